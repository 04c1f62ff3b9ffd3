//! `multifoe.Agent`: the core's [`cawm_core::agent::Agent`] on a weight file written by
//! `cawm-export` (any variant, any precision), run from numpy observations.

use std::path::PathBuf;

use cawm_core::agent::{self, workspace_len_for};
use cawm_core::env::{NUM_ACTIONS, OBS_LEN, Observation};
use cawm_core::model::Variant;
use cawm_core::rng::Rng;
use cawm_core::weights::Weights;
use numpy::PyArray1;
use pyo3::prelude::*;

use crate::array::read_observation;
use crate::error::{type_error, value_error};

/// The weight bytes and the workspace, and the core's agent borrowing both.
#[ouroboros::self_referencing]
struct Owned {
    bytes: Box<[u8]>,
    ws: Vec<f32>,
    #[borrows(bytes, mut ws)]
    #[covariant]
    agent: agent::Agent<'this, 'this>,
}

/// A trained agent: `begin_episode(...)` at each episode start, then `step(obs)` per decision.
#[pyclass(module = "multifoe._native")]
pub struct Agent {
    owned: Owned,
    /// The agent's generator: the `noise` variant's contexts and sampled decisions.
    rng: Rng,
    source: String,
}

#[pymethods]
impl Agent {
    /// Load the weight file at `path` (a `str` or `os.PathLike`), or the file's `data` as
    /// `bytes`; `seed` seeds the agent's generator.
    #[new]
    #[pyo3(signature = (path=None, *, data=None, seed=0))]
    fn new(path: Option<PathBuf>, data: Option<Vec<u8>>, seed: u64) -> PyResult<Agent> {
        let (bytes, source) = match (path, data) {
            (Some(p), None) => {
                let b = std::fs::read(&p)
                    .map_err(|e| value_error(format!("{}: cannot read: {e}", p.display())))?;
                (b, p.display().to_string())
            }
            (None, Some(d)) => (d, "<bytes>".to_string()),
            _ => return Err(type_error("give either a path or data=bytes")),
        };
        let bytes = bytes.into_boxed_slice();
        let len = {
            let w =
                Weights::from_bytes(&bytes).map_err(|e| value_error(format!("{source}: {e}")))?;
            workspace_len_for(w.arch(), w.precision())
        };
        let owned = Owned::try_new(bytes, vec![0.0; len], |bytes, ws| {
            let w = Weights::from_bytes(bytes).map_err(|e| e.to_string())?;
            agent::Agent::new(w, ws).map_err(|e| e.to_string())
        })
        .map_err(|e| value_error(format!("{source}: {e}")))?;
        Ok(Agent {
            owned,
            rng: Rng::seed(seed),
            source,
        })
    }

    /// The file this agent was loaded from.
    #[getter]
    fn source(&self) -> &str {
        &self.source
    }

    /// `cawm`, `byol`, `oracle` or `noise`.
    #[getter]
    fn variant(&self) -> String {
        self.owned.borrow_agent().arch().variant.to_string()
    }

    /// `f32`, `f16` or `q8`.
    #[getter]
    fn precision(&self) -> String {
        self.owned.borrow_agent().weights().precision().to_string()
    }

    /// Restart the agent's generator from `seed`.
    fn seed(&mut self, seed: u64) {
        self.rng = Rng::seed(seed);
    }

    /// Start an episode in the variant's way: `cawm` infers its context from `obs` (the first
    /// observation, required); `byol` needs nothing (`obs` is ignored); `oracle` embeds `task`
    /// (required); `noise` draws a fresh context from the agent's generator.
    #[pyo3(signature = (obs=None, *, task=None))]
    fn begin_episode(&mut self, obs: Option<&Bound<'_, PyAny>>, task: Option<i64>) -> PyResult<()> {
        let variant = self.owned.borrow_agent().arch().variant;
        let rng = &mut self.rng;
        match variant {
            Variant::Cawm => {
                let obs = obs.ok_or_else(|| {
                    type_error("a cawm agent infers its context: begin_episode(first_obs)")
                })?;
                let mut o = [0u8; OBS_LEN];
                read_observation(obs, &mut o)?;
                self.owned.with_agent_mut(|a| a.begin_episode(&o))
            }
            Variant::Byol => self
                .owned
                .with_agent_mut(|a| a.begin_episode_without_context()),
            Variant::Oracle => {
                let task = task.ok_or_else(|| {
                    type_error("an oracle agent embeds the task: begin_episode(task=t)")
                })?;
                let task = u16::try_from(task)
                    .map_err(|_| value_error(format!("task {task} is out of range")))?;
                self.owned
                    .with_agent_mut(|a| a.begin_episode_for_task(task))
            }
            Variant::Noise => self
                .owned
                .with_agent_mut(|a| a.begin_episode_with_noise(rng)),
        }
        .map_err(value_error)
    }

    /// Start an episode with a given context (`float32` values, the architecture's context
    /// dimension), for any variant with a context.
    fn begin_episode_with_context(&mut self, context: Vec<f32>) -> PyResult<()> {
        self.owned
            .with_agent_mut(|a| a.begin_episode_with_context(&context))
            .map_err(value_error)
    }

    /// One decision on `obs` (`(84, 84, 3)` uint8): the action index in `0..81`, greedy
    /// (argmax of the logits) or, with `sample=True`, drawn from their softmax with the agent's
    /// generator.
    #[pyo3(signature = (obs, sample=false))]
    fn step(&mut self, obs: &Bound<'_, PyAny>, sample: bool) -> PyResult<usize> {
        let mut o: Observation = [0u8; OBS_LEN];
        read_observation(obs, &mut o)?;
        let rng = &mut self.rng;
        self.owned
            .with_agent_mut(|a| {
                if sample {
                    a.decide_sampled(&o, rng)
                } else {
                    a.decide(&o)
                }
            })
            .map(|a| a.index())
            .map_err(value_error)
    }

    /// The 81 logits of the last decision as `float32` (q8: the integer logits scaled by the
    /// format's fixed-point step, exactly as the core reports them).
    fn logits<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        let mut l = [0.0f32; NUM_ACTIONS];
        let n = self.owned.borrow_agent().logits_f32_into(&mut l);
        PyArray1::from_slice(py, &l[..n])
    }

    /// The context of the current episode (f32 / f16 files; empty for q8).
    fn context<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        PyArray1::from_slice(py, self.owned.borrow_agent().context())
    }
}
