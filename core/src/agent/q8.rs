//! The q8 decision: the same network as the f32 one, in integers (formats in
//! [`crate::weights::q8`]), on typed views of the caller's `[f32]` workspace.
//!
//! Layout (offsets in 4-byte words, in this order): `u8` outputs of even-numbered
//! convolutions, of odd-numbered ones (first the glimpse as CHW planes), one block of convolution weights widened to `i16`, the `i16`
//! scratch (the im2col patches of one output row, then the fc and LSTM inputs widened), the fc output
//! (`i32`), the LSTM input `x = [z, e(a), c_task]` (`i8`), `h` (`i16`, Q15), `c` (`i32`, Q15), the
//! gates (`i32`, Q12), the 81 logits (`i32`, Q16) and, on x86_64, the observation encoder's
//! convolution weights packed for `nn::q8::packed_conv` (`i16`, written once by `Agent::new`)
//! and a packed layer's input widened to pairs of `i16` (`u32`). Every region starts on a word.

use super::regions::{conv_regions, max, resnet_regions};
use crate::model::{ContextEncoderArch, ConvStack, EncoderArch, ModelArch};
use crate::nn::conv::Input;
use crate::nn::q8::as_i8;
use crate::nn::q8::conv::{
    Epilogue as Q8Epilogue, Input as Q8Input, MR, conv2d_relu_q8, window_to_chw,
};
use crate::nn::q8::linear::linear_q8;
use crate::nn::q8::lstm::lstm_cell_q8;
use crate::nn::q8::norm::layer_norm_q8;
use crate::nn::q8::packed_conv;
use crate::nn::q8::resnet::Q8;
use crate::nn::q8::{plane_sums, requant, requant_row};
use crate::nn::resnet::resnet18;
use crate::rng::Rng;
use crate::weights::ConvTensors;
use crate::weights::q8::FC_OUT_MAX;
use crate::weights::{Tensor, Weights};

/// Offsets (in words) of the q8 workspace regions for one architecture.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Q8Layout {
    pub(crate) odd: usize,
    pub(crate) wide: usize,
    pub(crate) patches: usize,
    pub(crate) fc: usize,
    pub(crate) x: usize,
    pub(crate) h: usize,
    pub(crate) c: usize,
    pub(crate) gates: usize,
    pub(crate) logits: usize,
    /// Packed convolution weights (`i16`; empty off x86_64).
    pub(crate) packed: usize,
    /// A packed layer's input widened to pairs of `i16` (`u32`).
    pub(crate) pairs: usize,
    pub(crate) total: usize,
}

/// Words holding `bytes` bytes.
const fn words(bytes: usize) -> usize {
    bytes.div_ceil(4)
}

impl Q8Layout {
    /// The layout for `arch`.
    pub(crate) const fn new(arch: &ModelArch) -> Q8Layout {
        let mut r = [0; 4];
        match arch.encoder {
            EncoderArch::Conv { convs, .. } => {
                r = conv_regions(convs, arch.obs_size, MR, r);
                r[2] = max(r[2], convs.flat_dim(arch.obs_size));
            }
            EncoderArch::ResNet18(resnet) => r = resnet_regions(&resnet, arch.obs_size, 2, r),
        }
        // The context encoder (`cawm`) runs in the same regions at an episode start.
        if let Some(convs) = arch.context_convs() {
            r = conv_regions(convs, arch.obs_size, MR, r);
        }
        if let Some(resnet) = arch.context_resnet() {
            r = resnet_regions(&resnet, arch.obs_size, 2, r);
        }
        let [even, odd, patches, wide] = r;
        let patches = max(patches, arch.lstm.input_dim);
        let hidden = arch.lstm.hidden;
        // The odd region also holds the glimpse as CHW planes for the first convolution.
        let odd = max(odd, arch.obs_channels * arch.obs_size * arch.obs_size);
        let odd_at = words(even);
        let wide_at = odd_at + words(odd);
        let patches_at = wide_at + words(2 * wide);
        let fc = patches_at + words(2 * patches);
        // The fc output, or the context's pooled sums.
        let x = fc + max(arch.feature_dim(), arch.context_dim);
        let h = x + words(arch.lstm.input_dim);
        let c = h + words(2 * hidden);
        let gates = c + hidden;
        let logits = gates + 4 * hidden;
        let packed = logits + arch.num_actions;
        let (packed_len, pairs_len) = match arch.encoder {
            EncoderArch::Conv { convs, .. } => packed_conv::stack_lens(&convs, arch.obs_size),
            // A packed ResNet layer widens its input into the patch scratch (`nn::q8::resnet`).
            EncoderArch::ResNet18(resnet) => (
                crate::nn::resnet::packed_region_len(&resnet, arch.obs_size, true),
                0,
            ),
        };
        let pairs = packed + words(2 * packed_len);
        Q8Layout {
            odd: odd_at,
            wide: wide_at,
            patches: patches_at,
            fc,
            x,
            h,
            c,
            gates,
            logits,
            packed,
            pairs,
            total: pairs + pairs_len,
        }
    }
}

/// The workspace as `i32` words (the same bits; `f32` and `i32` have one size and alignment).
fn as_words(ws: &mut [f32]) -> &mut [i32] {
    bytemuck::cast_slice_mut(ws)
}

fn as_words_ref(ws: &[f32]) -> &[i32] {
    bytemuck::cast_slice(ws)
}

/// Zero state `(h, c)`.
pub(crate) fn reset(ws: &mut [f32], l: &Q8Layout) {
    as_words(ws)[l.h..l.gates].fill(0);
}

/// Quantize `c_task` into the LSTM input with the file's `s_x` (float, once per episode: the
/// context arrives as f32; the decisions themselves use no float).
pub(crate) fn set_context(w: &Weights<'_>, ws: &mut [f32], l: &Q8Layout, context: &[f32]) {
    let arch = w.arch();
    let s_x = w.q8.x_scale.get(0).unwrap_or(1.0);
    let words = as_words(ws);
    let x: &mut [i8] = bytemuck::cast_slice_mut(&mut words[l.x..l.h]);
    let at = arch.feature_dim() + arch.action_embed_dim;
    for (q, &v) in x[at..at + context.len()].iter_mut().zip(context) {
        *q = libm::roundf(v / s_x).clamp(-127.0, 127.0) as i8;
    }
}

/// The context's place in the LSTM input `x` (`i8`): after `z` and `e(a)`.
fn context_of_x<'a>(ws: &'a mut [f32], l: &Q8Layout, arch: &ModelArch) -> &'a mut [i8] {
    let x: &mut [i8] = bytemuck::cast_slice_mut(&mut as_words(ws)[l.x..l.h]);
    let at = arch.feature_dim() + arch.action_embed_dim;
    &mut x[at..at + arch.context_dim]
}

/// The current `c_task` (`i8`, scale `s_x`).
pub(crate) fn context<'a>(ws: &'a [f32], l: &Q8Layout, arch: &ModelArch) -> &'a [i8] {
    let x: &[i8] = bytemuck::cast_slice(&as_words_ref(ws)[l.x..l.h]);
    let at = arch.feature_dim() + arch.action_embed_dim;
    &x[at..at + arch.context_dim]
}

/// `oracle`: the embedding of `task` (a row below `ORACLE_TABLE_ROWS`, checked by the agent),
/// already in the LSTM input's scale.
pub(crate) fn set_task(w: &Weights<'_>, ws: &mut [f32], l: &Q8Layout, task: usize) {
    let d = w.arch().context_dim;
    let row = &as_i8(w.ctx_oracle.bytes())[task * d..(task + 1) * d];
    context_of_x(ws, l, w.arch()).copy_from_slice(row);
}

/// `noise`: fresh standard normal draws of `rng`, quantized with `s_x` (float, once per
/// episode, as [`set_context`]).
pub(crate) fn set_noise(w: &Weights<'_>, ws: &mut [f32], l: &Q8Layout, rng: &mut Rng) {
    let s_x = w.q8.x_scale.get(0).unwrap_or(1.0);
    for q in context_of_x(ws, l, w.arch()) {
        *q = libm::roundf(rng.gaussian() / s_x).clamp(-127.0, 127.0) as i8;
    }
}

/// `cawm`: `c_task` from the first glimpse in integers: the context convolutions, the sum of
/// the last one's outputs per channel (the mean up to `1 / N`, which the norm's `E` holds), and
/// the integer layer norm into the LSTM input (formats in [`crate::weights::q8`]).
pub(crate) fn infer_context(w: &Weights<'_>, ws: &mut [f32], l: &Q8Layout, input: &Input<'_>) {
    let arch = *w.arch();
    let Some(ctx) = arch.context() else {
        return;
    };
    let words = as_words(&mut ws[..l.total]);
    let (even, rest) = words.split_at_mut(l.odd);
    let (odd, rest) = rest.split_at_mut(l.wide - l.odd);
    let (wide, rest) = rest.split_at_mut(l.patches - l.wide);
    let (patches, rest) = rest.split_at_mut(l.fc - l.patches);
    let (fc, rest) = rest.split_at_mut(l.x - l.fc);
    let x: &mut [i8] = bytemuck::cast_slice_mut(&mut rest[..l.h - l.x]);
    let even: &mut [u8] = bytemuck::cast_slice_mut(even);
    let odd: &mut [u8] = bytemuck::cast_slice_mut(odd);
    let wide: &mut [i16] = bytemuck::cast_slice_mut(wide);
    let patches: &mut [i16] = bytemuck::cast_slice_mut(patches);
    let d = arch.context_dim;
    let sums = &mut fc[..d];
    match ctx.encoder {
        ContextEncoderArch::PooledConv { convs } => {
            let out_even = conv_stack_q8(
                &convs,
                &w.ctx_convs,
                &w.q8.ctx_conv_rq,
                input,
                arch.obs_size,
                (&mut *even, &mut *odd),
                (&mut *wide, &mut *patches),
                (&[], &mut []),
            );
            let side = convs.out_size(arch.obs_size);
            let n = side * side;
            let out: &[u8] = if out_even { even } else { odd };
            plane_sums(out, n, sums);
        }
        ContextEncoderArch::ResNet18(resnet) => {
            let glimpse = q8_input(input);
            let size = arch.obs_size;
            resnet18::<Q8>(
                &resnet,
                &w.ctx_resnet,
                &glimpse,
                size,
                even,
                odd,
                patches,
                &[],
                sums,
            );
        }
        // A q8 file never has it (`Unsupported::Q8Depthwise` at load).
        ContextEncoderArch::EfficientNet { .. } => sums.fill(0),
    }
    let at = arch.feature_dim() + arch.action_embed_dim;
    layer_norm_q8(
        w.q8.ctx_norm_w.bytes(),
        w.q8.ctx_norm_b.bytes(),
        w.q8.ctx_norm_eps.bytes(),
        sums,
        &mut x[at..at + d],
    );
}

/// The convolutions `convs` (tensors `t`, requantization `rq`) on a glimpse, ping-ponging
/// between the `u8` regions `even` and `odd` (the glimpse's CHW planes first go to `odd`);
/// returns whether the last output is in `even`. `scratch` is `(wide, patches)`; `packed`
/// the layers' packed weights one after another (`Agent::new`) and the scratch of their
/// widened input, or empty.
#[allow(clippy::too_many_arguments)]
fn conv_stack_q8(
    convs: &ConvStack,
    t: &[ConvTensors<'_>],
    rq: &[Tensor<'_>],
    input: &Input<'_>,
    obs_size: usize,
    (even, odd): (&mut [u8], &mut [u8]),
    (wide, patches): (&mut [i16], &mut [i16]),
    (mut packed, pairs): (&[i16], &mut [u32]),
) -> bool {
    let mut side = obs_size;
    for (i, layer) in convs.layers().iter().enumerate() {
        let (t, rq) = (&t[i], rq[i].bytes());
        let os = layer.out_size(side);
        let out_len = layer.out_channels * os * os;
        let (wb, bb) = (t.w.bytes(), t.b.bytes());
        let n = packed_conv::packed_len(layer, side).min(packed.len());
        let (p, rest) = packed.split_at(n);
        packed = rest;
        let relu = Q8Epilogue::Relu;
        if i == 0 {
            // The packed layer widens the glimpse itself; the im2col one reads it as CHW
            // planes in the odd region (free until the second convolution).
            let dst = &mut even[..out_len];
            if packed_conv::conv(layer, &q8_input(input), p, bb, rq, relu, pairs, dst) {
                side = os;
                continue;
            }
            let channels = layer.in_channels;
            if let Input::Hwc(window) = input {
                window_to_chw(window, odd);
            }
            let first = Q8Input::Chw {
                data: &odd[..channels * side * side],
                side,
            };
            conv2d_relu_q8(layer, &first, wb, bb, rq, wide, patches, dst);
        } else {
            let (src, dst): (&[u8], &mut [u8]) = if i % 2 == 1 {
                (&*even, &mut odd[..out_len])
            } else {
                (&*odd, &mut even[..out_len])
            };
            let src = Q8Input::Chw { data: src, side };
            if !packed_conv::conv(layer, &src, p, bb, rq, relu, pairs, dst) {
                conv2d_relu_q8(layer, &src, wb, bb, rq, wide, patches, dst);
            }
        }
        side = os;
    }
    convs.num_layers() % 2 == 1
}

/// The agent's glimpse (a window of a `u8` image) as the q8 kernels' input.
fn q8_input<'a>(input: &Input<'a>) -> Q8Input<'a> {
    match *input {
        Input::Hwc(window) => Q8Input::Hwc(window),
        // The agent only ever passes glimpses of u8 images.
        Input::Chw { side, .. } => Q8Input::Chw { data: &[], side },
    }
}

/// The Q16 logits of the last decision.
pub(crate) fn logits<'a>(ws: &'a [f32], l: &Q8Layout) -> &'a [i32] {
    &as_words_ref(ws)[l.logits..l.packed]
}

/// `(h, c)` in Q15.
pub(crate) fn state<'a>(ws: &'a [f32], l: &Q8Layout) -> (&'a [i16], &'a [i32]) {
    let words = as_words_ref(ws);
    let hidden = (l.gates - l.c).min(2 * (l.c - l.h));
    let h: &[i16] = bytemuck::cast_slice(&words[l.h..l.c]);
    (&h[..hidden], &words[l.c..l.gates])
}

/// Index of the largest logit; the lowest among equal ones.
pub(crate) fn argmax(logits: &[i32]) -> usize {
    let mut best = 0;
    for (i, &v) in logits.iter().enumerate() {
        if v > logits[best] {
            best = i;
        }
    }
    best
}

/// One integer forward pass of the decision network into the workspace (a validated q8 file).
pub(crate) fn forward(
    w: &Weights<'_>,
    ws: &mut [f32],
    l: &Q8Layout,
    input: &Input<'_>,
    prev_action: usize,
) {
    let arch = *w.arch();
    let feature_dim = arch.feature_dim();
    let words = as_words(&mut ws[..l.total]);
    let (even, rest) = words.split_at_mut(l.odd);
    let (odd, rest) = rest.split_at_mut(l.wide - l.odd);
    let (wide, rest) = rest.split_at_mut(l.patches - l.wide);
    let (patches, rest) = rest.split_at_mut(l.fc - l.patches);
    let (fc, rest) = rest.split_at_mut(l.x - l.fc);
    let (x, rest) = rest.split_at_mut(l.h - l.x);
    let (h, rest) = rest.split_at_mut(l.c - l.h);
    let (c, rest) = rest.split_at_mut(l.gates - l.c);
    let (gates, rest) = rest.split_at_mut(l.logits - l.gates);
    let (logits, rest) = rest.split_at_mut(l.packed - l.logits);
    let (packed, pairs) = rest.split_at_mut(l.pairs - l.packed);
    let packed: &[i16] = bytemuck::cast_slice(packed);
    let pairs: &mut [u32] = bytemuck::cast_slice_mut(pairs);
    let even: &mut [u8] = bytemuck::cast_slice_mut(even);
    let odd: &mut [u8] = bytemuck::cast_slice_mut(odd);
    let wide: &mut [i16] = bytemuck::cast_slice_mut(wide);
    let patches: &mut [i16] = bytemuck::cast_slice_mut(patches);
    let x: &mut [i8] = bytemuck::cast_slice_mut(x);
    let h: &mut [i16] = bytemuck::cast_slice_mut(h);
    let x = &mut x[..arch.lstm.input_dim];
    let h = &mut h[..arch.lstm.hidden];

    let fc = &mut fc[..feature_dim];
    let (z, rest) = x.split_at_mut(feature_dim);
    match arch.encoder {
        EncoderArch::Conv { convs, .. } => {
            let out_even = conv_stack_q8(
                &convs,
                &w.convs,
                &w.q8.conv_rq,
                input,
                arch.obs_size,
                (&mut *even, &mut *odd),
                (&mut *wide, &mut *patches),
                (packed, pairs),
            );
            let flat_len = convs.flat_dim(arch.obs_size);
            let flat = if out_even {
                &even[..flat_len]
            } else {
                &odd[..flat_len]
            };
            linear_q8(
                w.fc_w.bytes(),
                w.fc_b.bytes(),
                w.q8.fc_rq.bytes(),
                flat,
                fc,
                (0, FC_OUT_MAX as i64),
            );
            layer_norm_q8(
                w.norm_w.bytes(),
                w.norm_b.bytes(),
                w.q8.norm_eps.bytes(),
                fc,
                z,
            );
        }
        EncoderArch::ResNet18(resnet) => {
            let glimpse = q8_input(input);
            let size = arch.obs_size;
            resnet18::<Q8>(
                &resnet, &w.resnet, &glimpse, size, even, odd, patches, packed, fc,
            );
            // z = the pooled mean in the LSTM input's scale: S_c * s_y / (N s_x).
            let (m, shift) = requant_row(w.q8.pool_rq.bytes(), 0);
            for (q, &s) in z.iter_mut().zip(fc.iter()) {
                *q = requant(s as i64, m, shift).clamp(0, 127) as i8;
            }
        }
    }
    let e = arch.action_embed_dim;
    let row = &w.embed.bytes()[prev_action * e..(prev_action + 1) * e];
    for (d, &s) in rest[..e].iter_mut().zip(row) {
        *d = s as i8;
    }
    let x16 = &mut patches[..x.len()];
    for (d, &v) in x16.iter_mut().zip(x.iter()) {
        *d = v as i16;
    }
    lstm_cell_q8(
        w.w_ih.bytes(),
        w.w_hh.bytes(),
        w.lstm_b.bytes(),
        w.q8.lstm_rq.bytes(),
        x16,
        h,
        &mut c[..arch.lstm.hidden],
        &mut gates[..arch.lstm.gates()],
    );
    linear_q8(
        w.actor_w.bytes(),
        w.actor_b.bytes(),
        w.q8.actor_rq.bytes(),
        &*h,
        &mut logits[..arch.num_actions],
        (i32::MIN as i64, i32::MAX as i64),
    );
}
