//! Convolution + bias + ReLU + requantization to `u8`, by bands of im2col patches (as the f32
//! kernel): the patches of as many output positions as the scratch holds are gathered as `u8`
//! (`[positions, in * k * k]`, each patch in the weight's `[in, kh, kw]` order), and the band is
//! computed in register tiles of `MR` channels x `NR` positions ([`dot_u8_tile`]) that read the
//! file's `i8` weight rows and the patches as they are. The first layer reads the raw pixels
//! (scale 1/255).

use super::{AddLanes, Lanes, as_i8, i32_at, requant, requant_row, round_shift};
use crate::nn::kernel::{Kernels, multiversion};

/// Output channels per tile.
pub(crate) const MR: usize = 4;
/// Positions per tile.
const NR: usize = 4;
use crate::model::ConvLayer;
use crate::nn::input::{self, Window, valid_range};

/// The input of a q8 convolution: `u8` planes, or a window of a `u8` image read as it is
/// ([`input::Input`]).
pub(crate) type Input<'a> = input::Input<'a, u8>;

/// The `side x side` window of an HWC image as `[3, side, side]` planes in `planes` (0 outside
/// the image), so that a convolution gathers contiguous rows.
pub(crate) fn window_to_chw(window: &Window<'_>, planes: &mut [u8]) {
    let Window {
        pixels,
        width,
        height,
        x0,
        y0,
        side,
    } = *window;
    let planes = &mut planes[..3 * side * side];
    planes.fill(0);
    let (xa, xb) = valid_range(x0 as isize, side, 0, width as isize);
    for y in 0..side {
        let iy = y0 as isize + y as isize;
        if iy < 0 || iy >= height as isize || xa == xb {
            continue;
        }
        let first = (iy as usize * width + (x0 as isize + xa as isize) as usize) * 3;
        let src = &pixels[first..first + (xb - xa) * 3];
        let row = |c: usize| (c * side + y) * side;
        let (r, rest) = planes[row(0) + xa..].split_at_mut(xb - xa);
        let (g, rest) = rest[row(1) - row(0) - (xb - xa)..].split_at_mut(xb - xa);
        let b = &mut rest[row(2) - row(1) - (xb - xa)..][..xb - xa];
        // One pass over the pixels, whole RGB triples (vectorizes as shuffles).
        for (j, px) in src.chunks_exact(3).enumerate() {
            r[j] = px[0];
            g[j] = px[1];
            b[j] = px[2];
        }
    }
}

/// A patch wholly inside `[channels, side, side]` planes: kernel `K`, top-left `(ix0, iy0)`.
#[inline(always)]
fn chw_interior<const K: usize>(
    patch: &mut [u8],
    data: &[u8],
    side: usize,
    iy0: usize,
    ix0: usize,
) {
    for (c, pc) in patch.chunks_exact_mut(K * K).enumerate() {
        let base = (c * side + iy0) * side + ix0;
        for (ky, d) in pc.chunks_exact_mut(K).enumerate() {
            let at = base + ky * side;
            let s: &[u8; K] = data[at..at + K].try_into().unwrap();
            let d: &mut [u8; K] = d.try_into().unwrap();
            *d = *s;
        }
    }
}

/// [`chw_interior`] for any kernel size.
#[inline(always)]
fn chw_interior_any(patch: &mut [u8], data: &[u8], side: usize, k: usize, iy0: usize, ix0: usize) {
    for (c, pc) in patch.chunks_exact_mut(k * k).enumerate() {
        let base = (c * side + iy0) * side + ix0;
        for (ky, d) in pc.chunks_exact_mut(k).enumerate() {
            let at = base + ky * side;
            d.copy_from_slice(&data[at..at + k]);
        }
    }
}

/// The patches of the output positions `p0..p0 + patches.len() / kk` (row-major over the
/// `os x os` output) into `patches` (inlined into each path's copy of the layer).
#[inline(always)]
fn fill_patches(layer: &ConvLayer, input: &Input<'_>, os: usize, p0: usize, patches: &mut [u8]) {
    let (k, s, p) = (layer.kernel, layer.stride as isize, layer.padding as isize);
    let kk = layer.in_channels * k * k;
    for (i, patch) in patches.chunks_exact_mut(kk).enumerate() {
        let (oy, ox) = ((p0 + i) / os, (p0 + i) % os);
        let iy0 = oy as isize * s - p;
        let ix0 = ox as isize * s - p;
        match *input {
            Input::Chw { data, side } => {
                let (xa, xb) = valid_range(ix0, k, 0, side as isize);
                let (ya, yb) = valid_range(iy0, k, 0, side as isize);
                let inside = xa == 0 && xb == k;
                if inside && ya == 0 && yb == k {
                    // The common case (every patch of an unpadded layer): one fixed-size copy
                    // per kernel row (a copy of runtime length would call `memcpy`).
                    let (iy0, ix0) = (iy0 as usize, ix0 as usize);
                    match k {
                        8 => chw_interior::<8>(patch, data, side, iy0, ix0),
                        4 => chw_interior::<4>(patch, data, side, iy0, ix0),
                        3 => chw_interior::<3>(patch, data, side, iy0, ix0),
                        _ => chw_interior_any(patch, data, side, k, iy0, ix0),
                    }
                    continue;
                }
                for c in 0..layer.in_channels {
                    for ky in 0..k {
                        let dst = &mut patch[(c * k + ky) * k..(c * k + ky + 1) * k];
                        if ky < ya || ky >= yb || xa == xb {
                            dst.fill(0);
                            continue;
                        }
                        let iy = (iy0 + ky as isize) as usize;
                        let row = &data[(c * side + iy) * side..(c * side + iy + 1) * side];
                        if inside {
                            let x = ix0 as usize;
                            dst.copy_from_slice(&row[x..x + k]);
                        } else {
                            for (j, d) in dst.iter_mut().enumerate() {
                                let ix = ix0 + j as isize;
                                *d = if j >= xa && j < xb {
                                    row[ix as usize]
                                } else {
                                    0
                                };
                            }
                        }
                    }
                }
            }
            Input::Hwc(window) => {
                window.fill_patch(patch, layer.in_channels, (ix0, iy0), k, |v| v);
            }
        }
    }
}

/// What follows a q8 convolution's accumulation (formats in [`crate::weights::q8`]).
#[derive(Clone, Copy, Debug)]
pub(crate) enum Epilogue<'a> {
    /// `clamp(requant(acc + b), 0, 255)`: ReLU, `u8` out (`rq` `[o, 2]`).
    Relu,
    /// `clamp(requant(acc + b), -127, 127)`: `i8` out, stored as its bits (`rq` `[o, 2]`).
    Signed,
    /// The residual add and ReLU, in one rounding (`rq` `[o, 3]`):
    /// `clamp(round((sat32(acc + b) * M + skip * M_s) / 2^shift), 0, 255)`, `skip` the
    /// shortcut at the same output index.
    AddRelu(Skip<'a>),
}

/// A residual shortcut: `[out_channels, out_side, out_side]`.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Skip<'a> {
    /// The block input (`u8`).
    U8(&'a [u8]),
    /// A projection's output (`i8`, stored as bits in `u8`).
    I8(&'a [u8]),
}

impl Epilogue<'_> {
    /// The output at index `at` of channel `o` from its accumulator `acc` (bias not added).
    #[inline(always)]
    fn apply(&self, acc: i32, o: usize, at: usize, b: &[u8], rq: &[u8]) -> u8 {
        let a = acc as i64 + i32_at(b, o) as i64;
        match *self {
            Epilogue::Relu => {
                let (m, sh) = requant_row(rq, o);
                requant(a, m, sh).clamp(0, 255) as u8
            }
            Epilogue::Signed => {
                let (m, sh) = requant_row(rq, o);
                requant(a, m, sh).clamp(-127, 127) as i8 as u8
            }
            Epilogue::AddRelu(skip) => {
                let (m, ms, sh) = (
                    i32_at(rq, 3 * o),
                    i32_at(rq, 3 * o + 1),
                    i32_at(rq, 3 * o + 2),
                );
                let s = match skip {
                    Skip::U8(v) => v[at] as i64,
                    Skip::I8(v) => v[at] as i8 as i64,
                };
                let a = a.clamp(i32::MIN as i64, i32::MAX as i64);
                round_shift(a * m as i64 + s * ms as i64, sh as u32).clamp(0, 255) as u8
            }
        }
    }
}

/// `out = clamp(requant(conv(input, w) + b), 0, 255)` (`[out_channels, out_side, out_side]`);
/// `w` I8 `[o, in, k, k]`, `b` I32 `[o]`, `rq` I32 `[o, 2]` as file bytes; `patches` holds at
/// least `out_side * in * k * k` values (scratch, read as twice as many bytes: a band of two
/// output rows). `_wide` is not read: the `u8` tiles need no widened weights (it stays in the
/// signature and the workspace layout for the callers).
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv2d_relu_q8(
    layer: &ConvLayer,
    input: &Input<'_>,
    w: &[u8],
    b: &[u8],
    rq: &[u8],
    _wide: &mut [i16],
    patches: &mut [i16],
    out: &mut [u8],
) {
    conv2d_q8(layer, input, w, b, rq, Epilogue::Relu, patches, out);
}

multiversion! { K =>
    /// [`conv2d_relu_q8`] with any [`Epilogue`] (`rq` `[o, 3]` for [`Epilogue::AddRelu`]).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn conv2d_q8(
        layer: &ConvLayer,
        input: &Input<'_>,
        w: &[u8],
        b: &[u8],
        rq: &[u8],
        epilogue: Epilogue<'_>,
        patches: &mut [i16],
        out: &mut [u8],
    ) {
        let os = layer.out_size(input.side());
        let kk = layer.in_channels * layer.kernel * layer.kernel;
        let oc = layer.out_channels;
        let w = as_i8(w);
        let patches: &mut [u8] = bytemuck::cast_slice_mut(patches);
        // Positions per band: as many as the scratch holds, at least one output row.
        let band = (patches.len() / kk.max(1)).min(os * os);
        assert!(os == 0 || band > 0, "patch scratch smaller than one patch");
        let mut p0 = 0;
        while p0 < os * os {
            let n = band.min(os * os - p0);
            let patches = &mut patches[..n * kk];
            fill_patches(layer, input, os, p0, patches);
            let rows = Band {
                w,
                b,
                rq,
                kk,
                patches,
                plane: os * os,
                p0,
                epilogue,
            };
            let mut o = 0;
            while o + MR <= oc {
                rows.run::<K, MR>(o, out);
                o += MR;
            }
            while o < oc {
                rows.run::<K, 1>(o, out);
                o += 1;
            }
            p0 += n;
        }
    }
}

/// One band of output positions: their patches.
struct Band<'a> {
    w: &'a [i8],
    b: &'a [u8],
    rq: &'a [u8],
    kk: usize,
    patches: &'a [u8],
    /// Positions per output channel.
    plane: usize,
    /// The band's first position.
    p0: usize,
    epilogue: Epilogue<'a>,
}

impl Band<'_> {
    /// Channels `o0..o0 + M` at every position of the band, `NR` positions per tile, each tile's
    /// sums requantized in lanes: `Relu` by [`Lanes`], the residual add by [`AddLanes`] (done per
    /// output it took a tenth of a `paper` q8 decision), the projections' `Signed` (three 1x1
    /// layers) per output by [`Epilogue::apply`], as every output of the last positions.
    #[inline(always)]
    fn run<K: Kernels, const M: usize>(&self, o0: usize, out: &mut [u8]) {
        let (b, rq, plane, p0) = (self.b, self.rq, self.plane, self.p0);
        // The output index of lane `k` (channel `o0 + k / NR`) of the tile at band position `i`.
        let at = |i: usize, k: usize| (o0 + k / NR) * plane + p0 + i + k % NR;
        let one =
            |m: usize, i: usize, acc: i32| self.epilogue.apply(acc, o0 + m, at(i, m * NR), b, rq);
        match self.epilogue {
            Epilogue::Relu => {
                let lanes = Lanes::<LANES>::new(b, rq, |k| o0 + k / NR);
                let whole = |acc: &[i32; LANES], _| lanes.requant_relu(acc);
                self.tiles::<K, M>(o0, out, whole, |m, _, acc| lanes.one(m * NR, acc));
            }
            Epilogue::AddRelu(skip) => {
                let lanes = AddLanes::<LANES>::new(b, rq, |k| o0 + k / NR);
                let shortcut = |at: usize| match skip {
                    Skip::U8(v) => i32::from(v[at]),
                    Skip::I8(v) => i32::from(v[at] as i8),
                };
                // Lanes of rows past `M` are not outputs (their shortcut index may not exist).
                let whole = |acc: &[i32; LANES], i: usize| {
                    let s =
                        core::array::from_fn(|k| if k < M * NR { shortcut(at(i, k)) } else { 0 });
                    lanes.add_relu(acc, &s)
                };
                self.tiles::<K, M>(o0, out, whole, &one);
            }
            Epilogue::Signed => {
                let whole = |acc: &[i32; LANES], i: usize| {
                    core::array::from_fn(|k| {
                        if k < M * NR {
                            one(k / NR, i + k % NR, acc[k])
                        } else {
                            0
                        }
                    })
                };
                self.tiles::<K, M>(o0, out, whole, &one);
            }
        }
    }

    /// The tiles of channels `o0..o0 + M`: `whole(sums, i)` gives the outputs of the `NR`
    /// positions from band position `i` (lane `m * NR + j`: channel `o0 + m`, position `i + j`;
    /// lanes of rows past `M` are ignored), `one(m, i, sum)` one output of the last positions.
    #[inline(always)]
    fn tiles<K: Kernels, const M: usize>(
        &self,
        o0: usize,
        out: &mut [u8],
        whole: impl Fn(&[i32; LANES], usize) -> [u8; LANES],
        one: impl Fn(usize, usize, i32) -> u8,
    ) {
        let kk = self.kk;
        let n = self.patches.len() / kk;
        let w: [&[i8]; M] = core::array::from_fn(|m| &self.w[(o0 + m) * kk..(o0 + m + 1) * kk]);
        let patch = |i: usize| &self.patches[i * kk..(i + 1) * kk];
        let mut i = 0;
        while i + NR <= n {
            let t = K::dot_u8_tile::<M, NR>(w, core::array::from_fn(|j| patch(i + j)));
            let mut acc = [0i32; LANES];
            for (m, r) in t.iter().enumerate() {
                acc[m * NR..(m + 1) * NR].copy_from_slice(r);
            }
            let q = whole(&acc, i);
            for m in 0..M {
                let at = (o0 + m) * self.plane + self.p0 + i;
                out[at..at + NR].copy_from_slice(&q[m * NR..(m + 1) * NR]);
            }
            i += NR;
        }
        while i < n {
            let t = K::dot_u8_tile::<M, 1>(w, [patch(i)]);
            for (m, r) in t.iter().enumerate() {
                out[(o0 + m) * self.plane + self.p0 + i] = one(m, i, r[0]);
            }
            i += 1;
        }
    }
}

/// Lanes of one tile.
const LANES: usize = MR * NR;

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::nn::input::fixture::TestImage;
    use crate::rng::Rng;
    use std::vec;
    use std::vec::Vec;

    /// The textbook integer loop.
    fn conv_ref(
        l: &ConvLayer,
        x: &[u8],
        side: usize,
        w: &[i8],
        b: &[i32],
        rq: &[(i32, u32)],
    ) -> Vec<u8> {
        let os = l.out_size(side);
        let mut out = vec![0u8; l.out_channels * os * os];
        for o in 0..l.out_channels {
            for oy in 0..os {
                for ox in 0..os {
                    let mut s = 0i64;
                    for c in 0..l.in_channels {
                        for ky in 0..l.kernel {
                            for kx in 0..l.kernel {
                                let iy = (oy * l.stride + ky) as isize - l.padding as isize;
                                let ix = (ox * l.stride + kx) as isize - l.padding as isize;
                                if iy < 0 || ix < 0 || iy >= side as isize || ix >= side as isize {
                                    continue;
                                }
                                let wi = ((o * l.in_channels + c) * l.kernel + ky) * l.kernel + kx;
                                s += w[wi] as i64
                                    * x[(c * side + iy as usize) * side + ix as usize] as i64;
                            }
                        }
                    }
                    let v = requant(s + b[o] as i64, rq[o].0, rq[o].1);
                    out[(o * os + oy) * os + ox] = v.clamp(0, 255) as u8;
                }
            }
        }
        out
    }

    #[test]
    fn lane_requantization_equals_requant_then_clamp() {
        let mut rng = Rng::seed(5);
        let edges = [
            i32::MIN,
            i32::MIN + 1,
            -1,
            0,
            1,
            255,
            65535,
            i32::MAX - 1,
            i32::MAX,
        ];
        let b: Vec<u8> = [i32::MAX, i32::MIN, -7, 0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let rq: Vec<u8> = [(0, 1), (i32::MAX, 62), (1 << 30, 31), (12345, 20)]
            .iter()
            .flat_map(|&(m, s): &(i32, i32)| [m.to_le_bytes(), s.to_le_bytes()])
            .flatten()
            .collect();
        let band = Band {
            w: &[],
            b: &b,
            rq: &rq,
            kk: 1,
            patches: &[],
            plane: 0,
            p0: 0,
            epilogue: Epilogue::Relu,
        };
        let lanes = Lanes::<LANES>::new(band.b, band.rq, |k| k / NR);
        for round in 0..200 {
            let acc: [i32; LANES] = core::array::from_fn(|k| {
                if round < edges.len() {
                    edges[(round + k) % edges.len()]
                } else {
                    rng.next_u64() as i32 >> (k % 24)
                }
            });
            let got = lanes.requant_relu(&acc);
            for k in 0..LANES {
                let (m, s) = requant_row(&rq, k / NR);
                let want = requant(acc[k] as i64 + i32_at(&b, k / NR) as i64, m, s).clamp(0, 255);
                assert_eq!(got[k] as i64, want, "lane {k}, acc {}", acc[k]);
                assert_eq!(lanes.one(k, acc[k]), got[k]);
            }
        }
    }

    #[test]
    fn residual_lanes_equal_the_per_output_epilogue() {
        let mut rng = Rng::seed(6);
        let edges = [i32::MIN, -1, 0, 1, 255, 65535, i32::MAX];
        let b: Vec<u8> = [i32::MAX, i32::MIN, -7, 0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let rq: Vec<u8> = [
            (0, 0, 1),
            (i32::MAX, i32::MAX, 62),
            (1 << 30, 3 << 28, 31),
            (12345, 999, 20),
        ]
        .iter()
        .flat_map(|&(m, ms, s): &(i32, i32, i32)| [m, ms, s])
        .flat_map(|v| v.to_le_bytes())
        .collect();
        let lanes = AddLanes::<LANES>::new(&b, &rq, |k| k / NR);
        for round in 0..300 {
            let acc: [i32; LANES] = core::array::from_fn(|k| {
                if round < edges.len() {
                    edges[(round + k) % edges.len()]
                } else {
                    rng.next_u64() as i32 >> (k % 24)
                }
            });
            let u8_skip: Vec<u8> = (0..LANES).map(|_| rng.below(256) as u8).collect();
            let i8_skip: Vec<u8> = (0..LANES)
                .map(|k| [0x80, 0x7F, 0, rng.below(256) as u8][k % 4])
                .collect();
            for (skip, widened) in [
                (
                    Skip::U8(&u8_skip),
                    u8_skip.iter().map(|&v| v as i32).collect::<Vec<_>>(),
                ),
                (
                    Skip::I8(&i8_skip),
                    i8_skip.iter().map(|&v| v as i8 as i32).collect(),
                ),
            ] {
                let got = lanes.add_relu(&acc, &widened.try_into().unwrap());
                for k in 0..LANES {
                    let want = Epilogue::AddRelu(skip).apply(acc[k], k / NR, k, &b, &rq);
                    assert_eq!(got[k], want, "lane {k}, acc {}", acc[k]);
                }
            }
        }
    }

    #[test]
    fn conv_equals_the_integer_reference_with_padding_and_from_a_scene_window() {
        crate::nn::kernel::for_each_path("q8 conv", |_| conv_equals_the_integer_reference());
    }

    fn conv_equals_the_integer_reference() {
        let mut rng = Rng::seed(12);
        let layer = ConvLayer {
            in_channels: 3,
            out_channels: 6,
            kernel: 4,
            stride: 2,
            padding: 1,
        };
        let image = TestImage::random(&mut rng);
        let window = image.window();
        let side = window.side;
        let chw = image.planes();
        let w: Vec<i8> = (0..layer.weight_len())
            .map(|_| (rng.below(255) as i32 - 127) as i8)
            .collect();
        let b: Vec<i32> = (0..6).map(|_| rng.below(20000) as i32 - 10000).collect();
        let rq: Vec<(i32, u32)> = (0..6).map(|o| ((1 << 30) + o * 12345, 38)).collect();
        let wb: Vec<u8> = w.iter().map(|&v| v as u8).collect();
        let bb: Vec<u8> = b.iter().flat_map(|v| v.to_le_bytes()).collect();
        let rb: Vec<u8> = rq
            .iter()
            .flat_map(|&(m, s)| [m.to_le_bytes(), (s as i32).to_le_bytes()])
            .flatten()
            .collect();
        let expected = conv_ref(&layer, &chw, side, &w, &b, &rq);
        assert!(
            expected.iter().any(|&v| v > 0 && v < 255),
            "a test that exercises the range"
        );
        let os = layer.out_size(side);
        let mut wide = vec![0x5A5Ai16; 6 * 48];
        let mut planes = vec![7u8; 3 * side * side];
        window_to_chw(&window, &mut planes);
        assert_eq!(planes, chw);
        // The layout's scratch (bands of two output rows), and bands that end mid-row.
        for scratch in [os * 48, os * 48 + 100] {
            let mut patches = vec![0x5A5Ai16; scratch];
            for input in [Input::Chw { data: &chw, side }, Input::Hwc(window)] {
                let mut out = vec![0x55u8; expected.len()];
                conv2d_relu_q8(
                    &layer,
                    &input,
                    &wb,
                    &bb,
                    &rb,
                    &mut wide,
                    &mut patches,
                    &mut out,
                );
                assert_eq!(out, expected);
            }
        }
    }
}
