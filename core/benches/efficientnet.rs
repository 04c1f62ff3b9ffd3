//! Latency of one EfficientNet-Lite0 context inference (batch 1, one thread): the pooled
//! 1280-d feature of an 84 x 84 glimpse, run at 84 and upsampled to 224, f32 and f16 weights.
//! A plain timing loop like `decision`: p50 / p99 / max over individually timed calls after a
//! warm-up. Weights are pseudo-random (latency does not depend on their values).
//!
//! `cargo bench -p cawm-core --bench efficientnet` (`RUNS=n` to change the count, default 100).

#[path = "../tests/common/mod.rs"]
mod common;

use cawm_core::agent::efficientnet::{efficientnet_features, efficientnet_workspace_len};
use cawm_core::model::{EfficientNetArch, TensorName};
use cawm_core::rng::Rng;
use cawm_core::weights::EfficientNetWeights;
use cawm_core::weights::efficientnet::{CLASSIFIER_PREFIX, KEY_ARCHITECTURE, LITE0_NAME};
use common::{Entry, as_f16, write};
use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::Instant;

fn random_file(precision: &str, seed: u64) -> Vec<u8> {
    let mut rng = Rng::seed(seed);
    let mut entries = Vec::new();
    EfficientNetArch::LITE0.for_each_tensor(TensorName::new(CLASSIFIER_PREFIX), true, |t| {
        let fan_in: usize = t.shape()[1..].iter().product::<usize>().max(1);
        let scale = if t.rank > 1 {
            (3.0 / fan_in as f32).sqrt()
        } else {
            0.1
        };
        entries.push(Entry {
            name: t.name.as_str().to_string(),
            dtype: "F32".into(),
            shape: t.shape().to_vec(),
            values: (0..t.num_elements())
                .map(|_| scale * (2.0 * rng.next_f32() - 1.0))
                .collect(),
        });
    });
    if precision == "f16" {
        entries = as_f16(&entries);
    }
    let meta = BTreeMap::from([
        (KEY_ARCHITECTURE.to_string(), LITE0_NAME.to_string()),
        ("precision".to_string(), precision.to_string()),
    ]);
    write(&entries, &meta)
}

fn main() {
    let runs: usize = std::env::var("RUNS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100);
    let mut rng = Rng::seed(3);
    let glimpse: Vec<u8> = (0..84 * 84 * 3).map(|_| rng.below(256) as u8).collect();
    println!(
        "kernel path {}; EfficientNet-Lite0 context inference (84x84 glimpse)   p50 ms   p99 ms   max ms   (n = {runs})",
        cawm_core::kernel_path()
    );
    for precision in ["f32", "f16"] {
        let file = random_file(precision, 1);
        let w = EfficientNetWeights::from_bytes(&file).expect("the random file loads");
        for side in [84, 224] {
            let mut ws = vec![0.0f32; efficientnet_workspace_len(side)];
            let mut out = vec![0.0f32; 1280];
            for _ in 0..runs.div_ceil(10) {
                efficientnet_features(&w, &glimpse, 84, side, &mut ws, &mut out).unwrap();
            }
            let mut times: Vec<f64> = (0..runs)
                .map(|_| {
                    let t = Instant::now();
                    efficientnet_features(&w, black_box(&glimpse), 84, side, &mut ws, &mut out)
                        .unwrap();
                    black_box(&out);
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect();
            times.sort_by(|a, b| a.partial_cmp(b).unwrap());
            let q = |f: f64| times[((times.len() - 1) as f64 * f).round() as usize];
            println!(
                "{precision} at {side:3}x{side:<3} ({:.1} MB workspace)                     {:8.2} {:8.2} {:8.2}",
                ws.len() as f64 * 4.0 / 1e6,
                q(0.5),
                q(0.99),
                times[times.len() - 1]
            );
        }
    }
}
