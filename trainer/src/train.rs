//! `cawm-train train`: BYOL-Explore world model + recurrent PPO on Multi-FoE, one run on disk.
//!
//! The loop, top to bottom (CleanRL's `ppo_atari_lstm.py` with BYOL-Explore's intrinsic
//! reward):
//!
//! 1. setup: task set, config check, references, agent + EMA target encoder + AdamW, seeded
//!    Rng streams (or everything restored from the latest checkpoint with `--resume`);
//! 2. per update: `rounds_per_update` rounds of `num_envs` episodes ([`collect_round`], one
//!    batched forward per time step with the `valid()` model);
//! 3. intrinsic reward of every transition from the world model (no gradient), normalized by
//!    [`IntrinsicRewardNormalizer`]; `r = r_ext + intrinsic_coef * r_int`; GAE;
//! 4. `update_epochs` epochs over minibatches of whole sequences; loss = PPO + `wm_coef` * BYOL;
//!    global-norm clip; AdamW; EMA update of the target encoder after each step; target-KL early
//!    stop checked after each epoch (as CleanRL);
//! 5. evaluation every `eval_every_episodes` (checked at update boundaries), metrics.csv and
//!    curve.png rewritten; checkpoint every `checkpoint_every_episodes` (update boundaries only,
//!    with every piece of state, so a resumed run gives the same numbers);
//! 6. the final evaluation (`final_eval_starts_per_task` per task) -> `final_eval.json`.
//!
//! The context `c_task` of every variant comes from one [`ContextLearner`] (`crate::context`):
//! computed from each episode's `o_0` in the rollout (step 2) and the evaluations, fed to the
//! LSTM at every step of the update (4), and trained after each update (DINO for `cawm`, after
//! optional weights and pretraining before the first update; the oracle's embedding inside each
//! minibatch step). The places are marked `CONTEXT HOOK`. Each evaluation also logs the context
//! quality (`context/*` columns, `crate::probe`).
//!
//! Choices written down here:
//! - The EMA-target embeddings of a whole update's observations are computed once, after the
//!   rollout (with the target as it is then), and serve both the intrinsic reward and the BYOL
//!   targets of every minibatch of the update (the target moves by `1 - target_ema` per step;
//!   recomputing it per minibatch would cost another encoder pass).
//! - Open-loop predictions stay inside a sequence chunk (they never cross a chunk boundary).
//! - The evaluation runs on the training tasks (`tasks`, all 20 by default).
//! - An update never stops inside a round: the last update runs only the rounds still needed
//!   for `total_episodes` (so the count ends on a multiple of `num_envs`).

use crate::nn::init::DeviceRng;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device, Int, Tensor, TensorData};
use cawm_core::assets::TaskSet;
use cawm_core::env::{NUM_ACTIONS, OBS_LEN, Task, TaskId, VecEnv, hwc_to_chw_f32};
use cawm_core::model::{ModelArch, START_TOKEN, Variant};
use cawm_core::rng::Rng;
use serde::{Deserialize, Serialize};

use crate::byol::{
    IntrinsicRewardNormalizer, byol_loss, intrinsic_rewards, normalized_l2, open_loop_targets,
    open_loop_valid_mask,
};
use crate::config::{ConfigError, TrainConfig};
use crate::context::{ContextLearner, ContextMetrics, InferenceContext};
use crate::evaluate::{EvalReport, Policy, References, evaluate};
use crate::finite::{first_non_finite, record_error};
use crate::gae::{GaeInput, gae};
use crate::grad::{clip_grad_norm, global_grad_norm};
use crate::nn::{Agent, Encoder, EncoderConfig, LstmSequence, LstmState, ema_copy, ema_update};
use crate::nn::{encode_with, init_agent};
use crate::ppo::{PpoBatch, PpoCoefs, ppo_loss};
use crate::rollout::{
    EpisodeRecord, EpisodeTargets, RolloutModel, argmax, build_batch, collect_round_with,
    sample_action, sequences, step_batch, to_vec,
};
use crate::run::{
    MetricsRow, RunDir, RunError, decode_sections, encode_sections, read_state_section,
    state_section, write_atomic, write_metrics_csv,
};
use crate::shortcut_replay::ShortcutReplay;
use cawm_core::excerpt::{excerpt, one_line};

/// Why a training run could not start or go on.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// A configuration value breaks its rule.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The run folder or a checkpoint is unusable.
    #[error(transparent)]
    Run(#[from] RunError),
    /// The task manifest or a scene could not be read.
    #[error("{0}")]
    Assets(String),
    /// A command-line value or combination is unusable.
    #[error("{0}")]
    Usage(String),
    /// A checkpoint's contents do not fit this run.
    #[error("{path}: checkpoint does not fit this run: {reason}")]
    Checkpoint {
        /// The checkpoint.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// Training produced a NaN or an infinity: stopped before it reached a checkpoint.
    #[error(
        "{what} is not finite after {episodes} training episodes: training stopped; {}",
        last_good_text(.last_good)
    )]
    Diverged {
        /// What was not finite (a metric name, or a tensor).
        what: String,
        /// Training episodes when it was found.
        episodes: u64,
        /// The newest checkpoint on disk (every one written holds finite values only).
        last_good: Option<PathBuf>,
    },
    /// The environment refused a call (a bug, reported rather than panicking).
    #[error("environment: {0}")]
    Env(#[from] cawm_core::env::EnvError),
}

fn last_good_text(last_good: &Option<PathBuf>) -> String {
    match last_good {
        Some(p) => format!("the last good checkpoint is {}", p.display()),
        None => "no checkpoint had been written".to_string(),
    }
}

/// Everything one `train` call needs besides the config.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// The resolved config (on resume: the run folder's `config.toml`).
    pub config: TrainConfig,
    /// The run folder.
    pub out: PathBuf,
    /// Continue the run in `out` from its latest checkpoint.
    pub resume: bool,
    /// Stop (as if killed) after the first update that reaches this many training episodes,
    /// without a final checkpoint or evaluation: for testing resume. `None`: run to the end.
    pub stop_after_episodes: Option<u64>,
    /// Stop (as if killed) after the DINO pretraining checkpoint that reaches this many
    /// pretraining steps: for testing resume. `None`: run to the end.
    pub stop_after_dino_steps: Option<u64>,
    /// Draw a progress bar on stderr.
    pub progress: bool,
    /// On resume: where the run's task manifest is now (the scenes moved), instead of the path
    /// in its `config.toml`.
    pub manifest: Option<PathBuf>,
}

/// Per-update means (over every minibatch step of the update), in the metrics' fixed order.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateMetrics {
    /// `losses/policy`.
    pub policy: f64,
    /// `losses/value`.
    pub value: f64,
    /// `losses/entropy`.
    pub entropy: f64,
    /// `losses/approx_kl`.
    pub approx_kl: f64,
    /// `losses/clip_frac`.
    pub clip_frac: f64,
    /// `losses/byol`.
    pub byol: f64,
    /// `losses/grad_norm` (before clipping).
    pub grad_norm: f64,
    /// `losses/shortcut` (hindsight shortcut cross-entropy; 0 when `shortcut_coef` is 0).
    #[serde(default)]
    pub shortcut: f64,
    /// `charts/int_reward_mean` (normalized intrinsic reward per transition).
    pub int_reward_mean: f64,
    /// `charts/int_reward_std`.
    pub int_reward_std: f64,
    /// `charts/ext_reward_mean` (extrinsic reward per transition).
    pub ext_reward_mean: f64,
    /// `charts/env_steps_per_s` (rollout and update together).
    pub env_steps_per_s: f64,
    /// `charts/epochs` run before the target-KL stop.
    pub epochs: f64,
}

impl UpdateMetrics {
    fn columns(&self) -> [(&'static str, f64); 13] {
        [
            ("losses/policy", self.policy),
            ("losses/value", self.value),
            ("losses/entropy", self.entropy),
            ("losses/approx_kl", self.approx_kl),
            ("losses/clip_frac", self.clip_frac),
            ("losses/byol", self.byol),
            ("losses/grad_norm", self.grad_norm),
            ("losses/shortcut", self.shortcut),
            ("charts/int_reward_mean", self.int_reward_mean),
            ("charts/int_reward_std", self.int_reward_std),
            ("charts/ext_reward_mean", self.ext_reward_mean),
            ("charts/env_steps_per_s", self.env_steps_per_s),
            ("charts/epochs", self.epochs),
        ]
    }
}

/// What a finished (or stopped) run reports.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FinalEval {
    /// Training episodes behind the agent.
    pub episodes_trained: u64,
    /// Environment steps behind the agent.
    pub env_steps: u64,
    /// Episodes evaluated.
    pub episodes: u32,
    /// Overall success rate.
    pub success_rate: f64,
    /// Overall mean steps-to-target (failures count 25).
    pub mean_steps: f64,
    /// Start cells per task.
    pub starts_per_task: usize,
    /// The evaluation per task.
    pub per_task: Vec<crate::evaluate::TaskResult>,
    /// Random-policy and known-target references of the same tasks.
    pub references: References,
    /// How the context encoder started (`cawm` only): `random` or `weights PATH`, and any
    /// DINO pretraining.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub context_init: Option<String>,
}

impl FinalEval {
    /// The one line that sums the run up: `final evaluation (N episodes): success .., mean
    /// steps .. (random .. / .., known target .. steps)`; what `train --quiet` prints.
    pub fn summary(&self) -> String {
        format!(
            "final evaluation ({} episodes): success {:.3}, mean steps {:.2} (random {:.3} / {:.2}, known target {:.2} steps)",
            self.episodes,
            self.success_rate,
            self.mean_steps,
            self.references.random_success_rate,
            self.references.random_mean_steps,
            self.references.optimal_mean_steps,
        )
    }
}

/// Counters and generator states saved with a checkpoint (the `state` section, JSON).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Progress {
    episodes: u64,
    env_steps: u64,
    updates: u64,
    wall_s: f64,
    env_rng: [u64; 4],
    action_rng: [u64; 4],
    shuffle_rng: [u64; 4],
    normalizer: [f64; 3],
    normalizer_count: u64,
    last: UpdateMetrics,
    latest_success: Option<f64>,
    rows: Vec<MetricsRow>,
    /// The last update's DINO figures (`context/*`).
    #[serde(default)]
    context_last: ContextMetrics,
    /// The hindsight shortcut replay buffer (empty unless `shortcut_replay` > 0).
    #[serde(default)]
    replay: ShortcutReplay,
}

/// The learner: online agent (autodiff), EMA target encoder, optimizer, context source.
pub struct Learner {
    /// The online agent, on the autodiff device.
    pub agent: Agent,
    /// The EMA target encoder of the world model.
    pub target: Encoder,
    optim: ModuleOptimizer,
    /// Where `c_task` comes from (`crate::context`), with its own optimizer.
    pub context: ContextLearner,
}

/// Rows of the oracle variant's task-embedding table, fixed by the core's file format: manifests
/// may hold at most this many tasks for `oracle` (checked before any work).
pub use cawm_core::model::ORACLE_TABLE_ROWS;

/// A freshly initialized learner for `arch`: seeds the device RNG with `cfg.seed`, which the
/// caller holds ([`DeviceRng`]) for as long as the learner may still draw (burn initializes
/// lazily, at first use: for a training run, the whole run).
pub fn fresh_learner(
    arch: &ModelArch,
    cfg: &TrainConfig,
    device: &Device,
    rng: &DeviceRng,
) -> Learner {
    rng.seed(device, cfg.seed);
    let agent = init_agent(arch, device);
    let target = ema_copy(
        EncoderConfig::from_arch(&arch.encoder, arch.obs_size).init(device),
        &agent.encoder,
    );
    let optim = AdamWConfig::new()
        .with_weight_decay(cfg.weight_decay as f32)
        .init();
    let context = ContextLearner::new(arch, cfg, ORACLE_TABLE_ROWS, device);
    Learner {
        agent,
        target,
        optim,
        context,
    }
}

/// Run (or resume) a training run; logs go to `log`. Returns the final evaluation, or `None`
/// when stopped early by `stop_after_episodes`.
pub fn train(opts: &TrainOptions, log: &mut dyn Write) -> Result<Option<FinalEval>, TrainError> {
    // --- 1. setup: everything checked before any work -----------------------------------------
    let mut cfg = opts.config.clone();
    cfg.manifest = manifest_path(opts)?;
    let cfg = &cfg;
    let task_set = TaskSet::load(&cfg.manifest).map_err(|e| {
        let hint = if opts.resume && opts.manifest.is_none() && !cfg.manifest.is_file() {
            " (the run's manifest moved? pass --manifest with where it is now)"
        } else {
            ""
        };
        TrainError::Assets(format!("{e}{hint}"))
    })?;
    cfg.validate(task_set.len())?;
    let variant = cfg.variant()?;
    if variant == Variant::Oracle && task_set.len() > ORACLE_TABLE_ROWS {
        return Err(TrainError::Usage(format!(
            "the oracle variant embeds at most {ORACLE_TABLE_ROWS} tasks; the manifest has {}",
            task_set.len()
        )));
    }
    let arch = cfg.arch()?;
    let existed = opts.out.exists();
    let run = RunDir::open(&opts.out, opts.resume)?;
    if opts.resume {
        let saved = std::fs::read_to_string(run.config_path())
            .map_err(|e| TrainError::Usage(format!("{}: {e}", run.config_path().display())))?;
        let saved = TrainConfig::from_toml(&saved)
            .map_err(|e| TrainError::Usage(format!("{}: {e}", run.config_path().display())))?;
        // The manifest may have moved (`--manifest`); every other field must be the run's.
        let mut given = opts.config.clone();
        given.manifest = saved.manifest.clone();
        if saved != given {
            return Err(TrainError::Usage(format!(
                "{}: differs from the config given to resume with",
                run.config_path().display()
            )));
        }
    } else {
        write_atomic(&run.config_path(), cfg.to_toml().as_bytes())?;
    }
    let result = train_in(opts, cfg, &task_set, &arch, &run, log);
    // A fresh start that fails before its first checkpoint leaves nothing behind: its folder was
    // empty or absent, so everything in it is this call's (the same command then works again).
    if result.is_err() && !opts.resume && run.checkpoints().is_ok_and(|c| c.is_empty()) {
        run.discard(!existed);
    }
    result
}

/// Where the run's manifest is: `opts.manifest` (resume override), else the config's path.
/// A fresh run records it absolutely (so `--resume` works from any folder); a relative path of
/// an older run is tried from the working folder, then from the run folder.
fn manifest_path(opts: &TrainOptions) -> Result<PathBuf, TrainError> {
    let given = opts.manifest.as_ref().unwrap_or(&opts.config.manifest);
    let absolute = |p: &std::path::Path| {
        std::path::absolute(p)
            .map_err(|e| TrainError::Usage(format!("{}: cannot resolve: {e}", p.display())))
    };
    if given.is_absolute() || !opts.resume || opts.manifest.is_some() || given.is_file() {
        return absolute(given);
    }
    let beside = opts.out.join(given);
    if beside.is_file() {
        return absolute(&beside);
    }
    Err(TrainError::Usage(format!(
        "{}: the run's manifest is neither there nor at {}; pass --manifest with where it is now",
        given.display(),
        beside.display()
    )))
}

/// The training of [`train`] once its run folder is open.
fn train_in(
    opts: &TrainOptions,
    cfg: &TrainConfig,
    task_set: &TaskSet,
    arch: &ModelArch,
    run: &RunDir,
    log: &mut dyn Write,
) -> Result<Option<FinalEval>, TrainError> {
    let arch = *arch;
    let _ = writeln!(log, "# cawm-train: resolved config\n{}", cfg.to_toml());

    let tasks = task_set.tasks();
    let active = cfg.active_tasks(tasks.len());
    let references = References::compute(&tasks, &active, cfg.reference_episodes, cfg.eval_seed);
    let _ = writeln!(
        log,
        "references on tasks {active:?}: random policy {:.3} success, {:.2} steps; known target {:.2} steps",
        references.random_success_rate, references.random_mean_steps, references.optimal_mean_steps
    );

    // The whole run holds the device RNG: parameters keep drawing until their first use.
    let rng = DeviceRng::lock();
    // The device of the config, never burn's default (crate::device says why).
    let plain = crate::device::ComputeDevice::from_config(&cfg.device)?.device();
    let device = plain.clone().autodiff();
    let mut learner = fresh_learner(&arch, cfg, &device, &rng);
    let mut p = Progress {
        episodes: 0,
        env_steps: 0,
        updates: 0,
        wall_s: 0.0,
        env_rng: Rng::stream(cfg.seed, 1).state(),
        action_rng: Rng::stream(cfg.seed, 2).state(),
        shuffle_rng: Rng::stream(cfg.seed, 3).state(),
        normalizer: [0.0; 3],
        normalizer_count: 0,
        last: UpdateMetrics::default(),
        latest_success: None,
        rows: Vec::new(),
        context_last: ContextMetrics::default(),
        replay: ShortcutReplay::new(cfg.shortcut_buffer),
    };
    if opts.resume {
        if let Some((episodes, path, payload)) = run.latest_checkpoint()? {
            let (l, restored) = load_checkpoint(&path, &payload, &arch, cfg, &device, &rng)?;
            learner = l;
            p = restored;
            let _ = writeln!(log, "resumed from {} ({episodes} episodes)", path.display());
        } else {
            let _ = writeln!(log, "no checkpoint yet: starting from the beginning");
        }
    }
    if p.updates == 0 {
        // Context weights and DINO pretraining, before RL (cawm only). Pretraining can take an
        // hour: it is checkpointed (at episode 0) every tenth of it, and a resumed run goes on
        // from the DINO steps its checkpoint holds.
        let total = cfg.dino_pretrain_steps as u64;
        let mut at = learner.context.dino_steps();
        if at == 0 {
            learner
                .context
                .load_context_weights(cfg, log)
                .map_err(TrainError::Usage)?;
        }
        if at < total {
            let every = (total / 10).max(1);
            let bar = progress_bar(opts.progress, total, at, "DINO pretraining steps");
            let mut last = 0.0;
            while at < total {
                let n = (every - at % every).min(total - at);
                last = learner.context.pretrain(n, &tasks, &active, cfg, &device);
                at += n;
                bar.set_position(at);
                if at < total {
                    if let Some(tensor) = learner.first_non_finite() {
                        return Err(diverged(run, format!("tensor {tensor}"), 0));
                    }
                    let payload = save_payload(&learner, &p)?;
                    run.save_checkpoint(0, &payload, cfg.keep_checkpoints)?;
                    if opts.stop_after_dino_steps.is_some_and(|s| at >= s) {
                        bar.abandon();
                        return Ok(None);
                    }
                }
            }
            bar.finish_and_clear();
            learner.context.finish_pretraining(cfg, last, log);
        }
    }
    let mut normalizer = IntrinsicRewardNormalizer::new(cfg.reward_norm_ema.min(0.999_999), 1e-8);
    normalizer.mean = p.normalizer[0];
    normalizer.mean_sq = p.normalizer[1];
    normalizer.norm_mean = p.normalizer[2];
    normalizer.count = p.normalizer_count;
    let mut env = VecEnv::new(
        &tasks,
        &active,
        cfg.num_envs,
        cfg.envs_per_task,
        Rng::from_state(p.env_rng),
    )?;
    let mut action_rng = Rng::from_state(p.action_rng);
    let mut shuffle_rng = Rng::from_state(p.shuffle_rng);

    let bar = progress_bar(opts.progress, cfg.total_episodes, p.episodes, "episodes");
    let coefs = cfg.ppo_coefs();

    // --- the loop: one PPO update per iteration ----------------------------------------------
    while p.episodes < cfg.total_episodes {
        let started = Instant::now();
        let before = p.episodes;

        // --- 2. rollouts with the inference copy --------------------------------------------
        let rollout_agent = learner.agent.valid();
        let remaining = (cfg.total_episodes - p.episodes).div_ceil(cfg.num_envs as u64);
        let rounds = (cfg.rounds_per_update as u64).min(remaining) as usize;
        let mut records: Vec<EpisodeRecord> = Vec::with_capacity(rounds * cfg.num_envs);
        // CONTEXT HOOK: c_task of each episode from its o_0 (crate::context), fixed per episode.
        let rollout_context = learner.context.inference(cfg);
        let mut noise = learner.context.noise_rng().map_or(Rng::seed(0), |r| *r);
        for _ in 0..rounds {
            let model = RolloutModel {
                agent: &rollout_agent,
                device: &plain,
                context: None,
            };
            records.extend(collect_round_with(
                &mut env,
                &model,
                &mut action_rng,
                &mut |obs, slots| rollout_context.contexts(obs, slots, &mut noise, &plain),
            )?);
        }
        if let Some(r) = learner.context.noise_rng() {
            *r = noise;
        }
        let steps: usize = records.iter().map(EpisodeRecord::len).sum();
        if cfg.shortcut_coef > 0.0 && cfg.shortcut_replay > 0 {
            records.iter().for_each(|r| p.replay.push_episode(r));
        }

        // --- 3. intrinsic reward, total reward, GAE -------------------------------------------
        let target_z = target_embeddings(&learner.target.valid(), &records, &plain);
        let mut r_int = intrinsic_of(&rollout_agent, &records, &target_z, &arch, &plain);
        let flat: Vec<f32> = r_int.iter().flatten().copied().collect();
        let mut normalized = flat.clone();
        normalizer.normalize(&mut normalized);
        let mut at = 0;
        for r in &mut r_int {
            let n = r.len();
            r.copy_from_slice(&normalized[at..at + n]);
            at += n;
        }
        let (int_mean, int_std) = mean_std(&normalized);
        let ext_mean = records.iter().flat_map(|r| &r.rewards).sum::<f32>() as f64 / steps as f64;
        let targets: Vec<_> = tasks.iter().map(|t| t.target).collect();
        let (advantages, returns) = advantages_of(&records, &r_int, cfg, &targets);

        // --- 4. PPO + BYOL update over minibatches of whole sequences ------------------------
        let num_obs: Vec<usize> = records.iter().map(EpisodeRecord::num_obs).collect();
        let mut seqs = sequences(&num_obs, cfg.seq_len);
        let per_mb = (cfg.minibatch_steps / cfg.seq_len).max(1);
        let extra = EpisodeTargets {
            advantages: &advantages,
            returns: &returns,
            target_z: &target_z,
            feature_dim: arch.feature_dim(),
            horizon: arch.horizon,
        };
        let mut sums = UpdateMetrics::default();
        let mut minibatches = 0usize;
        let mut epochs = 0usize;
        for _ in 0..cfg.update_epochs {
            shuffle(&mut seqs, &mut shuffle_rng);
            let mut last_kl = 0.0;
            for chunk in seqs.chunks(per_mb) {
                let batch = build_batch(&records, &extra, chunk, cfg.seq_len);
                let replayed = p
                    .replay
                    .sample(cfg.shortcut_replay, &tasks, &mut shuffle_rng);
                let m;
                (learner, m) = train_step(
                    learner,
                    &batch,
                    replayed.as_ref(),
                    &arch,
                    cfg,
                    &coefs,
                    &device,
                );
                last_kl = m.approx_kl;
                add(&mut sums, &m);
                minibatches += 1;
            }
            epochs += 1;
            if cfg.target_kl > 0.0 && last_kl > cfg.target_kl {
                break;
            }
        }
        // CONTEXT HOOK: the context module learns from the update's initial observations.
        p.context_last = learner.context.after_update(&records, &tasks, cfg, &device);
        let k = minibatches.max(1) as f64;
        let elapsed = started.elapsed().as_secs_f64();
        p.last = UpdateMetrics {
            policy: sums.policy / k,
            value: sums.value / k,
            entropy: sums.entropy / k,
            approx_kl: sums.approx_kl / k,
            clip_frac: sums.clip_frac / k,
            byol: sums.byol / k,
            grad_norm: sums.grad_norm / k,
            shortcut: sums.shortcut / k,
            int_reward_mean: int_mean,
            int_reward_std: int_std,
            ext_reward_mean: ext_mean,
            env_steps_per_s: steps as f64 / elapsed.max(1e-9),
            epochs: epochs as f64,
        };
        p.episodes += records.len() as u64;
        p.env_steps += steps as u64;
        p.updates += 1;
        // NaN guard: a non-finite loss (or, before a checkpoint, weight) stops the run here, so
        // every checkpoint on disk holds finite values and the newest is the last good one.
        let not_finite = p
            .last
            .columns()
            .iter()
            .find(|(_, v)| !v.is_finite())
            .map(|(name, _)| name.to_string());
        if let Some(what) = not_finite {
            return Err(diverged(run, what, p.episodes));
        }

        // --- 5. evaluation, metrics, curve; checkpoint ----------------------------------------
        if p.episodes / cfg.eval_every_episodes > before / cfg.eval_every_episodes {
            let eval_context = learner.context.inference(cfg);
            let report = evaluate_agent(
                &learner.agent.valid(),
                &eval_context,
                &tasks,
                &active,
                cfg.periodic_eval_starts(active.len()),
                cfg,
                p.episodes,
                &plain,
            );
            let quality = eval_context.quality(
                &tasks,
                &active,
                cfg.context_probe_starts,
                cfg.eval_seed,
                &plain,
            );
            p.latest_success = Some(report.success_rate);
            p.wall_s += started.elapsed().as_secs_f64();
            p.rows.push(metrics_row(&p, &report, &quality));
            write_metrics_csv(&run.metrics_path(), &p.rows)?;
            draw_curve(run, &p.rows, &references, cfg)?;
        } else {
            p.wall_s += started.elapsed().as_secs_f64();
        }
        let done = p.episodes >= cfg.total_episodes;
        if done
            || p.episodes / cfg.checkpoint_every_episodes > before / cfg.checkpoint_every_episodes
        {
            p.env_rng = env.rng().state();
            p.action_rng = action_rng.state();
            p.shuffle_rng = shuffle_rng.state();
            p.normalizer = [normalizer.mean, normalizer.mean_sq, normalizer.norm_mean];
            p.normalizer_count = normalizer.count;
            if let Some(tensor) = learner.first_non_finite() {
                return Err(diverged(run, format!("tensor {tensor}"), p.episodes));
            }
            let payload = save_payload(&learner, &p)?;
            run.save_checkpoint(p.episodes, &payload, cfg.keep_checkpoints)?;
        }
        bar.set_position(p.episodes);
        if let Some(s) = p.latest_success {
            bar.set_message(format!("success {s:.2}"));
        }
        if opts.stop_after_episodes.is_some_and(|n| p.episodes >= n) && !done {
            bar.abandon();
            return Ok(None);
        }
    }
    bar.finish();

    // --- 6. the final evaluation ---------------------------------------------------------------
    let report = evaluate_agent(
        &learner.agent.valid(),
        &learner.context.inference(cfg),
        &tasks,
        &active,
        cfg.final_eval_starts_per_task,
        cfg,
        u64::MAX,
        &plain,
    );
    let fin = FinalEval {
        episodes_trained: p.episodes,
        env_steps: p.env_steps,
        episodes: report.episodes,
        success_rate: report.success_rate,
        mean_steps: report.mean_steps,
        starts_per_task: cfg.final_eval_starts_per_task,
        per_task: report.per_task,
        references,
        context_init: learner.context.init_description(),
    };
    let json = serde_json::to_string_pretty(&fin).expect("a FinalEval serializes");
    write_atomic(&run.final_eval_path(), json.as_bytes())?;
    let _ = writeln!(log, "{}; {:.0} s", fin.summary(), p.wall_s);
    let memory = crate::device::memory_bytes(&plain).map_or(String::new(), |(reserved, used)| {
        format!(
            "; device memory {:.0} MiB reserved, {:.0} MiB in use",
            reserved as f64 / 1048576.0,
            used as f64 / 1048576.0
        )
    });
    let _ = writeln!(
        log,
        "device {}: {} updates in {:.1} s, {:.3} s per update (rollouts and evaluations included){memory}",
        cfg.device,
        p.updates,
        p.wall_s,
        p.wall_s / p.updates.max(1) as f64
    );
    Ok(Some(fin))
}

/// One minibatch: forward with gradients, PPO + BYOL loss (+ the hindsight shortcut loss on
/// the batch and on `replayed` glimpses, [`crate::shortcut`]), global-norm clip, AdamW, EMA.
pub fn train_step(
    mut l: Learner,
    b: &crate::rollout::SeqBatch,
    replayed: Option<&crate::rollout::SeqBatch>,
    arch: &ModelArch,
    cfg: &TrainConfig,
    coefs: &PpoCoefs,
    device: &Device,
) -> (Learner, UpdateMetrics) {
    let (nb, t) = (b.batch, b.seq_len);
    let (h, f, k) = (arch.lstm.hidden, arch.feature_dim(), arch.horizon);
    let f1 = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [nb * t]), device);
    let f2 = |v: &[f32], d1| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [nb, d1]), device);
    let i2 = |v: &[i64]| Tensor::<2, Int>::from_data(TensorData::new(v.to_vec(), [nb, t]), device);
    let obs = Tensor::<5>::from_data(TensorData::new(b.obs.clone(), [nb, t, 3, 84, 84]), device);
    let state = LstmState {
        h: f2(&b.h0, h),
        c: f2(&b.c0, h),
    };
    // CONTEXT HOOK: [nb, t, context_dim]: stored (cawm, noise) or the oracle's embedding.
    let context = l.context.batch_context(b, device);
    let actions = i2(&b.actions);
    let (out, _) = l.agent.forward(
        obs,
        i2(&b.prev_actions),
        f2(&b.episode_start, t),
        context,
        Some(state),
    );
    let ppo = ppo_loss(
        PpoBatch {
            logits: out.logits.clone().reshape([nb * t, NUM_ACTIONS]),
            values: out.values.clone().reshape([nb * t]),
            actions: actions.clone().reshape([nb * t]),
            old_logprobs: f1(&b.old_logprobs),
            old_values: f1(&b.old_values),
            advantages: f1(&b.advantages),
            returns: f1(&b.returns),
            mask: Some(f1(&b.ppo_mask)),
        },
        coefs,
    );
    let preds = l.agent.predict(&out.belief, actions);
    let z = Tensor::<3>::from_data(TensorData::new(b.target_z.clone(), [nb, t, f]), device);
    let mask = Tensor::<3>::from_data(TensorData::new(b.wm_mask.clone(), [nb, t, k]), device);
    let byol = byol_loss(normalized_l2(preds, open_loop_targets(z, k)), mask);
    let mut loss = ppo.loss.clone() + byol.clone().mul_scalar(cfg.wm_coef);
    let mut shortcut = 0.0;
    if cfg.shortcut_coef > 0.0 {
        let mut nll = shortcut_nll(out.logits.clone(), b, device);
        if let Some(r) = replayed {
            let (o, _) = l.agent.forward(
                Tensor::<5>::from_data(
                    TensorData::new(r.obs.clone(), [r.batch, 1, 3, 84, 84]),
                    device,
                ),
                Tensor::<2, Int>::from_data(
                    TensorData::new(r.prev_actions.clone(), [r.batch, 1]),
                    device,
                ),
                Tensor::<2>::from_data(
                    TensorData::new(r.episode_start.clone(), [r.batch, 1]),
                    device,
                ),
                l.context.batch_context(r, device),
                None,
            );
            let (s2, n2) = shortcut_nll(o.logits, r, device);
            nll = (nll.0 + s2, nll.1 + n2);
        }
        let ce = nll.0 / nll.1.max(1.0);
        shortcut = ce.clone().into_scalar::<f32>() as f64;
        loss = loss + ce.mul_scalar(cfg.shortcut_coef);
    }
    let mut raw = loss.backward();
    l.context.after_backward(&mut raw, cfg); // CONTEXT HOOK: the oracle embedding's step
    let grads = GradientsParams::from_module(&mut raw, &l.agent);
    let (grads, norm) = if cfg.max_grad_norm > 0.0 {
        clip_grad_norm(&l.agent, grads, cfg.max_grad_norm as f32)
    } else {
        let n = global_grad_norm(&l.agent, &grads);
        (grads, n)
    };
    l.agent = l.optim.step(cfg.learning_rate, l.agent, grads);
    l.target = ema_update(l.target, &l.agent.encoder, cfg.target_ema);
    let s = |x: Tensor<1>| x.into_scalar::<f32>() as f64;
    let m = UpdateMetrics {
        policy: s(ppo.policy_loss),
        value: s(ppo.value_loss),
        entropy: s(ppo.entropy),
        approx_kl: s(ppo.approx_kl),
        clip_frac: s(ppo.clip_frac),
        byol: s(byol),
        grad_norm: norm as f64,
        shortcut,
        ..UpdateMetrics::default()
    };
    (l, m)
}

/// Summed cross-entropy of `logits` `[B, T, 81]` toward `b`'s shortcut labels where labelled,
/// and the number of labels.
fn shortcut_nll(
    logits: Tensor<3>,
    b: &crate::rollout::SeqBatch,
    device: &Device,
) -> (Tensor<1>, f32) {
    let n = b.batch * b.seq_len;
    let labels =
        Tensor::<2, Int>::from_data(TensorData::new(b.shortcut_actions.clone(), [n, 1]), device);
    let mask = Tensor::<1>::from_data(TensorData::new(b.shortcut_mask.clone(), [n]), device);
    let logp = burn::tensor::activation::log_softmax(logits.reshape([n, NUM_ACTIONS]), 1);
    let nll = -(logp.gather(1, labels).reshape([n]) * mask).sum();
    (nll, b.shortcut_mask.iter().sum())
}

fn add(sum: &mut UpdateMetrics, m: &UpdateMetrics) {
    sum.policy += m.policy;
    sum.value += m.value;
    sum.entropy += m.entropy;
    sum.approx_kl += m.approx_kl;
    sum.clip_frac += m.clip_frac;
    sum.byol += m.byol;
    sum.grad_norm += m.grad_norm;
    sum.shortcut += m.shortcut;
}

fn mean_std(x: &[f32]) -> (f64, f64) {
    if x.is_empty() {
        return (0.0, 0.0);
    }
    let n = x.len() as f64;
    let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// Fisher-Yates with the core Rng (deterministic, checkpointed).
fn shuffle<T>(v: &mut [T], rng: &mut Rng) {
    for i in (1..v.len()).rev() {
        let j = rng.below(i as u32 + 1) as usize;
        v.swap(i, j);
    }
}

/// EMA-target embeddings of every observation of every episode, `(L + 1) * F` each.
fn target_embeddings(
    target: &Encoder,
    records: &[EpisodeRecord],
    device: &Device,
) -> Vec<Vec<f32>> {
    let total: usize = records.iter().map(EpisodeRecord::num_obs).sum();
    let mut all = Vec::with_capacity(total * OBS_LEN);
    for r in records {
        all.extend_from_slice(&r.obs);
    }
    let mut out: Vec<Vec<f32>> = Vec::with_capacity(records.len());
    let mut z = Vec::new();
    // Encode in pieces to bound memory.
    for piece in all.chunks(256 * OBS_LEN) {
        let n = piece.len() / OBS_LEN;
        let mut chw = vec![0.0f32; piece.len()];
        hwc_to_chw_f32(piece, &mut chw).expect("whole observations");
        let x = Tensor::<5>::from_data(TensorData::new(chw, [n, 1, 3, 84, 84]), device);
        z.extend(to_vec(encode_with(target, x)));
    }
    let f = z.len() / total.max(1);
    let mut at = 0;
    for r in records {
        let n = r.num_obs() * f;
        out.push(z[at..at + n].to_vec());
        at += n;
    }
    out
}

/// Raw intrinsic reward of every transition (BYOL-Explore: the summed losses of the open-loop
/// predictions of `o_{j+1}`), from the beliefs the rollout recorded; `L` per episode.
fn intrinsic_of(
    agent: &Agent,
    records: &[EpisodeRecord],
    target_z: &[Vec<f32>],
    arch: &ModelArch,
    device: &Device,
) -> Vec<Vec<f32>> {
    let (e, hd, f, k) = (
        records.len(),
        arch.lstm.hidden,
        arch.feature_dim(),
        arch.horizon,
    );
    let t = records
        .iter()
        .map(EpisodeRecord::num_obs)
        .max()
        .unwrap_or(1);
    let mut h = vec![0.0f32; e * t * hd];
    let mut c = vec![0.0f32; e * t * hd];
    let mut z = vec![0.0f32; e * t * f];
    let mut actions = vec![0i64; e * t];
    let mut starts = vec![true; e * t];
    for (i, r) in records.iter().enumerate() {
        let n = r.num_obs();
        h[i * t * hd..(i * t + n) * hd].copy_from_slice(&r.h);
        c[i * t * hd..(i * t + n) * hd].copy_from_slice(&r.c);
        z[i * t * f..(i * t + n) * f].copy_from_slice(&target_z[i]);
        for (j, &a) in r.actions.iter().enumerate() {
            actions[i * t + j] = a as i64;
        }
        starts[i * t + 1..i * t + n].fill(false);
    }
    let belief = LstmSequence {
        h: Tensor::<3>::from_data(TensorData::new(h, [e, t, hd]), device),
        c: Tensor::<3>::from_data(TensorData::new(c, [e, t, hd]), device),
    };
    let a = Tensor::<2, Int>::from_data(TensorData::new(actions, [e, t]), device);
    let preds = agent.predict(&belief, a);
    let zt = Tensor::<3>::from_data(TensorData::new(z, [e, t, f]), device);
    let losses = to_vec(normalized_l2(preds, open_loop_targets(zt, k)));
    let mask = open_loop_valid_mask(&starts, e, t, k);
    let r = intrinsic_rewards(&losses, &mask, e, t, k);
    records
        .iter()
        .enumerate()
        .map(|(i, rec)| r[i * t..i * t + rec.len()].to_vec())
        .collect()
}

/// GAE per episode over the time-major padded layout; returns advantages and returns (`L` each).
fn advantages_of(
    records: &[EpisodeRecord],
    r_int: &[Vec<f32>],
    cfg: &TrainConfig,
    shaping_targets: &[cawm_core::env::Cell],
) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let n = records.len();
    let t_max = records.iter().map(EpisodeRecord::len).max().unwrap_or(0);
    let len = t_max * n;
    let mut rewards = vec![0.0f32; len];
    let mut values = vec![0.0f32; len];
    let mut terminated = vec![true; len]; // padding: self-contained zero steps
    let mut truncated = vec![false; len];
    let mut trunc_values = vec![0.0f32; len];
    for (e, r) in records.iter().enumerate() {
        let l = r.len();
        // Diagnostic shaping (0 by default): phi = -(fewest saccades to the target).
        let phi = (cfg.diagnostic_shaping != 0.0).then(|| {
            let target = shaping_targets[r.task as usize];
            let steps = cawm_core::env::reference::optimal_steps(target);
            r.cells
                .iter()
                .map(|c| -(steps[c.index()] as f32))
                .collect::<Vec<f32>>()
        });
        for (t, (&r_ext, &r_in)) in r.rewards.iter().zip(&r_int[e]).enumerate() {
            let i = t * n + e;
            rewards[i] = r_ext + (cfg.intrinsic_coef as f32) * r_in;
            if let Some(phi) = &phi {
                // A terminal state's potential is 0, so the shaping sums to -phi(l_0) at most.
                let next = if t + 1 == l && r.terminated {
                    0.0
                } else {
                    phi[t + 1]
                };
                rewards[i] += cfg.diagnostic_shaping as f32 * (cfg.gamma as f32 * next - phi[t]);
            }
            values[i] = r.values[t];
            terminated[i] = t + 1 == l && r.terminated;
            truncated[i] = t + 1 == l && r.truncated;
        }
        trunc_values[(l - 1) * n + e] = r.values[l];
    }
    let mut adv = vec![0.0f32; len];
    let mut ret = vec![0.0f32; len];
    let last = vec![0.0f32; n];
    let input = GaeInput {
        num_envs: n,
        rewards: &rewards,
        values: &values,
        terminated: &terminated,
        truncated: &truncated,
        truncation_values: &trunc_values,
        last_values: &last,
    };
    gae(
        &input,
        cfg.gamma as f32,
        cfg.gae_lambda as f32,
        &mut adv,
        &mut ret,
    );
    let pick = |v: &[f32]| -> Vec<Vec<f32>> {
        records
            .iter()
            .enumerate()
            .map(|(e, r)| (0..r.len()).map(|t| v[t * n + e]).collect())
            .collect()
    };
    (pick(&adv), pick(&ret))
}

/// The agent as an evaluation [`Policy`]: one batched forward per step for every slot, the
/// LSTM state carried per slot, actions sampled from a seeded Rng or argmax.
pub struct AgentPolicy<'a> {
    agent: &'a Agent,
    device: &'a Device,
    sample: bool,
    rng: Rng,
    state: Option<LstmState>,
    prev: Vec<i64>,
    start: Vec<f32>,
    source: Option<(&'a InferenceContext, Rng)>,
    context: Option<Vec<f32>>,
}

impl<'a> AgentPolicy<'a> {
    /// A policy over `agent` (inference copy on `device`).
    pub fn new(agent: &'a Agent, device: &'a Device, sample: bool, rng: Rng) -> Self {
        AgentPolicy {
            agent,
            device,
            sample,
            rng,
            state: None,
            prev: Vec::new(),
            start: Vec::new(),
            source: None,
            context: None,
        }
    }

    /// The same policy with `c_task` from `source`, computed at each batch's start (noise
    /// drawn from `noise`).
    pub fn with_context(mut self, source: &'a InferenceContext, noise: Rng) -> Self {
        self.source = Some((source, noise));
        self
    }
}

impl Policy for AgentPolicy<'_> {
    fn begin(&mut self, obs: &[u8], tasks: &[TaskId]) {
        let n = obs.len() / OBS_LEN;
        // CONTEXT HOOK (evaluation): c_task of every slot from its first observation.
        self.context = match &mut self.source {
            Some((source, noise)) => source.contexts(obs, tasks, noise, self.device),
            None => None,
        };
        self.state = None;
        self.prev = vec![START_TOKEN as i64; n];
        self.start = vec![1.0; n];
    }

    fn act(&mut self, obs: &[u8], active: &[bool], actions: &mut [u32]) {
        let model = RolloutModel {
            agent: self.agent,
            device: self.device,
            context: self.context.as_deref(), // CONTEXT HOOK (evaluation)
        };
        let (logits, _, state) =
            step_batch(&model, obs, &self.prev, &self.start, self.state.take())
                .expect("evaluation buffers have whole observations");
        self.state = Some(state);
        self.start.fill(0.0);
        for (i, a) in actions.iter_mut().enumerate() {
            if !active[i] {
                continue;
            }
            let l = &logits[i * NUM_ACTIONS..(i + 1) * NUM_ACTIONS];
            *a = if self.sample {
                sample_action(l, &mut self.rng).0
            } else {
                argmax(l)
            };
            self.prev[i] = *a as i64;
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn evaluate_agent(
    agent: &Agent,
    context: &InferenceContext,
    tasks: &[Task<'_>],
    ids: &[TaskId],
    starts: usize,
    cfg: &TrainConfig,
    salt: u64,
    device: &Device,
) -> EvalReport {
    let rng = Rng::stream(cfg.eval_seed ^ 0x5eed, salt);
    let noise = Rng::stream(cfg.eval_seed ^ 0x0015e, salt);
    let mut policy =
        AgentPolicy::new(agent, device, cfg.eval_sample, rng).with_context(context, noise);
    evaluate(tasks, ids, starts, cfg.eval_seed, &mut policy)
}

fn metrics_row(p: &Progress, r: &EvalReport, quality: &ContextMetrics) -> MetricsRow {
    let mut row: MetricsRow = vec![
        ("episode".into(), p.episodes as f64),
        ("env_steps".into(), p.env_steps as f64),
        ("wall_s".into(), p.wall_s),
        ("eval/success_rate".into(), r.success_rate),
        ("eval/mean_steps".into(), r.mean_steps),
    ];
    for t in &r.per_task {
        row.push((format!("eval/task{}_success", t.task), t.success_rate));
        row.push((format!("eval/task{}_steps", t.task), t.mean_steps));
    }
    row.extend(p.last.columns().iter().map(|&(k, v)| (k.to_string(), v)));
    let context = ContextMetrics {
        probe_acc: quality.probe_acc,
        nmi: quality.nmi,
        prototypes_used: quality.prototypes_used,
        ..p.context_last.clone()
    };
    row.extend(context.columns().iter().map(|&(k, v)| (k.to_string(), v)));
    row
}

fn draw_curve(
    run: &RunDir,
    rows: &[MetricsRow],
    refs: &References,
    cfg: &TrainConfig,
) -> Result<(), TrainError> {
    let points: Vec<(f64, f64, f64)> = rows.iter().map(|r| (r[0].1, r[3].1, r[4].1)).collect();
    let title = format!("{} / {} / seed {}", cfg.preset, cfg.variant, cfg.seed);
    crate::plot::learning_curve(
        &run.curve_path(),
        &title,
        &points,
        (refs.random_success_rate, refs.random_mean_steps),
        refs.optimal_mean_steps,
    )?;
    // Beside it, for the context variants: the context quality (`context.png`).
    let column = |name: &str| -> Option<Vec<(f64, f64)>> {
        rows.iter()
            .map(|r| {
                let v = r.iter().find(|(k, _)| k == name)?.1;
                Some((r[0].1, v))
            })
            .collect()
    };
    if let Some(acc) = column("context/probe_acc") {
        let series = |label: &str, points| crate::plot::Series {
            label: label.into(),
            points,
            band: None,
            colour: None,
        };
        let mut quality = vec![series("probe accuracy of c_task", acc)];
        if let Some(nmi) = column("context/nmi") {
            quality.push(series("NMI(prototype, task)", nmi));
        }
        let mut panels = vec![crate::plot::Panel {
            title: "context quality (held-out o_0)".into(),
            y_label: "accuracy / NMI".into(),
            y_range: (0.0, 1.05),
            series: quality,
            references: vec![crate::plot::Reference {
                label: "chance".into(),
                value: 1.0 / refs.per_task.len().max(1) as f64,
            }],
        }];
        if let Some(used) = column("context/prototypes_used") {
            panels.push(crate::plot::Panel {
                title: "prototypes in use".into(),
                y_label: "prototypes".into(),
                y_range: (0.0, cfg.dino_num_prototypes as f64 * 1.05),
                series: vec![series("teacher argmax", used)],
                references: Vec::new(),
            });
        }
        crate::plot::draw_panels(&run.root().join("context.png"), &title, &panels)?;
    }
    Ok(())
}

fn diverged(run: &RunDir, what: String, episodes: u64) -> TrainError {
    TrainError::Diverged {
        what,
        episodes,
        last_good: run
            .checkpoints()
            .ok()
            .and_then(|mut c| c.pop())
            .map(|(_, p)| p),
    }
}

fn progress_bar(show: bool, total: u64, at: u64, unit: &str) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{elapsed_precise}} [{{bar:30}}] {{pos}}/{{len}} {unit}, ETA {{eta}} {{msg}}"
        ))
        .expect("a valid template")
        .progress_chars("=> "),
    );
    bar.set_position(at);
    bar
}

impl Learner {
    /// The first tensor (`agent.…`, `target.…`, `context.…`) holding a NaN or an infinity.
    pub fn first_non_finite(&self) -> Option<String> {
        let prefixed = |p: &str, t: Option<String>| t.map(|t| format!("{p}.{t}"));
        prefixed("agent", first_non_finite(&self.agent))
            .or_else(|| prefixed("target", first_non_finite(&self.target)))
            .or_else(|| prefixed("context", self.context.first_non_finite()))
    }

    /// The same learner on `device` (an autodiff device): every module's values moved there.
    /// The optimizers' moments follow their parameters at the next step (burn's
    /// `ModuleOptimizer` migrates each state to its gradient's device). For comparing devices
    /// from one set of weights: each device's RNG draws other initial weights.
    pub fn fork(self, device: &Device) -> Learner {
        Learner {
            agent: self.agent.fork(device),
            target: self.target.fork(device),
            optim: self.optim,
            context: self.context.fork(device),
        }
    }
}

fn record_bytes<M: Module>(m: &M) -> Result<Vec<u8>, TrainError> {
    let bytes = m
        .clone()
        .into_record()
        .into_bytes()
        .map_err(|e| TrainError::Usage(record_error("cannot serialize a module", &e)))?;
    Ok(bytes.to_vec())
}

fn save_payload(l: &Learner, p: &Progress) -> Result<Vec<u8>, TrainError> {
    let agent = record_bytes(&l.agent)?;
    let target = record_bytes(&l.target)?;
    let optim = l
        .optim
        .into_bytes()
        .map_err(|e| TrainError::Usage(record_error("cannot serialize the optimizer", &e)))?
        .to_vec();
    let (state_name, state) = state_section("state", p);
    let context = l.context.to_bytes().map_err(TrainError::Usage)?;
    Ok(encode_sections(&[
        ("agent", &agent),
        ("target", &target),
        ("optim", &optim),
        (&state_name, &state),
        ("context", &context),
    ]))
}

fn load_checkpoint(
    path: &std::path::Path,
    payload: &[u8],
    arch: &ModelArch,
    cfg: &TrainConfig,
    device: &Device,
    rng: &DeviceRng,
) -> Result<(Learner, Progress), TrainError> {
    let bad = |reason: String| TrainError::Checkpoint {
        path: path.to_path_buf(),
        reason,
    };
    let sections = decode_sections(path, payload)?;
    let get = |name: &str| {
        sections
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, d)| d.clone())
            .ok_or_else(|| bad(format!("no `{name}` section")))
    };
    let record = |name: &str| -> Result<ModuleRecord, TrainError> {
        ModuleRecord::from_bytes(Bytes::from_bytes_vec(get(name)?))
            .map_err(|e| bad(record_error(&format!("`{name}` section"), &e)))
    };
    let fresh = fresh_learner(arch, cfg, device, rng);
    let agent = fresh
        .agent
        .try_load_record(record("agent")?)
        .map_err(|e| bad(record_error("agent", &e)))?;
    let target = fresh
        .target
        .try_load_record(record("target")?)
        .map_err(|e| bad(record_error("target encoder", &e)))?;
    let optim = fresh
        .optim
        .from_bytes(Bytes::from_bytes_vec(get("optim")?))
        .map_err(|e| bad(record_error("optimizer", &e)))?;
    let p: Progress = read_state_section(&sections, "state").map_err(bad)?;
    let context = match get("context") {
        Ok(bytes) => fresh.context.from_bytes(path, &bytes).map_err(bad)?,
        // Checkpoints written before the context module: fine for `byol`, which has none.
        Err(_) if matches!(fresh.context, ContextLearner::None) => ContextLearner::None,
        Err(e) => return Err(e),
    };
    let learner = Learner {
        agent,
        target,
        optim,
        context,
    };
    if let Some(tensor) = learner.first_non_finite() {
        return Err(bad(format!("tensor {tensor} holds a NaN or an infinity")));
    }
    Ok((learner, p))
}

/// The trained agent of a run folder (its newest checkpoint) or of one checkpoint file
/// (`RUN/checkpoints/ckpt-*.bin`, with the run's `config.toml` two folders up), on a plain
/// (inference) device, with the run's config and architecture, and the checkpoint's context
/// source in inference mode as the run's evaluations use it (`InferenceContext::None` for
/// `byol`): for the export tool. Every failure names the file and what was wrong.
pub fn load_agent(
    path: &std::path::Path,
) -> Result<(TrainConfig, ModelArch, Agent, InferenceContext), TrainError> {
    let (root, ckpt) = if path.is_dir() {
        (path.to_path_buf(), None)
    } else if path.is_file() {
        let root = path.parent().and_then(|p| p.parent()).ok_or_else(|| {
            TrainError::Usage(format!("{}: not inside RUN/checkpoints/", path.display()))
        })?;
        (root.to_path_buf(), Some(path.to_path_buf()))
    } else {
        return Err(TrainError::Usage(format!(
            "{}: no such run folder or checkpoint file",
            path.display()
        )));
    };
    let run = RunDir::existing(&root)?;
    let config_path = run.config_path();
    let text = std::fs::read_to_string(&config_path).map_err(|e| {
        TrainError::Usage(format!(
            "{}: not a cawm-train run (cannot read its config.toml: {e})",
            config_path.display()
        ))
    })?;
    let cfg = TrainConfig::from_toml(&text)
        .map_err(|e| TrainError::Usage(format!("{}: {e}", config_path.display())))?;
    let arch = cfg.arch()?;
    let (path, payload) = match ckpt {
        Some(path) => {
            let bytes = std::fs::read(&path)
                .map_err(|e| TrainError::Usage(format!("{}: cannot read: {e}", path.display())))?;
            let payload = crate::run::unframe_checkpoint(&path, &bytes)?.to_vec();
            (path, payload)
        }
        None => match run.latest_checkpoint()? {
            Some((_, path, payload)) => (path, payload),
            None => {
                return Err(TrainError::Usage(format!(
                    "{}: the run has no checkpoint yet",
                    run.checkpoints_dir().display()
                )));
            }
        },
    };
    let rng = DeviceRng::lock();
    let (learner, _) = load_checkpoint(&path, &payload, &arch, &cfg, &Device::flex(), &rng)?;
    let context = learner.context.inference(&cfg);
    Ok((cfg, arch, learner.agent, context))
}

// --- the command line ------------------------------------------------------------------------

/// Arguments of `cawm-train train`.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// The flags that make the run's config (refused with --resume).
    #[command(flatten)]
    pub config: ConfigFlags,
    /// The run folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue the run in --out from its latest checkpoint (with its config.toml).
    #[arg(long)]
    pub resume: bool,
    /// The task manifest (scenes and hidden targets); with --resume, where the run's manifest
    /// is now, when its scenes moved (the run's config.toml keeps the path it started with).
    #[arg(long)]
    pub manifest: Option<PathBuf>,
    /// Stop after this many training episodes as if killed (for testing --resume).
    #[arg(long, hide = true)]
    pub stop_after: Option<u64>,
    /// Print only the final evaluation line, on stdout (no configuration, it is in the run
    /// folder's config.toml; no progress bar). Errors still go to stderr.
    #[arg(long)]
    pub quiet: bool,
}

/// The flags of `cawm-train train` that set config fields. `--resume` continues with the
/// run's `config.toml` and refuses every one of them: each flag here is an `Option` or a `Vec`
/// (absent = default), so a flag added later is refused too, by the same comparison.
#[derive(Clone, Debug, Default, PartialEq, clap::Args)]
pub struct ConfigFlags {
    /// Network size preset: tiny, small or paper [default: small].
    #[arg(long)]
    pub preset: Option<String>,
    /// Variant: cawm (DINO context), byol (none), oracle (true task embedded) or noise
    /// [default: byol].
    #[arg(long)]
    pub variant: Option<String>,
    /// Seed of everything random in the run.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Train on these tasks only (comma-separated indices, e.g. `3` or `3,5`).
    #[arg(long, value_delimiter = ',')]
    pub tasks: Vec<u16>,
    /// Training episodes of the whole run.
    #[arg(long)]
    pub episodes: Option<u64>,
    /// A TOML file of config fields (applied over the preset's defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Compute device: cpu (burn-flex) or wgpu (a GPU through Vulkan, Metal or DX12; a build
    /// with `--features wgpu`). Default cpu; saved in config.toml as `device`.
    #[arg(long)]
    pub device: Option<String>,
    /// `key=value` config overrides (TOML values), applied last.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

impl ConfigFlags {
    /// The flags' names (`--preset`, ...), read from their clap definitions.
    pub fn names() -> Vec<String> {
        use clap::Args;
        ConfigFlags::augment_args(clap::Command::new("train"))
            .get_arguments()
            .filter_map(|a| a.get_long().map(|l| format!("--{l}")))
            .collect()
    }
}

/// Resolve the config of `args`: the preset's defaults, then --config, then the flags, then
/// --set; on --resume the run folder's config.toml, and every config flag is refused.
pub fn resolve_config(args: &TrainArgs) -> Result<TrainConfig, TrainError> {
    if args.resume {
        if args.config != ConfigFlags::default() {
            return Err(TrainError::Usage(format!(
                "--resume continues with the run's config.toml; do not pass {}",
                ConfigFlags::names().join(", ")
            )));
        }
        let path = args.out.join("config.toml");
        let text = std::fs::read_to_string(&path)
            .map_err(|_| TrainError::Run(RunError::NothingToResume(args.out.clone())))?;
        return TrainConfig::from_toml(&text)
            .map_err(|e| TrainError::Usage(format!("{}: {e}", path.display())));
    }
    let flags = &args.config;
    let preset_name = flags.preset.as_deref().unwrap_or("small");
    let preset = cawm_core::model::Preset::from_name(preset_name).ok_or_else(|| {
        TrainError::Usage(format!(
            "--preset {}: expected tiny, small or paper",
            excerpt(preset_name)
        ))
    })?;
    let variant_name = flags.variant.as_deref().unwrap_or("byol");
    let variant = Variant::from_name(variant_name).ok_or_else(|| {
        TrainError::Usage(format!(
            "--variant {}: expected cawm, byol, oracle or noise",
            excerpt(variant_name)
        ))
    })?;
    let base = TrainConfig::new(preset, variant);
    let mut table: toml::Table = toml::from_str(&base.to_toml()).expect("defaults parse");
    if let Some(path) = &flags.config {
        let text = std::fs::read_to_string(path)
            .map_err(|e| TrainError::Usage(format!("{}: {e}", path.display())))?;
        let over: toml::Table = toml::from_str(&text).map_err(|e| {
            TrainError::Usage(format!("{}: {}", path.display(), one_line(&e.to_string())))
        })?;
        table.extend(over);
    }
    if let Some(seed) = flags.seed {
        table.insert("seed".into(), toml::Value::Integer(seed as i64));
    }
    if let Some(m) = &args.manifest {
        table.insert(
            "manifest".into(),
            toml::Value::String(m.to_string_lossy().into_owned()),
        );
    }
    if !flags.tasks.is_empty() {
        let v = flags
            .tasks
            .iter()
            .map(|&t| toml::Value::Integer(t as i64))
            .collect();
        table.insert("tasks".into(), toml::Value::Array(v));
    }
    if let Some(n) = flags.episodes {
        table.insert("total_episodes".into(), toml::Value::Integer(n as i64));
    }
    if let Some(d) = &flags.device {
        table.insert("device".into(), toml::Value::String(d.clone()));
    }
    for kv in &flags.set {
        let shown = excerpt(kv);
        let (k, v) = kv
            .split_once('=')
            .ok_or_else(|| TrainError::Usage(format!("--set {shown}: expected KEY=VALUE")))?;
        let k = k.trim();
        let parsed: toml::Table = toml::from_str(&format!("v = {v}"))
            .or_else(|_| toml::from_str(&format!("v = {:?}", v)))
            .map_err(|e| {
                TrainError::Usage(format!("--set {shown}: {}", one_line(&e.to_string())))
            })?;
        if !table.contains_key(k) {
            return Err(TrainError::Usage(format!(
                "--set {shown}: no config field `{}`",
                excerpt(k)
            )));
        }
        table.insert(k.to_string(), parsed["v"].clone());
    }
    let text = toml::to_string(&table).expect("a table serializes");
    TrainConfig::from_toml(&text).map_err(|e| TrainError::Usage(format!("config: {e}")))
}

/// `cawm-train train`: resolve the config, then [`train`], logging to `log`; with `--quiet`
/// nothing is logged and only the run folder and [`FinalEval::summary`] go to `out`.
pub fn run(args: &TrainArgs, out: &mut dyn Write, log: &mut dyn Write) -> Result<(), TrainError> {
    let config = resolve_config(args)?;
    let opts = TrainOptions {
        config,
        out: args.out.clone(),
        resume: args.resume,
        stop_after_episodes: args.stop_after,
        stop_after_dino_steps: None,
        progress: !args.quiet,
        manifest: args.manifest.clone().filter(|_| args.resume),
    };
    if !args.quiet {
        train(&opts, log)?;
        return Ok(());
    }
    if let Some(fin) = train(&opts, &mut std::io::sink())? {
        let _ = writeln!(out, "{}: {}", args.out.display(), fin.summary());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use cawm_core::model::Preset;

    fn manifest() -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/tasks.toml")
    }

    /// A tiny run: 2 tasks, 2 updates of 16 episodes, evaluation and checkpoint after each.
    fn tiny(out: PathBuf) -> TrainOptions {
        tiny_variant(out, Variant::Byol)
    }

    fn tiny_variant(out: PathBuf, variant: Variant) -> TrainOptions {
        let mut c = TrainConfig::new(Preset::Tiny, variant);
        c.manifest = manifest();
        c.tasks = vec![3, 5];
        c.total_episodes = 32;
        c.num_envs = 8;
        c.envs_per_task = 4;
        c.rounds_per_update = 2;
        c.update_epochs = 2;
        c.minibatch_steps = 64;
        c.eval_every_episodes = 16;
        c.checkpoint_every_episodes = 16;
        c.reference_episodes = 200;
        c.seq_len = 16;
        TrainOptions {
            config: c,
            out,
            resume: false,
            stop_after_episodes: None,
            stop_after_dino_steps: None,
            progress: false,
            manifest: None,
        }
    }

    fn final_json(dir: &std::path::Path) -> serde_json::Value {
        let text = std::fs::read_to_string(dir.join("final_eval.json")).unwrap();
        serde_json::from_str(&text).unwrap()
    }

    #[test]
    fn a_tiny_run_writes_the_run_folder_and_resumes_to_the_same_numbers() {
        let d = tempfile::tempdir().unwrap();
        let mut sink = Vec::new();
        let whole = tiny(d.path().join("whole"));
        let fin = train(&whole, &mut sink).unwrap().unwrap();
        assert_eq!(fin.episodes_trained, 32);
        assert_eq!(fin.episodes, 100);
        for f in ["config.toml", "metrics.csv", "curve.png", "final_eval.json"] {
            assert!(whole.out.join(f).is_file(), "{f}");
        }
        let csv = std::fs::read_to_string(whole.out.join("metrics.csv")).unwrap();
        assert_eq!(csv.lines().count(), 3, "{csv}");
        assert!(csv.starts_with("episode,env_steps,wall_s,eval/success_rate"));
        assert!(csv.lines().next().unwrap().contains("eval/task5_steps"));
        assert!(csv.lines().next().unwrap().contains("losses/byol"));
        let run = RunDir::open(&whole.out, true).unwrap();
        assert_eq!(
            run.checkpoints()
                .unwrap()
                .iter()
                .map(|c| c.0)
                .collect::<Vec<_>>(),
            vec![16, 32]
        );

        // Interrupted after the first update (its checkpoint written), then resumed.
        let mut part = tiny(d.path().join("part"));
        part.stop_after_episodes = Some(16);
        assert!(train(&part, &mut sink).unwrap().is_none());
        assert!(!part.out.join("final_eval.json").exists());
        part.stop_after_episodes = None;
        part.resume = true;
        train(&part, &mut sink).unwrap().unwrap();
        assert_eq!(final_json(&part.out), final_json(&whole.out));
        let a = std::fs::read_to_string(part.out.join("metrics.csv")).unwrap();
        let strip = |s: &str| -> Vec<String> {
            // wall_s and env_steps_per_s are timings; everything else must match.
            s.lines()
                .map(|l| {
                    let mut c: Vec<&str> = l.split(',').collect();
                    c[2] = "";
                    let n = c.len();
                    c[n - 2] = "";
                    c.join(",")
                })
                .collect()
        };
        assert_eq!(strip(&a), strip(&csv));
    }

    #[test]
    fn every_variant_trains_and_logs_its_context_and_cawm_resumes_exactly() {
        let d = tempfile::tempdir().unwrap();
        let mut sink = Vec::new();
        let short = |name: &str, v: Variant| {
            let mut o = tiny_variant(d.path().join(name), v);
            o.config.total_episodes = 16;
            o.config.rounds_per_update = 1;
            o.config.update_epochs = 1;
            o.config.eval_every_episodes = 8;
            o.config.checkpoint_every_episodes = 8;
            o.config.dino_steps_per_update = 2;
            o.config.dino_batch_groups = 2;
            o.config.context_probe_starts = 2;
            o
        };
        for v in [Variant::Oracle, Variant::Noise] {
            let o = short(v.name(), v);
            let fin = train(&o, &mut sink).unwrap().unwrap();
            assert_eq!(fin.episodes_trained, 16);
            assert!(fin.context_init.is_none());
            let csv = std::fs::read_to_string(o.out.join("metrics.csv")).unwrap();
            let header = csv.lines().next().unwrap();
            assert!(header.contains("context/probe_acc"), "{v}: {header}");
            assert!(!header.contains("context/nmi"), "{v}: {header}");
        }
        // cawm, with 2 pretraining steps, interrupted after its first update and resumed.
        let mut whole = short("cawm", Variant::Cawm);
        whole.config.dino_pretrain_steps = 2;
        let fin = train(&whole, &mut sink).unwrap().unwrap();
        assert_eq!(
            fin.context_init.as_deref(),
            Some("random, DINO-pretrained 2 steps")
        );
        let csv = std::fs::read_to_string(whole.out.join("metrics.csv")).unwrap();
        let header = csv.lines().next().unwrap();
        for col in [
            "context/dino_loss",
            "context/probe_acc",
            "context/nmi",
            "context/prototypes_used",
        ] {
            assert!(header.contains(col), "{col}: {header}");
        }
        assert!(whole.out.join("context.png").is_file());
        let mut part = short("cawm-part", Variant::Cawm);
        part.config.dino_pretrain_steps = 2;
        part.stop_after_episodes = Some(8);
        assert!(train(&part, &mut sink).unwrap().is_none());
        part.stop_after_episodes = None;
        part.resume = true;
        train(&part, &mut sink).unwrap().unwrap();
        assert_eq!(final_json(&part.out), final_json(&whole.out));
        // ... and interrupted during its pretraining (checkpointed every step of 2 here), resumed.
        let mut early = short("cawm-early", Variant::Cawm);
        early.config.dino_pretrain_steps = 2;
        early.stop_after_dino_steps = Some(1);
        assert!(train(&early, &mut sink).unwrap().is_none());
        assert!(
            early.out.join("checkpoints/ckpt-00000000.bin").is_file(),
            "a checkpoint at episode 0 holds the pretraining so far"
        );
        early.stop_after_dino_steps = None;
        early.resume = true;
        sink.clear();
        train(&early, &mut sink).unwrap().unwrap();
        let said = String::from_utf8_lossy(&sink);
        assert!(said.contains("ckpt-00000000.bin (0 episodes)"), "{said}");
        assert_eq!(final_json(&early.out), final_json(&whole.out));
        // The metrics (DINO loss and context quality included) match but for the timings.
        let untimed = |dir: &std::path::Path| -> Vec<String> {
            let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
            let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
            let timing: Vec<usize> = ["wall_s", "charts/env_steps_per_s"]
                .iter()
                .map(|t| header.iter().position(|h| h == t).unwrap())
                .collect();
            csv.lines()
                .map(|l| {
                    let mut c: Vec<&str> = l.split(',').collect();
                    for &i in &timing {
                        c[i] = "";
                    }
                    c.join(",")
                })
                .collect()
        };
        assert_eq!(untimed(&early.out), untimed(&whole.out));
        // byol has no context columns.
        let o = short("byol", Variant::Byol);
        train(&o, &mut sink).unwrap().unwrap();
        let csv = std::fs::read_to_string(o.out.join("metrics.csv")).unwrap();
        assert!(!csv.lines().next().unwrap().contains("context/"));
    }

    #[test]
    fn a_checkpoint_restores_identical_outputs_and_damage_is_refused() {
        let d = tempfile::tempdir().unwrap();
        let opts = tiny(d.path().join("r"));
        let cfg = &opts.config;
        let arch = ModelArch::new(Preset::Tiny, Variant::Byol);
        let device = Device::flex().autodiff();
        let rng = DeviceRng::lock();
        let mut l = fresh_learner(&arch, cfg, &device, &rng);
        // Move the weights away from their initialization with one optimizer step (`rng` is
        // held: this draw is inside it).
        let obs = Tensor::<5>::random(
            [2, 3, 3, 84, 84],
            burn::tensor::Distribution::Uniform(0.0, 1.0),
            &device,
        );
        let prev = Tensor::<2, Int>::full([2, 3], START_TOKEN as i64, &device);
        let starts = Tensor::<2>::ones([2, 3], &device);
        let (out, _) = l
            .agent
            .forward(obs.clone(), prev.clone(), starts.clone(), None, None);
        let grads = GradientsParams::from_grads(out.values.sum().backward(), &l.agent);
        l.agent = l.optim.step(1e-2, l.agent, grads);
        let p = Progress {
            episodes: 8,
            env_steps: 100,
            updates: 1,
            wall_s: 1.0,
            env_rng: [1, 2, 3, 4],
            action_rng: [5, 6, 7, 8],
            shuffle_rng: [9, 10, 11, 12],
            normalizer: [0.5, 0.25, 0.125],
            normalizer_count: 3,
            last: UpdateMetrics::default(),
            latest_success: Some(0.5),
            rows: vec![vec![("episode".into(), 8.0)]],
            context_last: ContextMetrics::default(),
            replay: ShortcutReplay::new(7),
        };
        let run = RunDir::open(&opts.out, false).unwrap();
        let payload = save_payload(&l, &p).unwrap();
        run.save_checkpoint(8, &payload, 3).unwrap();
        let (_, path, loaded) = run.latest_checkpoint().unwrap().unwrap();
        let (l2, p2) = load_checkpoint(&path, &loaded, &arch, cfg, &device, &rng).unwrap();
        assert_eq!(p2.env_rng, p.env_rng);
        assert_eq!(p2.rows, p.rows);
        assert_eq!(p2.replay, p.replay);
        let outputs = |a: &Agent| {
            let (o, _) = a.valid().forward(
                obs.clone().inner(),
                prev.clone().inner(),
                starts.clone().inner(),
                None,
                None,
            );
            (to_vec(o.logits), to_vec(o.values))
        };
        assert_eq!(outputs(&l.agent), outputs(&l2.agent));
        let enc = |e: &Encoder| to_vec(encode_with(&e.valid(), obs.clone().inner()));
        assert_eq!(enc(&l.target), enc(&l2.target));
        // The optimizer state came back too: one more identical step gives identical weights.
        let step = |mut l: Learner| {
            let (out, _) = l
                .agent
                .forward(obs.clone(), prev.clone(), starts.clone(), None, None);
            let grads = GradientsParams::from_grads(out.logits.sum().backward(), &l.agent);
            l.agent = l.optim.step(1e-2, l.agent, grads);
            l
        };
        let (l, l2) = (step(l), step(l2));
        assert_eq!(outputs(&l.agent), outputs(&l2.agent));

        // Flip one byte in the middle: the CRC refuses it, with an error rather than a panic.
        drop(rng); // `train` below takes the device RNG
        let mut bytes = std::fs::read(&path).unwrap();
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0xff;
        std::fs::write(&path, &bytes).unwrap();
        let err = run.latest_checkpoint().unwrap_err();
        assert!(err.to_string().contains("corrupt checkpoint"), "{err}");
        // And resuming the run from it reports the same error.
        write_atomic(&run.config_path(), cfg.to_toml().as_bytes()).unwrap();
        let mut resume = opts.clone();
        resume.resume = true;
        let err = train(&resume, &mut Vec::new()).unwrap_err();
        assert!(
            matches!(err, TrainError::Run(RunError::Corrupt { .. })),
            "{err}"
        );
    }

    #[test]
    fn resume_refuses_every_config_flag() {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            args: TrainArgs,
        }
        use clap::{Args, Parser};
        let names = ConfigFlags::names();
        assert!(names.len() >= 7 && names.contains(&"--preset".to_string()));
        let cmd = ConfigFlags::augment_args(clap::Command::new("train"));
        for arg in cmd.get_arguments() {
            let flag = format!("--{}", arg.get_long().unwrap());
            let mut argv = vec!["train", "--out", "nowhere", "--resume", flag.as_str()];
            if arg.get_action().takes_values() {
                argv.push("1");
            }
            let cli = Cli::try_parse_from(&argv).unwrap();
            let err = resolve_config(&cli.args).unwrap_err().to_string();
            assert!(
                err.contains("--resume continues") && err.contains(&flag),
                "{flag}: {err}"
            );
        }
        // Without config flags, resume reads the run (here: none there).
        let cli = Cli::try_parse_from(["train", "--out", "nowhere", "--resume"]).unwrap();
        assert!(matches!(
            resolve_config(&cli.args),
            Err(TrainError::Run(RunError::NothingToResume(_)))
        ));
    }

    #[test]
    fn a_nan_stops_training_with_the_last_good_checkpoint_loadable() {
        let d = tempfile::tempdir().unwrap();
        let mut o = tiny(d.path().join("r"));
        // One optimizer step per update, of a size that makes the weights overflow at the
        // next forward pass: the first update is finite, the second is not.
        o.config.learning_rate = 1e30;
        o.config.update_epochs = 1;
        o.config.minibatch_steps = 4096;
        o.config.total_episodes = 64;
        let err = train(&o, &mut Vec::new()).unwrap_err();
        let ckpt = o.out.join("checkpoints/ckpt-00000016.bin");
        match &err {
            TrainError::Diverged {
                episodes,
                last_good,
                ..
            } => {
                assert_eq!(*episodes, 32, "{err}");
                assert_eq!(last_good.as_deref(), Some(ckpt.as_path()), "{err}");
            }
            other => panic!("{other}"),
        }
        let msg = err.to_string();
        assert!(
            msg.contains("not finite") && msg.contains("ckpt-00000016.bin"),
            "{msg}"
        );
        assert_eq!(
            RunDir::existing(&o.out)
                .unwrap()
                .checkpoints()
                .unwrap()
                .len(),
            1
        );
        load_agent(&o.out).expect("the last good checkpoint loads");
    }

    #[test]
    fn a_failed_start_leaves_nothing_and_the_same_command_then_works() {
        let d = tempfile::tempdir().unwrap();
        let mut o = tiny_variant(d.path().join("r"), Variant::Cawm);
        o.config.context_weights = d.path().join("missing.safetensors").display().to_string();
        let err = train(&o, &mut Vec::new()).unwrap_err().to_string();
        assert!(err.contains("missing.safetensors"), "{err}");
        assert!(!o.out.exists(), "nothing left behind");
        // An existing empty folder stays, and stays empty.
        std::fs::create_dir(&o.out).unwrap();
        assert!(train(&o, &mut Vec::new()).is_err());
        assert_eq!(std::fs::read_dir(&o.out).unwrap().count(), 0);
    }

    #[test]
    fn a_run_records_its_manifest_absolutely_and_resume_can_point_elsewhere() {
        let d = tempfile::tempdir().unwrap();
        // A manifest of its own, naming the repository's scenes absolutely, so it can move.
        let text = std::fs::read_to_string(manifest()).unwrap();
        let scenes = manifest().parent().unwrap().canonicalize().unwrap();
        let text = text.replace("scene = \"", &format!("scene = \"{}/", scenes.display()));
        let first = d.path().join("first.toml");
        std::fs::write(&first, &text).unwrap();
        let mut o = tiny(d.path().join("r"));
        o.config.manifest = first.clone();
        o.stop_after_episodes = Some(16);
        assert!(train(&o, &mut Vec::new()).unwrap().is_none());
        let saved = std::fs::read_to_string(o.out.join("config.toml")).unwrap();
        let saved = TrainConfig::from_toml(&saved).unwrap();
        assert!(saved.manifest.is_absolute(), "{}", saved.manifest.display());
        // The manifest moves: resume names the missing file; --manifest points at the new one.
        let moved = d.path().join("moved.toml");
        std::fs::rename(&first, &moved).unwrap();
        o.config = saved;
        o.resume = true;
        o.stop_after_episodes = None;
        let err = train(&o, &mut Vec::new()).unwrap_err().to_string();
        assert!(err.contains("first.toml"), "{err}");
        o.manifest = Some(moved);
        train(&o, &mut Vec::new()).unwrap().unwrap();
    }

    #[test]
    fn bad_configs_and_folders_are_refused_before_any_work() {
        let d = tempfile::tempdir().unwrap();
        let mut opts = tiny(d.path().join("r"));
        opts.config.gamma = 2.0;
        let err = train(&opts, &mut Vec::new()).unwrap_err();
        assert!(err.to_string().contains("gamma"), "{err}");
        assert!(!opts.out.exists(), "nothing written for a bad config");
        let mut opts = tiny(d.path().join("r"));
        opts.resume = true;
        assert!(matches!(
            train(&opts, &mut Vec::new()).unwrap_err(),
            TrainError::Run(RunError::NothingToResume(_))
        ));
        let args = |set: &[&str]| TrainArgs {
            config: ConfigFlags {
                preset: Some("tiny".into()),
                variant: Some("byol".into()),
                seed: Some(3),
                tasks: vec![3],
                episodes: Some(16),
                config: None,
                device: None,
                set: set.iter().map(|s| s.to_string()).collect(),
            },
            out: d.path().join("x"),
            resume: false,
            manifest: None,
            stop_after: None,
            quiet: true,
        };
        let c = resolve_config(&args(&["gamma=0.9", "clip_vloss=false"])).unwrap();
        assert_eq!(
            (c.seed, c.tasks.clone(), c.total_episodes),
            (3, vec![3], 16)
        );
        assert_eq!((c.gamma, c.clip_vloss), (0.9, false));
        assert!(
            resolve_config(&args(&["gama=0.9"]))
                .unwrap_err()
                .to_string()
                .contains("gama")
        );
    }
}
