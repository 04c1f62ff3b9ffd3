//! EfficientNet-Lite0 on its own ([`EfficientNetWeights`], a classifier file): the pooled
//! 1280-d feature of an RGB image and the ImageNet-1k logits, in a caller-owned workspace
//! ([`efficientnet_workspace_len`]). The port's classification check runs through here; a
//! `cawm` agent with the EfficientNet context encoder runs the same forward pass.
//!
//! ```
//! use cawm_core::agent::efficientnet::efficientnet_workspace_len;
//! // About 2.8 M f32 (11 MB) at ImageNet's 224 x 224, 0.4 M at the 84 x 84 glimpse.
//! assert!(efficientnet_workspace_len(224) < 3_000_000);
//! assert!(efficientnet_workspace_len(84) < 500_000);
//! ```

use super::AgentError;
use crate::model::EfficientNetArch;
use crate::nn::conv::Input;
use crate::nn::efficientnet::{classify, features, workspace_len};
use crate::nn::input::Window;
use crate::weights::EfficientNetWeights;

/// The largest network input side accepted (4 x ImageNet's; keeps every size far from overflow).
pub const MAX_SIDE: usize = 896;

/// f32 length of the workspace of [`efficientnet_features`] at network input side `side`
/// (at most [`MAX_SIDE`]).
pub const fn efficientnet_workspace_len(side: usize) -> usize {
    workspace_len(&EfficientNetArch::LITE0, side)
}

/// The pooled feature (`[1280]`, after the head's ReLU6) of an RGB image, resized bilinearly
/// (`model::efficientnet::bilinear_taps`) from its side to `side` (as is when equal), with the
/// input normalization `(x - 127) / 128`.
///
/// # Shapes
///
/// - `image`: `[image_side, image_side, 3]` `u8`, row-major (HWC, as a glimpse)
/// - `out`: `[1280]`
pub fn efficientnet_features(
    weights: &EfficientNetWeights<'_>,
    image: &[u8],
    image_side: usize,
    side: usize,
    workspace: &mut [f32],
    out: &mut [f32],
) -> Result<(), AgentError> {
    let arch = weights.arch();
    let pixels = image_side.saturating_mul(image_side).saturating_mul(3);
    if image.len() != pixels || image_side == 0 {
        return Err(AgentError::BufferSize {
            what: "image",
            needed: pixels.max(3),
            got: image.len(),
        });
    }
    if side == 0 || side > MAX_SIDE || image_side > MAX_SIDE {
        return Err(AgentError::BufferSize {
            what: "input side (1..=896)",
            needed: MAX_SIDE,
            got: side.max(image_side),
        });
    }
    if out.len() != arch.feature_dim() {
        return Err(AgentError::BufferSize {
            what: "features",
            needed: arch.feature_dim(),
            got: out.len(),
        });
    }
    let needed = workspace_len(arch, side);
    if workspace.len() < needed {
        return Err(AgentError::WorkspaceSize {
            needed,
            got: workspace.len(),
        });
    }
    let input = Input::Hwc(Window {
        pixels: image,
        width: image_side,
        height: image_side,
        x0: 0,
        y0: 0,
        side: image_side,
    });
    features(arch, &weights.tensors, &input, side, workspace, out);
    Ok(())
}

/// The ImageNet-1k logits (`[1000]`) of a pooled feature of [`efficientnet_features`].
pub fn efficientnet_logits(
    weights: &EfficientNetWeights<'_>,
    pooled: &[f32],
    logits: &mut [f32],
) -> Result<(), AgentError> {
    let arch = weights.arch();
    if pooled.len() != arch.feature_dim() {
        return Err(AgentError::BufferSize {
            what: "features",
            needed: arch.feature_dim(),
            got: pooled.len(),
        });
    }
    if logits.len() != arch.num_classes {
        return Err(AgentError::BufferSize {
            what: "logits",
            needed: arch.num_classes,
            got: logits.len(),
        });
    }
    classify(&weights.tensors, pooled, logits);
    Ok(())
}
