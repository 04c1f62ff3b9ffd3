//! EfficientNet-Lite0's forward pass (`model::efficientnet`), BatchNorm folded into every
//! convolution, in a caller-owned workspace, f32 or f16 weights (f32 accumulation).
//!
//! ```text
//! input [3, in, in] in [0, 1] -> resized to side, (255 v - 127) / 128   (d, padded for the stem)
//!   -> stem 3x3/2 + ReLU6                                                (p)
//!   -> per block: expand 1x1 + ReLU6 (q) -> depthwise + ReLU6 (d) -> project 1x1 (+ x) (q),
//!      then p and q swap roles
//!   -> head 1x1 + ReLU6 (q) -> global average pool [1280] (-> fc [1000])
//! ```
//!
//! The 1x1 and stem convolutions run on the shared convolution kernel (`nn::conv`, identity
//! epilogue) and are followed by a ReLU6 or residual pass here; the depthwise convolution is
//! `nn::depthwise`. The stem's asymmetric "same" padding is the extra zero row and column that
//! `resize_into` leaves at the bottom and right of the input planes, with the symmetric part as
//! the convolution's own padding.

use super::conv::{Epilogue, Input, conv2d};
use super::depthwise::depthwise_relu6;
use super::linear::linear;
use super::pool::global_avg_pool;
use super::resize::resize_into;
use crate::model::efficientnet::{INPUT_MEAN, INPUT_STD, same_out_size, same_padding};
use crate::model::{ConvLayer, EfficientNetArch};
use crate::weights::efficientnet::EfficientNetTensors;

const fn max(a: usize, b: usize) -> usize {
    if a > b { a } else { b }
}

/// Output sides above this get patches for four rows per pass of a 1x1 convolution; at or
/// below, for the whole map (each weight then read once per convolution, as ResNet-18's deep
/// stages).
const WHOLE_MAP_SIDE: usize = 14;

/// im2col room for a convolution with output side `os` and patch length `kk`.
const fn patch_room(os: usize, kk: usize) -> usize {
    if os <= WHOLE_MAP_SIDE {
        os * os * kk
    } else {
        4 * os * kk
    }
}

/// The stem's input planes: side and extra bottom/right zero row and column.
const fn stem_pitch(side: usize) -> (usize, usize) {
    let (before, after) = same_padding(side, EfficientNetArch::STEM_KERNEL, 2);
    (side + (after - before), before)
}

/// The f32 lengths of the regions of a forward pass at input side `side`: `[map, map, dw,
/// patches]` (two ping-pong maps holding block inputs, expanded maps and block outputs; the
/// depthwise outputs, first the stem's input; the im2col patches).
pub(crate) const fn regions(arch: &EfficientNetArch, side: usize) -> [usize; 4] {
    let s1 = EfficientNetArch::stem_out_size(side);
    let (pitch, _) = stem_pitch(side);
    let mut map = arch.stem_channels * s1 * s1;
    let mut dw = 3 * pitch * pitch;
    let mut patches = patch_room(s1, arch.in_channels * 9);
    let mut s = s1;
    let mut i = 0;
    while i < arch.num_blocks() {
        let b = arch.block(i);
        let os = same_out_size(s, b.stride);
        if b.has_expand() {
            map = max(map, b.hidden() * s * s);
            patches = max(patches, patch_room(s, b.in_channels));
        }
        dw = max(dw, b.hidden() * os * os);
        map = max(map, b.out_channels * os * os);
        patches = max(patches, patch_room(os, b.hidden()));
        s = os;
        i += 1;
    }
    map = max(map, arch.head_channels * s * s);
    patches = max(patches, patch_room(s, arch.last_channels()));
    [map, map, dw, patches]
}

/// The f32 length of the workspace of [`features`] at input side `side`.
pub(crate) const fn workspace_len(arch: &EfficientNetArch, side: usize) -> usize {
    let [a, b, c, d] = regions(arch, side);
    a + b + c + d
}

fn relu6(x: &mut [f32]) {
    for v in x {
        *v = v.clamp(0.0, 6.0);
    }
}

/// The pooled feature of `input` resized to `side x side` into `out` (`[head_channels]`),
/// in `ws` (at least [`workspace_len`]).
///
/// # Shapes
///
/// - `input`: `[3, in, in]` in `[0, 1]`
/// - `out`: `[1280]`
pub(crate) fn features(
    arch: &EfficientNetArch,
    t: &EfficientNetTensors<'_>,
    input: &Input<'_>,
    side: usize,
    ws: &mut [f32],
    out: &mut [f32],
) {
    let [map_len, _, dw_len, patches_len] = regions(arch, side);
    let (p, rest) = ws.split_at_mut(map_len);
    let (q, rest) = rest.split_at_mut(map_len);
    let (d, rest) = rest.split_at_mut(dw_len);
    let patches = &mut rest[..patches_len];
    let (pitch, before) = stem_pitch(side);
    resize_into(
        input,
        side,
        pitch,
        |v| (v * 255.0 - INPUT_MEAN) * (1.0 / INPUT_STD),
        d,
    );
    let stem = ConvLayer {
        in_channels: arch.in_channels,
        out_channels: arch.stem_channels,
        kernel: EfficientNetArch::STEM_KERNEL,
        stride: EfficientNetArch::STEM_STRIDE,
        padding: before,
    };
    let mut s = EfficientNetArch::stem_out_size(side);
    let n = arch.stem_channels * s * s;
    let src = Input::Chw {
        data: &d[..3 * pitch * pitch],
        side: pitch,
    };
    let (sw, sb) = (t.stem.w, t.stem.b);
    conv2d(
        &stem,
        &src,
        sw,
        sb,
        Epilogue::Identity,
        patches,
        &mut p[..n],
    ); // [32, s/2, s/2]
    relu6(&mut p[..n]);
    let mut x: &mut [f32] = p;
    let mut y: &mut [f32] = q;
    for i in 0..arch.num_blocks() {
        let b = arch.block(i);
        let w = &t.blocks[i];
        let h = b.hidden();
        let os = same_out_size(s, b.stride);
        let expanded: &[f32] = if b.has_expand() {
            let layer = ConvLayer::new(b.in_channels, h, 1, 1);
            let src = Input::Chw { data: x, side: s };
            let (ew, eb) = (w.expand.w, w.expand.b);
            let e = &mut y[..h * s * s];
            conv2d(&layer, &src, ew, eb, Epilogue::Identity, patches, e); // [h, s, s]
            relu6(e);
            e
        } else {
            &x[..h * s * s]
        };
        let dw = &mut d[..h * os * os];
        let (dwt, dbt) = (w.depthwise.w, w.depthwise.b);
        depthwise_relu6(h, s, b.kernel, b.stride, expanded, dwt, dbt, dw); // [h, os, os]
        let n = b.out_channels * os * os;
        let layer = ConvLayer::new(h, b.out_channels, 1, 1);
        let src = Input::Chw { data: dw, side: os };
        let (pw, pb) = (w.project.w, w.project.b);
        conv2d(
            &layer,
            &src,
            pw,
            pb,
            Epilogue::Identity,
            patches,
            &mut y[..n],
        ); // [out, os, os]
        if b.residual() {
            for (o, v) in y[..n].iter_mut().zip(&x[..n]) {
                *o += *v;
            }
        }
        core::mem::swap(&mut x, &mut y);
        s = os;
    }
    let hc = arch.head_channels;
    let n = hc * s * s;
    let layer = ConvLayer::new(arch.last_channels(), hc, 1, 1);
    let src = Input::Chw { data: x, side: s };
    let (hw, hb) = (t.head.w, t.head.b);
    conv2d(
        &layer,
        &src,
        hw,
        hb,
        Epilogue::Identity,
        patches,
        &mut y[..n],
    ); // [1280, s, s]
    relu6(&mut y[..n]);
    global_avg_pool(&y[..n], &mut out[..hc]); // [1280]
}

/// The classifier's logits `fc(pooled)`.
///
/// # Shapes
///
/// - `pooled`: `[1280]`
/// - `logits`: `[1000]`
pub(crate) fn classify(t: &EfficientNetTensors<'_>, pooled: &[f32], logits: &mut [f32]) {
    linear(t.fc.w, t.fc.b, pooled, logits, false);
}
