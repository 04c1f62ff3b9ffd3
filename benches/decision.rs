//! Latency of one saccade decision, batch 1, one thread, per preset x precision (f32, f16, q8),
//! and burn-flex batch-1 inference of the same weights in the same run.
//!
//! The weights are a seeded fresh init of the trainer's burn agent (`init_agent`, inference
//! mode), exported by `cawm-export`'s library (BatchNorm folded, the core's layout) to f32 and
//! f16 files and quantized to q8 with its quantizer, calibrated on glimpses of a test scene
//! (latency does not depend on the values). The core times `Agent::step` (foveation, encoder,
//! LSTM step, actor, argmax); burn times the trainer's rollout step at batch 1
//! (`rollout::step_batch`: the glimpse to CHW f32, one `Agent::forward` of one step with the
//! LSTM state carried over, logits and value read back), then the argmax.
//!
//! ```sh
//! cargo bench --bench decision
//! ```
//!
//! The core runs the best kernels of the CPU it runs on (`cawm_core::kernel_path()`, printed;
//! `CAWM_KERNEL_PATH=portable|avx2|avx512|avx512vnni` picks another the CPU has), so no
//! `-C target-cpu` is needed. Besides criterion's estimate of the mean, each case times `DECISIONS` (default
//! 3000; burn a tenth of that) individual decisions after a warm-up and prints p50 / p99 / max,
//! the fraction of one core's f32 arithmetic limit (`cawm::latency::peak_flops`: measured on
//! this core, or `CAWM_PEAK_GFLOPS`) that the
//! median reaches (for q8 also of the int8 (VNNI) limit, taken as four times the f32 one), and
//! how many times faster than burn's median on the same preset it is.
//! Run some cases only with `ONLY=small/f16,tiny` (substrings of `preset/precision`; burn's
//! cases are `preset/burn`).
//!
//! One thread for burn: burn-flex parallelizes with rayon (its own `par_iter`s and gemm's
//! `Parallelism::Rayon(0)`, which means `rayon::current_num_threads()`), so the bench makes the
//! global rayon pool one thread, the main thread itself (`use_current_thread`): every parallel
//! op then runs inline on the calling thread.

#[path = "../core/tests/common/mod.rs"]
mod common;

use burn::module::Module;
use burn::tensor::Device;
use cawm::latency::{Percentiles, decision_macs, fraction_of_limit};
use cawm_core::agent::{Agent, workspace_len_for};
use cawm_core::env::{Action, Cell, OBS_LEN, Scene, foveate};
use cawm_core::model::{ModelArch, Preset, START_TOKEN, Variant};
use cawm_core::weights::{Precision, Weights};
use cawm_export::file::{StoredTensor, encode};
use cawm_export::tensors::agent_tensors;
use cawm_export::weights::metadata;
use cawm_trainer::nn::init_agent;
use cawm_trainer::rollout::{RolloutModel, step_batch};
use criterion::measurement::WallTime;
use criterion::{BenchmarkGroup, Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Instant;

/// The presets timed, each at every precision and on burn.
const PRESETS: [Preset; 3] = [Preset::Tiny, Preset::Small, Preset::Paper];
/// `paper` decisions are about 35 times the arithmetic of `small`: they are timed this many
/// times fewer (and criterion takes 10 samples of them).
const PAPER_FEWER: usize = 20;
/// Seed of the burn init (and of the q8 calibration glimpses).
const SEED: u64 = 1;

/// One timed case: its name, architecture, precision (`None` for burn) and percentiles.
struct Row {
    id: String,
    arch: ModelArch,
    precision: Option<Precision>,
    p: Percentiles,
}

/// The core files of one burn agent's weights: f32, f16 and q8.
fn core_files(agent: &cawm_trainer::nn::Agent, arch: &ModelArch) -> Vec<(Precision, Vec<u8>)> {
    let tensors = agent_tensors(agent, arch).unwrap();
    let file = |precision: Precision, stored: Vec<StoredTensor>| {
        let bytes = encode(&stored, &metadata(arch, precision, &[]));
        Weights::from_bytes_for(&bytes, arch).expect("the core accepts the exported file");
        (precision, bytes)
    };
    let mut files = vec![
        file(
            Precision::F32,
            tensors.iter().map(StoredTensor::f32).collect(),
        ),
        file(
            Precision::F16,
            tensors.iter().map(StoredTensor::f16).collect(),
        ),
    ];
    {
        let q = cawm_export::quantize::quantize(
            arch,
            tensors
                .iter()
                .map(|t| (t.name.as_str(), t.shape.as_slice(), t.values.as_slice())),
            &common::q8::calibration_glimpses(100 + SEED, 16),
        )
        .unwrap();
        let q = q
            .into_iter()
            .map(|t| StoredTensor {
                name: t.name,
                dtype: t.dtype,
                shape: t.shape,
                data: t.data,
            })
            .collect();
        files.push(file(Precision::Q8, q));
    }
    files
}

/// Times `runs` individual calls of `step` after a 10% warm-up, then lets criterion time it.
fn time(
    g: &mut BenchmarkGroup<'_, WallTime>,
    id: &str,
    runs: usize,
    mut step: impl FnMut(usize),
) -> Option<Percentiles> {
    let mut times = Vec::with_capacity(runs);
    for i in 0..runs + runs / 10 {
        let t = Instant::now();
        step(i);
        let dt = t.elapsed().as_secs_f64();
        if i >= runs / 10 {
            times.push(dt);
        }
    }
    let mut i = runs + runs / 10;
    g.bench_function(id, |b| {
        b.iter(|| {
            step(i);
            i += 1;
        })
    });
    Percentiles::of(&mut times)
}

fn decisions(c: &mut Criterion) {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .use_current_thread()
        .build_global()
        .expect("the global rayon pool is built once, here");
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
    let wanted = |id: &str| filter.is_empty() || filter.iter().any(|f| id.contains(f.as_str()));
    let mut table = Vec::new();
    let mut g = c.benchmark_group("decision");
    for preset in PRESETS {
        let (runs, samples) = match preset {
            Preset::Paper => ((runs / PAPER_FEWER).max(1), 10),
            _ => (runs, 100),
        };
        g.sample_size(samples);
        let arch = ModelArch::new(preset, Variant::Byol);
        let device = Device::flex();
        device.seed(SEED);
        let burn_agent = init_agent(&arch, &device).valid();
        for (precision, file) in core_files(&burn_agent, &arch) {
            let id = format!("{}/{}", preset.name(), precision.name());
            if !wanted(&id) {
                continue;
            }
            let weights = Weights::from_bytes(&file).unwrap();
            let mut ws = vec![0.0f32; workspace_len_for(&arch, precision)];
            let mut agent = Agent::new(weights, &mut ws).unwrap();
            let mut cell = Cell::new(16, 11).unwrap();
            let step = |i: usize| {
                if i.is_multiple_of(25) {
                    agent.begin_episode_without_context().unwrap();
                }
                cell = agent.step(black_box(&scene), cell).unwrap().apply(cell);
            };
            if let Some(p) = time(&mut g, &id, runs, step) {
                table.push(Row {
                    id,
                    arch,
                    precision: Some(precision),
                    p,
                });
            }
        }
        let id = format!("{}/burn", preset.name());
        if !wanted(&id) {
            continue;
        }
        let model = RolloutModel {
            agent: &burn_agent,
            device: &device,
            context: None,
        };
        let (mut cell, mut state, mut prev) = (Cell::new(16, 11).unwrap(), None, START_TOKEN);
        let mut obs = [0u8; OBS_LEN];
        let step = |i: usize| {
            if i.is_multiple_of(25) {
                (state, prev) = (None, START_TOKEN);
            }
            foveate(black_box(&scene), cell, &mut obs);
            let start = [if state.is_none() { 1.0 } else { 0.0 }];
            let (logits, _, next) =
                step_batch(&model, &obs, &[prev as i64], &start, state.take()).unwrap();
            state = Some(next);
            prev = common::argmax(&logits);
            cell = Action::new(prev as u32).unwrap().apply(cell);
        };
        if let Some(p) = time(&mut g, &id, (runs / 10).max(1), step) {
            table.push(Row {
                id,
                arch,
                precision: None,
                p,
            });
        }
    }
    g.finish();
    print_table(&table, runs);
}

fn print_table(table: &[Row], runs: usize) {
    println!(
        "\ndecision latency, core kernel path `{}`, one thread, batch 1 ({} timed decisions each, \
         burn {}; paper {} times fewer)",
        cawm_core::kernel_path(),
        runs,
        (runs / 10).max(1),
        PAPER_FEWER
    );
    let (peak, source) = cawm::latency::peak_flops_and_source();
    println!(
        "f32 limit of this core: {:.0} GFLOP/s ({source})",
        peak / 1e9
    );
    println!(
        "case          MFLOP     p50 us     p99 us     max us   of the f32 limit   of its own limit   \
         x burn"
    );
    for r in table {
        let f32_fraction = fraction_of_limit(&r.arch, r.p.p50);
        // int8 with VNNI: about four times the f32 arithmetic limit (the issue's anchor).
        let own = match r.precision {
            Some(Precision::Q8) => f32_fraction / 4.0,
            _ => f32_fraction,
        };
        let burn = table
            .iter()
            .find(|b| b.precision.is_none() && b.arch == r.arch)
            .map_or(String::from("-"), |b| format!("{:.1}", b.p.p50 / r.p.p50));
        println!(
            "{:11} {:8.2} {:10.1} {:10.1} {:10.1}   {:15.1}%   {:15.1}%   {burn:>6}",
            r.id,
            2.0 * decision_macs(&r.arch) as f64 / 1e6,
            r.p.p50 * 1e6,
            r.p.p99 * 1e6,
            r.p.max * 1e6,
            100.0 * f32_fraction,
            100.0 * own
        );
    }
}

criterion_group!(benches, decisions);
criterion_main!(benches);
