//! Golden vectors written by `cawm-export golden` (see `cawm_export::golden`): for every
//! `tests/golden/NAME.golden.safetensors`, the weight file `NAME.safetensors` beside it run on
//! the stored observations must give the stored actions, and logits that are bit-identical
//! from run to run (whatever the workspace held before) and, against the stored ones,
//! bit-identical for `q8` and within 1e-5 of the logits' scale for `f32` / `f16` (whose
//! summation order may differ between kernels and platforms).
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

use std::path::PathBuf;

use cawm_core::agent::{Agent, workspace_len};
use cawm_core::env::{NUM_ACTIONS, OBS_LEN, Observation};
use cawm_core::weights::{Precision, Unsupported, Weights, WeightsError};
use safetensors::SafeTensors;

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

/// Logits and actions of the core on the golden observations, with a workspace first filled
/// with `junk`.
fn run(weights: Weights<'_>, obs: &[u8], starts: &[u8], junk: f32) -> (Vec<f32>, Vec<usize>) {
    let mut ws = vec![junk; workspace_len(weights.arch())];
    let mut agent = Agent::new(weights, &mut ws).unwrap();
    let (mut logits, mut actions) = (Vec::new(), Vec::new());
    for (i, &start) in starts.iter().enumerate() {
        let o: &Observation = obs[i * OBS_LEN..(i + 1) * OBS_LEN].try_into().unwrap();
        if start == 1 {
            agent.begin_episode(o).unwrap();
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
fn golden_vectors_are_reproduced() {
    let mut files: Vec<PathBuf> = std::fs::read_dir(golden_dir())
        .expect("core/tests/golden holds the golden vectors")
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(".golden.safetensors"))
        .collect();
    files.sort();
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
        let (logits, actions) = run(weights, obs, starts, 0.0);
        let (again, _) = run(weights, obs, starts, 1e30);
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
        checked.push(meta["precision"].clone());
    }
    assert!(
        checked.iter().any(|p| p == "f32"),
        "no f32 golden vectors checked in {}: {files:?}",
        golden_dir().display()
    );
}
