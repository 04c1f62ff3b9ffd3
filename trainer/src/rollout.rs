//! The rollout buffer: whole episodes collected by batched forward passes, cut into sequences
//! for recurrent PPO (CleanRL's `ppo_atari_lstm.py` conventions, DESIGN.md's rounds).
//!
//! # Layout
//!
//! A round runs the `num_envs` slots of the [`VecEnv`] together, one batched forward per time
//! step for every slot. Each slot of a round is exactly one episode, so the buffer is a list of
//! [`EpisodeRecord`]s. An episode of `L` transitions keeps `L + 1` observations: `o_0 .. o_{L-1}`
//! where actions were taken, and the final observation `o_L`, which is forwarded too, so that
//! the last transition has a BYOL target (and an intrinsic reward) and a truncated episode can
//! bootstrap from `V(o_L)`.
//!
//! # Sequences (the update's unit)
//!
//! The `L + 1` observations of an episode are cut into chunks of `seq_len` ([`sequences`]);
//! a chunk starts from the closed-loop state that the rollout had before its first step
//! (zero at the episode start, where `episode_start` is 1; CleanRL stores the LSTM state at
//! sequence starts in the same way). A minibatch ([`build_batch`]) is a set of whole chunks,
//! padded to `seq_len`:
//!
//! - `ppo_mask[t] = 1` where `o_t` is a step with an action (`t < L`), 0 at the final
//!   observation and at padding;
//! - `wm_mask[t, k-1]` = 1 for an open-loop prediction of `o_{t+k}` that stays inside the chunk's
//!   real observations (padding is marked as an episode start for
//!   [`open_loop_valid_mask`], so no prediction reaches it).

use burn::tensor::{Device, Int, Tensor, TensorData};
use cawm_core::env::{
    Cell, EnvError, EnvStep, NUM_ACTIONS, OBS_LEN, TaskId, VecEnv, hwc_to_chw_f32,
};
use cawm_core::model::START_TOKEN;
use cawm_core::rng::Rng;

use crate::byol::open_loop_valid_mask;
use crate::nn::{Agent, LstmState};

/// One episode of a round, as the rollout saw it.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeRecord {
    /// The slot's true task (never a training signal for `byol`).
    pub task: TaskId,
    /// Observations `o_0 ..= o_L`, HWC `u8`, `(L + 1) * OBS_LEN` bytes (the last is the final one).
    pub obs: Vec<u8>,
    /// Actions `a_0 .. a_{L-1}`.
    pub actions: Vec<u32>,
    /// `log pi(a_t | o_<=t)` under the rollout's parameters, `L` entries.
    pub logprobs: Vec<f32>,
    /// `V(o_t)` for `t = 0 ..= L` (the last is `V` of the final observation).
    pub values: Vec<f32>,
    /// Extrinsic rewards of the `L` transitions.
    pub rewards: Vec<f32>,
    /// The episode ended by meeting the target.
    pub terminated: bool,
    /// The episode ended at the step budget.
    pub truncated: bool,
    /// Closed-loop hidden states `h_t` after each of the `L + 1` observations, `[(L + 1), hidden]`.
    pub h: Vec<f32>,
    /// Closed-loop cell states `c_t`, same layout as `h`.
    pub c: Vec<f32>,
    /// Gaze cells `l_0 ..= l_L` (start, then after each step): for diagnostics and scanpath
    /// analysis, never an input of the agent.
    pub cells: Vec<Cell>,
    /// `c_task` of the episode as the rollout fed it at every step (`context_dim` values;
    /// empty for `byol`).
    pub context: Vec<f32>,
}

impl EpisodeRecord {
    /// Number of transitions `L`.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// Whether the episode has no transition (never, for a collected one).
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Number of observations, `L + 1`.
    pub fn num_obs(&self) -> usize {
        self.actions.len() + 1
    }
}

/// What a rollout call needs besides the environment.
pub struct RolloutModel<'a> {
    /// The agent in inference mode (`valid()`, on a plain device).
    pub agent: &'a Agent,
    /// The plain device of `agent`.
    pub device: &'a Device,
    /// Context per slot, `[num_envs, context_dim]` row-major, or `None` (the `byol` variant).
    /// [`collect_round_with`] replaces it by the contexts it computes from each round's `o_0`.
    pub context: Option<&'a [f32]>,
}

/// Sample an action from `logits` with one uniform draw of `rng` (inverse CDF of the softmax,
/// in f64); returns the action and its log-probability.
///
/// # Example
///
/// Logits `[0, ln 3]` give probabilities `[1/4, 3/4]`: a draw `u < 0.25` picks 0 with
/// log-probability `ln(1/4)`, otherwise 1 with `ln(3/4)`.
pub fn sample_action(logits: &[f32], rng: &mut Rng) -> (u32, f32) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
    let sum: f64 = logits.iter().map(|&l| (l as f64 - max).exp()).sum();
    let log_z = max + sum.ln();
    let u = rng.next_f32() as f64 * sum;
    let mut acc = 0.0;
    let mut pick = logits.len() - 1;
    for (i, &l) in logits.iter().enumerate() {
        acc += (l as f64 - max).exp();
        if u < acc {
            pick = i;
            break;
        }
    }
    (pick as u32, (logits[pick] as f64 - log_z) as f32)
}

/// The index of the largest logit (the first on ties).
pub fn argmax(logits: &[f32]) -> u32 {
    let mut best = 0;
    for (i, &l) in logits.iter().enumerate() {
        if l > logits[best] {
            best = i;
        }
    }
    best as u32
}

/// One batched step of the closed loop for `n` slots: `obs` (HWC, `n * OBS_LEN`), previous
/// actions (`START_TOKEN` at an episode start), `start[i]` resets slot `i` before the step.
/// Returns logits `[n, 81]`, values `[n]` and the new state.
pub fn step_batch(
    model: &RolloutModel<'_>,
    obs: &[u8],
    prev_actions: &[i64],
    start: &[f32],
    state: Option<LstmState>,
) -> Result<(Vec<f32>, Vec<f32>, LstmState), EnvError> {
    let n = prev_actions.len();
    let mut chw = vec![0.0f32; n * OBS_LEN];
    hwc_to_chw_f32(obs, &mut chw)?;
    let d = model.device;
    let obs_t = Tensor::<5>::from_data(TensorData::new(chw, [n, 1, 3, 84, 84]), d);
    let prev_t = Tensor::<2, Int>::from_data(TensorData::new(prev_actions.to_vec(), [n, 1]), d);
    let start_t = Tensor::<2>::from_data(TensorData::new(start.to_vec(), [n, 1]), d);
    let context = model.context.map(|c| {
        let dim = c.len() / n.max(1);
        Tensor::<3>::from_data(TensorData::new(c.to_vec(), [n, 1, dim]), d)
    });
    let (out, state) = model.agent.forward(obs_t, prev_t, start_t, context, state);
    let logits = to_vec(out.logits.reshape([n * NUM_ACTIONS]));
    let values = to_vec(out.values.reshape([n]));
    Ok((logits, values, state))
}

/// A tensor's values as `f32`.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("an f32 tensor")
}

/// Run one round of `env` to its end: reset, then one batched forward per time step for all
/// slots, actions sampled from the logits with `rng`. Returns one record per slot and the
/// number of environment steps taken.
pub fn collect_round(
    env: &mut VecEnv<'_>,
    model: &RolloutModel<'_>,
    rng: &mut Rng,
) -> Result<Vec<EpisodeRecord>, EnvError> {
    let fixed = model.context.map(<[f32]>::to_vec);
    collect_round_with(env, model, rng, &mut |_, _| fixed.clone())
}

/// Computes the context of a round's slots from their first observations and tasks (see
/// [`collect_round_with`]).
pub type ContextFn<'a> = dyn FnMut(&[u8], &[TaskId]) -> Option<Vec<f32>> + 'a;

/// [`collect_round`] with the context of each slot computed once per round, after the reset,
/// by `context_of(first observations (HWC, n * OBS_LEN), the slots' tasks)` (`[n, dim]`
/// row-major, or `None`); the tasks are for the oracle variant only.
pub fn collect_round_with(
    env: &mut VecEnv<'_>,
    model: &RolloutModel<'_>,
    rng: &mut Rng,
    context_of: &mut ContextFn<'_>,
) -> Result<Vec<EpisodeRecord>, EnvError> {
    let n = env.num_envs();
    let mut obs = vec![0u8; n * OBS_LEN];
    env.reset_round(&mut obs)?;
    let context = context_of(&obs, env.tasks());
    let dim = context.as_ref().map_or(0, |c| c.len() / n.max(1));
    let model = &RolloutModel {
        agent: model.agent,
        device: model.device,
        context: context.as_deref(),
    };
    let mut records: Vec<EpisodeRecord> = env
        .tasks()
        .iter()
        .enumerate()
        .map(|(i, &task)| EpisodeRecord {
            task,
            context: context
                .as_ref()
                .map_or(Vec::new(), |c| c[i * dim..(i + 1) * dim].to_vec()),
            obs: Vec::new(),
            actions: Vec::new(),
            logprobs: Vec::new(),
            values: Vec::new(),
            rewards: Vec::new(),
            terminated: false,
            truncated: false,
            h: Vec::new(),
            c: Vec::new(),
            cells: Vec::new(),
        })
        .collect();
    for (r, e) in records.iter_mut().zip(env.episodes()) {
        r.cells.push(e.cell());
    }
    // `ended[i]`: the env step that ended slot i has happened; `finished[i]`: its final
    // observation has been forwarded and recorded too.
    let mut ended = vec![false; n];
    let mut finished = vec![false; n];
    let mut prev = vec![START_TOKEN as i64; n];
    let mut start = vec![1.0f32; n];
    let mut state = None;
    let mut actions = vec![0u32; n];
    let mut steps = vec![EnvStep::default(); n];
    loop {
        let (logits, values, new_state) = step_batch(model, &obs, &prev, &start, state)?;
        let h = to_vec(new_state.h.clone());
        let c = to_vec(new_state.c.clone());
        let hidden = h.len() / n;
        for i in 0..n {
            if finished[i] {
                continue;
            }
            let r = &mut records[i];
            r.obs
                .extend_from_slice(&obs[i * OBS_LEN..(i + 1) * OBS_LEN]);
            r.values.push(values[i]);
            r.h.extend_from_slice(&h[i * hidden..(i + 1) * hidden]);
            r.c.extend_from_slice(&c[i * hidden..(i + 1) * hidden]);
            if ended[i] {
                finished[i] = true;
                continue;
            }
            let (a, logp) = sample_action(&logits[i * NUM_ACTIONS..(i + 1) * NUM_ACTIONS], rng);
            actions[i] = a;
            r.actions.push(a);
            r.logprobs.push(logp);
            prev[i] = a as i64;
        }
        if finished.iter().all(|&f| f) {
            break;
        }
        state = Some(new_state);
        start.fill(0.0);
        env.step(&actions, &mut obs, &mut steps)?;
        for (i, s) in steps.iter().enumerate() {
            if s.active {
                let r = &mut records[i];
                r.rewards.push(s.reward);
                r.cells.push(s.cell);
                r.terminated = s.terminated;
                r.truncated = s.truncated;
                ended[i] = s.terminated || s.truncated;
            }
        }
    }
    Ok(records)
}

/// One chunk of an episode's observations: `episode`, observation indices `start .. start+len`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SeqIndex {
    /// Index of the episode in the buffer.
    pub episode: usize,
    /// First observation index.
    pub start: usize,
    /// Real observations in the chunk (`1 ..= seq_len`).
    pub len: usize,
}

/// Cut every episode's observations into chunks of `seq_len` (the last one shorter).
///
/// # Example
///
/// Episodes with 26 and 3 observations, `seq_len` 16: `(0, 0, 16)`, `(0, 16, 10)`, `(1, 0, 3)`.
pub fn sequences(num_obs: &[usize], seq_len: usize) -> Vec<SeqIndex> {
    let mut out = Vec::new();
    for (episode, &n) in num_obs.iter().enumerate() {
        let mut start = 0;
        while start < n {
            let len = seq_len.min(n - start);
            out.push(SeqIndex {
                episode,
                start,
                len,
            });
            start += len;
        }
    }
    out
}

/// A padded minibatch of whole sequences, as flat row-major buffers (`B` sequences of `T`).
#[derive(Clone, Debug, PartialEq)]
pub struct SeqBatch {
    /// Sequences `B`.
    pub batch: usize,
    /// Steps per sequence `T` (`seq_len`).
    pub seq_len: usize,
    /// Observations CHW f32 `[B, T, 3, 84, 84]` (padding 0).
    pub obs: Vec<f32>,
    /// `a_{t-1}` (`START_TOKEN` at an episode start and at padding) `[B, T]`.
    pub prev_actions: Vec<i64>,
    /// 1 where `o_t` begins an episode (and at padding) `[B, T]`.
    pub episode_start: Vec<f32>,
    /// `a_t` (0 at the final observation and at padding) `[B, T]`.
    pub actions: Vec<i64>,
    /// Rollout log-probabilities `[B, T]`.
    pub old_logprobs: Vec<f32>,
    /// Rollout values `[B, T]`.
    pub old_values: Vec<f32>,
    /// GAE advantages `[B, T]`.
    pub advantages: Vec<f32>,
    /// GAE returns `[B, T]`.
    pub returns: Vec<f32>,
    /// 1 for steps with an action `[B, T]`.
    pub ppo_mask: Vec<f32>,
    /// Hindsight shortcut action of each step of a successful episode `[B, T]`
    /// ([`crate::shortcut`]); 0 elsewhere.
    pub shortcut_actions: Vec<i64>,
    /// 1 where `shortcut_actions` holds a label `[B, T]`.
    pub shortcut_mask: Vec<f32>,
    /// Valid open-loop predictions `[B, T, K]`.
    pub wm_mask: Vec<f32>,
    /// EMA-target embeddings of the observations `[B, T, F]` (padding 0).
    pub target_z: Vec<f32>,
    /// `c_task` of each sequence's episode at every step `[B, T, context_dim]` (padding 0;
    /// empty for `byol`).
    pub context: Vec<f32>,
    /// True task of each sequence's episode `[B]`: the oracle variant's input, nothing else.
    pub tasks: Vec<i64>,
    /// Closed-loop state before each sequence's first step `[B, hidden]` each.
    pub h0: Vec<f32>,
    /// See `h0`.
    pub c0: Vec<f32>,
}

impl SeqBatch {
    /// A batch of `batch` sequences of `seq_len` steps that is all padding: zero observations,
    /// every step an episode start after `START_TOKEN`, no step in any loss, zero context of
    /// `context_dim` per step; no world-model targets and no initial state (callers that need
    /// them fill `target_z`, `h0`, `c0`).
    pub fn padding(batch: usize, seq_len: usize, context_dim: usize) -> SeqBatch {
        let bt = batch * seq_len;
        SeqBatch {
            batch,
            seq_len,
            obs: vec![0.0; bt * OBS_LEN],
            prev_actions: vec![START_TOKEN as i64; bt],
            episode_start: vec![1.0; bt],
            actions: vec![0; bt],
            old_logprobs: vec![0.0; bt],
            old_values: vec![0.0; bt],
            advantages: vec![0.0; bt],
            returns: vec![0.0; bt],
            ppo_mask: vec![0.0; bt],
            shortcut_actions: vec![0; bt],
            shortcut_mask: vec![0.0; bt],
            wm_mask: Vec::new(),
            target_z: Vec::new(),
            context: vec![0.0; bt * context_dim],
            tasks: vec![0; batch],
            h0: Vec::new(),
            c0: Vec::new(),
        }
    }
}

/// Per-episode arrays the update reads besides the records.
pub struct EpisodeTargets<'a> {
    /// GAE advantages per episode, `L` each.
    pub advantages: &'a [Vec<f32>],
    /// GAE returns per episode, `L` each.
    pub returns: &'a [Vec<f32>],
    /// Target embeddings per episode, `(L + 1) * feature_dim` each.
    pub target_z: &'a [Vec<f32>],
    /// Feature size `F`.
    pub feature_dim: usize,
    /// Open-loop horizon `K`.
    pub horizon: usize,
}

/// Gather the sequences `seqs` into a padded [`SeqBatch`] of `seq_len` steps.
pub fn build_batch(
    records: &[EpisodeRecord],
    extra: &EpisodeTargets<'_>,
    seqs: &[SeqIndex],
    seq_len: usize,
) -> SeqBatch {
    let (b, t_len, f) = (seqs.len(), seq_len, extra.feature_dim);
    let hidden = records.first().map_or(0, |r| r.h.len() / r.num_obs());
    let cd = records.first().map_or(0, |r| r.context.len());
    let bt = b * t_len;
    let mut out = SeqBatch::padding(b, t_len, cd);
    out.target_z = vec![0.0; bt * f];
    out.tasks = seqs
        .iter()
        .map(|s| records[s.episode].task as i64)
        .collect();
    out.h0 = vec![0.0; b * hidden];
    out.c0 = vec![0.0; b * hidden];
    let mut wm_starts = vec![true; bt];
    for (j, s) in seqs.iter().enumerate() {
        let r = &records[s.episode];
        let l = r.len();
        let shortcut = crate::shortcut::shortcut_actions(&r.actions, r.terminated);
        if s.start > 0 {
            let p = (s.start - 1) * hidden;
            out.h0[j * hidden..(j + 1) * hidden].copy_from_slice(&r.h[p..p + hidden]);
            out.c0[j * hidden..(j + 1) * hidden].copy_from_slice(&r.c[p..p + hidden]);
        }
        let o = &mut out.obs[j * t_len * OBS_LEN..(j * t_len + s.len) * OBS_LEN];
        hwc_to_chw_f32(&r.obs[s.start * OBS_LEN..(s.start + s.len) * OBS_LEN], o)
            .expect("whole observations");
        for t in 0..s.len {
            let (i, e) = (j * t_len + t, s.start + t); // batch index, episode step
            wm_starts[i] = e == 0;
            out.episode_start[i] = if e == 0 { 1.0 } else { 0.0 };
            out.prev_actions[i] = if e == 0 {
                START_TOKEN as i64
            } else {
                r.actions[e - 1] as i64
            };
            out.old_values[i] = r.values[e];
            out.target_z[i * f..(i + 1) * f]
                .copy_from_slice(&extra.target_z[s.episode][e * f..(e + 1) * f]);
            out.context[i * cd..(i + 1) * cd].copy_from_slice(&r.context);
            if e < l {
                out.actions[i] = r.actions[e] as i64;
                out.old_logprobs[i] = r.logprobs[e];
                out.advantages[i] = extra.advantages[s.episode][e];
                out.returns[i] = extra.returns[s.episode][e];
                out.ppo_mask[i] = 1.0;
                if let Some(labels) = &shortcut {
                    out.shortcut_actions[i] = labels[e] as i64;
                    out.shortcut_mask[i] = 1.0;
                }
            }
        }
    }
    out.wm_mask = open_loop_valid_mask(&wm_starts, b, t_len, extra.horizon);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An episode of `l` transitions whose every number tells where it came from.
    fn record(l: usize, hidden: usize) -> EpisodeRecord {
        EpisodeRecord {
            task: 0,
            obs: (0..=l).flat_map(|t| vec![t as u8; OBS_LEN]).collect(),
            actions: (0..l as u32).map(|t| 10 + t).collect(),
            logprobs: (0..l).map(|t| -(t as f32)).collect(),
            values: (0..=l).map(|t| t as f32 * 0.5).collect(),
            rewards: vec![0.0; l],
            terminated: false,
            truncated: true,
            h: (0..=l).flat_map(|t| vec![t as f32; hidden]).collect(),
            c: (0..=l).flat_map(|t| vec![-(t as f32); hidden]).collect(),
            cells: vec![Cell::default(); l + 1],
            context: vec![0.5, -(l as f32)],
        }
    }

    #[test]
    fn episodes_cut_into_seq_len_chunks() {
        assert_eq!(
            sequences(&[26, 3], 16),
            vec![
                SeqIndex {
                    episode: 0,
                    start: 0,
                    len: 16
                },
                SeqIndex {
                    episode: 0,
                    start: 16,
                    len: 10
                },
                SeqIndex {
                    episode: 1,
                    start: 0,
                    len: 3
                },
            ]
        );
    }

    #[test]
    fn a_batch_pads_masks_and_starts_from_the_stored_state() {
        let (hidden, f, k, t_len) = (2, 1, 2, 4);
        let mut recs = vec![record(5, hidden), record(1, hidden)];
        recs[1].terminated = true;
        recs[1].truncated = false;
        let adv: Vec<Vec<f32>> = recs
            .iter()
            .map(|r| (0..r.len()).map(|t| t as f32 + 1.0).collect())
            .collect();
        let ret = adv.clone();
        let tz: Vec<Vec<f32>> = recs
            .iter()
            .map(|r| (0..r.num_obs()).map(|t| 100.0 + t as f32).collect())
            .collect();
        let extra = EpisodeTargets {
            advantages: &adv,
            returns: &ret,
            target_z: &tz,
            feature_dim: f,
            horizon: k,
        };
        // Episode 0 has 6 observations: chunks (0..4) and (4..6); episode 1 has 2: (0..2).
        let seqs = sequences(&[6, 2], t_len);
        assert_eq!(seqs.len(), 3);
        let b = build_batch(&recs, &extra, &seqs, t_len);
        // Second chunk of episode 0: steps 4, 5 (5 is the final observation), then padding.
        let row = |v: &[f32], j: usize| v[j * t_len..(j + 1) * t_len].to_vec();
        assert_eq!(row(&b.ppo_mask, 0), [1.0, 1.0, 1.0, 1.0]);
        assert_eq!(row(&b.ppo_mask, 1), [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(row(&b.ppo_mask, 2), [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(row(&b.episode_start, 0), [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(row(&b.episode_start, 1), [0.0, 0.0, 1.0, 1.0]);
        assert_eq!(
            &b.prev_actions[4..8],
            &[13, 14, START_TOKEN as i64, START_TOKEN as i64]
        );
        assert_eq!(&b.actions[4..8], &[14, 0, 0, 0]);
        assert_eq!(row(&b.old_values, 1), [2.0, 2.5, 0.0, 0.0]);
        assert_eq!(row(&b.advantages, 1), [5.0, 0.0, 0.0, 0.0]);
        assert_eq!(row(&b.target_z, 1), [104.0, 105.0, 0.0, 0.0]);
        // The episode's context at every real step, 0 at padding; the sequences' tasks.
        assert_eq!(
            &b.context[8..16],
            &[0.5, -5.0, 0.5, -5.0, 0.0, 0.0, 0.0, 0.0]
        );
        assert_eq!(&b.context[16..20], &[0.5, -1.0, 0.5, -1.0]);
        assert_eq!(b.tasks, [0, 0, 0]);
        // The second chunk starts from the state after observation 3; the others from zero.
        assert_eq!(b.h0, [0.0, 0.0, 3.0, 3.0, 0.0, 0.0]);
        assert_eq!(b.c0, [0.0, 0.0, -3.0, -3.0, 0.0, 0.0]);
        // Observations: chunk 1, step 1 holds o_5 (bytes 5 -> 5/255), padding is 0.
        let at = |j: usize, t: usize| b.obs[(j * t_len + t) * OBS_LEN];
        assert_eq!(
            (at(1, 0), at(1, 1), at(1, 2)),
            (4.0 / 255.0, 5.0 / 255.0, 0.0)
        );
        // World-model mask [t][k-1]: chunk 0 (4 real obs): t=0 [1,1], t=1 [1,1], t=2 [1,0], t=3 [0,0];
        // chunk 1 (2 real obs): t=0 [1, 0], rest 0; chunk 2 likewise.
        let m = |j: usize| b.wm_mask[j * t_len * k..(j + 1) * t_len * k].to_vec();
        assert_eq!(m(0), [1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0]);
        assert_eq!(m(1), [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(m(2), m(1));
        // Shortcut labels only for the successful episode (1): its one action is its own label.
        assert_eq!(row(&b.shortcut_mask, 0), [0.0; 4]);
        assert_eq!(row(&b.shortcut_mask, 2), [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(&b.shortcut_actions[8..10], &[10, 0]);
    }

    #[test]
    fn sampling_follows_the_softmax_and_reports_its_log_probability() {
        let logits = [0.0, 3f32.ln()];
        let mut rng = Rng::seed(1);
        let mut ones = 0;
        for _ in 0..4000 {
            let (a, lp) = sample_action(&logits, &mut rng);
            let expected = if a == 1 { 0.75f32.ln() } else { 0.25f32.ln() };
            assert!((lp - expected).abs() < 1e-6);
            ones += a as usize;
        }
        assert!(
            (2850..3150).contains(&ones),
            "{ones} of 4000 picked action 1"
        );
        assert_eq!(argmax(&[0.1, 2.0, 2.0, -1.0]), 1);
    }
}
