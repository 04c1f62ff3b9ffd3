//! Where `c_task` comes from, for every variant, through one code path: the training loop asks
//! a [`ContextLearner`] for the context of each round's episodes, for the context of each
//! minibatch, and lets it learn after each PPO update; only the source differs.
//!
//! | variant | `c_task` of an episode | trained by |
//! |---------|------------------------|------------|
//! | `cawm` | `context_of(pooled teacher encoder(o_0))` (`nn::context`) | the DINO loss only (`dino`) |
//! | `oracle` | learned embedding of the true task id | the PPO + BYOL loss (through the LSTM) |
//! | `noise` | fresh standard Gaussian draw per episode (seeded, checkpointed) | nothing |
//! | `byol` | none (`context_dim` 0) | - |
//!
//! Choices written down here:
//! - **`c_task` is detached from the RL and world-model losses** for `cawm`: the paper trains the
//!   context module with the DINO loss; letting PPO's gradients into the context encoder would
//!   make it a second, task-supervised encoder and blur what the experiment measures. Each
//!   episode's context is computed once, at its start, by the rollout, stored with the episode
//!   and fed unchanged to every step of the update, so the update sees exactly what the rollout
//!   saw (old log-probabilities stay exact). The oracle's embedding, by contrast, has no other
//!   training signal: it is recomputed with gradients in each minibatch.
//! - `c_task` comes from the EMA teacher's encoder (`context_from_teacher`, DINO's evaluation
//!   network, and the slower-moving one, so the LSTM sees a stabler input); false: the student.
//! - DINO learns after each PPO update: the update's groups of initial observations enter a
//!   buffer of the last `dino_buffer_groups` groups, and `dino_steps_per_update` steps each draw
//!   `dino_batch_groups` groups from it. Several groups per batch matter: BatchNorm statistics
//!   over one task's images would normalize the task away. The buffer keeps each `o_0` as its
//!   (scene, start cell) pixel address and re-renders it (21 KB of pixels per image would not fit
//!   a checkpoint); the scene index only renders pixels and never reaches the module.
//! - Rollouts and evaluations use `valid()` copies: BatchNorm running statistics change only in
//!   DINO steps (student: batch statistics; teacher: its EMA and its own batch statistics).

use std::collections::{HashMap, VecDeque};
use std::path::Path;

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::store::{ModuleRecord, ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore};
use burn::tensor::Gradients;
use burn::tensor::{Bytes, Device, Int, Tensor, TensorData};
use cawm_core::env::{
    Cell, NUM_CELLS, OBS_LEN, Observation, Task, TaskId, foveate, hwc_to_chw_f32,
};
use cawm_core::excerpt::{excerpt, one_line};
use cawm_core::model::{ModelArch, Variant};
use cawm_core::rng::Rng;
use serde::{Deserialize, Serialize};

use crate::config::TrainConfig;
use crate::dino::{batch_loss, teacher_momentum, update_center};
use crate::finite::{first_non_finite, record_error};
use crate::grad::clip_grad_norm;
use crate::nn::context::{DinoNet, DinoNetConfig, OracleEmbedding, context_of};
use crate::nn::{ema_copy, ema_update};
use crate::probe::{argmax_rows, distinct, nearest_centroid_accuracy, nmi};
use crate::rollout::{EpisodeRecord, SeqBatch, to_vec};
use crate::run::{decode_sections, encode_sections, read_state_section, state_section};

/// One initial observation by its pixel address: the scene it was rendered from and the cell.
pub type Glimpse = (TaskId, Cell);

/// A standard normal draw: the core's [`Rng::gaussian`], so that the inference core draws the
/// `noise` variant's context exactly as training did.
pub fn gaussian(rng: &mut Rng) -> f32 {
    rng.gaussian()
}

/// Render glimpses as CHW `f32` observations, `[n, 3, 84, 84]`.
pub fn render(glimpses: &[Glimpse], tasks: &[Task<'_>], device: &Device) -> Tensor<4> {
    let n = glimpses.len();
    let mut hwc = vec![0u8; n * OBS_LEN];
    for (o, &(t, cell)) in hwc.chunks_exact_mut(OBS_LEN).zip(glimpses) {
        let o: &mut Observation = o.try_into().expect("OBS_LEN bytes");
        foveate(&tasks[t as usize].scene, cell, o);
    }
    hwc_obs(&hwc, device)
}

fn hwc_obs(hwc: &[u8], device: &Device) -> Tensor<4> {
    let n = hwc.len() / OBS_LEN;
    let mut chw = vec![0.0f32; hwc.len()];
    hwc_to_chw_f32(hwc, &mut chw).expect("whole observations");
    Tensor::from_data(TensorData::new(chw, [n, 3, 84, 84]), device)
}

/// The context source of a run, with everything it learns and its optimizer.
pub enum ContextLearner {
    /// `byol`: no context.
    None,
    /// `cawm`: the DINO context module.
    Dino(Box<DinoLearner>),
    /// `oracle`: a learned embedding of the true task id.
    Oracle {
        /// The embedding table (one row per task of the manifest).
        embed: OracleEmbedding,
        /// Its AdamW.
        optim: ModuleOptimizer,
    },
    /// `noise`: fresh Gaussian noise per episode.
    Noise {
        /// Size of `c_task`.
        dim: usize,
        /// The noise stream of the rollouts (checkpointed).
        rng: Rng,
    },
}

/// The `cawm` context module in training.
pub struct DinoLearner {
    /// The student (trained by the DINO loss).
    pub student: DinoNet,
    /// The EMA teacher (no gradient).
    pub teacher: DinoNet,
    /// The teacher's center, `K` values.
    pub center: Vec<f32>,
    optim: ModuleOptimizer,
    /// DINO steps taken (the teacher schedule's position).
    pub steps: u64,
    /// DINO steps of the whole run (pretraining included): the schedule's length.
    pub total_steps: u64,
    /// The most recent groups of initial observations.
    pub buffer: VecDeque<Vec<Glimpse>>,
    /// Draws of the buffer's groups and of the pretraining crops.
    pub rng: Rng,
    /// How the context encoder started (`random`, `weights PATH`) and any pretraining, for the
    /// run's `final_eval.json`.
    pub init: String,
    /// The frozen backbone's feature of each glimpse seen so far (EfficientNet encoders only):
    /// a DINO step then costs the adapter and the heads, not a backbone forward per image
    /// (student and teacher share the frozen backbone). Deterministic, so never checkpointed.
    pub features: HashMap<Glimpse, Vec<f32>>,
}

/// A `valid()` (inference) copy of a context source, for rollouts and evaluations.
#[allow(clippy::large_enum_variant)] // one per rollout round: the size difference costs nothing
#[derive(Debug)]
pub enum InferenceContext {
    /// No context.
    None,
    /// The encoder that gives `c_task` (teacher or student) and the teacher (prototypes).
    Dino {
        /// The network whose pooled feature is `c_task` when it is the student; `None`: the
        /// teacher's.
        student: Option<DinoNet>,
        /// The teacher, for prototype assignments.
        teacher: DinoNet,
    },
    /// The oracle's embedding.
    Oracle(OracleEmbedding),
    /// Gaussian noise of this size.
    Noise(usize),
}

/// Per-update DINO figures and per-evaluation context quality (`context/*` columns).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ContextMetrics {
    /// `context/dino_loss`: mean DINO loss of the update's steps.
    pub dino_loss: Option<f64>,
    /// `context/teacher_momentum` after the update.
    pub teacher_momentum: Option<f64>,
    /// `context/probe_acc`: nearest-centroid accuracy of `c_task` on held-out `o_0`.
    pub probe_acc: Option<f64>,
    /// `context/nmi`: NMI of the teacher's prototype assignment and the true task.
    pub nmi: Option<f64>,
    /// `context/prototypes_used`: distinct prototypes assigned on the probe set.
    pub prototypes_used: Option<f64>,
}

impl ContextMetrics {
    /// The columns present for this variant, in a fixed order.
    pub fn columns(&self) -> Vec<(&'static str, f64)> {
        [
            ("context/dino_loss", self.dino_loss),
            ("context/teacher_momentum", self.teacher_momentum),
            ("context/probe_acc", self.probe_acc),
            ("context/nmi", self.nmi),
            ("context/prototypes_used", self.prototypes_used),
        ]
        .into_iter()
        .filter_map(|(k, v)| v.map(|v| (k, v)))
        .collect()
    }
}

#[derive(Serialize, Deserialize)]
struct DinoState {
    center: Vec<f32>,
    steps: u64,
    total_steps: u64,
    buffer: Vec<Vec<(TaskId, usize)>>,
    rng: [u64; 4],
    init: String,
}

/// DINO steps of a whole run: pretraining plus `dino_steps_per_update` after every update.
pub fn total_dino_steps(cfg: &TrainConfig) -> u64 {
    let rounds = cfg.total_episodes.div_ceil(cfg.num_envs as u64);
    let updates = rounds.div_ceil(cfg.rounds_per_update as u64);
    cfg.dino_pretrain_steps as u64 + updates * cfg.dino_steps_per_update as u64
}

impl ContextLearner {
    /// A fresh context source for `arch`'s variant (parameters drawn from `device`'s seeded
    /// generator, after the agent's). `num_tasks` sizes the oracle's table.
    pub fn new(arch: &ModelArch, cfg: &TrainConfig, num_tasks: usize, device: &Device) -> Self {
        let adamw = || {
            AdamWConfig::new()
                .with_weight_decay(cfg.weight_decay as f32)
                .init()
        };
        match arch.variant {
            Variant::Byol => ContextLearner::None,
            Variant::Noise => ContextLearner::Noise {
                dim: arch.context_dim,
                rng: Rng::stream(cfg.seed, 4),
            },
            Variant::Oracle => ContextLearner::Oracle {
                embed: OracleEmbedding::init(num_tasks, arch.context_dim, device),
                optim: adamw(),
            },
            Variant::Cawm => {
                let ctx = arch.context().expect("cawm has a context module");
                let net = || {
                    DinoNetConfig::new()
                        .with_num_prototypes(cfg.dino_num_prototypes)
                        .init(&ctx, device)
                };
                let student = net();
                let teacher = ema_copy(net(), &student);
                ContextLearner::Dino(Box::new(DinoLearner {
                    student,
                    teacher,
                    center: vec![0.0; cfg.dino_num_prototypes],
                    optim: adamw(),
                    steps: 0,
                    total_steps: total_dino_steps(cfg),
                    buffer: VecDeque::new(),
                    rng: Rng::stream(cfg.seed, 5),
                    init: "random".into(),
                    features: HashMap::new(),
                }))
            }
        }
    }

    /// The same context source with its modules on `device` (see `Learner::fork`).
    pub fn fork(self, device: &Device) -> Self {
        match self {
            ContextLearner::Dino(mut d) => {
                d.student = d.student.fork(device);
                d.teacher = d.teacher.fork(device);
                ContextLearner::Dino(d)
            }
            ContextLearner::Oracle { embed, optim } => ContextLearner::Oracle {
                embed: embed.fork(device),
                optim,
            },
            other => other,
        }
    }

    /// The inference copy for rollouts and evaluations.
    pub fn inference(&self, cfg: &TrainConfig) -> InferenceContext {
        match self {
            ContextLearner::None => InferenceContext::None,
            ContextLearner::Dino(d) => InferenceContext::Dino {
                student: (!cfg.context_from_teacher).then(|| d.student.valid()),
                teacher: d.teacher.valid(),
            },
            ContextLearner::Oracle { embed, .. } => InferenceContext::Oracle(embed.valid()),
            ContextLearner::Noise { dim, .. } => InferenceContext::Noise(*dim),
        }
    }

    /// The rollouts' noise stream (`noise` only).
    pub fn noise_rng(&mut self) -> Option<&mut Rng> {
        match self {
            ContextLearner::Noise { rng, .. } => Some(rng),
            _ => None,
        }
    }

    /// The context of a minibatch, `[B, T, context_dim]`: the rollout's stored contexts (cawm,
    /// noise; no gradient), or the oracle's embedding of the sequences' tasks (with gradient).
    pub fn batch_context(&self, b: &SeqBatch, device: &Device) -> Option<Tensor<3>> {
        let (nb, t) = (b.batch, b.seq_len);
        match self {
            ContextLearner::None => None,
            ContextLearner::Oracle { embed, .. } => {
                let tasks =
                    Tensor::<1, Int>::from_data(TensorData::new(b.tasks.clone(), [nb]), device);
                let e = embed.forward(tasks); // [B, dim]
                let [_, d] = e.dims();
                Some(e.reshape([nb, 1, d]).repeat_dim(1, t)) // [B, T, dim]
            }
            ContextLearner::Dino(_) | ContextLearner::Noise { .. } => {
                let d = b.context.len() / (nb * t).max(1);
                Some(Tensor::from_data(
                    TensorData::new(b.context.clone(), [nb, t, d]),
                    device,
                ))
            }
        }
    }

    /// After a minibatch's backward: the oracle embedding's AdamW step (its gradients clipped to
    /// `max_grad_norm` on their own); nothing for the other sources.
    pub fn after_backward(&mut self, grads: &mut Gradients, cfg: &TrainConfig) {
        if let ContextLearner::Oracle { embed, optim } = self {
            let g = GradientsParams::from_module(grads, embed);
            let g = if cfg.max_grad_norm > 0.0 {
                clip_grad_norm(embed, g, cfg.max_grad_norm as f32).0
            } else {
                g
            };
            *embed = optim.step(cfg.context_lr, embed.clone(), g);
        }
    }

    /// After a PPO update: the update's groups enter the buffer and DINO takes its steps
    /// (`cawm`); returns the update's DINO figures.
    pub fn after_update(
        &mut self,
        records: &[EpisodeRecord],
        tasks: &[Task<'_>],
        cfg: &TrainConfig,
        device: &Device,
    ) -> ContextMetrics {
        let ContextLearner::Dino(d) = self else {
            return ContextMetrics::default();
        };
        for group in records.chunks(cfg.envs_per_task) {
            d.buffer
                .push_back(group.iter().map(|r| (r.task, r.cells[0])).collect());
        }
        while d.buffer.len() > cfg.dino_buffer_groups {
            d.buffer.pop_front();
        }
        let mut sum = 0.0;
        for _ in 0..cfg.dino_steps_per_update {
            let groups = d.sample_groups(cfg.dino_batch_groups);
            sum += d.step(&groups, tasks, cfg, device);
        }
        ContextMetrics {
            dino_loss: (cfg.dino_steps_per_update > 0)
                .then(|| sum / cfg.dino_steps_per_update as f64),
            teacher_momentum: Some(teacher_momentum(
                d.steps,
                d.total_steps,
                cfg.dino_teacher_ema,
            )),
            ..ContextMetrics::default()
        }
    }

    /// Before RL (`cawm`): load `context_weights` if given, then `dino_pretrain_steps` DINO steps
    /// on groups of random grid crops of one random training scene each (label-free: a group is
    /// one scene, as a round's group is). Writes what it did to `log`. `train` runs the same
    /// parts itself, with checkpoints between blocks of pretraining steps.
    pub fn prepare(
        &mut self,
        tasks: &[Task<'_>],
        active: &[TaskId],
        cfg: &TrainConfig,
        device: &Device,
        log: &mut dyn std::io::Write,
    ) -> Result<(), String> {
        self.load_context_weights(cfg, log)?;
        let last = self.pretrain(cfg.dino_pretrain_steps as u64, tasks, active, cfg, device);
        self.finish_pretraining(cfg, last, log);
        Ok(())
    }

    /// DINO steps taken so far (`0` without DINO): before the first update, the pretraining
    /// steps done, which a checkpoint taken during pretraining holds.
    pub fn dino_steps(&self) -> u64 {
        match self {
            ContextLearner::Dino(d) => d.steps,
            _ => 0,
        }
    }

    /// Load `context_weights` if given (`cawm`): the pretrained backbone (frozen) or a whole
    /// context encoder. Writes what it did to `log`.
    pub fn load_context_weights(
        &mut self,
        cfg: &TrainConfig,
        log: &mut dyn std::io::Write,
    ) -> Result<(), String> {
        let ContextLearner::Dino(d) = self else {
            return Ok(());
        };
        if !cfg.context_weights.is_empty() && d.student.encoder.pretrained().is_some() {
            let path = Path::new(&cfg.context_weights);
            d.student.encoder = d.student.encoder.clone().load_pretrained(path)?;
            d.teacher = ema_update(d.teacher.clone(), &d.student, 0.0);
            d.teacher.encoder = d
                .teacher
                .encoder
                .clone()
                .with_backbone_of(&d.student.encoder);
            d.freeze();
            d.init = format!(
                "{} (ImageNet, frozen) {}, adapter random",
                cfg.context_encoder, cfg.context_weights
            );
            let _ = writeln!(
                log,
                "context encoder: {} backbone loaded from {} (frozen)",
                cfg.context_encoder, cfg.context_weights
            );
        } else if !cfg.context_weights.is_empty() {
            d.load_encoder(Path::new(&cfg.context_weights))?;
            d.init = format!("weights {}", cfg.context_weights);
            let _ = writeln!(log, "context encoder: loaded {}", cfg.context_weights);
        }
        Ok(())
    }

    /// `steps` DINO pretraining steps (`cawm`; nothing otherwise); returns the last loss.
    pub fn pretrain(
        &mut self,
        steps: u64,
        tasks: &[Task<'_>],
        active: &[TaskId],
        cfg: &TrainConfig,
        device: &Device,
    ) -> f64 {
        let ContextLearner::Dino(d) = self else {
            return 0.0;
        };
        let mut last = 0.0;
        for _ in 0..steps {
            let groups: Vec<Vec<Glimpse>> = (0..cfg.dino_batch_groups)
                .map(|_| {
                    let t = active[d.rng.below(active.len() as u32) as usize];
                    (0..cfg.envs_per_task)
                        .map(|_| {
                            let c = d.rng.below(NUM_CELLS as u32) as usize;
                            (t, Cell::from_index(c).unwrap_or_default())
                        })
                        .collect()
                })
                .collect();
            last = d.step(&groups, tasks, cfg, device);
        }
        last
    }

    /// After the last pretraining step: record it in the encoder's history and in `log`.
    pub fn finish_pretraining(
        &mut self,
        cfg: &TrainConfig,
        last: f64,
        log: &mut dyn std::io::Write,
    ) {
        let ContextLearner::Dino(d) = self else {
            return;
        };
        if cfg.dino_pretrain_steps > 0 {
            d.init = format!(
                "{}, DINO-pretrained {} steps",
                d.init, cfg.dino_pretrain_steps
            );
            let _ = writeln!(
                log,
                "context encoder: {} DINO pretraining steps, last loss {last:.4}",
                cfg.dino_pretrain_steps
            );
        }
    }

    /// How the context encoder started, for `final_eval.json` (`None` without one).
    pub fn init_description(&self) -> Option<String> {
        match self {
            ContextLearner::Dino(d) => Some(d.init.clone()),
            _ => None,
        }
    }

    /// The first tensor of the context source holding a NaN or an infinity (`student.…`,
    /// `teacher.…`, `embed.…`), or `None`.
    pub fn first_non_finite(&self) -> Option<String> {
        let prefixed = |p: &str, t: Option<String>| t.map(|t| format!("{p}.{t}"));
        match self {
            ContextLearner::Dino(d) => prefixed("student", first_non_finite(&d.student))
                .or_else(|| prefixed("teacher", first_non_finite(&d.teacher)))
                .or_else(|| {
                    d.center
                        .iter()
                        .any(|c| !c.is_finite())
                        .then(|| "center".to_string())
                }),
            ContextLearner::Oracle { embed, .. } => prefixed("embed", first_non_finite(embed)),
            ContextLearner::None | ContextLearner::Noise { .. } => None,
        }
    }

    /// The checkpoint section of the context source (empty for `byol` and `noise`'s weights;
    /// `noise` keeps its stream).
    pub fn to_bytes(&self) -> Result<Vec<u8>, String> {
        let rec = |m: &dyn Fn() -> Result<Bytes, String>| m().map(|b| b.to_vec());
        let optim = |o: &ModuleOptimizer| {
            o.into_bytes()
                .map(|b| b.to_vec())
                .map_err(|e| record_error("context optimizer", &e))
        };
        let sections: Vec<(String, Vec<u8>)> = match self {
            ContextLearner::None => Vec::new(),
            ContextLearner::Noise { rng, .. } => {
                vec![state_section("noise_rng", &rng.state())]
            }
            ContextLearner::Oracle { embed, optim: o } => vec![
                ("embed".into(), rec(&|| module_bytes(embed))?),
                ("optim".into(), optim(o)?),
            ],
            ContextLearner::Dino(d) => {
                let state = DinoState {
                    center: d.center.clone(),
                    steps: d.steps,
                    total_steps: d.total_steps,
                    buffer: d
                        .buffer
                        .iter()
                        .map(|g| g.iter().map(|&(t, c)| (t, c.index())).collect())
                        .collect(),
                    rng: d.rng.state(),
                    init: d.init.clone(),
                };
                vec![
                    ("student".into(), rec(&|| module_bytes(&d.student))?),
                    ("teacher".into(), rec(&|| module_bytes(&d.teacher))?),
                    ("optim".into(), optim(&d.optim)?),
                    state_section("state", &state),
                ]
            }
        };
        let refs: Vec<(&str, &[u8])> = sections
            .iter()
            .map(|(n, b)| (n.as_str(), b.as_slice()))
            .collect();
        Ok(encode_sections(&refs))
    }

    /// Restore a fresh source (same config) from [`Self::to_bytes`].
    pub fn from_bytes(self, path: &Path, bytes: &[u8]) -> Result<Self, String> {
        let sections = decode_sections(path, bytes).map_err(|e| e.to_string())?;
        let get = |name: &str| {
            sections
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, d)| d.clone())
                .ok_or_else(|| format!("no context `{name}` section"))
        };
        let record = |name: &str| -> Result<ModuleRecord, String> {
            ModuleRecord::from_bytes(Bytes::from_bytes_vec(get(name)?))
                .map_err(|e| record_error(&format!("context `{name}`"), &e))
        };
        let optim = |o: ModuleOptimizer| -> Result<ModuleOptimizer, String> {
            o.from_bytes(Bytes::from_bytes_vec(get("optim")?))
                .map_err(|e| record_error("context optimizer", &e))
        };
        Ok(match self {
            ContextLearner::None => ContextLearner::None,
            ContextLearner::Noise { dim, .. } => {
                let s: [u64; 4] = read_state_section(&sections, "noise_rng")?;
                ContextLearner::Noise {
                    dim,
                    rng: Rng::from_state(s),
                }
            }
            ContextLearner::Oracle { embed, optim: o } => ContextLearner::Oracle {
                embed: embed
                    .try_load_record(record("embed")?)
                    .map_err(|e| record_error("oracle embedding", &e))?,
                optim: optim(o)?,
            },
            ContextLearner::Dino(mut d) => {
                let s: DinoState = read_state_section(&sections, "state")?;
                d.student = d
                    .student
                    .try_load_record(record("student")?)
                    .map_err(|e| record_error("DINO student", &e))?;
                d.teacher = d
                    .teacher
                    .try_load_record(record("teacher")?)
                    .map_err(|e| record_error("DINO teacher", &e))?;
                let o = std::mem::replace(&mut d.optim, AdamWConfig::new().init());
                d.optim = optim(o)?;
                d.center = s.center;
                d.steps = s.steps;
                d.total_steps = s.total_steps;
                d.buffer = s
                    .buffer
                    .into_iter()
                    .map(|g| {
                        g.into_iter()
                            .map(|(t, c)| (t, Cell::from_index(c).unwrap_or_default()))
                            .collect()
                    })
                    .collect();
                d.rng = Rng::from_state(s.rng);
                d.init = s.init;
                d.freeze();
                ContextLearner::Dino(d)
            }
        })
    }
}

fn module_bytes<M: Module>(m: &M) -> Result<Bytes, String> {
    m.clone()
        .into_record()
        .into_bytes()
        .map_err(|e| record_error("context module", &e))
}

impl DinoLearner {
    /// `n` groups drawn uniformly (with replacement) from the buffer.
    fn sample_groups(&mut self, n: usize) -> Vec<Vec<Glimpse>> {
        if self.buffer.is_empty() {
            return Vec::new();
        }
        (0..n)
            .map(|_| self.buffer[self.rng.below(self.buffer.len() as u32) as usize].clone())
            .collect()
    }

    /// One DINO step on `groups` (pairs within each group): student AdamW step, teacher EMA at
    /// the schedule's momentum, center update. Returns the loss.
    pub fn step(
        &mut self,
        groups: &[Vec<Glimpse>],
        tasks: &[Task<'_>],
        cfg: &TrainConfig,
        device: &Device,
    ) -> f64 {
        let glimpses: Vec<Glimpse> = groups.iter().flatten().copied().collect();
        let ids: Vec<usize> = groups
            .iter()
            .enumerate()
            .flat_map(|(g, v)| std::iter::repeat_n(g, v.len()))
            .collect();
        if glimpses.len() < 2 {
            return 0.0;
        }
        let (loss, t_logits) = if self.student.encoder.pretrained().is_some() {
            let features = self.backbone_features(&glimpses, tasks, device);
            let adapt = |n: &DinoNet, f: Tensor<2>| {
                let e = n.encoder.pretrained().expect("student and teacher match");
                n.heads(e.adapt(f)).1
            };
            let s_logits = adapt(&self.student, features.clone());
            let t_logits = adapt(&self.teacher, features);
            self.loss_of_logits(s_logits, t_logits, &ids, cfg, device)
        } else {
            let x = render(&glimpses, tasks, device);
            self.loss(x, &ids, cfg, device)
        };
        let value = loss.clone().into_scalar::<f32>() as f64;
        let grads =
            GradientsParams::from_grads(loss.mul_scalar(cfg.dino_coef).backward(), &self.student);
        self.student = self.optim.step(cfg.context_lr, self.student.clone(), grads);
        let momentum = teacher_momentum(self.steps, self.total_steps, cfg.dino_teacher_ema);
        self.teacher = ema_update(self.teacher.clone(), &self.student, momentum);
        if self.student.encoder.pretrained().is_some() {
            self.teacher.encoder = self
                .teacher
                .encoder
                .clone()
                .with_backbone_of(&self.student.encoder);
        }
        self.center = update_center(&self.center, &t_logits, cfg.dino_center_momentum);
        self.steps += 1;
        value
    }

    /// The DINO loss of a batch and the teacher's raw logits (row-major `[n, K]`).
    pub fn loss(
        &self,
        x: Tensor<4>,
        groups: &[usize],
        cfg: &TrainConfig,
        device: &Device,
    ) -> (Tensor<1>, Vec<f32>) {
        let (_, s_logits) = self.student.forward(x.clone());
        let (_, t_logits) = self.teacher.forward(x);
        self.loss_of_logits(s_logits, t_logits, groups, cfg, device)
    }

    /// The DINO loss of student and teacher prototype logits, and the teacher's raw logits (for
    /// the center).
    fn loss_of_logits(
        &self,
        s_logits: Tensor<2>,
        t_logits: Tensor<2>,
        groups: &[usize],
        cfg: &TrainConfig,
        device: &Device,
    ) -> (Tensor<1>, Vec<f32>) {
        let t_logits = t_logits.detach();
        let raw = to_vec(t_logits.clone());
        let loss = batch_loss(
            s_logits,
            t_logits,
            &self.center,
            groups,
            cfg.dino_student_temp,
            cfg.dino_teacher_temp,
            device,
        );
        (loss, raw)
    }

    /// Student and teacher backbones frozen again (after a load).
    fn freeze(&mut self) {
        self.student.encoder = self.student.encoder.clone().freeze_pretrained();
        self.teacher.encoder = self.teacher.encoder.clone().freeze_pretrained();
    }

    /// The frozen backbone's features of `glimpses`, `[N, 1280]` on `device`: cached ones, the
    /// rest rendered and run through the backbone in pieces of 64 (inference, no graph).
    fn backbone_features(
        &mut self,
        glimpses: &[Glimpse],
        tasks: &[Task<'_>],
        device: &Device,
    ) -> Tensor<2> {
        let mut missing: Vec<Glimpse> = glimpses
            .iter()
            .filter(|g| !self.features.contains_key(g))
            .copied()
            .collect();
        missing.sort_by_key(|&(t, c)| (t, c.index()));
        missing.dedup();
        if !missing.is_empty() {
            let backbone = &self
                .student
                .encoder
                .pretrained()
                .expect("called for EfficientNet encoders only")
                .backbone
                .valid();
            for piece in missing.chunks(64) {
                let x = render(piece, tasks, device).inner();
                let f = to_vec(backbone.forward(x)); // [piece, 1280]
                let dim = f.len() / piece.len();
                for (g, row) in piece.iter().zip(f.chunks_exact(dim)) {
                    self.features.insert(*g, row.to_vec());
                }
            }
        }
        let rows: Vec<f32> = glimpses
            .iter()
            .flat_map(|g| self.features[g].iter().copied())
            .collect();
        let dim = rows.len() / glimpses.len();
        Tensor::from_data(TensorData::new(rows, [glimpses.len(), dim]), device)
    }

    /// Load the student's context encoder from a safetensors file (burn module paths, or
    /// PyTorch / torchvision ResNet-18 names, adapted), then copy it into the teacher.
    pub fn load_encoder(&mut self, path: &Path) -> Result<(), String> {
        let mut store = SafetensorsStore::from_file(path)
            .with_from_adapter(PyTorchToBurnAdapter)
            .skip_enum_variants(true)
            .allow_partial(false)
            .with_key_remapping(r"^conv1\.(.*)$", "stem.conv.$1")
            .with_key_remapping(r"^bn1\.(.*)$", "stem.bn.$1")
            .with_key_remapping(r"^layer1\.(\d+)\.(.*)$", "layers.0.$1.$2")
            .with_key_remapping(r"^layer2\.(\d+)\.(.*)$", "layers.1.$1.$2")
            .with_key_remapping(r"^layer3\.(\d+)\.(.*)$", "layers.2.$1.$2")
            .with_key_remapping(r"^layer4\.(\d+)\.(.*)$", "layers.3.$1.$2")
            .with_key_remapping(
                r"^(layers\.\d+\.\d+)\.conv(\d)\.(weight|bias)$",
                "$1.conv$2.conv.$3",
            )
            .with_key_remapping(r"^(layers\.\d+\.\d+)\.bn(\d)\.(.*)$", "$1.conv$2.bn.$3")
            .with_key_remapping(
                r"^(layers\.\d+\.\d+)\.downsample\.0\.(.*)$",
                "$1.down.conv.$2",
            )
            .with_key_remapping(
                r"^(layers\.\d+\.\d+)\.downsample\.1\.(.*)$",
                "$1.down.bn.$2",
            );
        let result = self
            .student
            .encoder
            .load_from(&mut store)
            .map_err(|e| format!("{}: {}", path.display(), one_line(&e.to_string())))?;
        if !result.errors.is_empty() || !result.missing.is_empty() {
            let missing: Vec<&str> = result.missing.iter().map(|m| m.0.as_str()).collect();
            return Err(format!(
                "{}: does not fit the context encoder ({} tensors missing{}, {} errors{})",
                path.display(),
                missing.len(),
                missing
                    .first()
                    .map(|m| format!(", e.g. {}", excerpt(m)))
                    .unwrap_or_default(),
                result.errors.len(),
                result
                    .errors
                    .first()
                    .map(|e| format!(", e.g. {}", one_line(&e.to_string())))
                    .unwrap_or_default(),
            ));
        }
        if let Some(tensor) = first_non_finite(&self.student.encoder) {
            return Err(format!(
                "{}: tensor {tensor} holds a NaN or an infinity",
                path.display()
            ));
        }
        self.teacher = ema_update(self.teacher.clone(), &self.student, 0.0);
        Ok(())
    }
}

impl InferenceContext {
    /// Whether there is no context (`byol`).
    pub fn is_none(&self) -> bool {
        matches!(self, InferenceContext::None)
    }

    /// `c_task` of every slot from its first observation (`obs0`, HWC, `n * OBS_LEN` bytes) and,
    /// for the oracle only, its true task; `noise` draws from `rng`. `[n, context_dim]`
    /// row-major, or `None` for `byol`.
    pub fn contexts(
        &self,
        obs0: &[u8],
        tasks: &[TaskId],
        rng: &mut Rng,
        device: &Device,
    ) -> Option<Vec<f32>> {
        let n = obs0.len() / OBS_LEN;
        match self {
            InferenceContext::None => None,
            InferenceContext::Dino { student, teacher } => {
                let context = student.as_ref().unwrap_or(teacher);
                let mut out = Vec::with_capacity(n * 256);
                for piece in obs0.chunks(128 * OBS_LEN) {
                    let pooled = context.encoder.forward(hwc_obs(piece, device));
                    out.extend(to_vec(context_of(pooled)));
                }
                Some(out)
            }
            InferenceContext::Oracle(embed) => {
                let ids: Vec<i64> = tasks.iter().map(|&t| t as i64).collect();
                let t = Tensor::<1, Int>::from_data(TensorData::new(ids, [n]), device);
                Some(to_vec(embed.forward(t)))
            }
            InferenceContext::Noise(dim) => Some((0..n * dim).map(|_| gaussian(rng)).collect()),
        }
    }

    /// Context quality on held-out initial observations: for every task of `active`,
    /// `2 * per_task` start cells from a fixed stream of `seed` (first half fits the centroids,
    /// second half is scored); NMI and prototypes in use from the teacher (`cawm` only).
    pub fn quality(
        &self,
        tasks: &[Task<'_>],
        active: &[TaskId],
        per_task: usize,
        seed: u64,
        device: &Device,
    ) -> ContextMetrics {
        if self.is_none() {
            return ContextMetrics::default();
        }
        let mut fit = Vec::new();
        let mut test = Vec::new();
        for &t in active {
            let mut rng = Rng::stream(seed ^ 0xc0_47e7, t as u64);
            for i in 0..2 * per_task {
                let c = Cell::from_index(rng.below(NUM_CELLS as u32) as usize).unwrap_or_default();
                if i < per_task {
                    fit.push((t, c))
                } else {
                    test.push((t, c))
                }
            }
        }
        let all: Vec<Glimpse> = fit.iter().chain(&test).copied().collect();
        let mut hwc = vec![0u8; all.len() * OBS_LEN];
        for (o, &(t, cell)) in hwc.chunks_exact_mut(OBS_LEN).zip(&all) {
            let o: &mut Observation = o.try_into().expect("OBS_LEN bytes");
            foveate(&tasks[t as usize].scene, cell, o);
        }
        let labels: Vec<TaskId> = all.iter().map(|g| g.0).collect();
        // The teacher's prototype logits (cawm), and with the same forward its c_task.
        let mut logits = Vec::new();
        let mut teacher_c = Vec::new();
        let mut k = 0;
        if let InferenceContext::Dino { teacher, .. } = self {
            for piece in hwc.chunks(128 * OBS_LEN) {
                let (pooled, l) = teacher.forward(hwc_obs(piece, device));
                k = l.dims()[1];
                logits.extend(to_vec(l));
                teacher_c.extend(to_vec(context_of(pooled)));
            }
        }
        let c = match self {
            InferenceContext::Dino { student: None, .. } => teacher_c,
            _ => {
                let mut rng = Rng::stream(seed ^ 0x6015e, 0);
                self.contexts(&hwc, &labels, &mut rng, device)
                    .unwrap_or_default()
            }
        };
        let dim = c.len() / all.len().max(1);
        let nf = fit.len();
        let acc = nearest_centroid_accuracy(
            &c[..nf * dim],
            &labels[..nf],
            &c[nf * dim..],
            &labels[nf..],
            dim,
        );
        let mut m = ContextMetrics {
            probe_acc: Some(acc),
            ..ContextMetrics::default()
        };
        if k > 0 {
            let assign = argmax_rows(&logits, k);
            let truth: Vec<usize> = labels.iter().map(|&t| t as usize).collect();
            m.nmi = Some(nmi(&assign, &truth));
            m.prototypes_used = Some(distinct(&assign) as f64);
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cawm_core::env::{SCENE_LEN, Scene};
    use cawm_core::model::Preset;

    /// Two flat scenes of different colours: tasks trivially told apart by their pixels.
    fn scenes() -> Vec<Vec<u8>> {
        vec![vec![40u8; SCENE_LEN], vec![200u8; SCENE_LEN]]
    }

    fn tasks(px: &[Vec<u8>]) -> Vec<Task<'_>> {
        px.iter()
            .map(|p| Task {
                scene: Scene::new(p).unwrap(),
                target: Cell::new(3, 3).unwrap(),
            })
            .collect()
    }

    fn tiny_dino() -> (TrainConfig, DinoLearner) {
        let mut cfg = TrainConfig::new(Preset::Tiny, Variant::Cawm);
        cfg.dino_num_prototypes = 8;
        let device = Device::flex().autodiff();
        let arch = ModelArch::new(Preset::Tiny, Variant::Cawm);
        let learner =
            crate::nn::init::seeded(&device, 1, || ContextLearner::new(&arch, &cfg, 2, &device));
        let ContextLearner::Dino(d) = learner else {
            panic!("cawm has a DINO module")
        };
        (cfg, *d)
    }

    fn params<M: Module>(m: &M) -> Vec<f32> {
        struct Collect(Vec<f32>);
        impl burn::module::ModuleVisitor for Collect {
            fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<D>>) {
                self.0.extend(to_vec(p.val()));
            }
        }
        let mut c = Collect(Vec::new());
        m.visit(&mut c);
        c.0
    }

    fn groups() -> Vec<Vec<Glimpse>> {
        let g = |t: TaskId, cells: &[(i32, i32)]| -> Vec<Glimpse> {
            cells
                .iter()
                .map(|&(c, r)| (t, Cell::new(c, r).unwrap()))
                .collect()
        };
        vec![
            g(0, &[(1, 1), (20, 10), (5, 17)]),
            g(1, &[(2, 3), (30, 20), (16, 8)]),
        ]
    }

    /// `context_encoder = "efficientnet-lite0"`: the backbone is the converted checkpoint's
    /// and stays bit for bit frozen through DINO steps (on cached features, which are the
    /// backbone's forward of the rendered glimpse), while DINO moves the adapter.
    #[test]
    fn the_efficientnet_backbone_stays_frozen_and_dino_trains_its_adapter() {
        let Some(path) = crate::nn::efficientnet::pretrained_for_test(
            "the_efficientnet_backbone_stays_frozen_and_dino_trains_its_adapter",
        ) else {
            return;
        };
        let px = scenes();
        let tasks = tasks(&px);
        let mut cfg = TrainConfig::new(Preset::Tiny, Variant::Cawm);
        cfg.dino_num_prototypes = 8;
        cfg.context_encoder = "efficientnet-lite0".into();
        cfg.context_weights = path.to_string_lossy().into_owned();
        let device = Device::flex().autodiff();
        let arch = cfg.arch().unwrap();
        assert_eq!(arch.context_dim, 32, "the preset's context size");
        let mut learner =
            crate::nn::init::seeded(&device, 1, || ContextLearner::new(&arch, &cfg, 2, &device));
        learner
            .prepare(&tasks, &[0, 1], &cfg, &device, &mut std::io::sink())
            .unwrap();
        let ContextLearner::Dino(d) = &mut learner else {
            panic!("cawm has a DINO module")
        };
        let backbone = |n: &DinoNet| params(&n.encoder.pretrained().unwrap().backbone);
        let adapter = |n: &DinoNet| params(&n.encoder.pretrained().unwrap().adapter);
        let file =
            crate::nn::efficientnet::EfficientNet::load(&path, 84, false, &Device::flex()).unwrap();
        assert!(
            backbone(&d.student) == params(&file),
            "the checkpoint's weights"
        );
        // The cache holds the backbone's forward of the rendered glimpse.
        let g = groups();
        let glimpses: Vec<Glimpse> = g.iter().flatten().copied().collect();
        let cached = to_vec(d.backbone_features(&glimpses, &tasks, &device));
        let direct = to_vec(file.forward(render(&glimpses, &tasks, &Device::flex())));
        assert!(cached == direct, "the cache is the forward");
        let (b0, a0) = (backbone(&d.student), adapter(&d.student));
        d.total_steps = 10;
        for _ in 0..3 {
            d.step(&g, &tasks, &cfg, &device);
        }
        assert!(backbone(&d.student) == b0, "frozen");
        assert!(backbone(&d.teacher) == b0, "frozen in the teacher too");
        assert_ne!(adapter(&d.student), a0, "DINO trains the adapter");
    }

    #[test]
    fn the_teacher_gets_no_gradient_and_follows_the_ema_and_the_center_moves() {
        let px = scenes();
        let tasks = tasks(&px);
        let (cfg, mut d) = tiny_dino();
        let device = Device::flex().autodiff();
        d.total_steps = 10;
        assert!(!d.teacher.prototypes.weight.val().is_require_grad());
        assert_eq!(
            params(&d.student),
            params(&d.teacher),
            "teacher starts as the student"
        );
        // The loss's gradient reaches the student only.
        let g = groups();
        let glimpses: Vec<Glimpse> = g.iter().flatten().copied().collect();
        let (loss, t_logits) = d.loss(
            render(&glimpses, &tasks, &device),
            &[0, 0, 0, 1, 1, 1],
            &cfg,
            &device,
        );
        let mut grads = loss.backward();
        assert!(!GradientsParams::from_module(&mut grads, &d.student).is_empty());
        assert_eq!(
            GradientsParams::from_module(&mut grads, &d.teacher).len(),
            0
        );

        // The weights (BatchNorm running statistics aside: the teacher's forward updates its
        // own from the batch before the EMA blends them).
        let weights = |n: &DinoNet| [params(&n.encoder), params(&n.prototypes)].concat();
        let teacher_before = weights(&d.teacher);
        let center_before = d.center.clone();
        d.step(&g, &tasks, &cfg, &device);
        // teacher' = m * teacher + (1 - m) * student' with m = 0.996 at step 0.
        let m = teacher_momentum(0, 10, cfg.dino_teacher_ema) as f32;
        let student = weights(&d.student);
        for ((t, b), s) in weights(&d.teacher)
            .iter()
            .zip(&teacher_before)
            .zip(&student)
        {
            let expected = m * b + (1.0 - m) * s;
            assert!((t - expected).abs() < 1e-5, "{t} vs {expected}");
        }
        assert_ne!(student, teacher_before, "the student moved");
        // center' = 0.9 * center + 0.1 * mean teacher logits (of the step's batch).
        let expected = update_center(&center_before, &t_logits, cfg.dino_center_momentum);
        for (c, e) in d.center.iter().zip(&expected) {
            assert!((c - e).abs() < 1e-4, "{c} vs {e}");
        }
        assert_ne!(d.center, center_before);
        assert_eq!(d.steps, 1);
    }

    #[test]
    fn the_buffer_keeps_each_group_of_a_round_apart() {
        // Two rounds of 4 slots, envs_per_task 2: groups are slots (0, 1), (2, 3) of each round,
        // whatever their tasks (round 2's second group drew task 0 again: still its own group).
        let px = scenes();
        let tasks = tasks(&px);
        let (mut cfg, d) = tiny_dino();
        cfg.envs_per_task = 2;
        cfg.dino_steps_per_update = 0;
        let record = |task: TaskId, col: i32| EpisodeRecord {
            task,
            obs: Vec::new(),
            actions: Vec::new(),
            logprobs: Vec::new(),
            values: Vec::new(),
            rewards: Vec::new(),
            terminated: false,
            truncated: true,
            h: Vec::new(),
            c: Vec::new(),
            cells: vec![Cell::new(col, 0).unwrap()],
            context: Vec::new(),
        };
        let records: Vec<EpisodeRecord> = [
            (0, 1),
            (0, 2),
            (1, 3),
            (1, 4),
            (1, 5),
            (1, 6),
            (0, 7),
            (0, 8),
        ]
        .iter()
        .map(|&(t, c)| record(t, c))
        .collect();
        let mut learner = ContextLearner::Dino(Box::new(d));
        let device = Device::flex().autodiff();
        learner.after_update(&records, &tasks, &cfg, &device);
        let ContextLearner::Dino(d) = learner else {
            unreachable!()
        };
        let cols: Vec<Vec<i32>> = d
            .buffer
            .iter()
            .map(|g| g.iter().map(|x| x.1.col() as i32).collect())
            .collect();
        assert_eq!(cols, [vec![1, 2], vec![3, 4], vec![5, 6], vec![7, 8]]);
    }

    #[test]
    fn every_source_gives_contexts_of_the_right_size_and_the_probe_reads_them() {
        let px = scenes();
        let tasks = tasks(&px);
        let device = Device::flex();
        let obs = vec![7u8; 3 * OBS_LEN];
        let ids = [0u16, 1, 1];
        let mut rng = Rng::seed(3);
        let noise = InferenceContext::Noise(5);
        let a = noise.contexts(&obs, &ids, &mut rng, &device).unwrap();
        let b = noise.contexts(&obs, &ids, &mut rng, &device).unwrap();
        assert_eq!(a.len(), 15);
        assert_ne!(a, b, "fresh noise for every episode");
        let mean = a.iter().chain(&b).sum::<f32>() / 30.0;
        assert!(mean.abs() < 0.8, "{mean}");
        let oracle = InferenceContext::Oracle(OracleEmbedding::init(2, 4, &device));
        let c = oracle.contexts(&obs, &ids, &mut rng, &device).unwrap();
        assert_eq!(&c[4..8], &c[8..12], "same task, same embedding");
        assert_ne!(&c[0..4], &c[4..8]);
        // The oracle identifies the task perfectly, noise is at chance (2 tasks).
        let q = oracle.quality(&tasks, &[0, 1], 8, 1, &device);
        assert_eq!(q.probe_acc, Some(1.0));
        assert!(q.nmi.is_none());
        let q = noise.quality(&tasks, &[0, 1], 8, 1, &device);
        assert!(q.probe_acc.unwrap() < 0.9, "{q:?}");
        // The cawm source: layer-normed pooled features of o_0, and prototype statistics.
        let (cfg, d) = tiny_dino();
        let dino = ContextLearner::Dino(Box::new(d)).inference(&cfg);
        let c = dino.contexts(&obs, &ids, &mut rng, &device).unwrap();
        assert_eq!(c.len(), 3 * 32);
        let m: f32 = c[..32].iter().sum::<f32>() / 32.0;
        assert!(m.abs() < 1e-4, "layer norm: zero mean ({m})");
        let q = dino.quality(&tasks, &[0, 1], 4, 1, &device);
        assert_eq!(
            q.probe_acc,
            Some(1.0),
            "flat scenes of two colours are separable"
        );
        assert!(q.prototypes_used.unwrap() >= 1.0 && q.nmi.is_some());
        assert!(
            InferenceContext::None
                .contexts(&obs, &ids, &mut rng, &device)
                .is_none()
        );
    }

    #[test]
    fn encoder_weights_load_from_a_safetensors_file() {
        let (_, mut d) = tiny_dino();
        let device = Device::flex().autodiff();
        let arch = ModelArch::new(Preset::Tiny, Variant::Cawm)
            .context()
            .unwrap();
        let other = crate::nn::init::seeded(&device, 9, || {
            crate::nn::init::materialize(
                DinoNetConfig::new()
                    .with_num_prototypes(8)
                    .init(&arch, &device),
            )
        });
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ctx.safetensors");
        let mut store = SafetensorsStore::from_file(&path).skip_enum_variants(true);
        other.encoder.save_into(&mut store).unwrap();
        assert_ne!(params(&d.student.encoder), params(&other.encoder));
        d.load_encoder(&path).unwrap();
        assert_eq!(params(&d.student.encoder), params(&other.encoder));
        assert_eq!(
            params(&d.teacher.encoder),
            params(&other.encoder),
            "teacher follows"
        );
        // A file of another shape is refused with its name.
        let small = ModelArch::new(Preset::Small, Variant::Cawm)
            .context()
            .unwrap();
        let wrong = crate::nn::init::module(|| DinoNetConfig::new().init(&small, &device));
        let bad = dir.path().join("wrong.safetensors");
        wrong
            .encoder
            .save_into(&mut SafetensorsStore::from_file(&bad).skip_enum_variants(true))
            .unwrap();
        let err = d.load_encoder(&bad).unwrap_err();
        assert!(err.contains("wrong.safetensors"), "{err}");
        assert!(
            !err.contains('\n') && err.len() < 400,
            "one short line: {err}"
        );
        // A NaN anywhere in the file is refused, naming the file and the tensor.
        let mut bytes = std::fs::read(&path).unwrap();
        let header = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let at = 8 + header + 4 * 7;
        bytes[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        let nan = dir.path().join("nan.safetensors");
        std::fs::write(&nan, &bytes).unwrap();
        let (_, mut d) = tiny_dino();
        let err = d.load_encoder(&nan).unwrap_err();
        assert!(
            err.contains("nan.safetensors") && err.contains("tensor ") && err.contains("NaN"),
            "{err}"
        );
    }
}
