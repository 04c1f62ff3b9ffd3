//! Convolution with 16 output channels in the vector lanes, from weights packed once (at
//! `Agent::new`, into the workspace) as `[out / 16][in * k * k][16]` f32.
//!
//! `nn::conv` computes each output as a dot product of a weight row with an im2col patch: the
//! patch copy and the horizontal sum of every output's vector cost as much as the
//! multiply-adds (AVX2, `small`: the FMA loop ran at the CPU's limit and was 52% of the
//! convolutions' time; docs/performance.md). Here each input tap is broadcast and multiplied
//! into 16 channels of `NR` positions at once, read straight from the f32 input planes, so
//! neither is needed: no patch copy (the first layer's `u8` input is converted to f32 planes
//! band by band, each pixel about `k / stride` times), no reduction. Each output sums its taps
//! in one fixed order (the weight's `[in, kh, kw]` order, one fused multiply-add each),
//! whatever its place in a tile.
//!
//! A padded layer (ResNet-18's) first copies its input planes into the scratch with a zero
//! border (`in * (side + 2p)^2` floats, a few percent of the layer's reads), then runs as an
//! unpadded one; a padded first layer reads its window grown by the padding, where that ring
//! lies outside the image and so reads zeros.
//!
//! Used for the observation encoder's layers with a multiple of 16 output channels (`small`'s
//! three, `tiny`'s second, and the ResNet-18 layers that `nn::resnet` packs) on the paths whose
//! [`Kernels::PACKED_CONV`] is set (AVX2; the AVX-512 paths keep `nn::conv`'s 16-lane tiles,
//! not measured against this). The context encoder, which runs once per episode, stays on
//! `nn::conv` and takes no packed copy.

use super::activation::relu;
use super::conv::Epilogue;
use super::elem::Elem;
use super::input::Input;
use super::kernel::Kernels;
use crate::model::{ConvLayer, ConvStack};
use crate::weights::Tensor;

/// Output channels per packed block: two AVX2 vectors.
pub(crate) const LANES: usize = 16;

/// How the taps of one output's receptive field sit in its input: `channels` planes
/// `c_stride` apart, `k` rows `y_stride` apart, `cols` consecutive values per row (`k` here;
/// the q8 kernel's column pairs hold two taps per value: `k / 2`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Taps {
    pub(crate) channels: usize,
    pub(crate) k: usize,
    pub(crate) cols: usize,
    pub(crate) c_stride: usize,
    pub(crate) y_stride: usize,
}

impl Taps {
    /// `layer`'s taps in `[in, rows, side]` planes (`rows` rows of `side` values each).
    #[inline(always)]
    fn planes(layer: &ConvLayer, rows: usize, side: usize) -> Taps {
        Taps {
            channels: layer.in_channels,
            k: layer.kernel,
            cols: layer.kernel,
            c_stride: rows * side,
            y_stride: side,
        }
    }

    /// The number of taps (`in * k * k`; values read per output).
    #[inline(always)]
    pub(crate) const fn len(&self) -> usize {
        self.channels * self.k * self.cols
    }

    /// One past the largest offset of a tap from its output's base (0 without taps).
    #[inline(always)]
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    pub(crate) fn reach(&self) -> usize {
        if self.len() == 0 {
            return 0;
        }
        (self.channels - 1) * self.c_stride + (self.k - 1) * self.y_stride + self.cols
    }
}

/// Whether `layer` runs here (given packed weights): whole 16-channel blocks.
pub(crate) const fn packs(layer: &ConvLayer) -> bool {
    layer.out_channels.is_multiple_of(LANES) && layer.out_channels > 0
}

/// f32 values of `layer`'s packed weights: all of them where it [`packs`], else none.
pub(crate) const fn packed_len(layer: &ConvLayer) -> usize {
    if packs(layer) { layer.weight_len() } else { 0 }
}

/// The packed weights of every layer of `convs`, one after another. Only x86_64 builds pack
/// (the only paths with a packed kernel are there); elsewhere the workspace does not grow.
pub(crate) const fn stack_packed_len(convs: &ConvStack) -> usize {
    if !cfg!(target_arch = "x86_64") {
        return 0;
    }
    let mut n = 0;
    let mut i = 0;
    while i < convs.num_layers() {
        n += packed_len(&convs.layer(i));
        i += 1;
    }
    n
}

/// Write `layer`'s weights `w` (`[out, in, kh, kw]`, f32 or f16) packed into `dst`
/// (`packed_len(layer)` values; f16 converted exactly). Nothing where it does not [`packs`].
pub(crate) fn pack(layer: &ConvLayer, w: Tensor<'_>, dst: &mut [f32]) {
    if !packs(layer) {
        return;
    }
    let kk = layer.in_channels * layer.kernel * layer.kernel;
    let wb = w.bytes();
    super::with_elem!(w.dtype(), E => {
        for (block, d) in dst.chunks_exact_mut(kk * LANES).enumerate() {
            for (i, tap) in d.chunks_exact_mut(LANES).enumerate() {
                for (j, v) in tap.iter_mut().enumerate() {
                    let o = block * LANES + j;
                    *v = E::load(&wb[(o * kk + i) * E::SIZE..]);
                }
            }
        }
    })
}

/// The packed tile without SIMD, in the same order as the SIMD ones (one multiply and add per
/// tap; they fuse them): the default of [`Kernels::packed_tile`] and the tests' reference.
#[inline(always)]
pub(crate) fn tile_ref<const NR: usize>(
    w: &[f32],
    x: &[f32],
    bases: [usize; NR],
    t: Taps,
) -> [[f32; LANES]; NR] {
    let mut out = [[0.0f32; LANES]; NR];
    let mut tap = 0;
    for c in 0..t.channels {
        for ky in 0..t.k {
            for kx in 0..t.cols {
                let off = c * t.c_stride + ky * t.y_stride + kx;
                let wt = &w[tap * LANES..(tap + 1) * LANES];
                for n in 0..NR {
                    let v = x[bases[n] + off];
                    for j in 0..LANES {
                        out[n][j] += wt[j] * v;
                    }
                }
                tap += 1;
            }
        }
    }
    out
}

/// Whether [`conv`] runs `layer` on `input` from `packed` with `patches` floats of scratch:
/// `packed` holds the layer's packed weights, a padded `Chw` input has room for its padded
/// planes, and a `u8` input (3 channels) for the converted rows of at least one output row,
/// its padding (if any) outside the image. Otherwise `nn::conv`'s im2col layer runs.
#[inline(always)]
pub(crate) fn runs(
    layer: &ConvLayer,
    input: &Input<'_, f32>,
    packed: &[f32],
    patches: usize,
) -> bool {
    let p = layer.padding;
    packs(layer)
        && packed.len() == layer.weight_len()
        && match *input {
            Input::Chw { side, .. } => {
                p == 0 || layer.in_channels * (side + 2 * p) * (side + 2 * p) <= patches
            }
            Input::Hwc(window) => {
                layer.in_channels == 3
                    && window.padded(p).is_some()
                    && 3 * layer.kernel * (window.side + 2 * p) <= patches
            }
        }
}

/// `out = epilogue(conv(input, w) + b)` from `packed` (`pack`ed `w`), `b` of element type
/// `E`, where [`runs`] says so; `patches` is `nn::conv`'s scratch, used for a `u8` or a padded
/// input only.
#[inline(always)]
pub(crate) fn conv<E: Elem, K: Kernels>(
    layer: &ConvLayer,
    input: &Input<'_, f32>,
    packed: &[f32],
    b: &[u8],
    epilogue: Epilogue<'_>,
    patches: &mut [f32],
    out: &mut [f32],
) {
    let os = layer.out_size(input.side());
    let (k, s, p) = (layer.kernel, layer.stride, layer.padding);
    let plane = os * os;
    let e = (epilogue, plane);
    match *input {
        Input::Chw { data, side } if p == 0 => {
            let taps = Taps::planes(layer, side, side);
            let at = Grid {
                os,
                stride: s,
                side,
            };
            run::<E, K>(packed, b, data, taps, at, 0, plane, e, out);
        }
        Input::Chw { data, side } => {
            let padded = side + 2 * p;
            let planes = &mut patches[..layer.in_channels * padded * padded];
            pad_planes(data, side, p, planes);
            let taps = Taps::planes(layer, padded, padded);
            let at = Grid {
                os,
                stride: s,
                side: padded,
            };
            run::<E, K>(packed, b, planes, taps, at, 0, plane, e, out);
        }
        Input::Hwc(window) => {
            // The first layer: bands of its `u8` input as f32 planes, as many output rows at
            // a time as `patches` holds the input rows of (each input row is converted
            // `k / s` times, not `(k / s)^2` as by im2col patches). `runs` checked the padding.
            let Some(window) = window.padded(p) else {
                return;
            };
            let side = window.side;
            let at = Grid {
                os,
                stride: s,
                side,
            };
            let band_rows = |r: usize| (r.max(1) - 1) * s + k;
            let fits = |r: usize| 3 * band_rows(r) * side <= patches.len();
            let mut rows_per_pass = 1;
            while rows_per_pass < os && fits(rows_per_pass + 1) {
                rows_per_pass += 1;
            }
            let mut oy = 0;
            while oy < os {
                let rows = rows_per_pass.min(os - oy);
                let in_rows = band_rows(rows);
                window.band_f32(oy * s, in_rows, patches);
                let taps = Taps::planes(layer, in_rows, side);
                let band = &patches[..3 * in_rows * side];
                run::<E, K>(packed, b, band, taps, at, oy * os, rows * os, e, out);
                oy += rows;
            }
        }
    }
}

/// `[c, side, side]` planes `x` into `[c, side + 2p, side + 2p]` planes `dst` with a zero
/// border `p` wide.
#[inline(always)]
fn pad_planes(x: &[f32], side: usize, p: usize, dst: &mut [f32]) {
    let padded = side + 2 * p;
    for (src, plane) in x
        .chunks_exact(side * side)
        .zip(dst.chunks_exact_mut(padded * padded))
    {
        let (top, rest) = plane.split_at_mut(p * padded);
        top.fill(0.0);
        let (rows, bottom) = rest.split_at_mut(side * padded);
        bottom.fill(0.0);
        for (row, src) in rows.chunks_exact_mut(padded).zip(src.chunks_exact(side)) {
            row[..p].fill(0.0);
            row[p..p + side].copy_from_slice(src);
            row[p + side..].fill(0.0);
        }
    }
}

/// Where each output position's taps start in f32 planes of side `side`: position `p` of an
/// `os x os` output at `stride`.
#[derive(Clone, Copy)]
struct Grid {
    os: usize,
    stride: usize,
    side: usize,
}

impl Grid {
    #[inline(always)]
    fn base(self, p: usize) -> usize {
        (p / self.os) * self.stride * self.side + (p % self.os) * self.stride
    }
}

/// Positions per packed tile (12 accumulators of AVX2's 16 registers, 2 weight vectors and
/// the broadcast tap).
const NR: usize = 6;

/// Every 16-channel block at `positions` positions of `x` (local index `p`, stored at
/// `first + p` of each output plane; `e`: the epilogue and the plane's length).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn run<E: Elem, K: Kernels>(
    packed: &[f32],
    b: &[u8],
    x: &[f32],
    taps: Taps,
    at: Grid,
    first: usize,
    positions: usize,
    e: (Epilogue<'_>, usize),
    out: &mut [f32],
) {
    let kk = taps.len();
    for (block, w) in packed.chunks_exact(kk * LANES).enumerate() {
        let o0 = block * LANES;
        let mut bias = [0.0f32; LANES];
        for (j, v) in bias.iter_mut().enumerate() {
            *v = E::load(&b[(o0 + j) * E::SIZE..]);
        }
        let mut p = 0;
        while p + NR <= positions {
            tile::<K, NR>(w, x, taps, at, &bias, o0, (first, p), e, out);
            p += NR;
        }
        // The rest in one narrower tile (a position's bits do not depend on its tile).
        match positions - p {
            0 => {}
            1 => tile::<K, 1>(w, x, taps, at, &bias, o0, (first, p), e, out),
            2 => tile::<K, 2>(w, x, taps, at, &bias, o0, (first, p), e, out),
            3 => tile::<K, 3>(w, x, taps, at, &bias, o0, (first, p), e, out),
            4 => tile::<K, 4>(w, x, taps, at, &bias, o0, (first, p), e, out),
            _ => tile::<K, 5>(w, x, taps, at, &bias, o0, (first, p), e, out),
        }
    }
}

/// The `N` positions from local position `p` of one block: computed, then stored.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn tile<K: Kernels, const N: usize>(
    w: &[f32],
    x: &[f32],
    taps: Taps,
    at: Grid,
    bias: &[f32; LANES],
    o0: usize,
    (first, p): (usize, usize),
    e: (Epilogue<'_>, usize),
    out: &mut [f32],
) {
    let mut bases = [0; N];
    for (n, v) in bases.iter_mut().enumerate() {
        *v = at.base(p + n);
    }
    let r = K::packed_tile::<N>(w, x, bases, taps);
    store(&r, bias, o0, first + p, e, out);
}

/// Bias, the epilogue and the `N` positions from `p` of channels `o0..o0 + 16`, into
/// `[C, H, W]` (`plane` values a channel), as `nn::conv`'s tiles write them.
#[inline(always)]
fn store<const N: usize>(
    r: &[[f32; LANES]; N],
    bias: &[f32; LANES],
    o0: usize,
    p: usize,
    (epilogue, plane): (Epilogue<'_>, usize),
    out: &mut [f32],
) {
    for j in 0..LANES {
        let at = (o0 + j) * plane + p;
        let row = &mut out[at..at + N];
        match epilogue {
            Epilogue::Relu => {
                for n in 0..N {
                    row[n] = relu(r[n][j] + bias[j]);
                }
            }
            Epilogue::Identity => {
                for n in 0..N {
                    row[n] = r[n][j] + bias[j];
                }
            }
            Epilogue::AddRelu(skip) => {
                let skip = &skip[at..at + N];
                for n in 0..N {
                    row[n] = relu(r[n][j] + bias[j] + skip[n]);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::rng::Rng;
    use std::vec::Vec;

    fn suite<K: Kernels>() {
        let mut rng = Rng::seed(7);
        // A 3-channel 9x9 plane set, 3x3 taps; bases of a stride-2 grid.
        let t = Taps {
            channels: 3,
            k: 3,
            cols: 3,
            c_stride: 81,
            y_stride: 9,
        };
        let x: Vec<f32> = (0..243).map(|_| rng.next_f32() * 2.0 - 1.0).collect();
        let w: Vec<f32> = (0..t.len() * LANES).map(|_| rng.next_f32() - 0.5).collect();
        let bases = [0, 2, 4, 18, 20, 22];
        let tile = K::packed_tile::<6>(&w, &x, bases, t);
        let reference = tile_ref::<6>(&w, &x, bases, t);
        for n in 0..6 {
            let one = K::packed_tile::<1>(&w, &x, [bases[n]], t);
            for j in 0..LANES {
                // The same bits alone as in a tile, and the reference's sum to rounding.
                assert_eq!(tile[n][j].to_bits(), one[0][j].to_bits(), "{}", K::PATH);
                let scale: f32 = (0..t.len()).map(|i| w[i * LANES + j].abs()).sum();
                assert!(
                    (tile[n][j] - reference[n][j]).abs() <= 1e-5 * scale,
                    "{} ({n}, {j}): {} vs {}",
                    K::PATH,
                    tile[n][j],
                    reference[n][j]
                );
            }
        }
    }

    #[test]
    fn packed_tiles_match_the_reference_on_every_path() {
        crate::nn::kernel::suite_on_each_path!("packed conv tile", suite);
    }

    #[test]
    fn packing_puts_16_channels_of_one_tap_together() {
        // 32 output channels of 1 x 1 x 2 taps: w[o][i] = o * 10 + i.
        let layer = ConvLayer::new(2, 32, 1, 1);
        let w: Vec<u8> = (0..64)
            .flat_map(|v| ((v / 2 * 10 + v % 2) as f32).to_le_bytes())
            .collect();
        let t = Tensor::test_new(crate::weights::DType::F32, &w);
        let mut dst = std::vec![f32::NAN; packed_len(&layer)];
        pack(&layer, t, &mut dst);
        // Block 1, tap 1, lane 3: channel 19, input 1.
        assert_eq!(dst[(32 + 16) + 3], 191.0);
        assert_eq!(dst[0..3], [0.0, 10.0, 20.0]);
        assert!(!packs(&ConvLayer::new(2, 24, 1, 1)));
    }
}
