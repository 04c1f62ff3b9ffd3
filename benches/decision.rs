//! Latency of one saccade decision (`Agent::step`: foveation, encoder, LSTM step, actor,
//! argmax), batch 1, one thread, per preset x precision (f32, f16, q8), on the tests'
//! pseudo-random weights (latency does not depend on their values; q8 quantizes them with the
//! export tool's quantizer).
//!
//! ```sh
//! RUSTFLAGS="-C target-cpu=native" CARGO_TARGET_DIR=target/native cargo bench --bench decision
//! ```
//!
//! Without the flags an x86_64 build runs the portable kernels (`cawm_core::KERNEL_PATH` is
//! printed). Besides criterion's estimate of the mean, each case times `DECISIONS` (default 3000)
//! individual decisions after a warm-up and prints p50 / p99 / max and the fraction of one
//! core's f32 arithmetic limit (`cawm::latency::PEAK_F32_FLOPS`) that the median reaches, and
//! for q8 the fraction of the int8 (VNNI) limit, taken as four times the f32 one.
//! Run some cases only with `ONLY=small/f16,tiny` (substrings of `preset/precision`).
//!
//! Not in this bench: burn-flex batch-1 inference of the same weights, which needs the trainer
//! (burn) built under the bench profile (thin LTO, one codegen unit).

#[path = "../core/tests/common/mod.rs"]
mod common;

use cawm::latency::{Percentiles, decision_macs, fraction_of_limit};
use cawm_core::agent::{Agent, workspace_len_for};
use cawm_core::env::{Cell, Scene};
use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::weights::{Precision, Weights};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Instant;

/// Every (preset, precision) timed.
const CASES: [(Preset, Precision); 6] = [
    (Preset::Tiny, Precision::F32),
    (Preset::Tiny, Precision::F16),
    (Preset::Tiny, Precision::Q8),
    (Preset::Small, Precision::F32),
    (Preset::Small, Precision::F16),
    (Preset::Small, Precision::Q8),
];

fn decisions(c: &mut Criterion) {
    let scene_px = common::test_scene(1);
    let scene = Scene::new(&scene_px).unwrap();
    let runs: usize = std::env::var("DECISIONS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3000);
    let filter: Vec<String> = std::env::var("ONLY")
        .unwrap_or_default()
        .split(',')
        .filter(|f| !f.is_empty())
        .map(str::to_string)
        .collect();
    let mut table = Vec::new();
    let mut g = c.benchmark_group("decision");
    for (preset, precision) in CASES {
        let id = format!("{}/{}", preset.name(), precision.name());
        if !filter.is_empty() && !filter.iter().any(|f| id.contains(f.as_str())) {
            continue;
        }
        let arch = ModelArch::new(preset, Variant::Byol);
        let file = match precision {
            Precision::Q8 => common::q8::q8_file(&arch, 1),
            _ => common::valid_file(&arch, precision, 1),
        };
        let weights = Weights::from_bytes(&file).unwrap();
        let mut ws = vec![0.0f32; workspace_len_for(&arch, precision)];
        let mut agent = Agent::new(weights, &mut ws).unwrap();
        let mut cell = Cell::new(16, 11).unwrap();
        let mut step = |agent: &mut Agent<'_, '_>, i: usize| {
            if i.is_multiple_of(25) {
                agent.begin_episode_without_context().unwrap();
            }
            cell = agent.step(black_box(&scene), cell).unwrap().apply(cell);
        };
        // Individually timed decisions for the percentiles, after a 10% warm-up.
        let mut times = Vec::with_capacity(runs);
        for i in 0..runs + runs / 10 {
            let t = Instant::now();
            step(&mut agent, i);
            let dt = t.elapsed().as_secs_f64();
            if i >= runs / 10 {
                times.push(dt);
            }
        }
        if let Some(p) = Percentiles::of(&mut times) {
            table.push((id.clone(), arch, precision, p));
        }
        let mut i = 0;
        g.bench_function(id.as_str(), |b| {
            b.iter(|| {
                step(&mut agent, i);
                i += 1;
            })
        });
    }
    g.finish();
    println!(
        "\ndecision latency, kernel path `{}`, one thread, batch 1 ({} timed decisions each)",
        cawm_core::KERNEL_PATH,
        runs
    );
    println!("case        MFLOP   p50 us   p99 us   max us   of the f32 limit   of its own limit");
    for (id, arch, precision, p) in table {
        let f32_fraction = fraction_of_limit(&arch, p.p50);
        // int8 with VNNI: about four times the f32 arithmetic limit (the issue's anchor).
        let own = match precision {
            Precision::Q8 => f32_fraction / 4.0,
            _ => f32_fraction,
        };
        println!(
            "{id:10} {:6.2} {:8.1} {:8.1} {:8.1}   {:15.1}%   {:15.1}%",
            2.0 * decision_macs(&arch) as f64 / 1e6,
            p.p50 * 1e6,
            p.p99 * 1e6,
            p.max * 1e6,
            100.0 * f32_fraction,
            100.0 * own
        );
    }
}

criterion_group!(benches, decisions);
criterion_main!(benches);
