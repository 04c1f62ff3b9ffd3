//! The agent: weights borrowed from a file, activations in a caller-owned workspace, one
//! saccade decision per call, nothing allocated.
//!
//! ```text
//! begin_episode(o_0)       h = c = 0, previous action = start token, c_task (see below)
//! decide(o_t) -> a_t       encoder -> e(a_{t-1}) -> LSTM step -> actor logits -> argmax
//! step(scene, cell) -> a_t the same, reading the glimpse at `cell` straight from the scene
//! ```
//!
//! Each variant starts its episodes in its own way, since each takes `c_task` from elsewhere
//! (`model::arch`, "The context module"); a start of the wrong kind is refused with
//! [`AgentError::EpisodeStart`]:
//!
//! | variant | episode start | `c_task` |
//! |---------|---------------|----------|
//! | `byol` | [`Agent::begin_episode`] or [`Agent::begin_episode_without_context`] | none |
//! | `cawm` | [`Agent::begin_episode`]`(o_0)` | the context encoder on `o_0`, pooled, layer-normed |
//! | `oracle` | [`Agent::begin_episode_for_task`]`(task)` | row `task` of `context.oracle.w` |
//! | `noise` | [`Agent::begin_episode_with_noise`]`(rng)` | `context_dim` draws of [`Rng::gaussian`] |
//!
//! [`Agent::begin_episode_with_context`] gives any variant an explicit `c_task` (for tools: the
//! export tool's parity check feeds burn's noise draws through it). Context inference runs once
//! per episode, in the workspace of the decisions (no allocation). The same weights, workspace
//! length and inputs give bit-identical logits on every run, whatever the workspace held before.
//!
//! Every preset runs on this API: the conv encoders of `tiny` and `small`, and the `paper`
//! preset's ResNet-18 (`nn::resnet`, also its `cawm` context encoder), in every precision.
//!
//! A `q8` file runs the same API in integer arithmetic (`agent::q8`, formats in
//! [`crate::weights::q8`]): the same inputs give the same integer logits on every platform.
//! Its logits are `i32` in Q16 ([`Agent::logits_q8`]); [`Agent::logits`] is empty for it, and
//! [`Agent::logits_f32_into`] gives the logits of any precision as f32 (for tools).
//!
//! ```no_run
//! use cawm_core::agent::{Agent, workspace_len};
//! use cawm_core::env::{Cell, Scene};
//! use cawm_core::weights::Weights;
//! # fn run(file: &[u8], scene: Scene<'_>) -> Result<(), Box<dyn std::error::Error>> {
//! let weights = Weights::from_bytes(file)?;
//! let mut ws = vec![0.0f32; workspace_len(weights.arch())];
//! let mut agent = Agent::new(weights, &mut ws)?;
//! let mut cell = Cell::new(3, 4)?;
//! agent.begin_episode_without_context()?;
//! for _ in 0..25 {
//!     cell = agent.step(&scene, cell)?.apply(cell);
//! }
//! # Ok(()) }
//! ```

pub mod efficientnet;
mod error;
mod policy;
mod q8;
mod regions;
mod workspace;

pub use error::AgentError;
pub use workspace::{workspace_len, workspace_len_for};

use crate::env::{
    Action, Cell, OBS_CHANNELS, OBS_SIZE, Observation, SCENE_HEIGHT, SCENE_WIDTH, Scene,
};
use crate::model::{
    ContextEncoderArch, ConvStack, EncoderArch, ModelArch, ORACLE_TABLE_ROWS, START_TOKEN, Variant,
};
use crate::nn::conv::{Epilogue, Input, conv2d_packed};
use crate::nn::input::Window;
use crate::nn::linear::{linear, row};
use crate::nn::lstm::lstm_cell;
use crate::nn::norm::{layer_norm, normalize};
use crate::nn::packed_conv;
use crate::nn::pool::global_avg_pool;
use crate::nn::q8::packed_conv as q8_packed_conv;
use crate::nn::q8::resnet::packed_len_q8;
use crate::nn::resnet::{self, Float, for_each_layer, resnet18};
use crate::rng::Rng;
use crate::weights::q8::LOGIT_FRAC_BITS;
use crate::weights::{ConvTensors, Precision, Weights};
use q8::Q8Layout;
use workspace::Layout;

/// A CaWM agent running one episode at a time on borrowed weights and workspace.
#[derive(Debug)]
pub struct Agent<'w, 'ws> {
    weights: Weights<'w>,
    ws: &'ws mut [f32],
    layout: Layout,
    /// Set for a q8 file: its layout replaces `layout`.
    q8: Option<Q8Layout>,
    prev_action: usize,
    context_ready: bool,
}

impl<'w, 'ws> Agent<'w, 'ws> {
    /// An agent at an episode start. `workspace` needs at least
    /// [`workspace_len_for`]`(weights.arch(), weights.precision())` f32s, which
    /// [`workspace_len`] covers for every precision (its contents do not matter).
    pub fn new(weights: Weights<'w>, workspace: &'ws mut [f32]) -> Result<Self, AgentError> {
        let arch = *weights.arch();
        let layout = Layout::new(&arch);
        let q8 = (weights.precision() == Precision::Q8).then(|| Q8Layout::new(&arch));
        let needed = workspace_len_for(&arch, weights.precision());
        if workspace.len() < needed {
            return Err(AgentError::WorkspaceSize {
                needed,
                got: workspace.len(),
            });
        }
        let mut agent = Agent {
            weights,
            ws: &mut workspace[..needed],
            layout,
            q8,
            prev_action: START_TOKEN,
            context_ready: !arch.variant.has_context(),
        };
        agent.pack();
        agent.reset();
        Ok(agent)
    }

    /// Pack the observation encoder's convolution weights into their region
    /// (`nn::packed_conv`), once: an f32 or f16 file on x86_64 (elsewhere the region is empty).
    fn pack(&mut self) {
        let l = self.layout;
        if let Some(q) = self.q8 {
            return self.pack_q8(&q);
        }
        if l.total == l.packed {
            return;
        }
        let arch = *self.weights.arch();
        match arch.encoder {
            EncoderArch::Conv { convs, .. } => {
                let mut dst = &mut self.ws[l.packed..l.total];
                for (layer, t) in convs.layers().iter().zip(&self.weights.convs) {
                    let (this, rest) = dst.split_at_mut(packed_conv::packed_len(layer));
                    packed_conv::pack(layer, t.w, this);
                    dst = rest;
                }
            }
            EncoderArch::ResNet18(resnet) => {
                let mut dst = &mut self.ws[l.packed..l.total];
                let t = &self.weights.resnet;
                for_each_layer(&resnet, t, arch.obs_size, |layer, side, t| {
                    let n = resnet::packed_len_f32(layer, side);
                    let (this, rest) = core::mem::take(&mut dst).split_at_mut(n);
                    packed_conv::pack(layer, t.w, this);
                    dst = rest;
                });
            }
        }
    }

    /// [`Agent::pack`] for a q8 file (`nn::q8::packed_conv`; x86_64 only, else no region).
    fn pack_q8(&mut self, q: &Q8Layout) {
        if q.pairs == q.packed {
            return;
        }
        let arch = *self.weights.arch();
        let words: &mut [i32] = bytemuck::cast_slice_mut(&mut self.ws[q.packed..q.pairs]);
        let mut dst: &mut [i16] = bytemuck::cast_slice_mut(words);
        match arch.encoder {
            EncoderArch::Conv { convs, .. } => {
                let mut side = arch.obs_size;
                for (layer, t) in convs.layers().iter().zip(&self.weights.convs) {
                    let (this, rest) = dst.split_at_mut(q8_packed_conv::packed_len(layer, side));
                    q8_packed_conv::pack(layer, side, crate::nn::q8::as_i8(t.w.bytes()), this);
                    dst = rest;
                    side = layer.out_size(side);
                }
            }
            EncoderArch::ResNet18(resnet) => {
                let t = &self.weights.resnet;
                for_each_layer(&resnet, t, arch.obs_size, |layer, side, t| {
                    let n = packed_len_q8(layer, side);
                    let (this, rest) = core::mem::take(&mut dst).split_at_mut(n);
                    q8_packed_conv::pack(layer, side, crate::nn::q8::as_i8(t.w.bytes()), this);
                    dst = rest;
                });
            }
        }
    }

    /// The architecture being run.
    pub fn arch(&self) -> &ModelArch {
        self.weights.arch()
    }

    /// The weights being run.
    pub fn weights(&self) -> &Weights<'w> {
        &self.weights
    }

    fn reset(&mut self) {
        let l = self.layout;
        match &self.q8 {
            Some(q) => q8::reset(self.ws, q),
            None => self.ws[l.h..l.gates].fill(0.0),
        }
        self.prev_action = START_TOKEN;
    }

    /// Start an episode whose first observation is `first_obs`: zero LSTM state, start token,
    /// and for `cawm` the context inferred from `first_obs`. `oracle` and `noise` get
    /// [`AgentError::EpisodeStart`] (they start with [`Agent::begin_episode_for_task`] and
    /// [`Agent::begin_episode_with_noise`]).
    pub fn begin_episode(&mut self, first_obs: &Observation) -> Result<(), AgentError> {
        match self.arch().variant {
            Variant::Byol => {
                self.reset();
                Ok(())
            }
            Variant::Cawm => {
                self.reset();
                let input = obs_input(first_obs);
                match &self.q8 {
                    Some(q) => q8::infer_context(&self.weights, self.ws, q, &input),
                    None => self.infer_context(&input),
                }
                self.context_ready = true;
                Ok(())
            }
            variant => Err(AgentError::EpisodeStart { variant }),
        }
    }

    /// [`Agent::begin_episode`] for a variant without context (`byol`), which never looks at
    /// the first observation before deciding on it.
    pub fn begin_episode_without_context(&mut self) -> Result<(), AgentError> {
        let variant = self.arch().variant;
        if variant.has_context() {
            return Err(AgentError::EpisodeStart { variant });
        }
        self.reset();
        Ok(())
    }

    /// Start an `oracle` episode of task `task` (its id in the task manifest): `c_task` is row
    /// `task` of the learned embedding. Other variants get [`AgentError::EpisodeStart`], a task
    /// past the table [`AgentError::TaskOutOfRange`].
    pub fn begin_episode_for_task(&mut self, task: u16) -> Result<(), AgentError> {
        let arch = *self.arch();
        if arch.variant != Variant::Oracle {
            return Err(AgentError::EpisodeStart {
                variant: arch.variant,
            });
        }
        let t = task as usize;
        if t >= ORACLE_TABLE_ROWS {
            return Err(AgentError::TaskOutOfRange {
                task,
                rows: ORACLE_TABLE_ROWS,
            });
        }
        self.reset();
        match &self.q8 {
            Some(q) => q8::set_task(&self.weights, self.ws, q, t),
            None => {
                let at = self.context_at();
                row(
                    self.weights.ctx_oracle,
                    t,
                    &mut self.ws[at..at + arch.context_dim],
                );
            }
        }
        self.context_ready = true;
        Ok(())
    }

    /// Start a `noise` episode: `c_task` is `context_dim` fresh standard normal draws of `rng`
    /// ([`Rng::gaussian`], in order), so the same seed gives the same episodes. Training drew
    /// its noise with the same function but from its own stream: seed `rng` alike (or give the
    /// draws with [`Agent::begin_episode_with_context`]) to reproduce a burn episode. Other
    /// variants get [`AgentError::EpisodeStart`].
    pub fn begin_episode_with_noise(&mut self, rng: &mut Rng) -> Result<(), AgentError> {
        let arch = *self.arch();
        if arch.variant != Variant::Noise {
            return Err(AgentError::EpisodeStart {
                variant: arch.variant,
            });
        }
        self.reset();
        match &self.q8 {
            Some(q) => q8::set_noise(&self.weights, self.ws, q, rng),
            None => {
                let at = self.context_at();
                for v in &mut self.ws[at..at + arch.context_dim] {
                    *v = rng.gaussian();
                }
            }
        }
        self.context_ready = true;
        Ok(())
    }

    /// Start an episode with an explicit `c_task` (`context_dim` values; empty for `byol`),
    /// for any variant.
    pub fn begin_episode_with_context(&mut self, context: &[f32]) -> Result<(), AgentError> {
        let arch = *self.arch();
        if context.len() != arch.context_dim {
            return Err(AgentError::ContextSize {
                expected: arch.context_dim,
                got: context.len(),
            });
        }
        self.reset();
        if let Some(q) = &self.q8 {
            q8::set_context(&self.weights, self.ws, q, context);
        } else {
            let at = self.context_at();
            self.ws[at..at + context.len()].copy_from_slice(context);
        }
        self.context_ready = true;
        Ok(())
    }

    /// The current episode's `c_task` (f32 and f16 files; empty for a q8 file and for `byol`).
    pub fn context(&self) -> &[f32] {
        if self.q8.is_some() {
            return &[];
        }
        let at = self.context_at();
        &self.ws[at..at + self.arch().context_dim]
    }

    /// A q8 file's current `c_task`, `i8` in the LSTM input's scale `s_x` (`wm.lstm.x_scale`);
    /// `None` for other precisions.
    pub fn context_q8(&self) -> Option<&[i8]> {
        self.q8
            .as_ref()
            .map(|q| q8::context(self.ws, q, self.weights.arch()))
    }

    /// Offset of `c_task` in the f32 workspace: the LSTM input `[z, e(a), c_task]`.
    fn context_at(&self) -> usize {
        let arch = self.arch();
        self.layout.x + arch.feature_dim() + arch.action_embed_dim
    }

    /// `cawm` in f32: the context encoder on the first glimpse (in the encoder's regions), the
    /// mean of each channel, and the norm without scale or shift, into the LSTM input.
    fn infer_context(&mut self, input: &Input<'_>) {
        let arch = *self.weights.arch();
        let Some(ctx) = arch.context() else {
            return;
        };
        let at = self.context_at() - self.layout.x;
        let l = self.layout;
        if let ContextEncoderArch::EfficientNet { net, side, dim } = ctx.encoder {
            // Backbone workspace and pooled feature in the scratch before the LSTM input
            // (`Layout::new` sized it), the adapter into `c_task`.
            let (scratch, rest) = self.ws.split_at_mut(l.x);
            let (feature, ws) = scratch.split_at_mut(net.feature_dim());
            let w = &self.weights;
            crate::nn::efficientnet::features(&net, &w.ctx_efficientnet, input, side, ws, feature);
            let c = &mut rest[at..at + dim];
            linear(w.ctx_adapter_w, w.ctx_adapter_b, feature, c, false);
            normalize(c);
            return;
        }
        let (even, rest) = self.ws.split_at_mut(l.odd);
        let (odd, rest) = rest.split_at_mut(l.patches - l.odd);
        let (patches, rest) = rest.split_at_mut(l.x - l.patches);
        let x = &mut rest[..l.h - l.x];
        let c = &mut x[at..at + arch.context_dim];
        match ctx.encoder {
            ContextEncoderArch::PooledConv { convs } => {
                let out_even = conv_stack(
                    &convs,
                    &self.weights.ctx_convs,
                    input,
                    arch.obs_size,
                    (&mut *even, &mut *odd),
                    patches,
                    &[],
                );
                let out: &[f32] = if out_even { even } else { odd };
                global_avg_pool(&out[..convs.flat_dim(arch.obs_size)], c);
            }
            ContextEncoderArch::ResNet18(resnet) => resnet18::<Float>(
                &resnet,
                &self.weights.ctx_resnet,
                input,
                arch.obs_size,
                even,
                odd,
                patches,
                &[],
                c,
            ),
            // Run above, before the regions are split.
            ContextEncoderArch::EfficientNet { .. } => {}
        }
        normalize(c);
    }

    /// Decide the next saccade from the current glimpse (argmax of the actor's logits).
    pub fn decide(&mut self, obs: &Observation) -> Result<Action, AgentError> {
        self.run(&obs_input(obs), None)
    }

    /// As [`Agent::decide`], drawing the action from the softmax of the logits with `rng`
    /// (for a q8 file, the softmax of its logits converted to f32: sampling uses float).
    pub fn decide_sampled(
        &mut self,
        obs: &Observation,
        rng: &mut Rng,
    ) -> Result<Action, AgentError> {
        self.run(&obs_input(obs), Some(rng))
    }

    /// Foveate `scene` at the gaze `cell` and decide: the same action as [`Agent::decide`] on
    /// `env::foveate(scene, cell)`, reading the glimpse's pixels in place.
    pub fn step(&mut self, scene: &Scene<'_>, cell: Cell) -> Result<Action, AgentError> {
        self.run(&scene_input(scene, cell), None)
    }

    /// [`Agent::step`] with a sampled action.
    pub fn step_sampled(
        &mut self,
        scene: &Scene<'_>,
        cell: Cell,
        rng: &mut Rng,
    ) -> Result<Action, AgentError> {
        self.run(&scene_input(scene, cell), Some(rng))
    }

    /// One decision: forward pass, then argmax (or a draw with `rng`).
    fn run(&mut self, input: &Input<'_>, rng: Option<&mut Rng>) -> Result<Action, AgentError> {
        if let Some(q) = self.q8 {
            if !self.context_ready {
                return Err(AgentError::ContextMissing);
            }
            q8::forward(&self.weights, self.ws, &q, input, self.prev_action);
            let index = match rng {
                None => q8::argmax(q8::logits(self.ws, &q)),
                Some(rng) => {
                    let mut f = [0.0f32; crate::env::NUM_ACTIONS];
                    let n = self.logits_f32_into(&mut f);
                    policy::sample(&f[..n], rng)
                }
            };
            return Ok(self.choose(index));
        }
        self.forward(input)?;
        let index = match rng {
            None => policy::argmax(self.logits()),
            Some(rng) => policy::sample(self.logits(), rng),
        };
        Ok(self.choose(index))
    }

    /// The actor's 81 logits of the last decision (f32 and f16 files; empty for a q8 file, see
    /// [`Agent::logits_q8`] and [`Agent::logits_f32_into`]).
    pub fn logits(&self) -> &[f32] {
        if self.q8.is_some() {
            return &[];
        }
        &self.ws[self.layout.logits..self.layout.packed]
    }

    /// The 81 integer logits of the last decision of a q8 file, in Q16 (`value = q / 2^16`;
    /// `None` for other precisions). The action is the lowest index of the largest one.
    pub fn logits_q8(&self) -> Option<&[i32]> {
        self.q8.as_ref().map(|q| q8::logits(self.ws, q))
    }

    /// The logits of the last decision as f32 for any precision (a q8 file's `q / 2^16`,
    /// exactly), written into the start of `out`; returns how many were written (81, or fewer
    /// when `out` is shorter). For tools: the decision itself never needs it.
    pub fn logits_f32_into(&self, out: &mut [f32]) -> usize {
        match self.logits_q8() {
            Some(q) => {
                let scale = 1.0 / (1u32 << LOGIT_FRAC_BITS) as f32;
                for (o, &v) in out.iter_mut().zip(q) {
                    *o = v as f32 * scale;
                }
                q.len().min(out.len())
            }
            None => {
                let l = self.logits();
                let n = l.len().min(out.len());
                out[..n].copy_from_slice(&l[..n]);
                n
            }
        }
    }

    /// The LSTM state `(h, c)` after the last decision (empty for a q8 file, see
    /// [`Agent::state_q8`]).
    pub fn state(&self) -> (&[f32], &[f32]) {
        if self.q8.is_some() {
            return (&[], &[]);
        }
        let l = self.layout;
        (&self.ws[l.h..l.c], &self.ws[l.c..l.gates])
    }

    /// A q8 file's LSTM state `(h, c)` in Q15 (`value = q / 2^15`); `None` for other precisions.
    pub fn state_q8(&self) -> Option<(&[i16], &[i32])> {
        self.q8.as_ref().map(|q| q8::state(self.ws, q))
    }

    /// Make `action` the previous action `a_{t-1}` of the next decision (its embedding feeds
    /// the LSTM) instead of the one this agent chose: for replaying a recorded trajectory
    /// step by step (the export tool's parity check feeds burn's actions).
    pub fn set_previous_action(&mut self, action: Action) {
        self.prev_action = action.index();
    }

    fn choose(&mut self, index: usize) -> Action {
        self.prev_action = index;
        // `index` < 81: the logits region has exactly `num_actions` (81) entries.
        Action::new(index as u32).unwrap_or(Action::STAY)
    }

    /// One forward pass of the decision network into the workspace.
    fn forward(&mut self, input: &Input<'_>) -> Result<(), AgentError> {
        if !self.context_ready {
            return Err(AgentError::ContextMissing);
        }
        let arch = *self.weights.arch();
        let l = self.layout;
        let w = &self.weights;
        let (even, rest) = self.ws.split_at_mut(l.odd);
        let (odd, rest) = rest.split_at_mut(l.patches - l.odd);
        let (patches, rest) = rest.split_at_mut(l.x - l.patches);
        let (x, rest) = rest.split_at_mut(l.h - l.x);
        let (h, rest) = rest.split_at_mut(l.c - l.h);
        let (c, rest) = rest.split_at_mut(l.gates - l.c);
        let (gates, rest) = rest.split_at_mut(l.logits - l.gates);
        let (logits, packed) = rest.split_at_mut(l.packed - l.logits);
        let (z, rest) = x.split_at_mut(arch.feature_dim());
        match arch.encoder {
            EncoderArch::Conv { convs, .. } => {
                let out_even = conv_stack(
                    &convs,
                    &w.convs,
                    input,
                    arch.obs_size,
                    (&mut *even, &mut *odd),
                    patches,
                    packed,
                );
                let flat_len = convs.flat_dim(arch.obs_size);
                // Flattened [C, H, W]: the last layer's output as stored.
                let flat = if out_even {
                    &even[..flat_len]
                } else {
                    &odd[..flat_len]
                };
                linear(w.fc_w, w.fc_b, flat, z, true);
                layer_norm(w.norm_w, w.norm_b, z);
            }
            EncoderArch::ResNet18(resnet) => resnet18::<Float>(
                &resnet,
                &w.resnet,
                input,
                arch.obs_size,
                even,
                odd,
                patches,
                packed,
                z,
            ),
        }
        row(
            w.embed,
            self.prev_action,
            &mut rest[..arch.action_embed_dim],
        );
        lstm_cell(w.w_ih, w.w_hh, w.lstm_b, x, h, c, gates);
        linear(w.actor_w, w.actor_b, h, logits, false);
        Ok(())
    }
}

/// The convolutions `convs` (tensors `t`) + ReLU on `input`, ping-ponging between `even` and
/// `odd`; returns whether the last output is in `even`. `packed`: the layers' packed weights
/// one after another (`Agent::pack`), or empty.
fn conv_stack(
    convs: &ConvStack,
    t: &[ConvTensors<'_>],
    input: &Input<'_>,
    obs_size: usize,
    (even, odd): (&mut [f32], &mut [f32]),
    patches: &mut [f32],
    mut packed: &[f32],
) -> bool {
    let mut side = obs_size;
    for (i, layer) in convs.layers().iter().enumerate() {
        let t = &t[i];
        let out_len = layer.out_channels * layer.out_size(side) * layer.out_size(side);
        let n = packed_conv::packed_len(layer).min(packed.len());
        let (p, rest) = packed.split_at(n);
        packed = rest;
        let relu = Epilogue::Relu;
        if i == 0 {
            conv2d_packed(
                layer,
                input,
                p,
                t.w,
                t.b,
                relu,
                patches,
                &mut even[..out_len],
            );
        } else if i % 2 == 1 {
            let src = Input::Chw { data: even, side };
            conv2d_packed(layer, &src, p, t.w, t.b, relu, patches, &mut odd[..out_len]);
        } else {
            let src = Input::Chw { data: odd, side };
            conv2d_packed(
                layer,
                &src,
                p,
                t.w,
                t.b,
                relu,
                patches,
                &mut even[..out_len],
            );
        }
        side = layer.out_size(side);
    }
    convs.num_layers() % 2 == 1
}

fn obs_input(obs: &Observation) -> Input<'_> {
    Input::Hwc(Window {
        pixels: obs,
        width: OBS_SIZE,
        height: OBS_SIZE,
        x0: 0,
        y0: 0,
        side: OBS_SIZE,
    })
}

fn scene_input<'a>(scene: &Scene<'a>, cell: Cell) -> Input<'a> {
    let (x0, y0) = cell.crop_origin();
    debug_assert_eq!(OBS_CHANNELS, 3);
    Input::Hwc(Window {
        pixels: scene.rgb(),
        width: SCENE_WIDTH,
        height: SCENE_HEIGHT,
        x0,
        y0,
        side: OBS_SIZE,
    })
}
