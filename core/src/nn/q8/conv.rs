//! Convolution + bias + ReLU + requantization to `u8`, by rows of im2col patches (as the f32
//! kernel): the patches of one output row are gathered widened to `i16` (`[out_side, in * k *
//! k]`, each patch in the weight's `[in, kh, kw]` order), and the row is computed in register
//! tiles of `MR` channels x `NR` positions ([`dot_tile`]), each block's `i8` weights widened to
//! `i16` first. The first layer reads the raw pixels (scale 1/255) of the HWC image.

use super::dot::dot_tile;
use super::{as_i8, i32_at, requant, requant_row};

/// Output channels per tile.
pub(crate) const MR: usize = 4;
/// Positions per tile.
const NR: usize = 2;
use crate::model::ConvLayer;

/// The input of a q8 convolution: one `side x side` image of `u8` values.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Input<'a> {
    /// `[channels, side, side]`.
    Chw {
        /// The planes.
        data: &'a [u8],
        /// Side in pixels.
        side: usize,
    },
    /// A `side x side` window of an HWC `u8` image of `width x height` pixels: window pixel
    /// `(x, y)` is image pixel `(x0 + x, y0 + y)`, 0 outside the image.
    Hwc {
        /// RGB bytes, row-major.
        pixels: &'a [u8],
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
        /// Window origin, image x.
        x0: i32,
        /// Window origin, image y.
        y0: i32,
        /// Window side.
        side: usize,
    },
}

impl Input<'_> {
    fn side(&self) -> usize {
        match *self {
            Input::Chw { side, .. } | Input::Hwc { side, .. } => side,
        }
    }
}

/// The `side x side` window of an HWC image (`Input::Hwc`) as `[3, side, side]` planes in
/// `planes` (0 outside the image), so that a convolution gathers contiguous rows.
pub(crate) fn window_to_chw(input: &Input<'_>, planes: &mut [u8]) {
    let Input::Hwc {
        pixels,
        width,
        height,
        x0,
        y0,
        side,
    } = *input
    else {
        return;
    };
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
        for c in 0..3 {
            let dst = &mut planes[(c * side + y) * side + xa..(c * side + y) * side + xb];
            for (d, px) in dst.iter_mut().zip(src[c..].iter().step_by(3)) {
                *d = *px;
            }
        }
    }
}

/// `dst[i] = src[i]` widened, in fixed chunks of 4 (kernel rows are short: a loop of runtime
/// length would run in the scalar tail of a wide vector loop).
#[inline(always)]
fn widen(src: &[u8], dst: &mut [i16]) {
    let mut d = dst.chunks_exact_mut(4);
    let mut s = src.chunks_exact(4);
    for (dc, sc) in (&mut d).zip(&mut s) {
        for j in 0..4 {
            dc[j] = sc[j] as i16;
        }
    }
    for (dv, &sv) in d.into_remainder().iter_mut().zip(s.remainder()) {
        *dv = sv as i16;
    }
}

/// `dst[i] = src[i]` sign-extended, in fixed chunks of 16.
#[inline(always)]
fn widen_i8(src: &[i8], dst: &mut [i16]) {
    let mut d = dst.chunks_exact_mut(16);
    let mut s = src.chunks_exact(16);
    for (dc, sc) in (&mut d).zip(&mut s) {
        for j in 0..16 {
            dc[j] = sc[j] as i16;
        }
    }
    for (dv, &sv) in d.into_remainder().iter_mut().zip(s.remainder()) {
        *dv = sv as i16;
    }
}

/// The `k` offsets `a..b` of a patch starting at `start` that land in `lo..hi`.
#[inline]
fn valid_range(start: isize, k: usize, lo: isize, hi: isize) -> (usize, usize) {
    let a = (lo - start).clamp(0, k as isize) as usize;
    let b = (hi - start).clamp(a as isize, k as isize) as usize;
    (a, b)
}

fn fill_patches(layer: &ConvLayer, input: &Input<'_>, oy: usize, os: usize, patches: &mut [i16]) {
    let (k, s, p) = (layer.kernel, layer.stride as isize, layer.padding as isize);
    let kk = layer.in_channels * k * k;
    let iy0 = oy as isize * s - p;
    for ox in 0..os {
        let patch = &mut patches[ox * kk..(ox + 1) * kk];
        let ix0 = ox as isize * s - p;
        match *input {
            Input::Chw { data, side } => {
                let (xa, xb) = valid_range(ix0, k, 0, side as isize);
                let (ya, yb) = valid_range(iy0, k, 0, side as isize);
                let inside = xa == 0 && xb == k;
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
                            // The common case: the whole kernel row is inside the image.
                            let x = ix0 as usize;
                            widen(&row[x..x + k], dst);
                        } else {
                            for (j, d) in dst.iter_mut().enumerate() {
                                let ix = ix0 + j as isize;
                                *d = if j >= xa && j < xb {
                                    row[ix as usize] as i16
                                } else {
                                    0
                                };
                            }
                        }
                    }
                }
            }
            Input::Hwc {
                pixels,
                width,
                height,
                x0,
                y0,
                side,
            } => {
                let (wx0, wy0) = (x0 as isize, y0 as isize);
                let x_hi = (side as isize).min(width as isize - wx0);
                let y_hi = (side as isize).min(height as isize - wy0);
                let (xa, xb) = valid_range(ix0, k, (-wx0).max(0), x_hi);
                let (ya, yb) = valid_range(iy0, k, (-wy0).max(0), y_hi);
                for c in 0..layer.in_channels {
                    for ky in 0..k {
                        let dst = &mut patch[(c * k + ky) * k..(c * k + ky + 1) * k];
                        if ky < ya || ky >= yb || xa == xb {
                            dst.fill(0);
                            continue;
                        }
                        let y = (wy0 + iy0 + ky as isize) as usize;
                        let x = (wx0 + ix0 + xa as isize) as usize;
                        let first = (y * width + x) * 3 + c;
                        dst[..xa].fill(0);
                        for (d, px) in dst[xa..xb]
                            .iter_mut()
                            .zip(pixels[first..].iter().step_by(3))
                        {
                            *d = *px as i16;
                        }
                        dst[xb..].fill(0);
                    }
                }
            }
        }
    }
}

/// `out = clamp(requant(conv(input, w) + b), 0, 255)` (`[out_channels, out_side, out_side]`);
/// `w` I8 `[o, in, k, k]`, `b` I32 `[o]`, `rq` I32 `[o, 2]` as file bytes; `wide` holds at least
/// `MR * in * k * k` and `patches` `out_side * in * k * k` values (scratch).
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv2d_relu_q8(
    layer: &ConvLayer,
    input: &Input<'_>,
    w: &[u8],
    b: &[u8],
    rq: &[u8],
    wide: &mut [i16],
    patches: &mut [i16],
    out: &mut [u8],
) {
    let os = layer.out_size(input.side());
    let kk = layer.in_channels * layer.kernel * layer.kernel;
    let oc = layer.out_channels;
    let w = as_i8(w);
    let patches = &mut patches[..os * kk];
    for oy in 0..os {
        fill_patches(layer, input, oy, os, patches);
        let rows = Rows {
            b,
            rq,
            kk,
            patches,
            os,
            oy,
        };
        let mut o = 0;
        while o < oc {
            let m = if o + MR <= oc { MR } else { 1 };
            // This block's weights, widened (a few percent of the block's multiply-adds).
            widen_i8(&w[o * kk..(o + m) * kk], &mut wide[..m * kk]);
            if m == MR {
                rows.run::<MR>(&wide[..MR * kk], o, out);
            } else {
                rows.run::<1>(&wide[..kk], o, out);
            }
            o += m;
        }
    }
}

/// One output row: the patches of its `os` positions.
struct Rows<'a> {
    b: &'a [u8],
    rq: &'a [u8],
    kk: usize,
    patches: &'a [i16],
    os: usize,
    oy: usize,
}

impl Rows<'_> {
    /// Channels `o0..o0 + M` (weights `wide`, `[M, kk]`) at every position of the row, `NR`
    /// positions per tile.
    #[inline(always)]
    fn run<const M: usize>(&self, wide: &[i16], o0: usize, out: &mut [u8]) {
        let (kk, os) = (self.kk, self.os);
        let w: [&[i16]; M] = core::array::from_fn(|m| &wide[m * kk..(m + 1) * kk]);
        let patch = |ox: usize| &self.patches[ox * kk..(ox + 1) * kk];
        let mut store = |ox: usize, r: &[i32], m: usize| {
            let o = o0 + m;
            let (mul, shift) = requant_row(self.rq, o);
            let bias = i32_at(self.b, o) as i64;
            let at = (o * os + self.oy) * os + ox;
            for (n, &acc) in r.iter().enumerate() {
                out[at + n] = requant(acc as i64 + bias, mul, shift).clamp(0, 255) as u8;
            }
        };
        let mut ox = 0;
        while ox + NR <= os {
            let t = dot_tile::<M, NR>(w, core::array::from_fn(|n| patch(ox + n)));
            for (m, r) in t.iter().enumerate() {
                store(ox, r, m);
            }
            ox += NR;
        }
        while ox < os {
            let t = dot_tile::<M, 1>(w, [patch(ox)]);
            for (m, r) in t.iter().enumerate() {
                store(ox, r, m);
            }
            ox += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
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
    fn conv_equals_the_integer_reference_with_padding_and_from_a_scene_window() {
        let mut rng = Rng::seed(12);
        let layer = ConvLayer {
            in_channels: 3,
            out_channels: 6,
            kernel: 4,
            stride: 2,
            padding: 1,
        };
        let (width, height, side) = (40usize, 30usize, 17usize);
        let pixels: Vec<u8> = (0..width * height * 3)
            .map(|_| rng.below(256) as u8)
            .collect();
        let (x0, y0) = (-3i32, -5i32);
        let mut chw = vec![0u8; 3 * side * side];
        for c in 0..3 {
            for y in 0..side {
                for x in 0..side {
                    let (ix, iy) = (x as i32 + x0, y as i32 + y0);
                    if ix >= 0 && iy >= 0 && (ix as usize) < width && (iy as usize) < height {
                        chw[(c * side + y) * side + x] =
                            pixels[(iy as usize * width + ix as usize) * 3 + c];
                    }
                }
            }
        }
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
        let mut patches = vec![0x5A5Ai16; os * 48];
        let mut wide = vec![0x5A5Ai16; 6 * 48];
        let mut planes = vec![7u8; 3 * side * side];
        window_to_chw(
            &Input::Hwc {
                pixels: &pixels,
                width,
                height,
                x0,
                y0,
                side,
            },
            &mut planes,
        );
        assert_eq!(planes, chw);
        for input in [
            Input::Chw { data: &chw, side },
            Input::Hwc {
                pixels: &pixels,
                width,
                height,
                x0,
                y0,
                side,
            },
        ] {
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
