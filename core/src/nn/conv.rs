//! Convolution + bias + ReLU by rows of im2col patches.
//!
//! For each output row the patches of all its positions are gathered into the workspace
//! (`[out_side, in * k * k]`, each patch in the weight's `[in, kh, kw]` order), then every output
//! channel's weight row is dotted with four patches at a time. The first layer reads its patches
//! straight from the `u8` HWC image (scaled by 1/255 as `env::hwc_to_chw_f32` does), so the
//! observation is never converted as a whole, and a scene can be read in place of its glimpse.

use super::activation::relu;
use super::dot::dotn;
use super::elem::Elem;
use super::with_elem;
use crate::model::ConvLayer;
use crate::weights::Tensor;

/// The input of a convolution: one image of `side x side` pixels.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Input<'a> {
    /// `[channels, side, side]` f32.
    Chw {
        /// The planes.
        data: &'a [f32],
        /// Side in pixels.
        side: usize,
    },
    /// A `side x side` window of an HWC `u8` image of `width x height` pixels: window pixel
    /// `(x, y)` is image pixel `(x0 + x, y0 + y)`, 0 outside the image, values scaled by 1/255.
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

/// Valid `k` offsets of a patch starting at `start` (may be negative) on an axis whose valid
/// coordinates are `lo..hi`: the kernel offsets `a..b` that land inside.
#[inline]
fn valid_range(start: isize, k: usize, lo: isize, hi: isize) -> (usize, usize) {
    let a = (lo - start).clamp(0, k as isize) as usize;
    let b = (hi - start).clamp(a as isize, k as isize) as usize;
    (a, b)
}

/// Write the patches of output row `oy` into `patches` (`[out_side, in * k * k]`).
fn fill_patches(
    layer: &ConvLayer,
    input: &Input<'_>,
    oy: usize,
    out_side: usize,
    patches: &mut [f32],
) {
    let (k, s, p) = (layer.kernel, layer.stride as isize, layer.padding as isize);
    let kk = layer.in_channels * k * k;
    let iy0 = oy as isize * s - p;
    for ox in 0..out_side {
        let patch = &mut patches[ox * kk..(ox + 1) * kk];
        let ix0 = ox as isize * s - p;
        match *input {
            Input::Chw { data, side } => {
                let (xa, xb) = valid_range(ix0, k, 0, side as isize);
                let (ya, yb) = valid_range(iy0, k, 0, side as isize);
                for c in 0..layer.in_channels {
                    for ky in 0..k {
                        let dst = &mut patch[(c * k + ky) * k..(c * k + ky + 1) * k];
                        if ky < ya || ky >= yb || xa == xb {
                            dst.fill(0.0);
                            continue;
                        }
                        let iy = (iy0 + ky as isize) as usize;
                        let row = &data[(c * side + iy) * side..(c * side + iy + 1) * side];
                        dst[..xa].fill(0.0);
                        let x = (ix0 + xa as isize) as usize;
                        dst[xa..xb].copy_from_slice(&row[x..x + (xb - xa)]);
                        dst[xb..].fill(0.0);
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
                // Inside the window and inside the image.
                let (wx0, wy0) = (x0 as isize, y0 as isize);
                let x_hi = (side as isize).min(width as isize - wx0);
                let y_hi = (side as isize).min(height as isize - wy0);
                let (xa, xb) = valid_range(ix0, k, (-wx0).max(0), x_hi);
                let (ya, yb) = valid_range(iy0, k, (-wy0).max(0), y_hi);
                for c in 0..layer.in_channels {
                    for ky in 0..k {
                        let dst = &mut patch[(c * k + ky) * k..(c * k + ky + 1) * k];
                        if ky < ya || ky >= yb || xa == xb {
                            dst.fill(0.0);
                            continue;
                        }
                        let y = (wy0 + iy0 + ky as isize) as usize;
                        let x = (wx0 + ix0 + xa as isize) as usize;
                        let first = (y * width + x) * 3 + c;
                        dst[..xa].fill(0.0);
                        for (d, px) in dst[xa..xb]
                            .iter_mut()
                            .zip(pixels[first..].iter().step_by(3))
                        {
                            *d = *px as f32 * (1.0 / 255.0);
                        }
                        dst[xb..].fill(0.0);
                    }
                }
            }
        }
    }
}

/// `out = relu(conv(input, w) + b)`, `out` `[out_channels, out_side, out_side]`; `patches`
/// holds at least `out_side * in * k * k` floats.
pub(crate) fn conv2d_relu(
    layer: &ConvLayer,
    input: &Input<'_>,
    w: Tensor<'_>,
    b: Tensor<'_>,
    patches: &mut [f32],
    out: &mut [f32],
) {
    with_elem!(w.dtype(), E => conv_e::<E>(layer, input, w.bytes(), b.bytes(), patches, out))
}

fn conv_e<E: Elem>(
    layer: &ConvLayer,
    input: &Input<'_>,
    w: &[u8],
    b: &[u8],
    patches: &mut [f32],
    out: &mut [f32],
) {
    let os = layer.out_size(input.side());
    let kk = layer.in_channels * layer.kernel * layer.kernel;
    let patches = &mut patches[..os * kk];
    for oy in 0..os {
        fill_patches(layer, input, oy, os, patches);
        let patch = |ox: usize| &patches[ox * kk..(ox + 1) * kk];
        for o in 0..layer.out_channels {
            let wrow = &w[o * kk * E::SIZE..(o + 1) * kk * E::SIZE];
            let bias = E::load(&b[o * E::SIZE..]);
            let orow = &mut out[(o * os + oy) * os..(o * os + oy + 1) * os];
            let mut ox = 0;
            while ox + 4 <= os {
                let r = dotn::<E, 8, 4>(
                    wrow,
                    [patch(ox), patch(ox + 1), patch(ox + 2), patch(ox + 3)],
                );
                for n in 0..4 {
                    orow[ox + n] = relu(r[n] + bias);
                }
                ox += 4;
            }
            while ox < os {
                orow[ox] = relu(dotn::<E, 8, 1>(wrow, [patch(ox)])[0] + bias);
                ox += 1;
            }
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

    /// The textbook loop: every output, every input channel and kernel tap, zero padding.
    fn conv_ref(l: &ConvLayer, x: &[f32], side: usize, w: &[f32], b: &[f32]) -> Vec<f32> {
        let os = l.out_size(side);
        let mut out = vec![0.0; l.out_channels * os * os];
        for o in 0..l.out_channels {
            for oy in 0..os {
                for ox in 0..os {
                    let mut s = b[o];
                    for c in 0..l.in_channels {
                        for ky in 0..l.kernel {
                            for kx in 0..l.kernel {
                                let iy = (oy * l.stride + ky) as isize - l.padding as isize;
                                let ix = (ox * l.stride + kx) as isize - l.padding as isize;
                                if iy < 0 || ix < 0 || iy >= side as isize || ix >= side as isize {
                                    continue;
                                }
                                let wi = ((o * l.in_channels + c) * l.kernel + ky) * l.kernel + kx;
                                s += w[wi] * x[(c * side + iy as usize) * side + ix as usize];
                            }
                        }
                    }
                    out[(o * os + oy) * os + ox] = s.max(0.0);
                }
            }
        }
        out
    }

    fn bytes(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|f| f.to_le_bytes()).collect()
    }

    #[test]
    fn conv_matches_the_reference_with_padding_and_from_a_scene_window() {
        let mut rng = Rng::seed(11);
        let layer = ConvLayer {
            in_channels: 3,
            out_channels: 5,
            kernel: 4,
            stride: 2,
            padding: 1,
        };
        // A 40x30 HWC image; the 17x17 window hangs over its top-left corner.
        let (width, height, side) = (40usize, 30usize, 17usize);
        let pixels: Vec<u8> = (0..width * height * 3)
            .map(|_| rng.below(256) as u8)
            .collect();
        let (x0, y0) = (-3i32, -5i32);
        let mut chw = vec![0.0f32; 3 * side * side];
        for c in 0..3 {
            for y in 0..side {
                for x in 0..side {
                    let (ix, iy) = (x as i32 + x0, y as i32 + y0);
                    if ix >= 0 && iy >= 0 && (ix as usize) < width && (iy as usize) < height {
                        let px = pixels[(iy as usize * width + ix as usize) * 3 + c];
                        chw[(c * side + y) * side + x] = px as f32 * (1.0 / 255.0);
                    }
                }
            }
        }
        let w: Vec<f32> = (0..layer.weight_len())
            .map(|_| rng.next_f32() - 0.5)
            .collect();
        let b: Vec<f32> = (0..5).map(|_| rng.next_f32() - 0.5).collect();
        let (wb, bb) = (bytes(&w), bytes(&b));
        let wt = crate::weights::Tensor::test_new(crate::weights::DType::F32, &wb);
        let bt = crate::weights::Tensor::test_new(crate::weights::DType::F32, &bb);
        let expected = conv_ref(&layer, &chw, side, &w, &b);
        let os = layer.out_size(side);
        let mut patches = vec![f32::NAN; os * 48];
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
            let mut out = vec![f32::NAN; expected.len()];
            conv2d_relu(&layer, &input, wt, bt, &mut patches, &mut out);
            for (a, e) in out.iter().zip(&expected) {
                assert!((a - e).abs() <= 1e-5 * e.abs().max(1.0), "{a} vs {e}");
            }
        }
    }
}
