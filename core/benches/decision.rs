//! Latency of one saccade decision (batch 1, one thread): a plain timing loop, not criterion.
//!
//! `cargo bench -p cawm-core --bench decision` prints p50 / p99 / max per preset and precision
//! over individually timed `Agent::step` calls (foveation included), after a warm-up. Weights
//! are the tests' pseudo-random fixture: latency does not depend on their values. `paper`
//! (ResNet-18) is timed 20 times fewer.

#[path = "../tests/common/mod.rs"]
mod common;

use cawm_core::agent::{Agent, workspace_len};
use cawm_core::env::{Cell, Scene};
use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::weights::{Precision, Weights};
use std::hint::black_box;
use std::time::Instant;

fn main() {
    let scene_px = common::test_scene(1);
    let scene = Scene::new(&scene_px).unwrap();
    let runs: usize = std::env::var("DECISIONS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3000);
    println!(
        "kernel path {}; preset precision     p50 us     p99 us     max us   (n = {runs})",
        cawm_core::kernel_path()
    );
    for preset in Preset::ALL {
        let arch = ModelArch::new(preset, Variant::Byol);
        let runs = match preset {
            Preset::Paper => (runs / 20).max(1),
            _ => runs,
        };
        for precision in [Precision::F32, Precision::F16, Precision::Q8] {
            let only = std::env::var("ONLY").unwrap_or_default();
            if !only.is_empty() && only != format!("{}-{}", preset.name(), precision.name()) {
                continue;
            }
            let file = match precision {
                // The same weights, quantized by the export tool's quantizer.
                Precision::Q8 => common::q8::q8_file(&arch, 1),
                _ => common::valid_file(&arch, precision, 1),
            };
            let weights = Weights::from_bytes(&file).unwrap();
            let mut ws = vec![0.0f32; workspace_len(&arch)];
            let mut agent = Agent::new(weights, &mut ws).unwrap();
            let mut cell = Cell::new(16, 11).unwrap();
            let mut times = Vec::with_capacity(runs);
            for i in 0..runs + runs / 10 {
                if i % 25 == 0 {
                    agent.begin_episode_without_context().unwrap();
                }
                let t = Instant::now();
                let a = agent.step(black_box(&scene), cell).unwrap();
                let dt = t.elapsed();
                cell = a.apply(cell);
                if i >= runs / 10 {
                    times.push(dt.as_secs_f64() * 1e6);
                }
            }
            times.sort_by(f64::total_cmp);
            let q = |p: f64| times[((times.len() - 1) as f64 * p) as usize];
            println!(
                "{:6} {:9} {:10.1} {:10.1} {:10.1}",
                preset.name(),
                precision.name(),
                q(0.5),
                q(0.99),
                times[times.len() - 1]
            );
        }
    }
}
