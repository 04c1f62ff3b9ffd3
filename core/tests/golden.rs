//! Golden vectors written by `cawm-export golden` (see `cawm_export::golden`): for every
//! `tests/golden/NAME.golden.safetensors`, the weight file `NAME.safetensors` beside it run on
//! the stored observations must give the stored actions, and logits that are bit-identical
//! from run to run (whatever the workspace held before) and, against the stored ones,
//! bit-identical for `q8` and within 1e-5 of the logits' scale for `f32` / `f16` (whose
//! summation order may differ between kernels and platforms). Checked on every kernel path the
//! CPU has, one after another (`with_kernel_path`).
//!
//! Regenerate (after a change of the weight format or of the tiny preset):
//!
//! ```sh
//! cargo run --release -p cawm-trainer -- train --preset tiny --variant byol --episodes 64 --seed 0 --out runs/golden-tiny --quiet
//! for p in f32 f16 q8; do
//!   cargo run --release -p cawm-export -- export --run runs/golden-tiny --precision $p --out runs/tiny-$p.safetensors
//!   cargo run --release -p cawm-export -- golden --weights runs/tiny-$p.safetensors --out core/tests/golden
//! done
//! ```
//!
//! and the same for each variant with context, `V` in `cawm oracle noise` (files `tiny-V-*`;
//! episodes start as `cawm_export::golden` documents: `cawm` infers `c_task` from the first
//! glimpse, `oracle` embeds the stored task, `noise` draws from one seeded `Rng`):
//!
//! ```sh
//! for v in cawm oracle noise; do
//!   cargo run --release -p cawm-trainer -- train --preset tiny --variant $v --episodes 64 --seed 0 --out runs/golden-tiny-$v --quiet
//!   for p in f32 f16 q8; do
//!     cargo run --release -p cawm-export -- export --run runs/golden-tiny-$v --precision $p --out runs/tiny-$v-$p.safetensors
//!     cargo run --release -p cawm-export -- golden --weights runs/tiny-$v-$p.safetensors --out core/tests/golden
//!   done
//! done
//! ```

use std::path::PathBuf;

use cawm_core::agent::{Agent, workspace_len};
use cawm_core::env::{NUM_ACTIONS, OBS_LEN, Observation};
use cawm_core::model::Variant;
use cawm_core::rng::Rng;
use cawm_core::weights::{Precision, Unsupported, Weights, WeightsError};
use cawm_core::{KernelPath, with_kernel_path};

/// `cawm_export::golden::GOLDEN_NOISE_SEED` (the core's tests do not depend on the exporter).
const GOLDEN_NOISE_SEED: u64 = 2026;
use safetensors::SafeTensors;

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

/// Logits and actions of the core on the golden observations, with a workspace first filled
/// with `junk`. Episodes start as `cawm_export::golden` documents for each variant (`tasks`:
/// each decision's task).
fn run(
    weights: Weights<'_>,
    obs: &[u8],
    starts: &[u8],
    tasks: &[u16],
    junk: f32,
) -> (Vec<f32>, Vec<usize>) {
    let mut ws = vec![junk; workspace_len(weights.arch())];
    let mut agent = Agent::new(weights, &mut ws).unwrap();
    let (mut logits, mut actions) = (Vec::new(), Vec::new());
    let mut noise = Rng::seed(GOLDEN_NOISE_SEED);
    for (i, &start) in starts.iter().enumerate() {
        let o: &Observation = obs[i * OBS_LEN..(i + 1) * OBS_LEN].try_into().unwrap();
        if start == 1 {
            match agent.arch().variant {
                Variant::Oracle => agent.begin_episode_for_task(tasks[i]),
                Variant::Noise => agent.begin_episode_with_noise(&mut noise),
                Variant::Byol | Variant::Cawm => agent.begin_episode(o),
            }
            .unwrap();
        }
        actions.push(agent.decide(o).unwrap().index());
        let mut l = [0.0f32; NUM_ACTIONS];
        agent.logits_f32_into(&mut l);
        logits.extend_from_slice(&l);
    }
    (logits, actions)
}

fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

#[test]
fn golden_vectors_are_reproduced_on_every_kernel_path() {
    for p in KernelPath::ALL {
        match with_kernel_path(p, golden_vectors_are_reproduced) {
            Ok(()) => eprintln!("golden vectors: kernel path `{p}` checked"),
            Err(e) => eprintln!("golden vectors: kernel path `{p}` SKIPPED: {e}"),
        }
    }
}

/// Every golden set on the kernel path this thread runs.
fn golden_vectors_are_reproduced() {
    let mut files: Vec<PathBuf> = std::fs::read_dir(golden_dir())
        .expect("core/tests/golden holds the golden vectors")
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".golden.safetensors"))
        .collect();
    files.sort();
    // (variant, precision) of every set checked.
    let mut checked = Vec::new();
    for path in &files {
        let bytes = std::fs::read(path).unwrap();
        let golden = SafeTensors::deserialize(&bytes).unwrap();
        let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
        let meta = meta.metadata().clone().unwrap();
        assert_eq!(meta["format"], "cawm-golden 1", "{}", path.display());
        let weights_bytes = std::fs::read(golden_dir().join(&meta["weights"])).unwrap();
        let weights = match Weights::from_bytes(&weights_bytes) {
            Err(WeightsError::Unsupported(Unsupported::Q8Precision)) => {
                eprintln!(
                    "SKIPPED {}: this core does not load q8 files yet",
                    path.display()
                );
                continue;
            }
            w => w.unwrap(),
        };
        assert_eq!(weights.precision().name(), meta["precision"]);
        let obs = golden.tensor("obs").unwrap().data();
        let starts = golden.tensor("episode_start").unwrap().data();
        let want_logits = f32s(golden.tensor("logits").unwrap().data());
        let want_actions: Vec<usize> = golden
            .tensor("actions")
            .unwrap()
            .data()
            .chunks_exact(4)
            .map(|b| i32::from_le_bytes(b.try_into().unwrap()) as usize)
            .collect();
        assert_eq!(obs.len(), starts.len() * OBS_LEN);
        // Older golden sets have no `task` tensor (byol only: it is not read).
        let tasks: Vec<u16> = match golden.tensor("task") {
            Ok(t) => t
                .data()
                .chunks_exact(4)
                .map(|b| i32::from_le_bytes(b.try_into().unwrap()) as u16)
                .collect(),
            Err(_) => vec![0; starts.len()],
        };
        let (logits, actions) = run(weights, obs, starts, &tasks, 0.0);
        let (again, _) = run(weights, obs, starts, &tasks, 1e30);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(&logits),
            bits(&again),
            "{}: run to run",
            path.display()
        );
        assert_eq!(actions, want_actions, "{}: actions", path.display());
        if weights.precision() == Precision::Q8 {
            assert_eq!(
                bits(&logits),
                bits(&want_logits),
                "{}: q8 bits",
                path.display()
            );
        }
        for (step, (got, want)) in logits
            .chunks(NUM_ACTIONS)
            .zip(want_logits.chunks(NUM_ACTIONS))
            .enumerate()
        {
            let scale = want.iter().fold(1.0f32, |m, v| m.max(v.abs()));
            let err = got
                .iter()
                .zip(want)
                .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                err <= 1e-5 * scale,
                "{} step {step}: logits differ by {err} (scale {scale})",
                path.display()
            );
        }
        checked.push((weights.arch().variant, weights.precision()));
    }
    for variant in Variant::ALL {
        for precision in Precision::ALL {
            assert!(
                checked.contains(&(variant, precision)),
                "no {variant} {precision} golden vectors checked in {}: {files:?}",
                golden_dir().display()
            );
        }
    }
}
