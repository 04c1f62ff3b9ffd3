//! The burn agent's evaluation trajectories, recorded step by step.
//!
//! The trainer's protocol ([`cawm_trainer::evaluate::evaluate`]): every task from its fixed,
//! seeded start cells ([`eval_starts`]), all episodes in one batch, here with argmax actions,
//! and `c_task` of each episode from the run's context source as the trainer's evaluation
//! computes it (`noise` from the stream of [`NOISE_SEED_SALT`]); each episode's context is kept.
//! Each step's logits and action are kept; observations are not (a `small` evaluation would
//! hold half a GiB of them): they are the glimpses at the cells the actions lead to, and
//! [`RecordedEpisode::replay`] regenerates them exactly.

use burn::tensor::Device;
use cawm_core::env::{Action, Cell, Episode, NUM_ACTIONS, OBS_LEN, Task, TaskId, foveate};
use cawm_core::model::START_TOKEN;
use cawm_core::rng::Rng;
use cawm_trainer::context::InferenceContext;
use cawm_trainer::evaluate::{EvalReport, Policy, eval_starts, evaluate};
use cawm_trainer::nn::{Agent, LstmState};
use cawm_trainer::rollout::{RolloutModel, argmax, step_batch};

use crate::{ExportError, Trained};

/// One evaluation episode of the burn agent.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedEpisode {
    /// The task.
    pub task: TaskId,
    /// The start cell.
    pub start: Cell,
    /// The action of every step (argmax of the logits).
    pub actions: Vec<u32>,
    /// The logits of every step, `NUM_ACTIONS` per step.
    pub logits: Vec<f32>,
    /// The `c_task` burn used (`context_dim` values; empty for `byol`).
    pub context: Vec<f32>,
}

impl RecordedEpisode {
    /// Number of decisions.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// Whether no decision was recorded.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// The logits of step `t`.
    pub fn step_logits(&self, t: usize) -> &[f32] {
        &self.logits[t * NUM_ACTIONS..(t + 1) * NUM_ACTIONS]
    }

    /// Replay the episode through the rules: `f(t, glimpse)` for every step, in order, with the
    /// observation the agent saw at step `t`.
    pub fn replay(&self, tasks: &[Task<'_>], mut f: impl FnMut(usize, &[u8; OBS_LEN])) {
        let task = &tasks[self.task as usize];
        let mut episode = Episode::new(task.target, self.start);
        let mut obs = [0u8; OBS_LEN];
        for (t, &a) in self.actions.iter().enumerate() {
            foveate(&task.scene, episode.cell(), &mut obs);
            f(t, &obs);
            let _ = episode.step(Action::new(a).unwrap_or(Action::STAY));
        }
    }
}

/// The burn agent's evaluation: every episode's steps, and the protocol's report.
#[derive(Clone, Debug)]
pub struct Recording {
    /// Episodes in the protocol's order (task by task, start cells in order).
    pub episodes: Vec<RecordedEpisode>,
    /// Success rate and mean steps, as the trainer's evaluation reports them.
    pub report: EvalReport,
}

impl Recording {
    /// Decisions in all.
    pub fn steps(&self) -> usize {
        self.episodes.iter().map(RecordedEpisode::len).sum()
    }
}

/// Mixed into the evaluation seed for the `noise` variant's draws (as the trainer's evaluation
/// does with its own salt: the draws differ from the run's, the distribution is the same).
pub const NOISE_SEED_SALT: u64 = 0x0015e;

/// Record the argmax evaluation of `trained` on `ids` (`starts_per_task` each, start cells of
/// `seed`).
pub fn record(
    trained: &Trained,
    tasks: &[Task<'_>],
    ids: &[TaskId],
    starts_per_task: usize,
    seed: u64,
) -> Result<Recording, ExportError> {
    if let Some(&bad) = ids.iter().find(|&&id| id as usize >= tasks.len()) {
        return Err(ExportError::Usage(format!(
            "task {bad}: the manifest has tasks 0..{}",
            tasks.len()
        )));
    }
    let device = burn::tensor::Device::flex();
    let mut episodes = Vec::with_capacity(ids.len() * starts_per_task);
    for &id in ids {
        for start in eval_starts(seed, id, starts_per_task) {
            episodes.push(RecordedEpisode {
                task: id,
                start,
                actions: Vec::new(),
                logits: Vec::new(),
                context: Vec::new(),
            });
        }
    }
    let mut recorder = Recorder {
        agent: &trained.agent,
        device: &device,
        source: &trained.context,
        noise: Rng::stream(seed ^ NOISE_SEED_SALT, 0),
        context: None,
        episodes,
        state: None,
        prev: Vec::new(),
        start: Vec::new(),
    };
    let report = evaluate(tasks, ids, starts_per_task, seed, &mut recorder);
    Ok(Recording {
        episodes: recorder.episodes,
        report,
    })
}

/// The trainer's evaluation policy with argmax actions, keeping every step's logits.
struct Recorder<'a> {
    agent: &'a Agent,
    device: &'a Device,
    source: &'a InferenceContext,
    noise: Rng,
    /// `c_task` of every slot, `[n, context_dim]`, or `None` (`byol`).
    context: Option<Vec<f32>>,
    episodes: Vec<RecordedEpisode>,
    state: Option<LstmState>,
    prev: Vec<i64>,
    start: Vec<f32>,
}

impl Policy for Recorder<'_> {
    fn begin(&mut self, obs: &[u8], tasks: &[TaskId]) {
        let n = obs.len() / OBS_LEN;
        assert_eq!(n, self.episodes.len(), "one slot per recorded episode");
        debug_assert!(self.episodes.iter().zip(tasks).all(|(e, &t)| e.task == t));
        self.context = self
            .source
            .contexts(obs, tasks, &mut self.noise, self.device);
        if let Some(c) = &self.context {
            let d = c.len() / n.max(1);
            for (e, row) in self.episodes.iter_mut().zip(c.chunks(d.max(1))) {
                e.context = row.to_vec();
            }
        }
        self.state = None;
        self.prev = vec![START_TOKEN as i64; n];
        self.start = vec![1.0; n];
    }

    fn act(&mut self, obs: &[u8], active: &[bool], actions: &mut [u32]) {
        let model = RolloutModel {
            agent: self.agent,
            device: self.device,
            context: self.context.as_deref(),
        };
        let (logits, _, state) =
            step_batch(&model, obs, &self.prev, &self.start, self.state.take())
                .expect("evaluation buffers hold whole observations");
        self.state = Some(state);
        self.start.fill(0.0);
        for (i, a) in actions.iter_mut().enumerate() {
            if !active[i] {
                continue;
            }
            let l = &logits[i * NUM_ACTIONS..(i + 1) * NUM_ACTIONS];
            *a = argmax(l);
            self.prev[i] = *a as i64;
            let e = &mut self.episodes[i];
            e.actions.push(*a);
            e.logits.extend_from_slice(l);
        }
    }
}
