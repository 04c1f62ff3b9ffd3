//! The ResNet-18 trunk in integers: `nn::resnet`'s layers and regions, on `u8` maps (formats
//! in [`crate::weights::q8`], "The ResNet-18 encoder").
//!
//! The same dataflow as the f32 trunk: `scratch` holds the stem's output, then the block maps
//! `t` and `u`; `map` holds the block input `x` (first the glimpse as CHW planes). A
//! projection writes its `i8` output to `u` and the block's `conv2` adds it over `x`. The
//! residual add and ReLU are `conv2`'s epilogue ([`Epilogue::AddRelu`]); the max-pool works on
//! the `u8` values as they are (a max keeps the scale).

use super::conv::{Epilogue, Input, Skip, conv2d_q8, window_to_chw};
use super::plane_sums;
use crate::model::ResNetArch;
use crate::nn::pool::max_pool2d;
use crate::nn::resnet::regions;
use crate::weights::ResNetTensors;

/// The per-channel sums of the last block's `u8` outputs of `input` (`side x side`) into
/// `sums` (`[resnet.feature_dim()]`); the pooled mean is `S_c * s_y / N`. `scratch` and `map`
/// hold at least [`regions`]' first two lengths in bytes (`map` also the glimpse's planes),
/// `patches` at least half the third (read as bytes).
#[allow(clippy::too_many_arguments)]
pub(crate) fn resnet18_q8(
    resnet: &ResNetArch,
    t: &ResNetTensors<'_>,
    input: &Input<'_>,
    side: usize,
    scratch: &mut [u8],
    map: &mut [u8],
    patches: &mut [i16],
    sums: &mut [i32],
) {
    let [_, map_len, _] = regions(resnet, side);
    let stem = resnet.stem;
    let s = stem.out_size(side);
    let ch = stem.out_channels;
    {
        let first = match *input {
            Input::Chw { .. } => *input,
            Input::Hwc { .. } => {
                window_to_chw(input, map);
                let planes = &map[..stem.in_channels * side * side];
                Input::Chw { data: planes, side }
            }
        };
        let (w, b, rq) = (t.stem.w.bytes(), t.stem.b.bytes(), t.stem.rq.bytes());
        let out = &mut scratch[..ch * s * s];
        conv2d_q8(&stem, &first, w, b, rq, Epilogue::Relu, patches, out); // [64, 42, 42]
    }
    let mut side = ResNetArch::pool_out_size(s);
    let pool = (
        ResNetArch::POOL_KERNEL,
        ResNetArch::POOL_STRIDE,
        ResNetArch::POOL_PADDING,
    );
    let stem_out = &scratch[..ch * s * s];
    max_pool2d(stem_out, ch, s, pool, &mut map[..ch * side * side]); // [64, 21, 21]
    let (t0, rest) = scratch.split_at_mut(map_len);
    let mut x: &mut [u8] = &mut map[..map_len];
    let tmp: &mut [u8] = t0;
    let mut u: &mut [u8] = &mut rest[..map_len];
    let mut channels = ch;
    for stage in 0..4 {
        for block in 0..resnet.blocks[stage] {
            let b = resnet.block(stage, block);
            let w = &t.blocks[stage][block];
            let os = b.conv1.out_size(side);
            let n = b.conv1.out_channels * os * os;
            let src = Input::Chw { data: x, side };
            let (c1, c2) = (&w.conv1, &w.conv2);
            let (w1, b1, r1) = (c1.w.bytes(), c1.b.bytes(), c1.rq.bytes());
            conv2d_q8(
                &b.conv1,
                &src,
                w1,
                b1,
                r1,
                Epilogue::Relu,
                patches,
                &mut tmp[..n],
            );
            let mid = Input::Chw {
                data: tmp,
                side: os,
            };
            let (w2, b2, r2) = (c2.w.bytes(), c2.b.bytes(), c2.rq.bytes());
            match b.down {
                None => {
                    let skip = Epilogue::AddRelu(Skip::U8(&x[..n]));
                    conv2d_q8(&b.conv2, &mid, w2, b2, r2, skip, patches, &mut u[..n]);
                    core::mem::swap(&mut x, &mut u);
                }
                Some(down) => {
                    let d = &w.down;
                    let (wd, bd, rd) = (d.w.bytes(), d.b.bytes(), d.rq.bytes());
                    let signed = Epilogue::Signed;
                    conv2d_q8(&down, &src, wd, bd, rd, signed, patches, &mut u[..n]);
                    let skip = Epilogue::AddRelu(Skip::I8(&u[..n]));
                    conv2d_q8(&b.conv2, &mid, w2, b2, r2, skip, patches, &mut x[..n]);
                }
            }
            side = os;
            channels = b.conv2.out_channels;
        }
    }
    let n = side * side;
    plane_sums(&x[..channels * n], n, &mut sums[..channels]);
}
