//! Architecture of the CaWM agent per preset, the LSTM convention, and the tensor names.
//!
//! # The network (one decision)
//!
//! ```text
//! o_t  [3, 84, 84] f32 in [0, 1] (CHW, `env::hwc_to_chw_f32`, no other normalization)
//!  -> encoder f            z_t = f(o_t)                                   [feature_dim]
//!  -> action embedding e   e(a_{t-1}), the start token START_TOKEN at t=0  [action_embed_dim]
//!  -> closed-loop LSTM     b_t = h(b_{t-1}, [z_t, e(a_{t-1}), c_task])     [lstm.hidden]
//!  -> actor / critic       logits = W_a b_t + b_a [81], value = W_v b_t + b_v [1]
//! ```
//!
//! The LSTM input is the concatenation `[z_t, e(a_{t-1}), c_task]` in this order; `c_task` has
//! `context_dim` entries, 0 for [`Variant::Byol`]. The world model adds, for training only, the
//! open-loop LSTM (input `e(a_{t+k-1})`, state started from `(h_t, c_t)` of the closed loop, same
//! hidden size) and the predictor MLP (`hidden -> predictor_hidden -> ReLU -> feature_dim`) that
//! gives `z^_{t+k}` for k = 1..=horizon; the action embedding table is shared by both loops.
//!
//! # Encoders
//!
//! - [`EncoderArch::Conv`]: each [`ConvLayer`] is a convolution followed by ReLU; the output is
//!   flattened in `[channels, height, width]` order, then a linear layer to `feature_dim`, a
//!   ReLU, and a layer norm (`y = (x - mean) / sqrt(var + LAYER_NORM_EPS) * w + b`, mean and
//!   biased variance over the `feature_dim` entries). The norm keeps `z_t` at unit scale: without
//!   it the features grew past 10 within 100 updates and saturated the LSTM's gates, and
//!   localization learned 2-3x slower (`trainer/examples/localize_probe.rs`).
//! - [`EncoderArch::ResNet18`]: the standard ResNet-18 (BasicBlocks `[2, 2, 2, 2]`, widths
//!   `[64, 128, 256, 512]`, 7x7/2 stem with padding 3, 3x3/2 max-pool with padding 1, BatchNorm
//!   after every convolution, 1x1/2 downsample on the first block of layers 2-4), global average
//!   pooling, no classifier: the 512 pooled features are `z_t`. On 84x84 the spatial sizes are
//!   84 -> 42 (stem) -> 21 (pool) -> 21 -> 11 -> 6 -> 3.
//!
//! # LSTM gate order and weight layout
//!
//! One fused cell, gates in the order **i, f, g, o** (input, forget, cell candidate, output), one
//! bias per gate:
//!
//! ```text
//! gates = W_ih x + W_hh h + b              [4 * hidden], blocks [i | f | g | o]
//! c'    = sigmoid(f) * c + sigmoid(i) * tanh(g)
//! h'    = sigmoid(o) * tanh(c')
//! ```
//!
//! At an episode start the state `(h, c)` is zero before the step. In weight files `W_ih` is
//! `[4 * hidden, input]`, `W_hh` is `[4 * hidden, hidden]`, `b` is `[4 * hidden]`, row blocks in
//! gate order. (The trainer keeps burn's input-major `[input, 4 * hidden]`; the export tool
//! transposes.)
//!
//! # Weight-file tensors
//!
//! Every weight in a file is row-major f32 (before quantization) in PyTorch's layout: linear
//! weights `[out, in]`, convolution weights `[out, in, kh, kw]`, biases `[out]`. BatchNorm is folded
//! into the preceding convolution, so every convolution has a bias. Names, in the order
//! [`ModelArch::for_each_tensor`] lists them:
//!
//! | name | shape | used to decide |
//! |------|-------|----------------|
//! | `encoder.conv{i}.w`, `encoder.conv{i}.b` | `[out, in, k, k]`, `[out]` | yes (conv encoder) |
//! | `encoder.fc.w`, `encoder.fc.b` | `[feature_dim, flat]`, `[feature_dim]` | yes (conv encoder) |
//! | `encoder.norm.w`, `encoder.norm.b` | `[feature_dim]` each (layer-norm scale, shift) | yes (conv encoder) |
//! | `encoder.stem.w`, `encoder.stem.b` | `[64, 3, 7, 7]`, `[64]` | yes (ResNet-18) |
//! | `encoder.layer{l}.{j}.conv{1,2}.{w,b}` | 3x3 | yes (ResNet-18, l = 1..=4, j = 0, 1) |
//! | `encoder.layer{l}.0.down.{w,b}` | 1x1 | yes (ResNet-18, l = 2..=4) |
//! | `wm.action_embed.w` | `[82, action_embed_dim]` (row 81 = start token) | yes |
//! | `wm.lstm.w_ih`, `wm.lstm.w_hh`, `wm.lstm.b` | see above | yes |
//! | `policy.actor.w`, `policy.actor.b` | `[81, hidden]`, `[81]` | yes |
//! | `policy.critic.w`, `policy.critic.b` | `[1, hidden]`, `[1]` | no |
//! | `wm.open_loop.w_ih`, `wm.open_loop.w_hh`, `wm.open_loop.b` | input `action_embed_dim` | no |
//! | `wm.predictor.fc0.{w,b}`, `wm.predictor.fc1.{w,b}` | `[p, hidden]`, `[feature_dim, p]` | no |
//!
//! The EMA target encoder is a training device and never written. A `q8` file holds the
//! decision tensors only, in integers, with their requantization tensors
//! (`encoder.conv0.requant`, `encoder.norm.eps`, `wm.lstm.requant`, ...): that layout and its
//! number formats are in `weights::q8` (`for_each_q8_tensor`).
//!
//! # The context module (`cawm`)
//!
//! [`ContextArch`] (from [`ModelArch::context`]) describes what turns the first observation
//! `o_0` of an episode into `c_task`, once per episode:
//!
//! ```text
//! o_0 [3, 84, 84] -> context encoder -> pooled feature p [context_dim]
//!                 -> c_task = (p - mean(p)) / sqrt(var(p) + LAYER_NORM_EPS)   (no scale, no shift)
//! ```
//!
//! - [`ContextEncoderArch::PooledConv`] (`tiny`, `small`): conv + ReLU layers, then the mean
//!   over all spatial positions (global average pooling): `p[c] = mean_{y,x} relu(conv(..))[c, y, x]`.
//!   Pooling forgets where in the glimpse things are, which is what a scene's identity needs.
//! - [`ContextEncoderArch::ResNet18`] (`paper`): the ResNet-18 trunk of the encoder section,
//!   pooled to 512.
//!
//! The parameter-free layer norm puts `c_task` at the unit scale of `z_t` (the oracle's embedding
//! and the noise variant's draws are unit-scale too). For training only (never written), DINO
//! adds the projector `Linear(context_dim, projector_hidden) -> BatchNorm -> ReLU ->
//! Linear(projector_hidden, projector_out)`, an L2 normalization, and a prototype head (cosine
//! similarity to `dino_num_prototypes` L2-normalized rows, no bias), and an EMA teacher copy of
//! all three. The weight file of a `cawm` agent adds the context encoder's tensors, listed by
//! [`ContextArch::for_each_tensor`]:
//!
//! | name | shape |
//! |------|-------|
//! | `context.encoder.conv{i}.w`, `context.encoder.conv{i}.b` | `[out, in, k, k]`, `[out]` (pooled conv) |
//! | `context.encoder.stem.*`, `context.encoder.layer{l}.{j}.*` | as `encoder.*` of ResNet-18 (`paper`) |
//!
//! The encoder is the one whose pooled feature gave `c_task` in training (the EMA teacher's by
//! default, `context_from_teacher`), BatchNorm folded as in the observation encoder (only
//! ResNet-18 has any). An `oracle` file holds instead its task embedding, and a `noise` file
//! nothing: its `c_task` is a fresh draw of [`crate::rng::Rng::gaussian`] per episode.
//!
//! | name | shape | variant |
//! |------|-------|---------|
//! | `context.oracle.w` | `[ORACLE_TABLE_ROWS, context_dim]` (row = task id) | `oracle` |
//!
//! [`ModelArch::for_each_tensor`] lists these right after the observation encoder's tensors;
//! a `q8` file's integer forms (and the integer pooling and norm) are in `weights::q8`.

use crate::env::{NUM_ACTIONS, OBS_CHANNELS, OBS_SIZE};
use core::fmt;

use super::efficientnet::EfficientNetArch;

/// Index of the start token in the action-embedding table: `e(a_{-1})` at an episode start.
pub const START_TOKEN: usize = NUM_ACTIONS;

/// The layer norm's `epsilon` (burn's `LayerNormConfig` default).
pub const LAYER_NORM_EPS: f32 = 1e-5;

/// The most convolution layers a [`ConvStack`] holds.
pub const MAX_CONV_LAYERS: usize = 4;

/// Rows of the `oracle` variant's task embedding `context.oracle.w`: the most tasks it embeds
/// (task ids `0..256`; a manifest has fewer, the other rows stay at their initialization).
/// The trainer's table has this many rows.
pub const ORACLE_TABLE_ROWS: usize = 256;

/// A size preset: the same network with other numbers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Preset {
    /// For tests: trains in seconds.
    Tiny,
    /// CPU-friendly: Nature-DQN encoder, LSTM 256.
    Small,
    /// As in the paper: ResNet-18 encoder, LSTM 512 (for a GPU).
    Paper,
}

impl Preset {
    /// Every preset, smallest first.
    pub const ALL: [Preset; 3] = [Preset::Tiny, Preset::Small, Preset::Paper];

    /// The preset's name as written in configs and file metadata (`tiny`, `small`, `paper`).
    pub const fn name(self) -> &'static str {
        match self {
            Preset::Tiny => "tiny",
            Preset::Small => "small",
            Preset::Paper => "paper",
        }
    }

    /// The preset of that name, if any.
    pub fn from_name(name: &str) -> Option<Preset> {
        Preset::ALL.into_iter().find(|p| p.name() == name)
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Where the context vector `c_task` comes from (DESIGN.md "Variants").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Variant {
    /// Context inferred by DINO from the episode's first observation.
    Cawm,
    /// No context input (`context_dim` 0): plain BYOL-Explore + PPO.
    Byol,
    /// A learned embedding of the true task id.
    Oracle,
    /// Fresh Gaussian noise each episode.
    Noise,
}

impl Variant {
    /// Every variant.
    pub const ALL: [Variant; 4] = [
        Variant::Cawm,
        Variant::Byol,
        Variant::Oracle,
        Variant::Noise,
    ];

    /// The variant's name as written in configs and file metadata.
    pub const fn name(self) -> &'static str {
        match self {
            Variant::Cawm => "cawm",
            Variant::Byol => "byol",
            Variant::Oracle => "oracle",
            Variant::Noise => "noise",
        }
    }

    /// The variant of that name, if any.
    pub fn from_name(name: &str) -> Option<Variant> {
        Variant::ALL.into_iter().find(|v| v.name() == name)
    }

    /// Whether the LSTM receives a context vector.
    pub const fn has_context(self) -> bool {
        !matches!(self, Variant::Byol)
    }
}

impl fmt::Display for Variant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// One square convolution, followed by ReLU in the conv encoder.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ConvLayer {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Kernel side.
    pub kernel: usize,
    /// Stride (both axes).
    pub stride: usize,
    /// Zero padding on every side.
    pub padding: usize,
}

impl ConvLayer {
    /// A layer without padding.
    pub const fn new(
        in_channels: usize,
        out_channels: usize,
        kernel: usize,
        stride: usize,
    ) -> Self {
        ConvLayer {
            in_channels,
            out_channels,
            kernel,
            stride,
            padding: 0,
        }
    }

    /// Output side for an input side: `(in + 2 * padding - kernel) / stride + 1`.
    pub const fn out_size(&self, in_size: usize) -> usize {
        (in_size + 2 * self.padding - self.kernel) / self.stride + 1
    }

    /// Number of weights (without bias).
    pub const fn weight_len(&self) -> usize {
        self.out_channels * self.in_channels * self.kernel * self.kernel
    }
}

/// Up to [`MAX_CONV_LAYERS`] convolutions applied in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ConvStack {
    layers: [ConvLayer; MAX_CONV_LAYERS],
    len: usize,
}

impl ConvStack {
    /// A stack of the first `len` layers of `layers`.
    ///
    /// # Panics
    ///
    /// When `len` is 0 or above [`MAX_CONV_LAYERS`] (the presets are checked at compile time).
    pub const fn new(layers: [ConvLayer; MAX_CONV_LAYERS], len: usize) -> Self {
        assert!(len > 0 && len <= MAX_CONV_LAYERS);
        ConvStack { layers, len }
    }

    /// Number of layers (at least 1).
    pub const fn num_layers(&self) -> usize {
        self.len
    }

    /// Layer `i` (first applied is 0), for `const` code; `i` must be below [`Self::num_layers`].
    pub const fn layer(&self, i: usize) -> ConvLayer {
        self.layers[i]
    }

    /// The layers, first applied first.
    pub fn layers(&self) -> &[ConvLayer] {
        &self.layers[..self.len]
    }

    /// Spatial side after the whole stack for an input side.
    pub const fn out_size(&self, in_size: usize) -> usize {
        let mut size = in_size;
        let mut i = 0;
        while i < self.len {
            size = self.layers[i].out_size(size);
            i += 1;
        }
        size
    }

    /// Channels after the whole stack.
    pub const fn out_channels(&self) -> usize {
        self.layers[self.len - 1].out_channels
    }

    /// Length of the flattened output `[channels, side, side]` for an input side.
    pub const fn flat_dim(&self, in_size: usize) -> usize {
        let side = self.out_size(in_size);
        self.out_channels() * side * side
    }
}

/// The ResNet-18 trunk (see the module docs for the exact layout).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ResNetArch {
    /// Channels of the four stages.
    pub widths: [usize; 4],
    /// BasicBlocks per stage.
    pub blocks: [usize; 4],
    /// Stem convolution (7x7, stride 2, padding 3), followed by BatchNorm, ReLU, max-pool.
    pub stem: ConvLayer,
}

/// The convolutions of one ResNet BasicBlock: `relu(conv2(relu(conv1(x))) + shortcut(x))`,
/// each convolution with its BatchNorm folded in (a bias).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct BasicBlockArch {
    /// First 3x3 convolution (carries the stride), followed by ReLU.
    pub conv1: ConvLayer,
    /// Second 3x3 convolution, no ReLU before the residual add.
    pub conv2: ConvLayer,
    /// The 1x1 projection shortcut where the shape changes (no ReLU); `None`: the identity.
    pub down: Option<ConvLayer>,
}

/// The most BasicBlocks a [`ResNetArch`] stage holds (ResNet-18 has 2).
pub const MAX_RESNET_BLOCKS: usize = 2;

impl ResNetArch {
    /// Side of the 3x3 max-pool window after the stem.
    pub const POOL_KERNEL: usize = 3;
    /// Stride of the max-pool.
    pub const POOL_STRIDE: usize = 2;
    /// Padding of the max-pool (padded taps never win: the max is over the taps inside).
    pub const POOL_PADDING: usize = 1;

    /// The standard ResNet-18 on RGB input.
    pub const RESNET18: ResNetArch = ResNetArch {
        widths: [64, 128, 256, 512],
        blocks: [2, 2, 2, 2],
        stem: ConvLayer {
            in_channels: 3,
            out_channels: 64,
            kernel: 7,
            stride: 2,
            padding: 3,
        },
    };

    /// Pooled feature size (the last stage's width).
    pub const fn feature_dim(&self) -> usize {
        self.widths[3]
    }

    /// Side after the max-pool for the stem's output side.
    pub const fn pool_out_size(side: usize) -> usize {
        (side + 2 * Self::POOL_PADDING - Self::POOL_KERNEL) / Self::POOL_STRIDE + 1
    }

    /// Input channels of stage `stage` (0-based): the stem's output, then the previous width.
    pub const fn stage_in_channels(&self, stage: usize) -> usize {
        if stage == 0 {
            self.stem.out_channels
        } else {
            self.widths[stage - 1]
        }
    }

    /// Block `block` of stage `stage` (both 0-based): the first block of stages 1-3 halves the
    /// side (stride 2) and projects its shortcut; every 3x3 convolution has padding 1.
    pub const fn block(&self, stage: usize, block: usize) -> BasicBlockArch {
        let width = self.widths[stage];
        let in_ch = if block == 0 {
            self.stage_in_channels(stage)
        } else {
            width
        };
        let stride = if stage > 0 && block == 0 { 2 } else { 1 };
        BasicBlockArch {
            conv1: ConvLayer {
                in_channels: in_ch,
                out_channels: width,
                kernel: 3,
                stride,
                padding: 1,
            },
            conv2: ConvLayer {
                in_channels: width,
                out_channels: width,
                kernel: 3,
                stride: 1,
                padding: 1,
            },
            down: if stride != 1 || in_ch != width {
                Some(ConvLayer::new(in_ch, width, 1, stride))
            } else {
                None
            },
        }
    }
}

/// The observation encoder `f`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EncoderArch {
    /// Conv + ReLU layers, flatten, linear to `feature_dim`, ReLU, layer norm.
    Conv {
        /// The convolutions.
        convs: ConvStack,
        /// Output size of the final linear layer.
        feature_dim: usize,
    },
    /// ResNet-18 with global average pooling.
    ResNet18(ResNetArch),
}

impl EncoderArch {
    /// Size of `z_t`.
    pub const fn feature_dim(&self) -> usize {
        match self {
            EncoderArch::Conv { feature_dim, .. } => *feature_dim,
            EncoderArch::ResNet18(resnet) => resnet.feature_dim(),
        }
    }
}

/// One fused LSTM cell (gate order i, f, g, o; see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct LstmArch {
    /// Input size per step.
    pub input_dim: usize,
    /// Hidden (and cell) state size.
    pub hidden: usize,
}

impl LstmArch {
    /// Rows of the fused gate matrices: `4 * hidden`.
    pub const fn gates(&self) -> usize {
        4 * self.hidden
    }
}

/// The encoder of the context module (see the module docs, "The context module").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ContextEncoderArch {
    /// Conv + ReLU layers, then global average pooling: the pooled size is the last layer's
    /// channels.
    PooledConv {
        /// The convolutions.
        convs: ConvStack,
    },
    /// ResNet-18 with global average pooling (512).
    ResNet18(ResNetArch),
    /// EfficientNet-Lite0, ImageNet-pretrained and frozen (`context.encoder.{stem, blocks,
    /// head}`), pooled to its 1280 head channels, then a trainable linear adapter
    /// (`context.encoder.adapter`, `[dim, 1280]`) to the preset's `context_dim`: DINO trains the
    /// adapter, and the policy's input keeps the size every other variant's context has.
    EfficientNet {
        /// The backbone.
        net: EfficientNetArch,
        /// The side the 84 x 84 glimpse is bilinearly resized to before the backbone (84: as
        /// is; 224: ImageNet's).
        side: usize,
        /// Adapter output: the pooled size.
        dim: usize,
    },
}

impl ContextEncoderArch {
    /// Size of the pooled feature (`context_dim`).
    pub const fn pooled_dim(&self) -> usize {
        match self {
            ContextEncoderArch::PooledConv { convs } => convs.out_channels(),
            ContextEncoderArch::ResNet18(resnet) => resnet.feature_dim(),
            ContextEncoderArch::EfficientNet { dim, .. } => *dim,
        }
    }
}

/// Which context encoder a `cawm` agent has: its preset's own (random init, trained by DINO),
/// or the ImageNet-pretrained EfficientNet-Lite0 with a DINO-trained adapter. A weight file names
/// the second in its metadata (`context_encoder`, [`ContextEncoderKind::name`]); files without
/// the key have the preset's.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum ContextEncoderKind {
    /// The preset's context encoder (the table of [`ContextArch::new`]).
    #[default]
    Preset,
    /// EfficientNet-Lite0 at input side `side` (84 or 224).
    EfficientNetLite0 {
        /// The side the glimpse is resized to.
        side: usize,
    },
}

impl ContextEncoderKind {
    /// The metadata key of a weight file that names a non-default context encoder.
    pub const METADATA_KEY: &'static str = "context_encoder";

    /// Every kind a file or a config can name, with its name.
    pub const NAMED: [(&'static str, ContextEncoderKind); 3] = [
        ("preset", ContextEncoderKind::Preset),
        (
            "efficientnet-lite0",
            ContextEncoderKind::EfficientNetLite0 { side: 84 },
        ),
        (
            "efficientnet-lite0@224",
            ContextEncoderKind::EfficientNetLite0 { side: 224 },
        ),
    ];

    /// The name of a config value or metadata entry (`preset`, `efficientnet-lite0`,
    /// `efficientnet-lite0@224`).
    pub fn name(&self) -> &'static str {
        let mut i = 0;
        while i < Self::NAMED.len() {
            if Self::NAMED[i].1 == *self {
                return Self::NAMED[i].0;
            }
            i += 1;
        }
        "preset"
    }

    /// The kind a name gives (`""` is the preset's); `None` for an unknown name.
    pub fn parse(name: &str) -> Option<ContextEncoderKind> {
        if name.is_empty() {
            return Some(ContextEncoderKind::Preset);
        }
        Self::NAMED
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, k)| *k)
    }
}

/// The context module of the `cawm` variant: the encoder that gives `c_task`, and the sizes of
/// the DINO projector that trains it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ContextArch {
    /// The context encoder.
    pub encoder: ContextEncoderArch,
    /// Hidden size of the projector MLP (after BatchNorm and ReLU).
    pub projector_hidden: usize,
    /// Output size of the projector (the space of the prototypes).
    pub projector_out: usize,
}

const TINY_CONTEXT_CONVS: ConvStack = ConvStack::new(
    [
        ConvLayer::new(OBS_CHANNELS, 8, 8, 4),
        ConvLayer::new(8, 32, 4, 2),
        ConvLayer::new(0, 0, 1, 1),
        ConvLayer::new(0, 0, 1, 1),
    ],
    2,
);

const SMALL_CONTEXT_CONVS: ConvStack = ConvStack::new(
    [
        ConvLayer::new(OBS_CHANNELS, 32, 8, 4),
        ConvLayer::new(32, 64, 4, 2),
        ConvLayer::new(64, 256, 3, 1),
        ConvLayer::new(0, 0, 1, 1),
    ],
    3,
);

impl ContextArch {
    /// The context module of a preset.
    ///
    /// | preset | context encoder | pooled (`context_dim`) | projector |
    /// |--------|-----------------|------------------------|-----------|
    /// | `tiny` | 8x8/4 8, 4x4/2 32, mean over 9x9 | 32 | 32-64-32 |
    /// | `small` | 8x8/4 32, 4x4/2 64, 3x3/1 256, mean over 7x7 | 256 | 256-512-256 |
    /// | `paper` | ResNet-18, pooled | 512 | 512-1024-1024 (Appendix A) |
    pub const fn new(preset: Preset) -> ContextArch {
        match preset {
            Preset::Tiny => ContextArch {
                encoder: ContextEncoderArch::PooledConv {
                    convs: TINY_CONTEXT_CONVS,
                },
                projector_hidden: 64,
                projector_out: 32,
            },
            Preset::Small => ContextArch {
                encoder: ContextEncoderArch::PooledConv {
                    convs: SMALL_CONTEXT_CONVS,
                },
                projector_hidden: 512,
                projector_out: 256,
            },
            Preset::Paper => ContextArch {
                encoder: ContextEncoderArch::ResNet18(ResNetArch::RESNET18),
                projector_hidden: 1024,
                projector_out: 1024,
            },
        }
    }

    /// The context module of a preset with the context encoder `kind`: the preset's projector
    /// sizes and `context_dim` whatever the encoder.
    pub const fn with_encoder(preset: Preset, kind: ContextEncoderKind) -> ContextArch {
        let base = ContextArch::new(preset);
        match kind {
            ContextEncoderKind::Preset => base,
            ContextEncoderKind::EfficientNetLite0 { side } => ContextArch {
                encoder: ContextEncoderArch::EfficientNet {
                    net: EfficientNetArch::LITE0,
                    side,
                    dim: base.context_dim(),
                },
                ..base
            },
        }
    }

    /// Size of `c_task`.
    pub const fn context_dim(&self) -> usize {
        self.encoder.pooled_dim()
    }

    /// The context encoder's tensors of a weight file (BatchNorm folded, as the encoder's), in
    /// file order; every one is used at an episode start. No allocation.
    pub fn for_each_tensor(&self, mut f: impl FnMut(&TensorSpec)) {
        let mut emit = |name: TensorName, shape: &[usize]| {
            let mut dims = [0; 4];
            dims[..shape.len()].copy_from_slice(shape);
            f(&TensorSpec {
                name,
                dims,
                rank: shape.len(),
                decision: true,
            });
        };
        let mut conv = |base: TensorName, l: ConvLayer| {
            let (o, i, k) = (l.out_channels, l.in_channels, l.kernel);
            emit(base.join("w"), &[o, i, k, k]);
            emit(base.join("b"), &[o]);
        };
        match self.encoder {
            ContextEncoderArch::PooledConv { convs } => {
                for (i, layer) in convs.layers().iter().enumerate() {
                    conv(
                        TensorName::new("context.encoder").join("conv").index(i),
                        *layer,
                    );
                }
            }
            ContextEncoderArch::ResNet18(resnet) => {
                resnet_convs(TensorName::new("context.encoder"), resnet, &mut conv)
            }
            ContextEncoderArch::EfficientNet { net, dim, .. } => {
                let prefix = TensorName::new("context.encoder");
                net.for_each_tensor(prefix, false, |s| emit(s.name, &s.dims[..s.rank]));
                emit(prefix.join("adapter").join("w"), &[dim, net.feature_dim()]);
                emit(prefix.join("adapter").join("b"), &[dim]);
            }
        }
    }
}

/// Every convolution of a ResNet-18 under `prefix` (`stem`, `layer{l}.{j}.conv{1,2}`,
/// `layer{l}.0.down`), in file order.
fn resnet_convs(
    prefix: TensorName,
    resnet: ResNetArch,
    conv: &mut dyn FnMut(TensorName, ConvLayer),
) {
    for_each_resnet_conv(prefix, resnet, &mut |name, layer, _| conv(name, layer));
}

/// The place of a convolution in a ResNet-18 (it fixes what follows it: see `weights::q8`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ResNetConv {
    /// The 7x7 stem, then ReLU and the max-pool.
    Stem,
    /// A block's first convolution, then ReLU.
    Conv1,
    /// A block's second convolution, then the residual add and ReLU.
    Conv2,
    /// The projection shortcut (no ReLU).
    Down,
}

/// [`resnet_convs`] with each convolution's role, in file order.
pub fn for_each_resnet_conv(
    prefix: TensorName,
    resnet: ResNetArch,
    conv: &mut dyn FnMut(TensorName, ConvLayer, ResNetConv),
) {
    conv(prefix.join("stem"), resnet.stem, ResNetConv::Stem);
    for stage in 0..4 {
        for block in 0..resnet.blocks[stage] {
            let base = prefix.join("layer").index(stage + 1).join("").index(block);
            let b = resnet.block(stage, block);
            conv(base.join("conv1"), b.conv1, ResNetConv::Conv1);
            conv(base.join("conv2"), b.conv2, ResNetConv::Conv2);
            if let Some(down) = b.down {
                conv(base.join("down"), down, ResNetConv::Down);
            }
        }
    }
}

/// The whole agent: encoder, world model, policy heads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ModelArch {
    /// The size preset.
    pub preset: Preset,
    /// The context source.
    pub variant: Variant,
    /// Observation channels (3, RGB).
    pub obs_channels: usize,
    /// Observation side in pixels (84).
    pub obs_size: usize,
    /// The encoder `f` (online and EMA target share it).
    pub encoder: EncoderArch,
    /// Number of actions (81); the embedding table has one more row, the start token.
    pub num_actions: usize,
    /// Size of the learned action embedding `e`.
    pub action_embed_dim: usize,
    /// Size of `c_task` in the LSTM input: 0 for `byol`.
    pub context_dim: usize,
    /// The closed-loop LSTM; `input_dim = feature_dim + action_embed_dim + context_dim`.
    pub lstm: LstmArch,
    /// The open-loop LSTM of the world model; input `action_embed_dim`, hidden = `lstm.hidden`.
    pub open_loop: LstmArch,
    /// Hidden size of the predictor MLP.
    pub predictor_hidden: usize,
    /// Open-loop horizon K of the BYOL-Explore loss.
    pub horizon: usize,
    /// The context encoder of a `cawm` agent (ignored by the other variants).
    pub context_encoder: ContextEncoderKind,
}

const TINY_CONVS: ConvStack = ConvStack::new(
    [
        ConvLayer::new(OBS_CHANNELS, 8, 8, 4),
        ConvLayer::new(8, 16, 4, 2),
        ConvLayer::new(0, 0, 1, 1),
        ConvLayer::new(0, 0, 1, 1),
    ],
    2,
);

const NATURE_CONVS: ConvStack = ConvStack::new(
    [
        ConvLayer::new(OBS_CHANNELS, 32, 8, 4),
        ConvLayer::new(32, 64, 4, 2),
        ConvLayer::new(64, 64, 3, 1),
        ConvLayer::new(0, 0, 1, 1),
    ],
    3,
);

impl ModelArch {
    /// The architecture of a preset for a variant.
    ///
    /// | preset | encoder | z | e | LSTM | predictor | K |
    /// |--------|---------|---|---|------|-----------|---|
    /// | `tiny` | 8x8/4 8, 4x4/2 16 (1296) -> 32 | 32 | 16 | 32 | 32 | 3 |
    /// | `small` | Nature DQN: 8x8/4 32, 4x4/2 64, 3x3/1 64 (3136) -> 256 | 256 | 128 | 256 | 256 | 8 |
    /// | `paper` | ResNet-18, pooled | 512 | 128 | 512 | 512 | 8 |
    ///
    /// `tiny` uses a 16-d action embedding instead of the paper's 128 to stay small. The context,
    /// where a variant has one, has the size of the preset's pooled encoder feature (`z`).
    pub const fn new(preset: Preset, variant: Variant) -> ModelArch {
        let (encoder, action_embed_dim, hidden, predictor_hidden, horizon) = match preset {
            Preset::Tiny => (
                EncoderArch::Conv {
                    convs: TINY_CONVS,
                    feature_dim: 32,
                },
                16,
                32,
                32,
                3,
            ),
            Preset::Small => (
                EncoderArch::Conv {
                    convs: NATURE_CONVS,
                    feature_dim: 256,
                },
                128,
                256,
                256,
                8,
            ),
            Preset::Paper => (
                EncoderArch::ResNet18(ResNetArch::RESNET18),
                128,
                512,
                512,
                8,
            ),
        };
        let feature_dim = encoder.feature_dim();
        let context_dim = if variant.has_context() {
            feature_dim
        } else {
            0
        };
        ModelArch {
            preset,
            variant,
            obs_channels: OBS_CHANNELS,
            obs_size: OBS_SIZE,
            encoder,
            num_actions: NUM_ACTIONS,
            action_embed_dim,
            context_dim,
            lstm: LstmArch {
                input_dim: feature_dim + action_embed_dim + context_dim,
                hidden,
            },
            open_loop: LstmArch {
                input_dim: action_embed_dim,
                hidden,
            },
            predictor_hidden,
            horizon,
            context_encoder: ContextEncoderKind::Preset,
        }
    }

    /// The same agent with the context encoder `kind` (a `cawm` agent's; the other variants
    /// keep it only as a label, and their tensors do not change).
    pub const fn with_context_encoder(self, kind: ContextEncoderKind) -> ModelArch {
        ModelArch {
            context_encoder: kind,
            ..self
        }
    }

    /// Size of `z_t`.
    pub const fn feature_dim(&self) -> usize {
        self.encoder.feature_dim()
    }

    /// The context module, for the variant that infers its context (`cawm`); `oracle` and
    /// `noise` have a context of the same size (`context_dim`) from elsewhere.
    pub const fn context(&self) -> Option<ContextArch> {
        match self.variant {
            Variant::Cawm => Some(ContextArch::with_encoder(self.preset, self.context_encoder)),
            _ => None,
        }
    }

    /// The ResNet-18 context encoder (`cawm` on `paper`); `None` otherwise.
    pub const fn context_resnet(&self) -> Option<ResNetArch> {
        match self.context() {
            Some(ContextArch {
                encoder: ContextEncoderArch::ResNet18(resnet),
                ..
            }) => Some(resnet),
            _ => None,
        }
    }

    /// The convolutions of the pooled conv context encoder (`cawm` on `tiny` and `small`);
    /// `None` for the other variants and for the ResNet-18 context encoder.
    pub const fn context_convs(&self) -> Option<ConvStack> {
        match self.context() {
            Some(ContextArch {
                encoder: ContextEncoderArch::PooledConv { convs },
                ..
            }) => Some(convs),
            _ => None,
        }
    }

    /// Rows of the action-embedding table: the actions plus the start token.
    pub const fn action_embed_rows(&self) -> usize {
        self.num_actions + 1
    }

    /// Every tensor of a weight file, in file order, with its shape and whether a decision uses
    /// it. No allocation: `f` is called once per tensor.
    pub fn for_each_tensor(&self, mut f: impl FnMut(&TensorSpec)) {
        let mut emit = |name: TensorName, shape: &[usize], decision: bool| {
            let mut dims = [0; 4];
            dims[..shape.len()].copy_from_slice(shape);
            f(&TensorSpec {
                name,
                dims,
                rank: shape.len(),
                decision,
            });
        };
        let conv =
            |emit: &mut dyn FnMut(TensorName, &[usize], bool), base: TensorName, l: ConvLayer| {
                let (o, i, k) = (l.out_channels, l.in_channels, l.kernel);
                emit(base.join("w"), &[o, i, k, k], true);
                emit(base.join("b"), &[o], true);
            };
        match self.encoder {
            EncoderArch::Conv { convs, feature_dim } => {
                for (i, layer) in convs.layers().iter().enumerate() {
                    conv(
                        &mut emit,
                        TensorName::new("encoder").join("conv").index(i),
                        *layer,
                    );
                }
                let flat = convs.flat_dim(self.obs_size);
                emit(TensorName::new("encoder.fc.w"), &[feature_dim, flat], true);
                emit(TensorName::new("encoder.fc.b"), &[feature_dim], true);
                emit(TensorName::new("encoder.norm.w"), &[feature_dim], true);
                emit(TensorName::new("encoder.norm.b"), &[feature_dim], true);
            }
            EncoderArch::ResNet18(resnet) => {
                resnet_convs(TensorName::new("encoder"), resnet, &mut |name, layer| {
                    conv(&mut emit, name, layer)
                })
            }
        }
        // The context source's tensors (decision: they give `c_task` at each episode start).
        match self.variant {
            Variant::Cawm => ContextArch::with_encoder(self.preset, self.context_encoder)
                .for_each_tensor(|t| emit(t.name, t.shape(), t.decision)),
            Variant::Oracle => emit(
                TensorName::new("context.oracle.w"),
                &[ORACLE_TABLE_ROWS, self.context_dim],
                true,
            ),
            Variant::Byol | Variant::Noise => {}
        }
        let hidden = self.lstm.hidden;
        emit(
            TensorName::new("wm.action_embed.w"),
            &[self.action_embed_rows(), self.action_embed_dim],
            true,
        );
        emit(
            TensorName::new("wm.lstm.w_ih"),
            &[self.lstm.gates(), self.lstm.input_dim],
            true,
        );
        emit(
            TensorName::new("wm.lstm.w_hh"),
            &[self.lstm.gates(), hidden],
            true,
        );
        emit(TensorName::new("wm.lstm.b"), &[self.lstm.gates()], true);
        emit(
            TensorName::new("policy.actor.w"),
            &[self.num_actions, hidden],
            true,
        );
        emit(TensorName::new("policy.actor.b"), &[self.num_actions], true);
        emit(TensorName::new("policy.critic.w"), &[1, hidden], false);
        emit(TensorName::new("policy.critic.b"), &[1], false);
        let ol = self.open_loop;
        emit(
            TensorName::new("wm.open_loop.w_ih"),
            &[ol.gates(), ol.input_dim],
            false,
        );
        emit(
            TensorName::new("wm.open_loop.w_hh"),
            &[ol.gates(), ol.hidden],
            false,
        );
        emit(TensorName::new("wm.open_loop.b"), &[ol.gates()], false);
        let (p, z) = (self.predictor_hidden, self.feature_dim());
        emit(
            TensorName::new("wm.predictor.fc0.w"),
            &[p, ol.hidden],
            false,
        );
        emit(TensorName::new("wm.predictor.fc0.b"), &[p], false);
        emit(TensorName::new("wm.predictor.fc1.w"), &[z, p], false);
        emit(TensorName::new("wm.predictor.fc1.b"), &[z], false);
    }

    /// Number of f32 parameters in a weight file (all tensors, or only those a decision uses).
    pub fn num_params(&self, decision_only: bool) -> usize {
        let mut n = 0;
        self.for_each_tensor(|t| {
            if t.decision || !decision_only {
                n += t.num_elements();
            }
        });
        n
    }
}

/// The most bytes a [`TensorName`] holds.
pub const MAX_NAME_LEN: usize = 48;

/// A dotted tensor name (`wm.lstm.w_ih`) in a fixed buffer, built without allocation.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct TensorName {
    buf: [u8; MAX_NAME_LEN],
    len: usize,
}

impl TensorName {
    /// A name from a string.
    ///
    /// # Panics
    ///
    /// When the name is longer than [`MAX_NAME_LEN`] bytes (names are the fixed ones above).
    pub fn new(name: &str) -> TensorName {
        TensorName {
            buf: [0; MAX_NAME_LEN],
            len: 0,
        }
        .push(name.as_bytes())
    }

    /// A name from any text, cut to at most [`MAX_NAME_LEN`] bytes at a character boundary:
    /// for error messages about names read from a file, never panics.
    pub fn truncated(name: &str) -> TensorName {
        let mut end = name.len().min(MAX_NAME_LEN);
        while !name.is_char_boundary(end) {
            end -= 1;
        }
        let mut buf = [0; MAX_NAME_LEN];
        buf[..end].copy_from_slice(&name.as_bytes()[..end]);
        TensorName { buf, len: end }
    }

    fn push(mut self, bytes: &[u8]) -> TensorName {
        let end = self.len + bytes.len();
        assert!(end <= MAX_NAME_LEN, "tensor name too long");
        self.buf[self.len..end].copy_from_slice(bytes);
        self.len = end;
        self
    }

    /// `self` + `.` + `part` (no dot when `self` ends in one or `part` is empty and this is an
    /// index join).
    pub fn join(self, part: &str) -> TensorName {
        self.push(b".").push(part.as_bytes())
    }

    /// `self` with a decimal index appended (`conv` -> `conv0`; after `join("")`, `layer1.0`).
    pub fn index(self, i: usize) -> TensorName {
        let mut digits = [0u8; 20];
        let mut n = i;
        let mut k = digits.len();
        loop {
            k -= 1;
            digits[k] = b'0' + (n % 10) as u8;
            n /= 10;
            if n == 0 {
                break;
            }
        }
        self.push(&digits[k..])
    }

    /// The name as text.
    pub fn as_str(&self) -> &str {
        // Only whole `&str`s and ASCII digits are ever pushed.
        core::str::from_utf8(&self.buf[..self.len]).unwrap_or("")
    }
}

impl fmt::Display for TensorName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl fmt::Debug for TensorName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

/// One tensor of a weight file.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TensorSpec {
    /// Stable dotted name.
    pub name: TensorName,
    /// Shape in the file's (PyTorch) layout; entries past `rank` are 0.
    pub dims: [usize; 4],
    /// Number of dimensions.
    pub rank: usize,
    /// Whether a decision (encoder -> LSTM -> actor) reads it; the rest serve training.
    pub decision: bool,
}

impl TensorSpec {
    /// The shape, `rank` entries.
    pub fn shape(&self) -> &[usize] {
        &self.dims[..self.rank]
    }

    /// Number of elements.
    pub fn num_elements(&self) -> usize {
        self.shape().iter().product()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_is_the_nature_dqn_encoder() {
        let arch = ModelArch::new(Preset::Small, Variant::Byol);
        let EncoderArch::Conv { convs, feature_dim } = arch.encoder else {
            panic!("conv encoder")
        };
        assert_eq!(convs.out_size(84), 7);
        assert_eq!(convs.flat_dim(84), 3136);
        assert_eq!(feature_dim, 256);
        assert_eq!(
            arch.lstm,
            LstmArch {
                input_dim: 256 + 128,
                hidden: 256
            }
        );
        assert_eq!(
            ModelArch::new(Preset::Small, Variant::Cawm).lstm.input_dim,
            256 + 128 + 256
        );
    }

    #[test]
    fn tiny_flattens_to_1296() {
        let EncoderArch::Conv { convs, .. } = ModelArch::new(Preset::Tiny, Variant::Byol).encoder
        else {
            panic!("conv encoder")
        };
        assert_eq!(convs.flat_dim(84), 16 * 9 * 9);
    }

    #[test]
    fn tensor_names_are_dotted_paths() {
        let mut names = [TensorName::new(""); 64];
        let mut n = 0;
        ModelArch::new(Preset::Paper, Variant::Byol).for_each_tensor(|t| {
            names[n] = t.name;
            n += 1;
        });
        let has = |s: &str| names[..n].iter().any(|x| x.as_str() == s);
        assert!(has("encoder.stem.w"));
        assert!(has("encoder.layer1.0.conv1.w"));
        assert!(has("encoder.layer4.1.conv2.b"));
        assert!(has("encoder.layer2.0.down.w"));
        assert!(!has("encoder.layer1.0.down.w"));
        assert!(has("wm.lstm.w_ih") && has("policy.actor.w"));
        let mut small = [TensorName::new(""); 64];
        let mut m = 0;
        ModelArch::new(Preset::Small, Variant::Byol).for_each_tensor(|t| {
            small[m] = t.name;
            m += 1;
        });
        assert_eq!(small[0].as_str(), "encoder.conv0.w");
        assert_eq!(small[5].as_str(), "encoder.conv2.b");
        assert_eq!(small[6].as_str(), "encoder.fc.w");
        assert_eq!(small[8].as_str(), "encoder.norm.w");
    }

    #[test]
    fn small_decision_params_are_about_1_8_million() {
        // conv 6144+32 + 32768+64 + 36864+64, fc 802816+256, norm 2*256, embed 82*128,
        // LSTM 4*256*(384+256+1), actor 81*257.
        let n = ModelArch::new(Preset::Small, Variant::Byol).num_params(true);
        assert_eq!(
            n,
            6176 + 32832 + 36928 + 803072 + 512 + 10496 + 656384 + 20817
        );
    }

    #[test]
    fn the_context_has_the_size_of_the_pooled_context_feature() {
        for preset in Preset::ALL {
            let ctx = ContextArch::new(preset);
            for v in [Variant::Cawm, Variant::Oracle, Variant::Noise] {
                assert_eq!(ModelArch::new(preset, v).context_dim, ctx.context_dim());
            }
            assert!(ModelArch::new(preset, Variant::Oracle).context().is_none());
            assert_eq!(ModelArch::new(preset, Variant::Cawm).context(), Some(ctx));
        }
        let ContextEncoderArch::PooledConv { convs } = ContextArch::new(Preset::Small).encoder
        else {
            panic!("pooled conv")
        };
        assert_eq!((convs.out_size(84), convs.out_channels()), (7, 256));
        let mut names = [TensorName::new(""); 64];
        let mut n = 0;
        ContextArch::new(Preset::Paper).for_each_tensor(|t| {
            names[n] = t.name;
            n += 1;
        });
        assert_eq!(names[0].as_str(), "context.encoder.stem.w");
        let has = |s: &str| names[..n].iter().any(|x| x.as_str() == s);
        assert!(has("context.encoder.layer4.1.conv2.b"));
        assert!(has("context.encoder.layer2.0.down.w") && !has("context.encoder.layer1.0.down.w"));
        let mut encoder = [[0usize; 4]; 64];
        let mut m = 0;
        ModelArch::new(Preset::Paper, Variant::Byol).for_each_tensor(|t| {
            if t.name.as_str().starts_with("encoder.") {
                encoder[m] = t.dims;
                m += 1;
            }
        });
        let mut context = [[0usize; 4]; 64];
        let mut k = 0;
        ContextArch::new(Preset::Paper).for_each_tensor(|t| {
            context[k] = t.dims;
            k += 1;
        });
        assert_eq!((m, &encoder[..m]), (k, &context[..k]));
    }

    #[test]
    fn names_round_trip() {
        for p in Preset::ALL {
            assert_eq!(Preset::from_name(p.name()), Some(p));
        }
        for v in Variant::ALL {
            assert_eq!(Variant::from_name(v.name()), Some(v));
        }
        assert_eq!(TensorName::new("a").index(120).as_str(), "a120");
    }
}
