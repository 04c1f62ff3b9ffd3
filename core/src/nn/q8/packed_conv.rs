//! q8 convolution with 16 output channels in the vector lanes: `nn::packed_conv` for integers.
//!
//! The im2col tiles of `nn::q8::conv` spend most of their time outside the multiply-adds on
//! AVX2 without VNNI (the patch copy, the horizontal sum of every output's accumulator, the
//! widening of each `u8` patch block once per weight pair; docs/performance.md). Here the input
//! is widened to `i16` once per layer, as pairs of values in one word, and the weights once at
//! `Agent::new`, as `[out / 16][tap pairs][16][2]` `i16`. One `vpmaddwd` of a broadcast input
//! pair with a weight vector adds two taps into 8 output channels, exactly (`u8 x i8`
//! products, `i32` sums), so every output is the same integer as the textbook loop and no
//! reduction is left. Two ways to pair the taps ([`Pairing`]):
//!
//! - channel pairs: word `(c, y, x)` holds channels `2c` and `2c + 1` at pixel `(x, y)` (an odd
//!   channel count gets a zero partner);
//! - column pairs, for an odd channel count with an even kernel and stride (`small`'s first
//!   layer: 3 channels, 8 x 8 at stride 4): word `(c, y, j)` holds pixels `2j` and `2j + 1`,
//!   so no lane multiplies a zero partner.
//!
//! Applies to layers of whole 16-channel blocks ([`packs`]: `small`'s three observation layers,
//! `tiny`'s second, and the ResNet-18 layers that `nn::q8::resnet` packs) with the ReLU or the
//! residual epilogue, on the paths that set [`Kernels::PACKED_CONV`] (AVX2; the AVX-512 VNNI
//! path keeps its `vpdpbusd` tiles). A padded layer (channel pairs only) widens its planes into
//! words of a zero-bordered `side + 2p` grid, then runs as an unpadded one. The context
//! encoder, once per episode, stays on `nn::q8::conv`.

use super::conv::{Epilogue, Input, Skip};
use super::{AddLanes, Lanes};
use crate::model::{ConvLayer, ConvStack};
use crate::nn::input::{Window, valid_range};
use crate::nn::kernel::{Kernels, multiversion};
use crate::nn::packed_conv::{LANES, Taps};

/// Which two taps share a word of the widened input and a weight pair.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Pairing {
    /// Channels `2c` and `2c + 1` at one pixel.
    Channels,
    /// Pixels `2j` and `2j + 1` of one row of one channel.
    Columns,
}

impl Pairing {
    /// The pairing of `layer` on a `side x side` input: columns where the channel count is odd
    /// and every output's taps start on an even column (even kernel, stride and side).
    pub(crate) const fn of(layer: &ConvLayer, side: usize) -> Pairing {
        let odd_channels = !layer.in_channels.is_multiple_of(2);
        let even_steps = layer.kernel.is_multiple_of(2) && layer.stride.is_multiple_of(2);
        if odd_channels && even_steps && side.is_multiple_of(2) {
            Pairing::Columns
        } else {
            Pairing::Channels
        }
    }

    /// Words of the widened `[in, side, side]` input.
    const fn words(self, layer: &ConvLayer, side: usize) -> usize {
        match self {
            Pairing::Channels => layer.in_channels.div_ceil(2) * side * side,
            Pairing::Columns => layer.in_channels * side * (side / 2),
        }
    }

    /// Where an output's taps sit in the widened input.
    const fn taps(self, layer: &ConvLayer, side: usize) -> Taps {
        match self {
            Pairing::Channels => Taps {
                channels: layer.in_channels.div_ceil(2),
                k: layer.kernel,
                cols: layer.kernel,
                c_stride: side * side,
                y_stride: side,
            },
            Pairing::Columns => Taps {
                channels: layer.in_channels,
                k: layer.kernel,
                cols: layer.kernel / 2,
                c_stride: side * (side / 2),
                y_stride: side / 2,
            },
        }
    }
}

/// The side of `layer`'s input grid on a `side x side` input: its padding on every side.
const fn grid(layer: &ConvLayer, side: usize) -> usize {
    side + 2 * layer.padding
}

/// Whether `layer` runs here on a `side x side` input (given packed weights): whole 16-channel
/// blocks (`nn::packed_conv::packs`) and, if padded, channel pairs (a column pair would
/// straddle the border).
pub(crate) const fn packs(layer: &ConvLayer, side: usize) -> bool {
    crate::nn::packed_conv::packs(layer)
        && (layer.padding == 0
            || matches!(Pairing::of(layer, grid(layer, side)), Pairing::Channels))
}

/// `i16` values of `layer`'s packed weights on a `side x side` input where it [`packs`], else
/// none: two per tap pair and output channel.
pub(crate) const fn packed_len(layer: &ConvLayer, side: usize) -> usize {
    if packs(layer, side) {
        let g = grid(layer, side);
        layer.out_channels * 2 * Pairing::of(layer, g).taps(layer, g).len()
    } else {
        0
    }
}

/// The packed weights of every layer of `convs`, one after another, and the largest widened
/// input of one (in words): x86_64 only (the only packed kernel is there), else 0.
pub(crate) const fn stack_lens(convs: &ConvStack, obs_size: usize) -> (usize, usize) {
    if !cfg!(target_arch = "x86_64") {
        return (0, 0);
    }
    let (mut weights, mut pairs) = (0, 0);
    let mut side = obs_size;
    let mut i = 0;
    while i < convs.num_layers() {
        let l = convs.layer(i);
        if packs(&l, side) {
            weights += packed_len(&l, side);
            let p = Pairing::of(&l, side).words(&l, side);
            if p > pairs {
                pairs = p;
            }
        }
        side = l.out_size(side);
        i += 1;
    }
    (weights, pairs)
}

/// Write `layer`'s `i8` weights `w` (`[out, in, kh, kw]`) for a `side x side` input packed
/// into `dst` (`packed_len(layer, side)` values). Nothing where it does not [`packs`].
pub(crate) fn pack(layer: &ConvLayer, side: usize, w: &[i8], dst: &mut [i16]) {
    if !packs(layer, side) {
        return;
    }
    let (c_in, k) = (layer.in_channels, layer.kernel);
    let kk = c_in * k * k;
    let g = grid(layer, side);
    let pairing = Pairing::of(layer, g);
    let t = pairing.taps(layer, g);
    // The weight index of tap pair `i`'s half `h` for output `o` (None: the zero partner).
    let tap = |o: usize, i: usize, h: usize| -> Option<usize> {
        let (c, ky, j) = (i / (t.k * t.cols), i / t.cols % t.k, i % t.cols);
        match pairing {
            Pairing::Channels => {
                let c = 2 * c + h;
                (c < c_in).then_some(o * kk + (c * k + ky) * k + j)
            }
            Pairing::Columns => Some(o * kk + (c * k + ky) * k + 2 * j + h),
        }
    };
    for (block, d) in dst.chunks_exact_mut(t.len() * 2 * LANES).enumerate() {
        for (i, pair) in d.chunks_exact_mut(2 * LANES).enumerate() {
            for (j, v) in pair.chunks_exact_mut(2).enumerate() {
                for (h, v) in v.iter_mut().enumerate() {
                    *v = tap(block * LANES + j, i, h).map_or(0, |at| i16::from(w[at]));
                }
            }
        }
    }
}

/// `[channels, side, side]` `u8` planes widened into channel-pair words of a `[channels / 2,
/// side + 2p, side + 2p]` grid with a zero border `p` wide.
#[inline(always)]
fn to_padded_pairs(data: &[u8], channels: usize, side: usize, p: usize, pairs: &mut [u32]) {
    let (n, g) = (side * side, side + 2 * p);
    for (cp, dst) in pairs[..channels.div_ceil(2) * g * g]
        .chunks_exact_mut(g * g)
        .enumerate()
    {
        dst[..p * g].fill(0);
        dst[(p + side) * g..].fill(0);
        let lo = &data[2 * cp * n..(2 * cp + 1) * n];
        let hi = (2 * cp + 1 < channels).then(|| &data[(2 * cp + 1) * n..(2 * cp + 2) * n]);
        for y in 0..side {
            let row = &mut dst[(p + y) * g..(p + y + 1) * g];
            row[..p].fill(0);
            row[p + side..].fill(0);
            let (row, a) = (&mut row[p..p + side], &lo[y * side..(y + 1) * side]);
            match hi {
                Some(hi) => {
                    for ((d, &a), &b) in row.iter_mut().zip(a).zip(&hi[y * side..(y + 1) * side]) {
                        *d = u32::from(a) | u32::from(b) << 16;
                    }
                }
                None => {
                    for (d, &a) in row.iter_mut().zip(a) {
                        *d = u32::from(a);
                    }
                }
            }
        }
    }
}

/// `[channels, side, side]` `u8` planes widened into `pairs`, as `pairing` says (the low half
/// of each word the first of its two values).
#[inline(always)]
fn to_pairs(data: &[u8], channels: usize, side: usize, pairing: Pairing, pairs: &mut [u32]) {
    let n = side * side;
    match pairing {
        Pairing::Channels => {
            for (cp, dst) in pairs[..channels.div_ceil(2) * n]
                .chunks_exact_mut(n)
                .enumerate()
            {
                let lo = &data[2 * cp * n..(2 * cp + 1) * n];
                if 2 * cp + 1 < channels {
                    let hi = &data[(2 * cp + 1) * n..(2 * cp + 2) * n];
                    for ((d, &a), &b) in dst.iter_mut().zip(lo).zip(hi) {
                        *d = u32::from(a) | u32::from(b) << 16;
                    }
                } else {
                    for (d, &a) in dst.iter_mut().zip(lo) {
                        *d = u32::from(a);
                    }
                }
            }
        }
        Pairing::Columns => {
            for (d, px) in pairs[..channels * n / 2]
                .iter_mut()
                .zip(data[..channels * n].chunks_exact(2))
            {
                *d = u32::from(px[0]) | u32::from(px[1]) << 16;
            }
        }
    }
}

/// The `side x side` window of an RGB image widened into `pairs` as `pairing` says, 0
/// outside the image: the first layer's input without CHW planes. Channel pairs are
/// `[2, side, side]` words (`R | G << 16`, then `B`); column pairs `[3, side, side / 2]`.
#[inline(always)]
fn window_to_pairs(window: &Window<'_>, pairing: Pairing, pairs: &mut [u32]) {
    let Window {
        pixels,
        width,
        height,
        x0,
        y0,
        side,
    } = *window;
    let (xa, xb) = valid_range(x0 as isize, side, 0, width as isize);
    let row = |y: usize| -> Option<&[u8]> {
        let iy = y0 as isize + y as isize;
        if iy < 0 || iy >= height as isize || xa == xb {
            return None;
        }
        let first = (iy as usize * width + (x0 as isize + xa as isize) as usize) * 3;
        Some(&pixels[first..first + (xb - xa) * 3])
    };
    // Channel `c` of window column `x` of a row read by `row` (0 outside the image).
    let at = |src: Option<&[u8]>, x: usize, c: usize| -> u32 {
        match src {
            Some(src) if (xa..xb).contains(&x) => u32::from(src[(x - xa) * 3 + c]),
            _ => 0,
        }
    };
    match pairing {
        Pairing::Channels => {
            let n = side * side;
            let (rg, b) = pairs[..2 * n].split_at_mut(n);
            for y in 0..side {
                let (rg, b) = (&mut rg[y * side..][..side], &mut b[y * side..][..side]);
                let src = row(y);
                match src {
                    Some(src) if xa == 0 && xb == side => {
                        for ((px, rg), b) in src.chunks_exact(3).zip(rg).zip(b) {
                            *rg = u32::from(px[0]) | u32::from(px[1]) << 16;
                            *b = u32::from(px[2]);
                        }
                    }
                    _ => {
                        for x in 0..side {
                            rg[x] = at(src, x, 0) | at(src, x, 1) << 16;
                            b[x] = at(src, x, 2);
                        }
                    }
                }
            }
        }
        Pairing::Columns => {
            let half = side / 2;
            let n = side * half;
            let (r, rest) = pairs[..3 * n].split_at_mut(n);
            let (g, b) = rest.split_at_mut(n);
            for y in 0..side {
                let dst = [
                    &mut r[y * half..][..half],
                    &mut g[y * half..][..half],
                    &mut b[y * half..][..half],
                ];
                let src = row(y);
                match src {
                    Some(src) if xa == 0 && xb == side => {
                        // Whole row inside: two pixels (6 bytes) per word of each channel.
                        let [r, g, b] = dst;
                        for (((px, r), g), b) in src.chunks_exact(6).zip(r).zip(g).zip(b) {
                            *r = u32::from(px[0]) | u32::from(px[3]) << 16;
                            *g = u32::from(px[1]) | u32::from(px[4]) << 16;
                            *b = u32::from(px[2]) | u32::from(px[5]) << 16;
                        }
                    }
                    _ => {
                        for (c, d) in dst.into_iter().enumerate() {
                            for (j, d) in d.iter_mut().enumerate() {
                                *d = at(src, 2 * j, c) | at(src, 2 * j + 1, c) << 16;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The packed tile without SIMD: `out[n][j] = sum over tap pairs t of the two products of
/// `w[t][j]` with the input pair at `bases[n] + offset(t)`. The default of
/// [`Kernels::packed_tile_q8`] and the tests' reference (integer: any order gives these bits).
#[inline(always)]
pub(crate) fn tile_ref<const NR: usize>(
    w: &[i16],
    x: &[u32],
    bases: [usize; NR],
    t: Taps,
) -> [[i32; LANES]; NR] {
    let mut out = [[0i32; LANES]; NR];
    let mut tap = 0;
    for c in 0..t.channels {
        for ky in 0..t.k {
            for kx in 0..t.k {
                let off = c * t.c_stride + ky * t.y_stride + kx;
                let wt = &w[tap * 2 * LANES..(tap + 1) * 2 * LANES];
                for n in 0..NR {
                    let v = x[bases[n] + off];
                    let (lo, hi) = (i32::from(v as u16 as i16), i32::from((v >> 16) as i16));
                    for j in 0..LANES {
                        out[n][j] += i32::from(wt[2 * j]) * lo + i32::from(wt[2 * j + 1]) * hi;
                    }
                }
                tap += 1;
            }
        }
    }
    out
}

/// Where output position `p` of an `os x os` output starts in the widened input: `row` words
/// per output row, `col` per output column.
#[derive(Clone, Copy)]
struct Grid {
    os: usize,
    row: usize,
    col: usize,
}

/// Every position of one 16-channel block (weights `w`, channels `o0..o0 + 16`) into the
/// `[C, os, os]` output, `epilogue(sums, p)` turning position `p`'s sums into its 16 outputs.
#[inline(always)]
fn block_tiles<K: Kernels>(
    w: &[i16],
    x: &[u32],
    taps: Taps,
    at: Grid,
    o0: usize,
    epilogue: impl Fn(&[i32; LANES], usize) -> [u8; LANES],
    out: &mut [u8],
) {
    let plane = at.os * at.os;
    let base = |p: usize| (p / at.os) * at.row + (p % at.os) * at.col;
    let mut p = 0;
    while p < plane {
        let m = NR.min(plane - p);
        // The rest in one narrower tile, not one pass over the weights per position (layer4's
        // 9 positions: two passes, not four); integer sums do not depend on the tile.
        match m {
            NR => tile::<K, NR>(w, x, taps, base, p, o0, plane, &epilogue, out),
            1 => tile::<K, 1>(w, x, taps, base, p, o0, plane, &epilogue, out),
            2 => tile::<K, 2>(w, x, taps, base, p, o0, plane, &epilogue, out),
            3 => tile::<K, 3>(w, x, taps, base, p, o0, plane, &epilogue, out),
            4 => tile::<K, 4>(w, x, taps, base, p, o0, plane, &epilogue, out),
            _ => tile::<K, 5>(w, x, taps, base, p, o0, plane, &epilogue, out),
        }
        p += m;
    }
}

/// The `N` positions from `p` of one block: summed, then through `epilogue` into `out`.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn tile<K: Kernels, const N: usize>(
    w: &[i16],
    x: &[u32],
    taps: Taps,
    base: impl Fn(usize) -> usize,
    p: usize,
    o0: usize,
    plane: usize,
    epilogue: &impl Fn(&[i32; LANES], usize) -> [u8; LANES],
    out: &mut [u8],
) {
    let bases: [usize; N] = core::array::from_fn(|i| base(p + i));
    let r = K::packed_tile_q8::<N>(w, x, bases, taps);
    for (i, acc) in r.iter().enumerate() {
        let q = epilogue(acc, p + i);
        for (j, &v) in q.iter().enumerate() {
            out[(o0 + j) * plane + p + i] = v;
        }
    }
}

/// Positions per tile (12 accumulators of AVX2's 16 registers, 2 weight vectors, the
/// broadcast pair and one product).
const NR: usize = 6;

multiversion! { K =>
    /// `out = epilogue(conv(input, w) + b)` from `packed` (`pack`ed weights) on `u8` planes or
    /// an RGB window, if this path packs, the epilogue is `Relu` or `AddRelu` (`Signed` has no
    /// lanes here), and `packed` and `pairs` (the widened input's scratch) fit; returns whether
    /// it ran (else `nn::q8::conv` must). A padded layer reads planes only.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn conv(
        layer: &ConvLayer,
        input: &Input<'_>,
        packed: &[i16],
        b: &[u8],
        rq: &[u8],
        epilogue: Epilogue<'_>,
        pairs: &mut [u32],
        out: &mut [u8],
    ) -> bool {
        let (side, p) = (input.side(), layer.padding);
        let g = grid(layer, side);
        let pairing = Pairing::of(layer, g);
        let words = pairing.words(layer, g);
        if !K::PACKED_CONV
            || !packs(layer, side)
            || matches!(epilogue, Epilogue::Signed)
            || packed.len() != packed_len(layer, side)
            || pairs.len() < words
        {
            return false;
        }
        match *input {
            Input::Chw { data, .. } if data.len() >= layer.in_channels * side * side => {
                if p == 0 {
                    to_pairs(data, layer.in_channels, side, pairing, pairs)
                } else {
                    to_padded_pairs(data, layer.in_channels, side, p, pairs)
                }
            }
            Input::Hwc(window) if layer.in_channels == 3 && p == 0 => {
                window_to_pairs(&window, pairing, pairs)
            }
            _ => return false,
        }
        let x = &pairs[..words];
        let (os, s) = (layer.out_size(side), layer.stride);
        let plane = os * os;
        let taps = pairing.taps(layer, g);
        // An output's first word: column pairs hold two pixels a word (the stride is even).
        let x_step = match pairing {
            Pairing::Channels => s,
            Pairing::Columns => s / 2,
        };
        let at = Grid { os, row: s * taps.y_stride, col: x_step };
        for (block, w) in packed.chunks_exact(taps.len() * 2 * LANES).enumerate() {
            let o0 = block * LANES;
            match epilogue {
                Epilogue::AddRelu(skip) => {
                    let lanes = AddLanes::<LANES>::new(b, rq, |j| o0 + j);
                    let shortcut = |at: usize| match skip {
                        Skip::U8(v) => i32::from(v[at]),
                        Skip::I8(v) => i32::from(v[at] as i8),
                    };
                    let add = |acc: &[i32; LANES], q: usize| {
                        let s = core::array::from_fn(|j| shortcut((o0 + j) * plane + q));
                        lanes.add_relu(acc, &s)
                    };
                    block_tiles::<K>(w, x, taps, at, o0, add, out);
                }
                _ => {
                    let lanes = Lanes::<LANES>::new(b, rq, |j| o0 + j);
                    let relu = |acc: &[i32; LANES], _| lanes.requant_relu(acc);
                    block_tiles::<K>(w, x, taps, at, o0, relu, out);
                }
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::nn::input::fixture::TestImage;
    use crate::nn::q8::conv::conv2d_q8;
    use crate::rng::Rng;
    use std::vec;
    use std::vec::Vec;

    fn tiles<K: Kernels>() {
        let mut rng = Rng::seed(11);
        // 3 channel pairs of 9x9, 3x3 taps, bases of a stride-2 grid; extreme values included.
        let t = Taps {
            channels: 3,
            k: 3,
            cols: 3,
            c_stride: 81,
            y_stride: 9,
        };
        let x: Vec<u32> = (0..243)
            .map(|i| {
                if i % 7 == 0 {
                    255 | 255 << 16
                } else {
                    rng.below(256) | rng.below(256) << 16
                }
            })
            .collect();
        let w: Vec<i16> = (0..t.len() * 2 * LANES)
            .map(|i| {
                if i % 5 == 0 {
                    -128
                } else {
                    rng.below(256) as i16 - 128
                }
            })
            .collect();
        let bases = [0, 2, 4, 18, 20, 22];
        let tile = K::packed_tile_q8::<6>(&w, &x, bases, t);
        assert_eq!(tile, tile_ref::<6>(&w, &x, bases, t), "{}", K::PATH);
        for (n, &b) in bases.iter().enumerate() {
            assert_eq!(
                K::packed_tile_q8::<1>(&w, &x, [b], t)[0],
                tile[n],
                "{}",
                K::PATH
            );
        }
    }

    #[test]
    fn packed_q8_tiles_equal_the_reference_on_every_path() {
        crate::nn::kernel::suite_on_each_path!("packed q8 tile", tiles);
    }

    /// `layer` on `[in, side, side]` planes by `nn::q8::conv`'s im2col kernel (the reference).
    fn im2col(layer: &ConvLayer, x: &[u8], side: usize, w: &[i8], b: &[u8], rq: &[u8]) -> Vec<u8> {
        let os = layer.out_size(side);
        let mut out = vec![0u8; layer.out_channels * os * os];
        let mut patches = vec![0i16; os * os * layer.in_channels * layer.kernel * layer.kernel];
        let input = Input::Chw { data: x, side };
        let wb: &[u8] = bytemuck::cast_slice(w);
        conv2d_q8(
            layer,
            &input,
            wb,
            b,
            rq,
            Epilogue::Relu,
            &mut patches,
            &mut out,
        );
        out
    }

    /// A random `[in, side, side]` `u8` input of `layer`, its `i8` weights and `i32` bias bytes.
    fn random_layer(layer: &ConvLayer, side: usize, rng: &mut Rng) -> (Vec<u8>, Vec<i8>, Vec<u8>) {
        let x: Vec<u8> = (0..layer.in_channels * side * side)
            .map(|_| rng.below(256) as u8)
            .collect();
        let w: Vec<i8> = (0..layer.weight_len())
            .map(|_| (rng.below(256) as i32 - 128) as i8)
            .collect();
        let b: Vec<u8> = (0..layer.out_channels)
            .flat_map(|_| (rng.below(20000) as i32 - 10000).to_le_bytes())
            .collect();
        (x, w, b)
    }

    /// A layer through `conv` equals the im2col kernel bit for bit on every path that
    /// packs (odd and even channel counts, strides 1 and 4, tails of every width).
    fn layers<K: Kernels>() {
        let mut rng = Rng::seed(3);
        for (c_in, k, s, side, pairing) in [
            (3, 8, 4, 84, Pairing::Columns),
            (3, 4, 2, 20, Pairing::Columns),
            (32, 4, 2, 20, Pairing::Channels),
            (5, 3, 1, 11, Pairing::Channels),
            (5, 4, 2, 11, Pairing::Channels),
        ] {
            let layer = ConvLayer::new(c_in, 32, k, s);
            let (x, w, b) = random_layer(&layer, side, &mut rng);
            let rq: Vec<u8> = (0..32)
                .flat_map(|_| {
                    [
                        (1 << 20) + rng.below(1 << 20) as i32,
                        24 + rng.below(4) as i32,
                    ]
                })
                .flat_map(i32::to_le_bytes)
                .collect();
            let os = layer.out_size(side);
            assert_eq!(Pairing::of(&layer, side), pairing);
            let mut packed = vec![0i16; packed_len(&layer, side)];
            pack(&layer, side, &w, &mut packed);
            let mut pairs = vec![u32::MAX; pairing.words(&layer, side)];
            let mut got = vec![0u8; 32 * os * os];
            let input = Input::Chw { data: &x, side };
            let relu = Epilogue::Relu;
            let ran = conv(&layer, &input, &packed, &b, &rq, relu, &mut pairs, &mut got);
            assert_eq!(ran, K::PACKED_CONV, "{}", K::PATH);
            if !ran {
                continue;
            }
            let want = im2col(&layer, &x, side, &w, &b, &rq);
            assert_eq!(got, want, "{} layer {c_in}x{k}x{k}/{s}", K::PATH);
            assert!(want.iter().any(|&v| v > 0) && want.contains(&0));
        }
    }

    #[test]
    fn packed_q8_layers_equal_the_im2col_kernel() {
        crate::nn::kernel::suite_on_each_path!("packed q8 layer", layers);
    }

    /// Padded layers (ResNet-18's 7x7/2 pad-3 stem on 3 channels, its 3x3 pad-1 layers at
    /// strides 1 and 2) through `conv` equal the im2col kernel bit for bit with the ReLU and
    /// both residual epilogues (a `u8` block input and an `i8` projection as the shortcut);
    /// `Signed` is left to im2col.
    fn padded<K: Kernels>() {
        let mut rng = Rng::seed(17);
        for (c_in, c_out, k, s, p, side) in [
            (3, 16, 7, 2, 3, 20),
            (32, 32, 3, 1, 1, 9),
            (32, 16, 3, 2, 1, 11),
        ] {
            let layer = ConvLayer {
                in_channels: c_in,
                out_channels: c_out,
                kernel: k,
                stride: s,
                padding: p,
            };
            assert!(packs(&layer, side));
            let os = layer.out_size(side);
            let n = c_out * os * os;
            let (x, w, b) = random_layer(&layer, side, &mut rng);
            let rq2: Vec<u8> = (0..c_out)
                .flat_map(|_| [(1 << 20) + rng.below(1 << 20) as i32, 26])
                .flat_map(i32::to_le_bytes)
                .collect();
            let rq3: Vec<u8> = (0..c_out)
                .flat_map(|_| {
                    let m = (1 << 20) + rng.below(1 << 20) as i32;
                    [m, (1 << 28) + rng.below(1 << 20) as i32, 26]
                })
                .flat_map(i32::to_le_bytes)
                .collect();
            let skip: Vec<u8> = (0..n).map(|_| rng.below(256) as u8).collect();
            let mut packed = vec![0i16; packed_len(&layer, side)];
            pack(&layer, side, &w, &mut packed);
            let input = Input::Chw { data: &x, side };
            let wb: &[u8] = bytemuck::cast_slice(&w);
            for (epilogue, rq) in [
                (Epilogue::Relu, &rq2),
                (Epilogue::AddRelu(Skip::U8(&skip)), &rq3),
                (Epilogue::AddRelu(Skip::I8(&skip)), &rq3),
            ] {
                let mut pairs = vec![u32::MAX; c_in.div_ceil(2) * (side + 2 * p).pow(2)];
                let mut got = vec![0u8; n];
                let ran = conv(
                    &layer, &input, &packed, &b, rq, epilogue, &mut pairs, &mut got,
                );
                assert_eq!(ran, K::PACKED_CONV, "{}", K::PATH);
                if !ran {
                    return;
                }
                let mut patches = vec![0i16; os * os * c_in * k * k];
                let mut want = vec![0u8; n];
                conv2d_q8(
                    &layer,
                    &input,
                    wb,
                    &b,
                    rq,
                    epilogue,
                    &mut patches,
                    &mut want,
                );
                assert_eq!(
                    got,
                    want,
                    "{} {c_in}x{k}x{k}/{s} pad {p} {epilogue:?}",
                    K::PATH
                );
                assert!(want.iter().any(|&v| v > 0) && want.contains(&0));
            }
            // No lanes for the projections' `i8` outputs: im2col runs them.
            let (mut pairs, mut got) = (vec![0u32; 1 << 16], vec![0u8; n]);
            let signed = Epilogue::Signed;
            assert!(!conv(
                &layer, &input, &packed, &b, &rq2, signed, &mut pairs, &mut got
            ));
        }
    }

    #[test]
    fn padded_packed_q8_layers_equal_the_im2col_kernel_with_each_epilogue() {
        crate::nn::kernel::suite_on_each_path!("padded packed q8 layer", padded);
    }

    /// `window` as `[3, side, side]` planes by the textbook bounds test.
    fn planes_of(w: &Window<'_>) -> Vec<u8> {
        let mut chw = vec![0u8; 3 * w.side * w.side];
        for c in 0..3 {
            for y in 0..w.side {
                for x in 0..w.side {
                    let (ix, iy) = (x as i32 + w.x0, y as i32 + w.y0);
                    if ix >= 0 && iy >= 0 && (ix as usize) < w.width && (iy as usize) < w.height {
                        chw[(c * w.side + y) * w.side + x] =
                            w.pixels[(iy as usize * w.width + ix as usize) * 3 + c];
                    }
                }
            }
        }
        chw
    }

    /// The first layer from windows inside, across and beyond the edges of their image
    /// (widened straight to pairs, both pairings) equals the im2col kernel on their planes.
    fn window<K: Kernels>() {
        let mut rng = Rng::seed(9);
        let image = TestImage::random(&mut rng);
        let b: Vec<u8> = (0..16)
            .flat_map(|_| (rng.below(2000) as i32 - 1000).to_le_bytes())
            .collect();
        let rq: Vec<u8> = (0..16)
            .flat_map(|_| [1 << 20, 20])
            .flat_map(i32::to_le_bytes)
            .collect();
        for (x0, y0, side, k, pairing) in [
            (-3, -5, 17, 3, Pairing::Channels),
            (-3, -5, 16, 4, Pairing::Columns),
            (0, 0, 16, 4, Pairing::Columns),
            (2, 3, 17, 3, Pairing::Channels),
            (30, 20, 16, 4, Pairing::Columns),
            (-20, 0, 16, 4, Pairing::Columns),
        ] {
            let window = Window {
                x0,
                y0,
                side,
                ..image.window()
            };
            let layer = ConvLayer::new(3, 16, k, 2);
            assert_eq!(Pairing::of(&layer, side), pairing);
            let w: Vec<i8> = (0..layer.weight_len())
                .map(|_| (rng.below(256) as i32 - 128) as i8)
                .collect();
            let os = layer.out_size(side);
            let mut packed = vec![0i16; packed_len(&layer, side)];
            pack(&layer, side, &w, &mut packed);
            let mut pairs = vec![u32::MAX; pairing.words(&layer, side)];
            let mut got = vec![0u8; 16 * os * os];
            let input = Input::Hwc(window);
            if !conv(
                &layer,
                &input,
                &packed,
                &b,
                &rq,
                Epilogue::Relu,
                &mut pairs,
                &mut got,
            ) {
                assert!(!K::PACKED_CONV, "{}", K::PATH);
                return;
            }
            let want = im2col(&layer, &planes_of(&window), side, &w, &b, &rq);
            assert_eq!(got, want, "{} window ({x0}, {y0}) side {side}", K::PATH);
            assert!(want.iter().any(|&v| v > 0) && want.contains(&0));
        }
    }

    #[test]
    fn packed_q8_first_layer_reads_a_window_like_its_planes() {
        crate::nn::kernel::suite_on_each_path!("packed q8 window", window);
    }
}
