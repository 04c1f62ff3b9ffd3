//! The ResNet-18 trunk (`model::arch`, "Encoders"), BatchNorm folded into every convolution:
//! the `paper` preset's observation encoder and its `cawm` context encoder, one code, and one
//! walk over the blocks for every element kind: [`resnet18`] is generic over [`ResNetOps`],
//! the per-layer operations of f32/f16 ([`Float`]) and of q8 (`nn::q8::resnet::Q8`).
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
//! and its ReLU are the epilogue of `conv2` ([`TrunkEpilogue::AddInput`],
//! [`TrunkEpilogue::AddProjection`]): no extra pass, no fourth map.
//!
//! The trait holds only what differs between the kinds (how a convolution reads its tensors
//! and which epilogue it runs, how the stem reads the glimpse, how the last map is pooled);
//! each kind's convolution is its own kernel, dispatched per SIMD path as before
//! (`nn::kernel_path`), so sharing the walk costs nothing at run time.

use super::conv::{Epilogue, conv2d_packed, widened_len};
use super::input::Input;
use super::packed_conv;
use super::pool::{global_avg_pool, max_pool2d};
use crate::model::{ConvLayer, ResNetArch};
use crate::weights::{ConvTensors, ResNetTensors};

const fn max(a: usize, b: usize) -> usize {
    if a > b { a } else { b }
}

/// The f32 lengths of the regions a forward pass needs on a `side x side` input:
/// `[scratch, map, patches, widened]` (see the module docs; `widened`: what f16 weight rows
/// widened once per pass need beyond the patches, `nn::conv::widened_len` of the longest row). `patches` holds the im2col patches of the
/// whole output map of every convolution of stages 3 and 4 (layer3's 36 x 2304 = 82,944 f32,
/// 332 KB, on 84x84): each convolution there, whose weights (10.5 M of ResNet-18's 11.2 M) are
/// used by only 36 or 9 positions, then streams them once instead of once per output row
/// (6 or 3 times). The earlier layers get 6 to 13 output rows per pass from the same room.
pub(crate) const fn regions(resnet: &ResNetArch, side: usize) -> [usize; 4] {
    let stem = resnet.stem;
    let s = stem.out_size(side);
    let stem_out = stem.out_channels * s * s;
    let mut side = ResNetArch::pool_out_size(s);
    let mut map = stem.out_channels * side * side;
    let mut patches = s * stem.in_channels * stem.kernel * stem.kernel;
    let mut row = stem.in_channels * stem.kernel * stem.kernel;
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
            row = max(row, max(k1, k2));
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
    [max(stem_out, 2 * map), map, patches, widened_len(row)]
}

/// Output positions from which an f32 or f16 layer of the observation encoder runs from packed
/// weights (`nn::packed_conv`), where the path has the kernel: at 84x84 the stem and layers 1
/// to 3 (1764 to 36 positions). layer4 (9 positions, 8.4 M of the 11.2 M weights) was no faster
/// packed (its weights stream from memory either way: Zen 3, docs/performance.md), and its f16
/// rows read as filed are half the bytes of a packed f32 copy; it also keeps the workspace 34 MB
/// smaller.
pub(crate) const MIN_PACKED_POSITIONS: usize = 16;

/// f32 values of `layer`'s packed weights on a `side x side` input (0: it stays im2col).
pub(crate) const fn packed_len_f32(layer: &ConvLayer, side: usize) -> usize {
    let os = layer.out_size(side);
    if cfg!(target_arch = "x86_64") && os * os >= MIN_PACKED_POSITIONS {
        packed_conv::packed_len(layer)
    } else {
        0
    }
}

/// The packed weights of every layer of `resnet` on a `side x side` input, in walk order (the
/// workspace's packed region): f32 values, or with `q8` the `i16` values of
/// `nn::q8::resnet::packed_len_q8`.
pub(crate) const fn packed_region_len(resnet: &ResNetArch, side: usize, q8: bool) -> usize {
    const fn len(layer: &ConvLayer, side: usize, q8: bool) -> usize {
        if q8 {
            crate::nn::q8::resnet::packed_len_q8(layer, side)
        } else {
            packed_len_f32(layer, side)
        }
    }
    let mut n = len(&resnet.stem, side, q8);
    let mut side = ResNetArch::pool_out_size(resnet.stem.out_size(side));
    let mut stage = 0;
    while stage < 4 {
        let mut block = 0;
        while block < resnet.blocks[stage] {
            let b = resnet.block(stage, block);
            let os = b.conv1.out_size(side);
            n += len(&b.conv1, side, q8);
            if let Some(d) = b.down {
                n += len(&d, side, q8);
            }
            n += len(&b.conv2, os, q8);
            side = os;
            block += 1;
        }
        stage += 1;
    }
    n
}

/// Every layer of `resnet` with its input side and tensors, in walk order (stem; per block
/// conv1, down, conv2): how `Agent::new` packs them.
pub(crate) fn for_each_layer(
    resnet: &ResNetArch,
    t: &ResNetTensors<'_>,
    side: usize,
    mut f: impl FnMut(&ConvLayer, usize, &ConvTensors<'_>),
) {
    f(&resnet.stem, side, &t.stem);
    let mut side = ResNetArch::pool_out_size(resnet.stem.out_size(side));
    for stage in 0..4 {
        for block in 0..resnet.blocks[stage] {
            let (b, w) = (resnet.block(stage, block), &t.blocks[stage][block]);
            let os = b.conv1.out_size(side);
            f(&b.conv1, side, &w.conv1);
            if let Some(d) = b.down {
                f(&d, side, &w.down);
            }
            f(&b.conv2, os, &w.conv2);
            side = os;
        }
    }
}

/// What ends one convolution of the trunk, in the trunk's terms (each element kind maps it to
/// its own epilogue).
#[derive(Clone, Copy, Debug)]
pub(crate) enum TrunkEpilogue<'a, T> {
    /// `relu(y)`: the stem and each block's `conv1`.
    Relu,
    /// `y`, no activation: a projection shortcut (`down`), whose output meets the residual add.
    Projection,
    /// `relu(y + x)`: a block's `conv2` adding the block input `x` (identity shortcut).
    AddInput(&'a [T]),
    /// `relu(y + d)`: a block's `conv2` adding the projection's output `d`.
    AddProjection(&'a [T]),
}

/// The per-layer operations of a ResNet-18 trunk on one element kind: what [`resnet18`] needs
/// beyond the walk itself (the max-pool is `nn::pool::max_pool2d` for every kind).
pub(crate) trait ResNetOps {
    /// An element of a feature map (`f32`; q8: `u8`).
    type Map: Copy + PartialOrd;
    /// An element of the im2col scratch (`f32`; q8: `i16`, read as bytes).
    type Patch;
    /// An element of the pooled feature (`f32` means; q8: `i32` sums).
    type Pooled;
    /// An element of a layer's packed weights (`f32`; q8: `i16` tap pairs).
    type Packed;

    /// Elements of `layer`'s packed weights on a `side x side` input: what [`resnet18`] hands
    /// the layer's `conv` of the packed region, in walk order (0: the layer unpacked).
    fn packed_len(layer: &ConvLayer, side: usize) -> usize;

    /// The stem's input: `input` itself, or the window as planes written into `planes` (free
    /// until the max-pool) where the kind's convolution gathers from planes only.
    fn stem_input<'a>(
        input: &Input<'a, Self::Map>,
        planes: &'a mut [Self::Map],
    ) -> Input<'a, Self::Map>;

    /// `out = epilogue(conv(input, t.w) + t.b)` (`[out_channels, out_side, out_side]`), from
    /// `packed` where it holds the layer's packed weights.
    fn conv(
        layer: &ConvLayer,
        input: &Input<'_, Self::Map>,
        t: &ConvTensors<'_>,
        packed: &[Self::Packed],
        epilogue: TrunkEpilogue<'_, Self::Map>,
        patches: &mut [Self::Patch],
        out: &mut [Self::Map],
    );

    /// The pooled feature of `x` (`[out.len(), n]`) into `out`.
    fn pool(x: &[Self::Map], n: usize, out: &mut [Self::Pooled]);
}

/// f32 maps, weights stored as f32 or f16 (`nn::conv`).
pub(crate) struct Float;

impl ResNetOps for Float {
    type Map = f32;
    type Patch = f32;
    type Pooled = f32;
    type Packed = f32;

    #[inline(always)]
    fn packed_len(layer: &ConvLayer, side: usize) -> usize {
        packed_len_f32(layer, side)
    }

    #[inline(always)]
    fn stem_input<'a>(input: &Input<'a, f32>, _planes: &'a mut [f32]) -> Input<'a, f32> {
        // The f32 stem reads its patches straight from the window.
        *input
    }

    #[inline(always)]
    fn conv(
        layer: &ConvLayer,
        input: &Input<'_, f32>,
        t: &ConvTensors<'_>,
        packed: &[f32],
        epilogue: TrunkEpilogue<'_, f32>,
        patches: &mut [f32],
        out: &mut [f32],
    ) {
        let epilogue = match epilogue {
            TrunkEpilogue::Relu => Epilogue::Relu,
            TrunkEpilogue::Projection => Epilogue::Identity,
            TrunkEpilogue::AddInput(s) | TrunkEpilogue::AddProjection(s) => Epilogue::AddRelu(s),
        };
        conv2d_packed(layer, input, packed, t.w, t.b, epilogue, patches, out);
    }

    #[inline(always)]
    fn pool(x: &[f32], _n: usize, out: &mut [f32]) {
        global_avg_pool(x, out);
    }
}

/// The pooled ResNet-18 feature of `input` (`side x side`) into `out`
/// (`[resnet.feature_dim()]`), in the regions of [`regions`] (at least that long each, in
/// elements of the kind: q8's `patches` holds them as bytes, half as many `i16`).
///
/// # Shapes
///
/// - `input`: `[3, side, side]`
/// - `out`: `[512]`
#[allow(clippy::too_many_arguments)]
pub(crate) fn resnet18<K: ResNetOps>(
    resnet: &ResNetArch,
    t: &ResNetTensors<'_>,
    input: &Input<'_, K::Map>,
    side: usize,
    scratch: &mut [K::Map],
    map: &mut [K::Map],
    patches: &mut [K::Patch],
    mut packed: &[K::Packed],
    out: &mut [K::Pooled],
) {
    // Each layer's packed weights, in walk order (stem; per block conv1, down, conv2).
    let mut next = |layer: &ConvLayer, side: usize| {
        let (p, rest) = packed.split_at(K::packed_len(layer, side).min(packed.len()));
        packed = rest;
        p
    };
    let [_, map_len, _, _] = regions(resnet, side);
    let stem = resnet.stem;
    let s = stem.out_size(side);
    let ch = stem.out_channels;
    {
        let first = K::stem_input(input, map);
        let out = &mut scratch[..ch * s * s];
        let p = next(&stem, side);
        K::conv(&stem, &first, &t.stem, p, TrunkEpilogue::Relu, patches, out); // [64, 42, 42]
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
    let mut x: &mut [K::Map] = &mut map[..map_len];
    let tmp: &mut [K::Map] = t0;
    let mut u: &mut [K::Map] = &mut rest[..map_len];
    let mut channels = ch;
    for stage in 0..4 {
        for block in 0..resnet.blocks[stage] {
            let b = resnet.block(stage, block);
            let w = &t.blocks[stage][block];
            let os = b.conv1.out_size(side);
            let n = b.conv1.out_channels * os * os;
            let src = Input::Chw { data: x, side };
            let relu = TrunkEpilogue::Relu;
            let p = next(&b.conv1, side);
            K::conv(&b.conv1, &src, &w.conv1, p, relu, patches, &mut tmp[..n]);
            let mid = Input::Chw {
                data: tmp,
                side: os,
            };
            match b.down {
                None => {
                    let add = TrunkEpilogue::AddInput(&x[..n]);
                    let p = next(&b.conv2, os);
                    K::conv(&b.conv2, &mid, &w.conv2, p, add, patches, &mut u[..n]);
                    core::mem::swap(&mut x, &mut u);
                }
                Some(down) => {
                    let project = TrunkEpilogue::Projection;
                    let p = next(&down, side);
                    K::conv(&down, &src, &w.down, p, project, patches, &mut u[..n]);
                    let add = TrunkEpilogue::AddProjection(&u[..n]);
                    let p = next(&b.conv2, os);
                    K::conv(&b.conv2, &mid, &w.conv2, p, add, patches, &mut x[..n]);
                }
            }
            side = os;
            channels = b.conv2.out_channels;
        }
    }
    let n = side * side;
    K::pool(&x[..channels * n], n, &mut out[..channels]); // [512]
}
