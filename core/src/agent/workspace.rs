//! The workspace: every activation of a decision, in one caller-owned `[f32]`.
//!
//! Layout (f32 offsets, in this order): the outputs of even-numbered convolutions, of
//! odd-numbered ones (they ping-pong), the im2col patches of one output row, the LSTM input
//! `[z, e(a), c_task]`, `h`, `c`, the gates `[4 * hidden]`, the 81 logits and, on x86_64, the
//! observation encoder's convolution weights packed for `nn::packed_conv` (written once by
//! `Agent::new`; `small`: 75,776 f32, 303 KB; `tiny` less; `paper`: 2,778,304 f32, 11.1 MB, its
//! layers with at least 16 output positions, `nn::resnet::MIN_PACKED_POSITIONS`). A ResNet-18
//! encoder (`paper`) uses the first two regions as its scratch (the stem's output, then two
//! block maps) and its block-input map (`nn::resnet::regions`): 112,896 and 28,224 f32 on
//! 84x84, with 82,944 of patches (whole maps of the deep layers, so that their weights are read
//! once per convolution) and 18,432 after them (f16 weight rows widened once per pass).

use super::q8::Q8Layout;
use super::regions::{conv_regions, max, resnet_regions};
use crate::model::{ContextArch, ContextEncoderArch, EncoderArch, ModelArch};
use crate::weights::Precision;

/// Offsets and lengths of the workspace regions for one architecture.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Layout {
    pub(crate) even: usize,
    pub(crate) odd: usize,
    pub(crate) patches: usize,
    pub(crate) x: usize,
    pub(crate) h: usize,
    pub(crate) c: usize,
    pub(crate) gates: usize,
    pub(crate) logits: usize,
    /// The observation encoder's convolution weights packed for `nn::packed_conv` (x86_64
    /// only; empty elsewhere and for encoders that do not use it), written at `Agent::new`.
    pub(crate) packed: usize,
    pub(crate) total: usize,
}

impl Layout {
    /// The layout for `arch`. The context encoder (`cawm`) runs in the encoder's regions at an
    /// episode start.
    pub(crate) const fn new(arch: &ModelArch) -> Layout {
        let mut r = [0; 4];
        if let EncoderArch::Conv { convs, .. } = arch.encoder {
            r = conv_regions(convs, arch.obs_size, 0, r);
        }
        if let Some(convs) = arch.context_convs() {
            r = conv_regions(convs, arch.obs_size, 0, r);
        }
        if let EncoderArch::ResNet18(resnet) = arch.encoder {
            r = resnet_regions(&resnet, arch.obs_size, 1, r);
        }
        if let Some(ContextArch {
            encoder: ContextEncoderArch::ResNet18(resnet),
            ..
        }) = arch.context()
        {
            r = resnet_regions(&resnet, arch.obs_size, 1, r);
        }
        if let Some(ContextArch {
            encoder: ContextEncoderArch::EfficientNet { net, side, .. },
            ..
        }) = arch.context()
        {
            // The whole scratch before the LSTM input: the backbone's workspace, then its
            // pooled feature (the episode start has no other activation alive).
            let need = crate::nn::efficientnet::workspace_len(&net, side) + net.feature_dim();
            let have = r[0] + r[1] + r[2];
            if need > have {
                r[0] += need - have;
            }
        }
        let [even, odd, patches, _] = r;
        let hidden = arch.lstm.hidden;
        let odd_at = even;
        let patches_at = odd_at + odd;
        let x = patches_at + patches;
        let h = x + arch.lstm.input_dim;
        let c = h + hidden;
        let gates = c + hidden;
        let logits = gates + 4 * hidden;
        let packed = logits + arch.num_actions;
        let packed_len = match arch.encoder {
            EncoderArch::Conv { convs, .. } => crate::nn::packed_conv::stack_packed_len(&convs),
            EncoderArch::ResNet18(resnet) => {
                crate::nn::resnet::packed_region_len(&resnet, arch.obs_size, false)
            }
        };
        Layout {
            even: 0,
            odd: odd_at,
            patches: patches_at,
            x,
            h,
            c,
            gates,
            logits,
            packed,
            total: packed + packed_len,
        }
    }
}

/// Length in f32 of the workspace an [`Agent`](super::Agent) needs for `arch`, as a `const fn`
/// so that firmware can size a `static` buffer:
///
/// ```
/// use cawm_core::agent::workspace_len;
/// use cawm_core::model::{ModelArch, Preset, Variant};
///
/// const TINY: ModelArch = ModelArch::new(Preset::Tiny, Variant::Byol);
/// static WORKSPACE: [f32; workspace_len(&TINY)] = [0.0; workspace_len(&TINY)];
/// assert_eq!(WORKSPACE.len(), workspace_len(&TINY));
/// ```
///
/// The `paper` preset (ResNet-18) needs about 0.9 MB of activations, and on x86_64 11.1 MB
/// more for the packed weights of its stem and layers 1-3 (q8 less):
///
/// ```
/// use cawm_core::agent::workspace_len;
/// use cawm_core::model::{ModelArch, Preset, Variant};
///
/// const PAPER: ModelArch = ModelArch::new(Preset::Paper, Variant::Cawm);
/// const LEN: usize = workspace_len(&PAPER);
/// let packed = if cfg!(target_arch = "x86_64") { 2_778_304 } else { 0 };
/// assert!(LEN > 112_896 + 28_224 + 82_944 + packed && (LEN - packed) * 4 < 1_000_000);
/// ```
pub const fn workspace_len(arch: &ModelArch) -> usize {
    max(Layout::new(arch).total, Q8Layout::new(arch).total)
}

/// Length in f32 of the workspace for `arch` at one precision: what [`workspace_len`] gives
/// for f32 and f16 files, and less for a q8 file (its activations are bytes, packed four to an
/// f32 slot), for firmware that links one q8 agent:
///
/// ```
/// use cawm_core::agent::{workspace_len, workspace_len_for};
/// use cawm_core::model::{ModelArch, Preset, Variant};
/// use cawm_core::weights::Precision;
///
/// const SMALL: ModelArch = ModelArch::new(Preset::Small, Variant::Byol);
/// static WORKSPACE: [f32; workspace_len_for(&SMALL, Precision::Q8)] =
///     [0.0; workspace_len_for(&SMALL, Precision::Q8)];
/// assert!(WORKSPACE.len() * 3 < workspace_len(&SMALL) * 2);
/// ```
pub const fn workspace_len_for(arch: &ModelArch, precision: Precision) -> usize {
    match precision {
        Precision::Q8 => Q8Layout::new(arch).total,
        Precision::F32 | Precision::F16 => Layout::new(arch).total,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Preset, Variant};

    #[test]
    fn small_workspace_holds_the_largest_activations() {
        let l = Layout::new(&ModelArch::new(Preset::Small, Variant::Byol));
        // conv0 out 32x20x20 and conv2 out 64x7x7 share the even region; conv1 64x9x9 is odd;
        // the widest patch row is conv1's 9 x 32*4*4.
        assert_eq!(l.odd, 12800);
        assert_eq!(l.patches - l.odd, 5184);
        assert_eq!(l.x - l.patches, 9 * 512);
        assert_eq!(l.packed - l.x, 384 + 256 + 256 + 1024 + 81);
        // Packed conv weights (x86_64): conv0 32 x 192 (16-channel blocks), conv1 64 x 512,
        // conv2 64 x 576.
        let packed = if cfg!(target_arch = "x86_64") {
            32 * 192 + 64 * 512 + 64 * 576
        } else {
            0
        };
        assert_eq!(l.total - l.packed, packed);
        // cawm: the context's conv2 (256 x 7 x 7) fits the even region; conv1's patches are
        // the encoder's; the LSTM input grows by c_task.
        let c = Layout::new(&ModelArch::new(Preset::Small, Variant::Cawm));
        assert_eq!((c.odd, c.patches, c.x), (l.odd, l.patches, l.x));
        assert_eq!(c.packed - c.x, 384 + 256 + 256 + 256 + 1024 + 81);
        // The context encoder runs once an episode, unpacked.
        assert_eq!(c.total - c.packed, packed);
    }

    #[test]
    fn paper_workspace_holds_the_stem_output_and_the_block_maps() {
        // Stem 64x42x42 (above two 64x21x21 block maps), the pooled 64x21x21 input map, and
        // the patches of layer3's whole 6x6 map of 256*3*3 patches (82,944), then room for
        // four f16 rows of layer4's 512*3*3 widened to f32 (`nn::conv`).
        for v in [Variant::Byol, Variant::Cawm] {
            let l = Layout::new(&ModelArch::new(Preset::Paper, v));
            assert_eq!(l.odd, 64 * 42 * 42);
            assert_eq!(l.patches - l.odd, 64 * 21 * 21);
            assert_eq!(l.x - l.patches, 36 * 2304 + 4 * 4608);
        }
        let p = Layout::new(&ModelArch::new(Preset::Paper, Variant::Byol));
        assert_eq!(p.packed - p.x, 640 + 512 + 512 + 2048 + 81);
        // Packed weights (x86_64) of the layers with at least 16 positions: the stem (64 x 3*7*7),
        // layer1 (4 x 64 x 64*9), layer2 (128 x 64*9, the 1x1 projection 128 x 64, 3 x 128 x
        // 128*9) and layer3 (the same at 256); layer4 (3x3 positions) reads its weights as filed.
        let packed = 64 * 147
            + 4 * 64 * 576
            + (128 * 576 + 128 * 64 + 3 * 128 * 1152)
            + (256 * 1152 + 256 * 128 + 3 * 256 * 2304);
        let packed = if cfg!(target_arch = "x86_64") {
            packed
        } else {
            0
        };
        assert_eq!(p.total - p.packed, packed);
    }
}
