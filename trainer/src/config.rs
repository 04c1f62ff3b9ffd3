//! The one flat training configuration: every hyperparameter named once (CleanRL's names where
//! it has one), with a doc line and a default, printed at start and saved with the run as TOML.
//!
//! Derived sizes are computed and checked once, by [`TrainConfig::validate`], before any work.

use std::path::PathBuf;

use cawm_core::model::arch::{ContextEncoderKind, ModelArch, Preset, Variant};
use serde::{Deserialize, Serialize};

use crate::ppo::PpoCoefs;

/// Why a configuration is unusable. The message names the field and the constraint.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("invalid config: {field} = {value}: {reason}")]
pub struct ConfigError {
    /// The offending field.
    pub field: &'static str,
    /// Its value, as written.
    pub value: String,
    /// The rule it breaks.
    pub reason: String,
}

fn bad(field: &'static str, value: impl ToString, reason: impl Into<String>) -> ConfigError {
    ConfigError {
        field,
        value: cawm_core::excerpt::excerpt(&value.to_string()).into_owned(),
        reason: reason.into(),
    }
}

/// Everything a training run depends on. `TrainConfig::new(preset, variant)` gives the defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    // --- run -------------------------------------------------------------------------------
    /// Network size preset: `tiny`, `small` or `paper`.
    pub preset: String,
    /// Context source: `cawm`, `byol`, `oracle` or `noise`.
    pub variant: String,
    /// Seed of everything random in the run (same seed, same numbers).
    pub seed: u64,
    /// Task manifest (scenes and hidden targets).
    pub manifest: PathBuf,
    /// Tasks to train on (indices into the manifest); empty means all of them.
    pub tasks: Vec<u16>,
    /// Training episodes in the whole run (the paper: 4000).
    pub total_episodes: u64,
    /// Compute device: `cpu` (burn-flex) or `wgpu` (a GPU; builds with the `wgpu` feature),
    /// see [`crate::device`]. Older run folders, without the field, ran on `cpu`.
    #[serde(default = "default_device")]
    pub device: String,

    // --- rollouts ----------------------------------------------------------------------------
    /// Parallel episodes per rollout round (M).
    pub num_envs: usize,
    /// Episodes of a round that share one task (a DINO positive group); `num_envs` = all.
    pub envs_per_task: usize,
    /// Rollout rounds per PPO update, so that one update never sees a single task only.
    pub rounds_per_update: usize,

    // --- PPO (paper Appendix A) ------------------------------------------------------------
    /// AdamW learning rate, all components.
    pub learning_rate: f64,
    /// AdamW weight decay.
    pub weight_decay: f64,
    /// Discount factor.
    pub gamma: f64,
    /// GAE lambda.
    pub gae_lambda: f64,
    /// PPO epochs per update.
    pub update_epochs: usize,
    /// BPTT sequence length: each episode is cut into chunks of this many steps.
    pub seq_len: usize,
    /// Time steps per minibatch (whole sequences of `seq_len`, grouped by environment).
    pub minibatch_steps: usize,
    /// Policy-ratio clip.
    pub clip_coef: f64,
    /// Clip the value loss around the old values as well.
    pub clip_vloss: bool,
    /// Value-loss coefficient.
    pub vf_coef: f64,
    /// Entropy-bonus coefficient.
    pub ent_coef: f64,
    /// Early stop of an update's epochs once the approximate KL exceeds this (0 disables).
    pub target_kl: f64,
    /// Global gradient-norm clip across all parameters (0 disables).
    pub max_grad_norm: f64,
    /// Normalize advantages within each minibatch.
    pub norm_adv: bool,

    // --- world model (BYOL-Explore) ----------------------------------------------------------
    /// Intrinsic-reward coefficient beta in `r = r_ext + beta * r_int`.
    pub intrinsic_coef: f64,
    /// EMA decay of the target encoder.
    pub target_ema: f64,
    /// EMA decay of the intrinsic-reward normalization statistics.
    pub reward_norm_ema: f64,
    /// Weight of the BYOL world-model loss next to the PPO loss.
    pub wm_coef: f64,
    /// DIAGNOSTIC ONLY, 0 in every reported result: coefficient of a potential-based shaping
    /// reward `gamma * phi(l') - phi(l)` with `phi = -(fewest saccades to the target)` (Ng et
    /// al. 1999: leaves the optimal policies unchanged). It uses the true target, so it tells
    /// whether the learner can learn at all when the reward is dense; it is not the benchmark.
    #[serde(default)]
    pub diagnostic_shaping: f64,
    /// Weight of the hindsight shortcut imitation loss ([`crate::shortcut`]): cross-entropy of
    /// the policy toward the shortcut saccade of each step of a successful episode, computed
    /// from the reward and the agent's own actions only. 0: pure PPO, as in the paper.
    /// On by default: without it PPO does not learn the shipped scenes in 4000 episodes.
    #[serde(default)]
    pub shortcut_coef: f64,
    /// Replayed shortcut-labelled glimpses per minibatch (0: only the update's own episodes).
    #[serde(default)]
    pub shortcut_replay: usize,
    /// Glimpses the shortcut replay buffer holds (the most recent successes).
    #[serde(default = "default_shortcut_buffer")]
    pub shortcut_buffer: usize,

    // --- context module (DINO, `cawm`) and the other context sources --------------------------
    /// DINO student temperature `tau_s` (DINO's default).
    #[serde(default = "ctx::student_temp")]
    pub dino_student_temp: f64,
    /// DINO teacher temperature `tau_t` (sharpening; DINO's default).
    #[serde(default = "ctx::teacher_temp")]
    pub dino_teacher_temp: f64,
    /// Momentum of the teacher's center (centering; DINO's default).
    #[serde(default = "ctx::center_momentum")]
    pub dino_center_momentum: f64,
    /// Teacher EMA momentum at the first DINO step; it rises to 1 by a cosine over the run.
    #[serde(default = "ctx::teacher_ema")]
    pub dino_teacher_ema: f64,
    /// Prototypes `K` of the DINO head.
    #[serde(default = "ctx::num_prototypes")]
    pub dino_num_prototypes: usize,
    /// Weight of the DINO loss (the context module has its own optimizer, see `context_lr`).
    #[serde(default = "ctx::one")]
    pub dino_coef: f64,
    /// DINO steps after each PPO update (each on `dino_batch_groups` groups of initial
    /// observations from the context buffer).
    #[serde(default = "ctx::steps_per_update")]
    pub dino_steps_per_update: usize,
    /// Groups (of `envs_per_task` initial observations each) per DINO step.
    #[serde(default = "ctx::batch_groups")]
    pub dino_batch_groups: usize,
    /// Groups kept in the context buffer (the most recent rounds' groups; pairs stay in a group).
    #[serde(default = "ctx::buffer_groups")]
    pub dino_buffer_groups: usize,
    /// Label-free DINO pretraining steps of the context module on random grid crops of the
    /// training scenes before RL (0: none).
    #[serde(default)]
    pub dino_pretrain_steps: usize,
    /// The context encoder of `cawm`: empty (the preset's, random init, trained by DINO),
    /// `efficientnet-lite0` (ImageNet-pretrained EfficientNet-Lite0, frozen, on the 84 x 84
    /// glimpse, then a linear adapter to `context_dim` trained by DINO) or
    /// `efficientnet-lite0@224` (the same on the glimpse upsampled to 224). The EfficientNet
    /// encoders need `context_weights` = the converted checkpoint
    /// (`scripts/convert-efficientnet.py`).
    #[serde(default)]
    pub context_encoder: String,
    /// A safetensors file of context-encoder weights to start from (burn module paths, e.g.
    /// `conv.0.weight`; PyTorch names are adapted; for an EfficientNet `context_encoder`, the
    /// converted checkpoint); empty: none.
    #[serde(default)]
    pub context_weights: String,
    /// AdamW learning rate of the context module (DINO) and of the oracle's task embedding.
    #[serde(default = "ctx::lr")]
    pub context_lr: f64,
    /// `c_task` from the EMA teacher's encoder (DINO's better network); false: the student's.
    #[serde(default = "ctx::yes")]
    pub context_from_teacher: bool,
    /// Held-out initial observations per task in each half (fit, test) of the context probe.
    #[serde(default = "ctx::probe_starts")]
    pub context_probe_starts: usize,

    // --- evaluation (DESIGN.md protocol) -----------------------------------------------------
    /// Evaluate every this many training episodes (the paper: 10).
    pub eval_every_episodes: u64,
    /// Start cells per task in the periodic evaluations.
    pub eval_starts_per_task: usize,
    /// At least this many episodes in each periodic evaluation: with few tasks the starts per
    /// task are raised to `ceil(eval_min_episodes / tasks)` (2 starts on one task say nothing).
    #[serde(default = "default_eval_min_episodes")]
    pub eval_min_episodes: usize,
    /// Start cells per task in the final evaluation (at least 50).
    pub final_eval_starts_per_task: usize,
    /// Seed of the fixed evaluation start cells (the same at every evaluation).
    pub eval_seed: u64,
    /// Sample actions from the policy at evaluation (false: argmax).
    pub eval_sample: bool,
    /// Episodes per task of the random-policy reference simulation.
    pub reference_episodes: u32,

    // --- checkpoints -------------------------------------------------------------------------
    /// Checkpoint every this many training episodes (and at the end).
    pub checkpoint_every_episodes: u64,
    /// Checkpoints kept on disk (the oldest are removed).
    pub keep_checkpoints: usize,
}

impl TrainConfig {
    /// The defaults for a preset and variant: Appendix A's PPO numbers, sizes fit for the preset,
    /// except where measurement on Multi-FoE said otherwise (README, "Why these defaults"):
    ///
    /// - `rounds_per_update` 1 and `envs_per_task` M/2 (16 episodes, two tasks per update, not
    ///   64): learning is bound by the number of updates (each moves the policy by about the
    ///   target KL), so 4000 episodes must give hundreds of updates, not 62;
    /// - `learning_rate` 1e-3 and `target_kl` 0.05 (not 3e-4 / 0.015): at 3e-4 an update moved
    ///   the policy by KL ~0.012 even after 5 epochs, and the entropy fell 0.5 nats in 2000
    ///   episodes;
    /// - `wm_coef` 0.1 and `intrinsic_coef` 0.01 (not 1 / 0.1): on a scene where the gaze cell is
    ///   trivially readable, PPO alone reached 100% in 1150 episodes, with the world-model loss at
    ///   weight 1 it learned at half the speed, and with the intrinsic reward at 0.1 it rose to
    ///   47% and collapsed to 10% (the bonus, up to 0.75 per episode, outweighed the target).
    pub fn new(preset: Preset, variant: Variant) -> TrainConfig {
        let (num_envs, total_episodes, eval_starts) = match preset {
            Preset::Tiny => (8, 64, 1),
            Preset::Small => (16, 4000, 2),
            Preset::Paper => (16, 4000, 5),
        };
        TrainConfig {
            preset: preset.name().into(),
            variant: variant.name().into(),
            seed: 0,
            manifest: PathBuf::from("assets/tasks.toml"),
            tasks: Vec::new(),
            total_episodes,
            device: default_device(),
            num_envs,
            envs_per_task: num_envs / 2,
            rounds_per_update: 1,
            learning_rate: 1e-3,
            weight_decay: 1e-4,
            gamma: 0.99,
            gae_lambda: 0.95,
            update_epochs: 5,
            seq_len: 16,
            minibatch_steps: 128,
            clip_coef: 0.2,
            clip_vloss: true,
            vf_coef: 0.5,
            ent_coef: 0.01,
            target_kl: 0.05,
            max_grad_norm: 0.5,
            norm_adv: true,
            intrinsic_coef: 0.01,
            target_ema: 0.99,
            reward_norm_ema: 0.99,
            wm_coef: 0.1,
            diagnostic_shaping: 0.0,
            shortcut_coef: 0.5,
            shortcut_replay: 64,
            shortcut_buffer: default_shortcut_buffer(),
            dino_student_temp: ctx::student_temp(),
            dino_teacher_temp: ctx::teacher_temp(),
            dino_center_momentum: ctx::center_momentum(),
            dino_teacher_ema: ctx::teacher_ema(),
            dino_num_prototypes: ctx::num_prototypes(),
            dino_coef: ctx::one(),
            dino_steps_per_update: ctx::steps_per_update(),
            dino_batch_groups: ctx::batch_groups(),
            dino_buffer_groups: ctx::buffer_groups(),
            dino_pretrain_steps: 0,
            context_encoder: String::new(),
            context_weights: String::new(),
            context_lr: ctx::lr(),
            context_from_teacher: ctx::yes(),
            context_probe_starts: ctx::probe_starts(),
            eval_every_episodes: 10,
            eval_starts_per_task: eval_starts,
            eval_min_episodes: default_eval_min_episodes(),
            final_eval_starts_per_task: 50,
            eval_seed: 12345,
            eval_sample: true,
            reference_episodes: 10_000,
            checkpoint_every_episodes: 200,
            keep_checkpoints: 3,
        }
    }

    /// The preset, parsed.
    pub fn preset(&self) -> Result<Preset, ConfigError> {
        Preset::from_name(&self.preset)
            .ok_or_else(|| bad("preset", &self.preset, "expected tiny, small or paper"))
    }

    /// The context encoder, parsed (`""`: the preset's).
    pub fn context_encoder(&self) -> Result<ContextEncoderKind, ConfigError> {
        ContextEncoderKind::parse(&self.context_encoder).ok_or_else(|| {
            bad(
                "context_encoder",
                &self.context_encoder,
                "expected \"\" (the preset's), efficientnet-lite0 or efficientnet-lite0@224",
            )
        })
    }

    /// The architecture of this run: preset, variant and context encoder.
    pub fn arch(&self) -> Result<ModelArch, ConfigError> {
        Ok(ModelArch::new(self.preset()?, self.variant()?)
            .with_context_encoder(self.context_encoder()?))
    }

    /// The variant, parsed.
    pub fn variant(&self) -> Result<Variant, ConfigError> {
        Variant::from_name(&self.variant).ok_or_else(|| {
            bad(
                "variant",
                &self.variant,
                "expected cawm, byol, oracle or noise",
            )
        })
    }

    /// Check every field against its rule and the derived sizes against each other. `num_tasks`
    /// is the manifest's task count. Called once, before any work.
    pub fn validate(&self, num_tasks: usize) -> Result<(), ConfigError> {
        self.preset()?;
        self.variant()?;
        crate::device::ComputeDevice::from_config(&self.device)?;
        let positive = |field: &'static str, v: u64| {
            if v == 0 {
                Err(bad(field, v, "must be at least 1"))
            } else {
                Ok(())
            }
        };
        positive("total_episodes", self.total_episodes)?;
        positive("num_envs", self.num_envs as u64)?;
        positive("envs_per_task", self.envs_per_task as u64)?;
        positive("rounds_per_update", self.rounds_per_update as u64)?;
        positive("update_epochs", self.update_epochs as u64)?;
        positive("seq_len", self.seq_len as u64)?;
        positive("minibatch_steps", self.minibatch_steps as u64)?;
        positive("eval_every_episodes", self.eval_every_episodes)?;
        positive("eval_starts_per_task", self.eval_starts_per_task as u64)?;
        positive("checkpoint_every_episodes", self.checkpoint_every_episodes)?;
        positive("keep_checkpoints", self.keep_checkpoints as u64)?;
        positive("reference_episodes", self.reference_episodes as u64)?;
        if !self.num_envs.is_multiple_of(self.envs_per_task) {
            return Err(bad(
                "envs_per_task",
                self.envs_per_task,
                format!("must divide num_envs ({})", self.num_envs),
            ));
        }
        if self.variant()? == Variant::Cawm && self.envs_per_task < 2 {
            return Err(bad(
                "envs_per_task",
                self.envs_per_task,
                "cawm needs at least 2 episodes per task for DINO pairs",
            ));
        }
        positive("dino_num_prototypes", self.dino_num_prototypes as u64)?;
        positive("dino_batch_groups", self.dino_batch_groups as u64)?;
        positive("dino_buffer_groups", self.dino_buffer_groups as u64)?;
        positive("context_probe_starts", self.context_probe_starts as u64)?;
        if !self.context_weights.is_empty() && self.variant()? != Variant::Cawm {
            return Err(bad(
                "context_weights",
                &self.context_weights,
                "only the cawm variant has a context encoder",
            ));
        }
        let kind = self.context_encoder()?;
        if kind != ContextEncoderKind::Preset {
            if self.variant()? != Variant::Cawm {
                return Err(bad(
                    "context_encoder",
                    &self.context_encoder,
                    "only the cawm variant has a context encoder",
                ));
            }
            if self.context_weights.is_empty() {
                return Err(bad(
                    "context_encoder",
                    &self.context_encoder,
                    "needs context_weights = the converted EfficientNet-Lite0 checkpoint \
                     (python3 scripts/convert-efficientnet.py writes \
                     assets/pretrained/efficientnet-lite0.safetensors)",
                ));
            }
        }
        if !self.context_weights.is_empty()
            && !std::path::Path::new(&self.context_weights).is_file()
        {
            return Err(bad(
                "context_weights",
                &self.context_weights,
                "no such file",
            ));
        }
        if !self.minibatch_steps.is_multiple_of(self.seq_len) {
            return Err(bad(
                "minibatch_steps",
                self.minibatch_steps,
                format!("must be a multiple of seq_len ({})", self.seq_len),
            ));
        }
        if self.final_eval_starts_per_task < 50 {
            return Err(bad(
                "final_eval_starts_per_task",
                self.final_eval_starts_per_task,
                "the protocol needs at least 50",
            ));
        }
        for (field, v) in [
            ("learning_rate", self.learning_rate),
            ("clip_coef", self.clip_coef),
            ("dino_student_temp", self.dino_student_temp),
            ("dino_teacher_temp", self.dino_teacher_temp),
            ("context_lr", self.context_lr),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, v, "must be a finite number above 0"));
            }
        }
        for (field, v) in [
            ("weight_decay", self.weight_decay),
            ("vf_coef", self.vf_coef),
            ("ent_coef", self.ent_coef),
            ("target_kl", self.target_kl),
            ("max_grad_norm", self.max_grad_norm),
            ("intrinsic_coef", self.intrinsic_coef),
            ("wm_coef", self.wm_coef),
            ("diagnostic_shaping", self.diagnostic_shaping),
            ("shortcut_coef", self.shortcut_coef),
            ("dino_coef", self.dino_coef),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(field, v, "must be a finite number, 0 or above"));
            }
        }
        for (field, v) in [
            ("gamma", self.gamma),
            ("gae_lambda", self.gae_lambda),
            ("target_ema", self.target_ema),
            ("reward_norm_ema", self.reward_norm_ema),
            ("dino_center_momentum", self.dino_center_momentum),
            ("dino_teacher_ema", self.dino_teacher_ema),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(bad(field, v, "must lie in [0, 1]"));
            }
        }
        if num_tasks == 0 {
            return Err(bad("manifest", self.manifest.display(), "holds no task"));
        }
        if let Some(&t) = self.tasks.iter().find(|&&t| t as usize >= num_tasks) {
            return Err(bad(
                "tasks",
                t,
                format!("the manifest has tasks 0..{num_tasks}"),
            ));
        }
        Ok(())
    }

    /// Start cells per task of a periodic evaluation over `num_active` tasks: at least
    /// `eval_starts_per_task`, and enough for `eval_min_episodes` episodes in all.
    pub fn periodic_eval_starts(&self, num_active: usize) -> usize {
        self.eval_starts_per_task
            .max(self.eval_min_episodes.div_ceil(num_active.max(1)))
    }

    /// The coefficients the PPO loss reads, from this config.
    pub fn ppo_coefs(&self) -> PpoCoefs {
        PpoCoefs {
            clip_coef: self.clip_coef as f32,
            vf_coef: self.vf_coef as f32,
            ent_coef: self.ent_coef as f32,
            clip_vloss: self.clip_vloss,
            norm_adv: self.norm_adv,
        }
    }

    /// The task indices a run trains on (`tasks`, or every task of the manifest).
    pub fn active_tasks(&self, num_tasks: usize) -> Vec<u16> {
        if self.tasks.is_empty() {
            (0..num_tasks as u16).collect()
        } else {
            self.tasks.clone()
        }
    }

    /// The config as TOML, for `config.toml` and the start-of-run printout.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a TrainConfig always serializes")
    }

    /// Parse a config written by [`TrainConfig::to_toml`].
    pub fn from_toml(text: &str) -> Result<TrainConfig, String> {
        toml::from_str(text).map_err(|e| cawm_core::excerpt::one_line(&e.to_string()))
    }
}

fn default_device() -> String {
    "cpu".into()
}

fn default_shortcut_buffer() -> usize {
    4096
}

fn default_eval_min_episodes() -> usize {
    40
}

/// Defaults of the context fields (also for configs written before they existed).
mod ctx {
    pub fn student_temp() -> f64 {
        0.1
    }
    pub fn teacher_temp() -> f64 {
        0.04
    }
    pub fn center_momentum() -> f64 {
        0.9
    }
    pub fn teacher_ema() -> f64 {
        0.996
    }
    pub fn num_prototypes() -> usize {
        64
    }
    pub fn one() -> f64 {
        1.0
    }
    pub fn steps_per_update() -> usize {
        8
    }
    pub fn batch_groups() -> usize {
        8
    }
    pub fn buffer_groups() -> usize {
        64
    }
    pub fn lr() -> f64 {
        3e-4
    }
    pub fn yes() -> bool {
        true
    }
    pub fn probe_starts() -> usize {
        8
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_for_every_preset_and_variant() {
        for p in Preset::ALL {
            for v in Variant::ALL {
                TrainConfig::new(p, v).validate(20).unwrap();
            }
        }
    }

    #[test]
    fn periodic_evaluations_hold_enough_episodes() {
        let c = TrainConfig::new(Preset::Small, Variant::Byol);
        assert_eq!(c.periodic_eval_starts(20), 2); // 40 episodes over 20 tasks
        assert_eq!(c.periodic_eval_starts(1), 40);
        assert_eq!(c.periodic_eval_starts(3), 14);
    }

    #[test]
    fn toml_round_trips() {
        let mut c = TrainConfig::new(Preset::Small, Variant::Byol);
        c.tasks = vec![3];
        assert_eq!(TrainConfig::from_toml(&c.to_toml()).unwrap(), c);
        assert!(TrainConfig::from_toml("seed = 1\nbogus = 2").is_err());
        // A key given twice is an error (TOML's rule), in one short line naming the key.
        let twice = format!("seed = 1\n{}", c.to_toml());
        let e = TrainConfig::from_toml(&twice).unwrap_err();
        assert!(e.contains("seed") && !e.contains('\n'), "{e}");
        let long = format!("seed = \"{}\"", "x".repeat(100_000));
        let e = TrainConfig::from_toml(&long).unwrap_err();
        assert!(e.len() < 400, "{e}");
    }

    #[test]
    fn bad_values_name_the_field() {
        let base = TrainConfig::new(Preset::Tiny, Variant::Byol);
        let check = |f: &dyn Fn(&mut TrainConfig), field: &str| {
            let mut c = base.clone();
            f(&mut c);
            let e = c.validate(20).unwrap_err();
            assert_eq!(e.field, field, "{e}");
        };
        check(&|c| c.num_envs = 0, "num_envs");
        check(&|c| c.envs_per_task = 3, "envs_per_task");
        check(&|c| c.gamma = 1.5, "gamma");
        check(&|c| c.learning_rate = f64::NAN, "learning_rate");
        check(&|c| c.tasks = vec![20], "tasks");
        check(&|c| c.minibatch_steps = 100, "minibatch_steps");
        check(
            &|c| c.final_eval_starts_per_task = 10,
            "final_eval_starts_per_task",
        );
        check(&|c| c.preset = "huge".into(), "preset");
        check(&|c| c.variant = "dreamer".into(), "variant");
        let mut c = TrainConfig::new(Preset::Tiny, Variant::Cawm);
        c.envs_per_task = 1;
        assert_eq!(c.validate(20).unwrap_err().field, "envs_per_task");
        check(&|c| c.dino_teacher_temp = 0.0, "dino_teacher_temp");
        check(&|c| c.dino_center_momentum = 1.5, "dino_center_momentum");
        check(
            &|c| c.context_weights = "w.safetensors".into(),
            "context_weights",
        );
        let mut c = TrainConfig::new(Preset::Tiny, Variant::Cawm);
        c.context_weights = "/no/such/file.safetensors".into();
        let e = c.validate(20).unwrap_err();
        assert_eq!(
            (e.field, e.reason.as_str()),
            ("context_weights", "no such file")
        );
    }
}
