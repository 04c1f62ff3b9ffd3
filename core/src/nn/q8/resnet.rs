//! The ResNet-18 trunk in integers: [`Q8`], the per-layer operations that
//! [`crate::nn::resnet::resnet18`] walks the blocks with, on `u8` maps (formats in
//! [`crate::weights::q8`], "The ResNet-18 encoder").
//!
//! The stem reads the glimpse as CHW planes (written into `map`, which is free until the
//! max-pool). A projection writes its `i8` output ([`Epilogue::Signed`]) and the block's
//! `conv2` adds it; the residual add and ReLU are `conv2`'s epilogue in one rounding
//! ([`Epilogue::AddRelu`]); the max-pool works on the `u8` values as they are (a max keeps the
//! scale); the pooled output is each channel's sum, the mean being `S_c * s_y / N`.

use super::conv::{Epilogue, Input, Skip, conv2d_q8, window_to_chw};
use super::packed_conv;
use super::plane_sums;
use crate::model::ConvLayer;
use crate::nn::resnet::{MIN_PACKED_POSITIONS, ResNetOps, TrunkEpilogue};
use crate::weights::ConvTensors;

/// `i16` values of `layer`'s packed weights (`nn::q8::packed_conv`) on a `side x side` input,
/// where it runs packed: on x86_64, the padded layers (the 1x1 projections end in `Signed`,
/// which the packed kernel has no lanes for) of at least [`MIN_PACKED_POSITIONS`] positions,
/// as for f32: the stem and the 3x3 layers of layers 1 to 3. 0 elsewhere.
pub(crate) const fn packed_len_q8(layer: &ConvLayer, side: usize) -> usize {
    let os = layer.out_size(side);
    if cfg!(target_arch = "x86_64") && layer.padding > 0 && os * os >= MIN_PACKED_POSITIONS {
        packed_conv::packed_len(layer, side)
    } else {
        0
    }
}

/// `u8` maps, `i8` weights with `i32` biases and requantization rows: `scratch` and `map` hold
/// [`crate::nn::resnet::regions`]' first two lengths in bytes (`map` also the glimpse's
/// planes), `patches` at least half the third (read as bytes).
pub(crate) struct Q8;

impl ResNetOps for Q8 {
    type Map = u8;
    type Patch = i16;
    type Pooled = i32;
    type Packed = i16;

    #[inline(always)]
    fn packed_len(layer: &ConvLayer, side: usize) -> usize {
        packed_len_q8(layer, side)
    }

    #[inline(always)]
    fn stem_input<'a>(input: &Input<'a>, planes: &'a mut [u8]) -> Input<'a> {
        match *input {
            Input::Chw { .. } => *input,
            Input::Hwc(window) => {
                window_to_chw(&window, planes);
                let side = window.side;
                Input::Chw {
                    data: &planes[..3 * side * side],
                    side,
                }
            }
        }
    }

    #[inline(always)]
    fn conv(
        layer: &ConvLayer,
        input: &Input<'_>,
        t: &ConvTensors<'_>,
        packed: &[i16],
        epilogue: TrunkEpilogue<'_, u8>,
        patches: &mut [i16],
        out: &mut [u8],
    ) {
        let epilogue = match epilogue {
            TrunkEpilogue::Relu => Epilogue::Relu,
            TrunkEpilogue::Projection => Epilogue::Signed,
            TrunkEpilogue::AddInput(x) => Epilogue::AddRelu(Skip::U8(x)),
            TrunkEpilogue::AddProjection(d) => Epilogue::AddRelu(Skip::I8(d)),
        };
        let (w, b, rq) = (t.w.bytes(), t.b.bytes(), t.rq.bytes());
        if !packed.is_empty() {
            // The packed layer widens its input into the patch scratch (free: it takes no
            // patches), as whole words from its start (the region starts on a word).
            let words = patches.len() / 2;
            if let Ok(pairs) = bytemuck::try_cast_slice_mut(&mut patches[..2 * words])
                && packed_conv::conv(layer, input, packed, b, rq, epilogue, pairs, out)
            {
                return;
            }
        }
        conv2d_q8(layer, input, w, b, rq, epilogue, patches, out);
    }

    #[inline(always)]
    fn pool(x: &[u8], n: usize, sums: &mut [i32]) {
        plane_sums(x, n, sums);
    }
}
