//! The ResNet-18 trunk (`model::arch`, "Encoders"), BatchNorm folded into every convolution:
//! the `paper` preset's observation encoder and its `cawm` context encoder, one code.
//!
//! ```text
//! input [3, 84, 84] -> stem 7x7/2 + ReLU  [64, 42, 42]   (scratch)
//!                   -> max-pool 3x3/2     [64, 21, 21]   (map)
//!                   -> 4 stages x 2 BasicBlocks: [64, 21, 21] [128, 11, 11] [256, 6, 6] [512, 3, 3]
//!                   -> global average pool [512]
//! block: t = relu(conv1(x)); s = down(x) or x; y = relu(conv2(t) + s)
//! ```
//!
//! The regions ([`regions`]): `scratch` holds the stem's output, then two block maps `t` and
//! `u`; `map` holds the block input `x`. A block without projection writes `conv1(x)` to `t`
//! and `relu(conv2(t) + x)` to `u`, which becomes the next `x`; a block with one writes
//! `down(x)` to `u` and `relu(conv2(t) + u)` over `x`, which is dead by then. The residual add
//! and its ReLU are the epilogue of `conv2` ([`Epilogue::AddRelu`]): no extra pass, no fourth
//! map.

use super::conv::{Epilogue, Input, conv2d};
use super::pool::{global_avg_pool, max_pool2d};
use crate::model::ResNetArch;
use crate::weights::ResNetTensors;

const fn max(a: usize, b: usize) -> usize {
    if a > b { a } else { b }
}

/// The f32 lengths of the regions a forward pass needs on a `side x side` input:
/// `[scratch, map, patches]` (see the module docs). `patches` holds the im2col patches of the
/// whole output map of every convolution of stages 3 and 4 (layer3's 36 x 2304 = 82,944 f32,
/// 332 KB, on 84x84): each convolution there, whose weights (10.5 M of ResNet-18's 11.2 M) are
/// used by only 36 or 9 positions, then streams them once instead of once per output row
/// (6 or 3 times). The earlier layers get 6 to 13 output rows per pass from the same room.
pub(crate) const fn regions(resnet: &ResNetArch, side: usize) -> [usize; 3] {
    let stem = resnet.stem;
    let s = stem.out_size(side);
    let stem_out = stem.out_channels * s * s;
    let mut side = ResNetArch::pool_out_size(s);
    let mut map = stem.out_channels * side * side;
    let mut patches = s * stem.in_channels * stem.kernel * stem.kernel;
    let mut stage = 0;
    while stage < 4 {
        let mut block = 0;
        while block < resnet.blocks[stage] {
            let b = resnet.block(stage, block);
            let os = b.conv1.out_size(side);
            map = max(map, b.conv1.out_channels * os * os);
            let k1 = b.conv1.in_channels * b.conv1.kernel * b.conv1.kernel;
            let k2 = b.conv2.in_channels * b.conv2.kernel * b.conv2.kernel;
            patches = max(patches, os * max(k1, k2));
            if stage >= 2 {
                // The whole map's patches of the deep stages (see `regions`).
                patches = max(patches, os * os * max(k1, k2));
            }
            if let Some(d) = b.down {
                patches = max(patches, os * d.in_channels * d.kernel * d.kernel);
            }
            side = os;
            block += 1;
        }
        stage += 1;
    }
    [max(stem_out, 2 * map), map, patches]
}

/// The pooled ResNet-18 feature of `input` (`side x side`) into `out`
/// (`[resnet.feature_dim()]`), in the regions of [`regions`] (at least that long each).
///
/// # Shapes
///
/// - `input`: `[3, side, side]`
/// - `out`: `[512]`
#[allow(clippy::too_many_arguments)]
pub(crate) fn resnet18(
    resnet: &ResNetArch,
    t: &ResNetTensors<'_>,
    input: &Input<'_>,
    side: usize,
    scratch: &mut [f32],
    map: &mut [f32],
    patches: &mut [f32],
    out: &mut [f32],
) {
    let [_, map_len, _] = regions(resnet, side);
    let stem = resnet.stem;
    let s = stem.out_size(side);
    let ch = stem.out_channels;
    let stem_out = &mut scratch[..ch * s * s];
    conv2d(
        &stem,
        input,
        t.stem.w,
        t.stem.b,
        Epilogue::Relu,
        patches,
        stem_out,
    ); // [64, 42, 42]
    let mut side = ResNetArch::pool_out_size(s);
    let pool = (
        ResNetArch::POOL_KERNEL,
        ResNetArch::POOL_STRIDE,
        ResNetArch::POOL_PADDING,
    );
    max_pool2d(stem_out, ch, s, pool, &mut map[..ch * side * side]); // [64, 21, 21]
    let (t0, rest) = scratch.split_at_mut(map_len);
    let mut x: &mut [f32] = &mut map[..map_len];
    let tmp: &mut [f32] = t0;
    let mut u: &mut [f32] = &mut rest[..map_len];
    let mut channels = ch;
    for stage in 0..4 {
        for block in 0..resnet.blocks[stage] {
            let b = resnet.block(stage, block);
            let w = &t.blocks[stage][block];
            let os = b.conv1.out_size(side);
            let n = b.conv1.out_channels * os * os;
            let src = Input::Chw { data: x, side };
            conv2d(
                &b.conv1,
                &src,
                w.conv1.w,
                w.conv1.b,
                Epilogue::Relu,
                patches,
                &mut tmp[..n],
            );
            let mid = Input::Chw {
                data: tmp,
                side: os,
            };
            match b.down {
                None => {
                    let skip = Epilogue::AddRelu(&x[..n]);
                    conv2d(
                        &b.conv2,
                        &mid,
                        w.conv2.w,
                        w.conv2.b,
                        skip,
                        patches,
                        &mut u[..n],
                    );
                    core::mem::swap(&mut x, &mut u);
                }
                Some(down) => {
                    let (dw, db) = (w.down.w, w.down.b);
                    conv2d(
                        &down,
                        &src,
                        dw,
                        db,
                        Epilogue::Identity,
                        patches,
                        &mut u[..n],
                    );
                    let skip = Epilogue::AddRelu(&u[..n]);
                    conv2d(
                        &b.conv2,
                        &mid,
                        w.conv2.w,
                        w.conv2.b,
                        skip,
                        patches,
                        &mut x[..n],
                    );
                }
            }
            side = os;
            channels = b.conv2.out_channels;
        }
    }
    global_avg_pool(&x[..channels * side * side], &mut out[..channels]); // [512]
}
