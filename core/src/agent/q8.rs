//! The q8 decision: the same network as the f32 one, in integers (formats in
//! [`crate::weights::q8`]), on typed views of the caller's `[f32]` workspace.
//!
//! Layout (offsets in 4-byte words, in this order): `u8` outputs of even-numbered
//! convolutions, of odd-numbered ones (first the glimpse as CHW planes), one block of convolution weights widened to `i16`, the `i16`
//! scratch (the im2col patches of one output row, then the fc and LSTM inputs widened), the fc output
//! (`i32`), the LSTM input `x = [z, e(a), c_task]` (`i8`), `h` (`i16`, Q15), `c` (`i32`, Q15), the
//! gates (`i32`, Q12) and the 81 logits (`i32`, Q16). Every region starts on a word.

use super::workspace::max;
use crate::model::{EncoderArch, ModelArch};
use crate::nn::conv::Input;
use crate::nn::q8::conv::{Input as Q8Input, MR, conv2d_relu_q8, window_to_chw};
use crate::nn::q8::linear::linear_q8;
use crate::nn::q8::lstm::lstm_cell_q8;
use crate::nn::q8::norm::layer_norm_q8;
use crate::weights::Weights;
use crate::weights::q8::FC_OUT_MAX;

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
    pub(crate) total: usize,
}

/// Words holding `bytes` bytes.
const fn words(bytes: usize) -> usize {
    bytes.div_ceil(4)
}

impl Q8Layout {
    /// The layout for `arch` (conv encoders; the ResNet-18 encoder gets empty encoder regions).
    pub(crate) const fn new(arch: &ModelArch) -> Q8Layout {
        let (mut even, mut odd, mut patches, mut wide) = (0, 0, 0, 0);
        if let EncoderArch::Conv { convs, .. } = arch.encoder {
            let mut side = arch.obs_size;
            let mut i = 0;
            while i < convs.num_layers() {
                let l = convs.layer(i);
                let os = l.out_size(side);
                let out = l.out_channels * os * os;
                if i % 2 == 0 {
                    even = max(even, out);
                } else {
                    odd = max(odd, out);
                }
                patches = max(patches, os * l.in_channels * l.kernel * l.kernel);
                wide = max(wide, MR * l.in_channels * l.kernel * l.kernel);
                side = os;
                i += 1;
            }
            patches = max(patches, convs.flat_dim(arch.obs_size));
        }
        patches = max(patches, arch.lstm.input_dim);
        let hidden = arch.lstm.hidden;
        // The odd region also holds the glimpse as CHW planes for the first convolution.
        let odd = max(odd, arch.obs_channels * arch.obs_size * arch.obs_size);
        let odd_at = words(even);
        let wide_at = odd_at + words(odd);
        let patches_at = wide_at + words(2 * wide);
        let fc = patches_at + words(2 * patches);
        let x = fc + arch.feature_dim();
        let h = x + words(arch.lstm.input_dim);
        let c = h + words(2 * hidden);
        let gates = c + hidden;
        let logits = gates + 4 * hidden;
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
            total: logits + arch.num_actions,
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

/// The Q16 logits of the last decision.
pub(crate) fn logits<'a>(ws: &'a [f32], l: &Q8Layout) -> &'a [i32] {
    &as_words_ref(ws)[l.logits..l.total]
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

/// One integer forward pass of the decision network into the workspace (a conv encoder and a
/// validated q8 file: the agent checked both).
pub(crate) fn forward(
    w: &Weights<'_>,
    ws: &mut [f32],
    l: &Q8Layout,
    input: &Input<'_>,
    prev_action: usize,
) {
    let arch = *w.arch();
    let EncoderArch::Conv { convs, feature_dim } = arch.encoder else {
        return;
    };
    let words = as_words(&mut ws[..l.total]);
    let (even, rest) = words.split_at_mut(l.odd);
    let (odd, rest) = rest.split_at_mut(l.wide - l.odd);
    let (wide, rest) = rest.split_at_mut(l.patches - l.wide);
    let (patches, rest) = rest.split_at_mut(l.fc - l.patches);
    let (fc, rest) = rest.split_at_mut(l.x - l.fc);
    let (x, rest) = rest.split_at_mut(l.h - l.x);
    let (h, rest) = rest.split_at_mut(l.c - l.h);
    let (c, rest) = rest.split_at_mut(l.gates - l.c);
    let (gates, logits) = rest.split_at_mut(l.logits - l.gates);
    let even: &mut [u8] = bytemuck::cast_slice_mut(even);
    let odd: &mut [u8] = bytemuck::cast_slice_mut(odd);
    let wide: &mut [i16] = bytemuck::cast_slice_mut(wide);
    let patches: &mut [i16] = bytemuck::cast_slice_mut(patches);
    let x: &mut [i8] = bytemuck::cast_slice_mut(x);
    let h: &mut [i16] = bytemuck::cast_slice_mut(h);
    let x = &mut x[..arch.lstm.input_dim];
    let h = &mut h[..arch.lstm.hidden];

    let glimpse = match *input {
        Input::Hwc {
            pixels,
            width,
            height,
            x0,
            y0,
            side,
        } => Q8Input::Hwc {
            pixels,
            width,
            height,
            x0,
            y0,
            side,
        },
        // The agent only ever passes glimpses of u8 images.
        Input::Chw { side, .. } => Q8Input::Chw { data: &[], side },
    };
    // The glimpse as CHW planes in the odd region (free until the second convolution).
    window_to_chw(&glimpse, odd);
    let mut side = arch.obs_size;
    for (i, layer) in convs.layers().iter().enumerate() {
        let (t, rq) = (&w.convs[i], w.q8.conv_rq[i].bytes());
        let os = layer.out_size(side);
        let out_len = layer.out_channels * os * os;
        let (wb, bb) = (t.w.bytes(), t.b.bytes());
        if i == 0 {
            let (planes, _) = odd.split_at(arch.obs_channels * side * side);
            let first = Q8Input::Chw { data: planes, side };
            conv2d_relu_q8(
                layer,
                &first,
                wb,
                bb,
                rq,
                wide,
                patches,
                &mut even[..out_len],
            );
        } else if i % 2 == 1 {
            let src = Q8Input::Chw { data: even, side };
            conv2d_relu_q8(layer, &src, wb, bb, rq, wide, patches, &mut odd[..out_len]);
        } else {
            let src = Q8Input::Chw { data: odd, side };
            conv2d_relu_q8(layer, &src, wb, bb, rq, wide, patches, &mut even[..out_len]);
        }
        side = os;
    }
    let flat_len = convs.flat_dim(arch.obs_size);
    let flat = if convs.num_layers() % 2 == 1 {
        &even[..flat_len]
    } else {
        &odd[..flat_len]
    };
    let fc = &mut fc[..feature_dim];
    let flat16 = &mut patches[..flat_len];
    for (d, &v) in flat16.iter_mut().zip(flat) {
        *d = v as i16;
    }
    linear_q8(
        w.fc_w.bytes(),
        w.fc_b.bytes(),
        w.q8.fc_rq.bytes(),
        flat16,
        fc,
        (0, FC_OUT_MAX as i64),
    );
    let (z, rest) = x.split_at_mut(feature_dim);
    layer_norm_q8(
        w.norm_w.bytes(),
        w.norm_b.bytes(),
        w.q8.norm_eps.bytes(),
        fc,
        z,
    );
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
