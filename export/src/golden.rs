//! Golden vectors: inputs and the core's outputs, written once, checked by the core's tests.
//!
//! A golden set for a weight file `NAME.safetensors` is `NAME.golden.safetensors` beside it, a
//! safetensors file (readable anywhere) holding:
//!
//! | tensor | dtype | shape | meaning |
//! |--------|-------|-------|---------|
//! | `obs` | `U8` | `[n, 84, 84, 3]` | the glimpses, HWC, in decision order |
//! | `episode_start` | `U8` | `[n]` | 1 where an episode begins (`begin_episode` before it) |
//! | `logits` | `F32` | `[n, 81]` | the actor's logits of each decision (q8: `q / 2^16`, exact) |
//! | `actions` | `I32` | `[n]` | the argmax action of each decision |
//! | `task` | `I32` | `[n]` | the task of each decision's episode (the `oracle`'s context) |
//!
//! and metadata `format` (`cawm-golden 1`), `weights` (the weight file's name), `precision`.
//! Each episode starts as its variant does: `begin_episode` on the first glimpse (`byol`,
//! `cawm`: the context inferred by the core), `begin_episode_for_task` (`oracle`), or
//! `begin_episode_with_noise` with one `Rng::seed(GOLDEN_NOISE_SEED)` for all episodes, in
//! order (`noise`).
//! The episodes ([`GOLDEN_EPISODES`]) are short closed-loop runs of the core on shipped scenes:
//! each decision's action moves the gaze for the next glimpse. `q8` outputs must be reproduced
//! bit for bit on every platform; `f32` and `f16` bit for bit from run to run, and to 1e-5 of
//! the logits' scale across kernels and platforms.

use cawm_core::agent::{Agent, workspace_len};
use cawm_core::env::{Cell, NUM_ACTIONS, OBS_CHANNELS, OBS_LEN, OBS_SIZE, Task, TaskId, foveate};
use cawm_core::model::Variant;
use cawm_core::rng::Rng;
use cawm_core::weights::{DType, Weights};

use crate::ExportError;
use crate::file::{StoredTensor, encode};

/// The golden episodes: task, start cell (col, row), decisions.
pub const GOLDEN_EPISODES: [(TaskId, (i32, i32), usize); 2] = [(3, (2, 5), 3), (11, (30, 19), 3)];

/// The seed of the `noise` variant's draws in golden vectors.
pub const GOLDEN_NOISE_SEED: u64 = 2026;

/// Value of the `format` metadata key.
pub const GOLDEN_FORMAT: &str = "cawm-golden 1";

/// The golden set of the weight file `weights_name` (`weights` its bytes) on `tasks`.
pub fn golden(
    weights_name: &str,
    weights: &[u8],
    tasks: &[Task<'_>],
) -> Result<Vec<u8>, ExportError> {
    let w = Weights::from_bytes(weights)
        .map_err(|e| ExportError::file(weights_name, format!("the core refuses it: {e}")))?;
    let precision = w.precision();
    let mut ws = vec![0.0f32; workspace_len(w.arch())];
    let refuse = |e: cawm_core::agent::AgentError| {
        ExportError::file(weights_name, format!("the core cannot run it: {e}"))
    };
    let mut agent = Agent::new(w, &mut ws).map_err(refuse)?;
    let (mut obs, mut starts, mut logits, mut actions) = (vec![], vec![], vec![], vec![]);
    let mut task_of = Vec::new();
    let mut noise = Rng::seed(GOLDEN_NOISE_SEED);
    let mut glimpse = [0u8; OBS_LEN];
    for &(task, (col, row), decisions) in &GOLDEN_EPISODES {
        let t = tasks.get(task as usize).ok_or_else(|| {
            ExportError::Usage(format!(
                "golden vectors use task {task}; the manifest has {}",
                tasks.len()
            ))
        })?;
        let mut cell = Cell::clipped(col, row);
        for k in 0..decisions {
            foveate(&t.scene, cell, &mut glimpse);
            if k == 0 {
                match agent.arch().variant {
                    Variant::Oracle => agent.begin_episode_for_task(task),
                    Variant::Noise => agent.begin_episode_with_noise(&mut noise),
                    Variant::Byol | Variant::Cawm => agent.begin_episode(&glimpse),
                }
                .map_err(refuse)?;
            }
            task_of.push(task as i32);
            let a = agent.decide(&glimpse).map_err(refuse)?;
            obs.extend_from_slice(&glimpse);
            starts.push((k == 0) as u8);
            let mut l = [0.0f32; NUM_ACTIONS];
            agent.logits_f32_into(&mut l);
            logits.extend_from_slice(&l);
            actions.push(a.index() as i32);
            cell = a.apply(cell);
        }
    }
    let n = starts.len();
    let tensors = [
        StoredTensor {
            name: "obs".into(),
            dtype: DType::U8,
            shape: vec![n, OBS_SIZE, OBS_SIZE, OBS_CHANNELS],
            data: obs,
        },
        StoredTensor {
            name: "episode_start".into(),
            dtype: DType::U8,
            shape: vec![n],
            data: starts,
        },
        StoredTensor {
            name: "logits".into(),
            dtype: DType::F32,
            shape: vec![n, NUM_ACTIONS],
            data: logits.iter().flat_map(|v| v.to_le_bytes()).collect(),
        },
        StoredTensor {
            name: "actions".into(),
            dtype: DType::I32,
            shape: vec![n],
            data: actions.iter().flat_map(|v| v.to_le_bytes()).collect(),
        },
        StoredTensor {
            name: "task".into(),
            dtype: DType::I32,
            shape: vec![n],
            data: task_of.iter().flat_map(|v| v.to_le_bytes()).collect(),
        },
    ];
    let meta = [
        ("format", GOLDEN_FORMAT),
        ("weights", weights_name),
        ("precision", precision.name()),
    ]
    .map(|(k, v)| (k.to_string(), v.to_string()));
    Ok(encode(&tensors, &meta))
}
