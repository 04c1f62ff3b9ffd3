//! EfficientNet-Lite0, the ImageNet-pretrained context encoder (`context_encoder =
//! "efficientnet-lite0"`), described once: layer shapes, padding, normalization, and the tensor
//! names of the core's files and of the source checkpoint.
//!
//! # The network
//!
//! ```text
//! x [3, s, s] RGB in 0..255 -> (x - 127) / 128
//!  -> stem      3x3/2 conv 3 -> 32, BN, ReLU6                    [32, s/2, s/2]
//!  -> 16 MBConv blocks (7 stages, the table of `EfficientNetArch::LITE0`):
//!       expand    1x1 conv in -> in * e, BN, ReLU6   (absent when e = 1)
//!       depthwise k x k conv (one filter per channel), stride 1 or 2, BN, ReLU6
//!       project   1x1 conv -> out, BN                (no activation)
//!       + x when stride 1 and in == out              (no drop-connect at inference)
//!  -> head      1x1 conv 320 -> 1280, BN, ReLU6
//!  -> global average pool                                         [1280]
//!  -> (classification only) fc 1280 -> 1000                      ImageNet-1k logits
//! ```
//!
//! As in lukemelas `efficientnet_pytorch` with the Lite changes (no squeeze-excite, ReLU6 in
//! place of swish, stem and head not scaled): every convolution has no bias and is followed by
//! BatchNorm with epsilon [`BN_EPS`] (1e-3, TensorFlow's). Every convolution uses TensorFlow
//! "same" padding, computed from the actual input side ([`same_padding`]): output side
//! `ceil(in / stride)`, total padding `max((out - 1) * stride + k - in, 0)`, of which
//! `total / 2` before (top, left) and the rest after (bottom, right), so at stride 2 on an even
//! side the extra row and column are at the bottom and right. At 224 this is what lukemelas's
//! `Conv2dStaticSamePadding` (built for 224) pads; at other sides it is TensorFlow's (and
//! lukemelas's `Conv2dDynamicSamePadding`'s) rule. Spatial sides: 224 -> 112 -> 112 -> 56 -> 28
//! -> 14 -> 14 -> 7 -> 7; the 84 x 84 glimpse: 84 -> 42 -> 42 -> 21 -> 11 -> 6 -> 6 -> 3 -> 3.
//!
//! # Tensors
//!
//! In the core's files BatchNorm is folded into its convolution (as for ResNet-18: a weight and
//! a bias per convolution), under a prefix (`context.encoder` in a `cawm` agent file), in the
//! order [`EfficientNetArch::for_each_tensor`] lists them:
//!
//! | name | shape |
//! |------|-------|
//! | `{prefix}.stem.{w,b}` | `[32, 3, 3, 3]`, `[32]` |
//! | `{prefix}.blocks.{i}.expand.{w,b}` | `[in * e, in, 1, 1]` (blocks 1..=15) |
//! | `{prefix}.blocks.{i}.depthwise.{w,b}` | `[in * e, 1, k, k]` |
//! | `{prefix}.blocks.{i}.project.{w,b}` | `[out, in * e, 1, 1]` |
//! | `{prefix}.head.{w,b}` | `[1280, 320, 1, 1]` |
//! | `{prefix}.fc.{w,b}` | `[1000, 1280]`, `[1000]` (classifier files only) |
//!
//! The source checkpoint (`scripts/convert-efficientnet.py`) keeps lukemelas's names, BatchNorm
//! unfolded: [`EfficientNetArch::for_each_source_tensor`]; [`EfficientNetArch::for_each_conv`]
//! pairs each folded convolution with its source convolution and BatchNorm.

use super::arch::{TensorName, TensorSpec};

/// BatchNorm epsilon of every BatchNorm (TensorFlow's 1e-3).
pub const BN_EPS: f64 = 1e-3;

/// The input normalization `(x - INPUT_MEAN) / INPUT_STD`, `x` in 0..255.
pub const INPUT_MEAN: f32 = 127.0;
/// See [`INPUT_MEAN`].
pub const INPUT_STD: f32 = 128.0;

/// ImageNet's input side.
pub const IMAGENET_SIDE: usize = 224;

/// The most MBConv blocks (Lite0 has 16).
pub const MAX_MBCONV_BLOCKS: usize = 16;

/// One stage of MBConv blocks (lukemelas's block args).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct MbStage {
    /// Blocks in the stage.
    pub repeats: usize,
    /// Depthwise kernel side.
    pub kernel: usize,
    /// Stride of the stage's first block (the others have 1).
    pub stride: usize,
    /// Expansion ratio of the hidden width.
    pub expand: usize,
    /// Output channels of every block of the stage.
    pub out_channels: usize,
}

/// One MBConv block (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct MbConvArch {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Expansion ratio (1: no expand convolution).
    pub expand: usize,
    /// Depthwise kernel side.
    pub kernel: usize,
    /// Depthwise stride.
    pub stride: usize,
}

impl MbConvArch {
    /// Channels of the expanded (depthwise) maps.
    pub const fn hidden(&self) -> usize {
        self.in_channels * self.expand
    }

    /// Whether the block has an expand convolution.
    pub const fn has_expand(&self) -> bool {
        self.expand != 1
    }

    /// Whether the block adds its input to its output.
    pub const fn residual(&self) -> bool {
        self.stride == 1 && self.in_channels == self.out_channels
    }
}

/// TensorFlow "same" padding of one axis: `(before, after)` for an input side, kernel, stride.
pub const fn same_padding(side: usize, kernel: usize, stride: usize) -> (usize, usize) {
    let out = same_out_size(side, stride);
    let need = (out.saturating_sub(1)) * stride + kernel;
    let total = need.saturating_sub(side);
    (total / 2, total - total / 2)
}

/// Output side under "same" padding: `ceil(side / stride)`.
pub const fn same_out_size(side: usize, stride: usize) -> usize {
    side.div_ceil(stride)
}

/// The two source pixels and the weight of the second for output pixel `dst` of a bilinear
/// resize of one axis from `in_size` to `out_size` pixels: half-pixel centres, source
/// coordinate `(dst + 0.5) * in / out - 0.5` clamped at 0, taps `floor` and the next (clamped
/// to the last pixel), as PyTorch's `interpolate(mode="bilinear", align_corners=False,
/// antialias=False)`. The value is `(1 - t) * p[i0] + t * p[i1]`, rows then columns. The
/// context path upsamples the 84 x 84 glimpse to 224 x 224 with it.
pub fn bilinear_taps(dst: usize, in_size: usize, out_size: usize) -> (usize, usize, f32) {
    let scale = in_size as f32 / out_size.max(1) as f32;
    let src = ((dst as f32 + 0.5) * scale - 0.5).max(0.0);
    let last = in_size.saturating_sub(1);
    let i0 = (src as usize).min(last);
    let i1 = (i0 + 1).min(last);
    (i0, i1, src - i0 as f32)
}

/// Where a convolution sits in the network (it fixes its shape's meaning and what follows).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EfficientNetConv {
    /// The 3x3/2 stem (then ReLU6).
    Stem,
    /// Block `i`'s 1x1 expand (then ReLU6).
    Expand(usize),
    /// Block `i`'s depthwise convolution (then ReLU6).
    Depthwise(usize),
    /// Block `i`'s 1x1 projection (then the residual add, if any).
    Project(usize),
    /// The 1x1 head (then ReLU6 and the pool).
    Head,
}

/// One convolution with its names: the core's folded base name, and the source checkpoint's
/// convolution and BatchNorm module names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ConvNames {
    /// Its place.
    pub conv: EfficientNetConv,
    /// The core's base name (`{prefix}.blocks.3.expand`): `.w` and `.b` follow.
    pub name: TensorName,
    /// The source convolution (`_blocks.3._expand_conv`): `.weight` follows.
    pub source: TensorName,
    /// The source BatchNorm (`_blocks.3._bn0`): `.weight`, `.bias`, `.running_mean`,
    /// `.running_var` follow.
    pub source_bn: TensorName,
    /// Weight shape `[out, in / groups, k, k]`.
    pub dims: [usize; 4],
}

/// EfficientNet (Lite) with its classifier.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct EfficientNetArch {
    /// Input channels (RGB).
    pub in_channels: usize,
    /// Stem output channels.
    pub stem_channels: usize,
    /// The MBConv stages.
    pub stages: [MbStage; 7],
    /// Head output channels (the pooled feature size).
    pub head_channels: usize,
    /// Classes of the classifier.
    pub num_classes: usize,
}

const fn stage(
    repeats: usize,
    kernel: usize,
    stride: usize,
    expand: usize,
    out_channels: usize,
) -> MbStage {
    MbStage {
        repeats,
        kernel,
        stride,
        expand,
        out_channels,
    }
}

impl EfficientNetArch {
    /// EfficientNet-Lite0 (width and depth 1.0; lukemelas's block args
    /// `r1_k3_s11_e1_i32_o16`, `r2_k3_s22_e6_i16_o24`, `r2_k5_s22_e6_i24_o40`,
    /// `r3_k3_s22_e6_i40_o80`, `r3_k5_s11_e6_i80_o112`, `r4_k5_s22_e6_i112_o192`,
    /// `r1_k3_s11_e6_i192_o320`, without `se0.25`).
    pub const LITE0: EfficientNetArch = EfficientNetArch {
        in_channels: 3,
        stem_channels: 32,
        stages: [
            stage(1, 3, 1, 1, 16),
            stage(2, 3, 2, 6, 24),
            stage(2, 5, 2, 6, 40),
            stage(3, 3, 2, 6, 80),
            stage(3, 5, 1, 6, 112),
            stage(4, 5, 2, 6, 192),
            stage(1, 3, 1, 6, 320),
        ],
        head_channels: 1280,
        num_classes: 1000,
    };

    /// The stem's kernel side.
    pub const STEM_KERNEL: usize = 3;
    /// The stem's stride.
    pub const STEM_STRIDE: usize = 2;

    /// Number of MBConv blocks.
    pub const fn num_blocks(&self) -> usize {
        let mut n = 0;
        let mut s = 0;
        while s < self.stages.len() {
            n += self.stages[s].repeats;
            s += 1;
        }
        n
    }

    /// Block `i` (0-based, below [`Self::num_blocks`]).
    pub const fn block(&self, i: usize) -> MbConvArch {
        let mut in_channels = self.stem_channels;
        let mut first = 0;
        let mut s = 0;
        while s < self.stages.len() {
            let st = self.stages[s];
            if i < first + st.repeats {
                let j = i - first;
                return MbConvArch {
                    in_channels: if j == 0 { in_channels } else { st.out_channels },
                    out_channels: st.out_channels,
                    expand: st.expand,
                    kernel: st.kernel,
                    stride: if j == 0 { st.stride } else { 1 },
                };
            }
            first += st.repeats;
            in_channels = st.out_channels;
            s += 1;
        }
        panic!("block index past the last block")
    }

    /// Size of the pooled feature (the head's channels).
    pub const fn feature_dim(&self) -> usize {
        self.head_channels
    }

    /// Channels into the head (the last block's output).
    pub const fn last_channels(&self) -> usize {
        self.stages[self.stages.len() - 1].out_channels
    }

    /// Side of the map after the stem for an input side.
    pub const fn stem_out_size(side: usize) -> usize {
        same_out_size(side, Self::STEM_STRIDE)
    }

    /// Side of the final map (into the head) for an input side.
    pub const fn out_size(&self, side: usize) -> usize {
        let mut s = Self::stem_out_size(side);
        let mut i = 0;
        while i < self.num_blocks() {
            s = same_out_size(s, self.block(i).stride);
            i += 1;
        }
        s
    }

    /// Every convolution, in file order, with the core's names under `prefix` and the source
    /// checkpoint's names. No allocation.
    pub fn for_each_conv(&self, prefix: TensorName, mut f: impl FnMut(&ConvNames)) {
        let k = Self::STEM_KERNEL;
        f(&ConvNames {
            conv: EfficientNetConv::Stem,
            name: prefix.join("stem"),
            source: TensorName::new("_conv_stem"),
            source_bn: TensorName::new("_bn0"),
            dims: [self.stem_channels, self.in_channels, k, k],
        });
        for i in 0..self.num_blocks() {
            let b = self.block(i);
            let base = prefix.join("blocks").join("").index(i);
            let src = TensorName::new("_blocks").join("").index(i);
            let h = b.hidden();
            if b.has_expand() {
                f(&ConvNames {
                    conv: EfficientNetConv::Expand(i),
                    name: base.join("expand"),
                    source: src.join("_expand_conv"),
                    source_bn: src.join("_bn0"),
                    dims: [h, b.in_channels, 1, 1],
                });
            }
            f(&ConvNames {
                conv: EfficientNetConv::Depthwise(i),
                name: base.join("depthwise"),
                source: src.join("_depthwise_conv"),
                source_bn: src.join("_bn1"),
                dims: [h, 1, b.kernel, b.kernel],
            });
            f(&ConvNames {
                conv: EfficientNetConv::Project(i),
                name: base.join("project"),
                source: src.join("_project_conv"),
                source_bn: src.join("_bn2"),
                dims: [b.out_channels, h, 1, 1],
            });
        }
        f(&ConvNames {
            conv: EfficientNetConv::Head,
            name: prefix.join("head"),
            source: TensorName::new("_conv_head"),
            source_bn: TensorName::new("_bn1"),
            dims: [self.head_channels, self.last_channels(), 1, 1],
        });
    }

    /// The core's tensors under `prefix` (BatchNorm folded: a weight and a bias per
    /// convolution), in file order, then with `classifier` the fc layer `{prefix}.fc.{w,b}`.
    /// Every one is used by a forward pass (`decision` true).
    pub fn for_each_tensor(
        &self,
        prefix: TensorName,
        classifier: bool,
        mut f: impl FnMut(&TensorSpec),
    ) {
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
        self.for_each_conv(prefix, |c| {
            emit(c.name.join("w"), &c.dims);
            emit(c.name.join("b"), &c.dims[..1]);
        });
        if classifier {
            emit(
                prefix.join("fc").join("w"),
                &[self.num_classes, self.head_channels],
            );
            emit(prefix.join("fc").join("b"), &[self.num_classes]);
        }
    }

    /// The source checkpoint's tensors (lukemelas names, BatchNorm unfolded, the classifier
    /// `_fc` last), as `scripts/convert-efficientnet.py` writes them (`decision` true for the
    /// convolution and fc weights, false for the BatchNorm statistics and parameters).
    pub fn for_each_source_tensor(&self, mut f: impl FnMut(&TensorSpec)) {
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
        self.for_each_conv(TensorName::new(""), |c| {
            emit(c.source.join("weight"), &c.dims, true);
            for part in ["weight", "bias", "running_mean", "running_var"] {
                emit(c.source_bn.join(part), &c.dims[..1], false);
            }
        });
        emit(
            TensorName::new("_fc.weight"),
            &[self.num_classes, self.head_channels],
            true,
        );
        emit(TensorName::new("_fc.bias"), &[self.num_classes], true);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lite0_has_16_blocks_with_lukemelas_widths() {
        let a = EfficientNetArch::LITE0;
        assert_eq!(a.num_blocks(), 16);
        let b0 = a.block(0);
        assert_eq!((b0.in_channels, b0.out_channels, b0.hidden()), (32, 16, 32));
        assert!(!b0.has_expand() && !b0.residual());
        let b1 = a.block(1);
        assert_eq!(
            (b1.in_channels, b1.out_channels, b1.hidden(), b1.stride),
            (16, 24, 96, 2)
        );
        let b2 = a.block(2);
        assert!(b2.residual() && b2.stride == 1 && b2.kernel == 3);
        let b15 = a.block(15);
        assert_eq!(
            (b15.in_channels, b15.out_channels, b15.hidden()),
            (192, 320, 1152)
        );
        assert!(!b15.residual());
        assert_eq!(a.out_size(224), 7);
        assert_eq!(a.out_size(84), 3);
    }

    #[test]
    fn bilinear_taps_use_half_pixel_centres() {
        // 2 -> 4: sources (0.5 * 0.5 - 0.5) = -0.25 -> 0, 0.25, 0.75, 1.25 -> taps (0, 1).
        assert_eq!(bilinear_taps(0, 2, 4), (0, 1, 0.0));
        assert_eq!(bilinear_taps(1, 2, 4), (0, 1, 0.25));
        assert_eq!(bilinear_taps(2, 2, 4), (0, 1, 0.75));
        let (i0, i1, t) = bilinear_taps(3, 2, 4);
        assert_eq!((i0, i1), (1, 1));
        assert!((t - 0.25).abs() < 1e-6);
        // Same size: the identity.
        assert_eq!(bilinear_taps(5, 84, 84), (5, 6, 0.0));
    }

    #[test]
    fn same_padding_puts_the_extra_pixel_after() {
        // 224, k3 s2: out 112, need 111*2+3 = 225, total 1: (0, 1).
        assert_eq!(same_padding(224, 3, 2), (0, 1));
        // 21, k3 s2: out 11, need 23, total 2: (1, 1).
        assert_eq!(same_padding(21, 3, 2), (1, 1));
        // 56, k5 s2: out 28, need 59, total 3: (1, 2).
        assert_eq!(same_padding(56, 5, 2), (1, 2));
        // stride 1: (k - 1) / 2 each side.
        assert_eq!(same_padding(14, 5, 1), (2, 2));
        assert_eq!(same_padding(3, 3, 1), (1, 1));
    }

    #[test]
    fn source_tensors_are_the_converted_checkpoints_247() {
        // 49 convolutions, each a weight and a BatchNorm's 4 tensors (stem 1, block 0 2, blocks
        // 1..=15 3 each, head 1): 245, + the fc's 2 = 247; values 4,694,024 (what the
        // converter checks).
        let a = EfficientNetArch::LITE0;
        let (mut n, mut values) = (0, 0);
        a.for_each_source_tensor(|t| {
            n += 1;
            values += t.num_elements();
        });
        assert_eq!((n, values), (247, 4_694_024));
        let mut names = [TensorName::new(""); 247];
        let mut i = 0;
        a.for_each_source_tensor(|t| {
            names[i] = t.name;
            i += 1;
        });
        assert_eq!(names[0].as_str(), "_conv_stem.weight");
        assert_eq!(names[5].as_str(), "_blocks.0._depthwise_conv.weight");
        assert_eq!(names[246].as_str(), "_fc.bias");
        assert!(
            names
                .iter()
                .any(|n| n.as_str() == "_blocks.15._bn2.running_var")
        );
    }

    #[test]
    fn folded_tensors_have_a_bias_per_convolution() {
        let a = EfficientNetArch::LITE0;
        let mut n = 0;
        let mut last = TensorName::new("");
        a.for_each_tensor(TensorName::new("context.encoder"), false, |t| {
            n += 1;
            last = t.name;
        });
        // stem + 15 expand + 16 depthwise + 16 project + head = 49 convolutions.
        assert_eq!(n, 98);
        assert_eq!(last.as_str(), "context.encoder.head.b");
        let mut first = [TensorName::new(""); 3];
        let mut i = 0;
        a.for_each_tensor(TensorName::new("context.encoder"), true, |t| {
            if i < 3 {
                first[i] = t.name;
            }
            i += 1;
            last = t.name;
        });
        assert_eq!(i, 100);
        assert_eq!(first[2].as_str(), "context.encoder.blocks.0.depthwise.w");
        assert_eq!(last.as_str(), "context.encoder.fc.b");
    }
}
