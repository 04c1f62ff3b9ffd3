//! Convolution + bias, then ReLU (or nothing, or a residual add and ReLU: [`Epilogue`]), by
//! rows of im2col patches.
//!
//! For each output row the patches of all its positions are gathered into the workspace
//! (`[out_side, in * k * k]`, each patch in the weight's `[in, kh, kw]` order), then the row is
//! computed in register tiles of `CONV_MR` output channels x `CONV_NR` positions (a GEMM of the
//! weights `[out, in * k * k]` with the patches, see `nn::kernel`; `CONV_NR` per path): each
//! weight load serves `CONV_NR` patches and each patch load `CONV_MR` channels. The first layer reads its patches
//! straight from the `u8` HWC image (scaled by 1/255 as `env::hwc_to_chw_f32` does), so the
//! observation is never converted as a whole, and a scene can be read in place of its glimpse.

use super::activation::relu;
use super::elem::{Elem, F32};
use super::input::{self, valid_range};
use super::kernel::{CONV_MR, Kernels, multiversion};
use super::packed_conv;
use super::with_elem;
use crate::model::ConvLayer;
use crate::weights::Tensor;

/// The input of an f32 convolution: f32 planes, or a window of a `u8` image read scaled by
/// 1/255 ([`input::Input`]).
pub(crate) type Input<'a> = input::Input<'a, f32>;

/// Write the patches of output row `oy` into `patches` (`[out_side, in * k * k]`). Inlined
/// into each path's copy of the layer, so that its copies vectorize with that path's registers.
#[inline(always)]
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
                if (xa, xb, ya, yb) == (0, k, 0, k) {
                    // Whole patch inside: fixed-size row copies for the presets' kernels.
                    let at = (iy0 as usize) * side + ix0 as usize;
                    let cin = layer.in_channels;
                    match k {
                        1 => chw_interior::<1>(patch, data, side, cin, at),
                        3 => chw_interior::<3>(patch, data, side, cin, at),
                        4 => chw_interior::<4>(patch, data, side, cin, at),
                        8 => chw_interior::<8>(patch, data, side, cin, at),
                        _ => chw_interior_any(patch, data, side, cin, k, at),
                    }
                    continue;
                }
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
            Input::Hwc(window) => {
                // Inside the window and inside the image.
                let ((xa, xb), (ya, yb)) = window.taps(ix0, iy0, k);
                let (pixels, width) = (window.pixels, window.width);
                let (wx0, wy0) = (window.x0 as isize, window.y0 as isize);
                if (xa, xb, ya, yb) == (0, k, 0, k) && layer.in_channels == 3 {
                    // Whole patch inside the image: one pass over its RGB rows.
                    let y = (wy0 + iy0) as usize;
                    let x = (wx0 + ix0) as usize;
                    match k {
                        8 => rgb_interior::<8>(patch, pixels, width, y, x),
                        7 => rgb_interior::<7>(patch, pixels, width, y, x),
                        4 => rgb_interior::<4>(patch, pixels, width, y, x),
                        _ => rgb_interior_any(patch, pixels, width, k, y, x),
                    }
                    continue;
                }
                let scale = |v: u8| v as f32 * (1.0 / 255.0);
                window.fill_patch(patch, layer.in_channels, (ix0, iy0), k, scale);
            }
        }
    }
}

/// A patch wholly inside a `[channels, side, side]` input, its top-left tap at plane offset
/// `at`: `channels * K` row copies of `K` floats.
#[inline(always)]
fn chw_interior<const K: usize>(
    patch: &mut [f32],
    data: &[f32],
    side: usize,
    channels: usize,
    at: usize,
) {
    for c in 0..channels {
        for ky in 0..K {
            let src = c * side * side + at + ky * side;
            let dst = (c * K + ky) * K;
            let row: &[f32; K] = data[src..src + K].try_into().unwrap_or(&[0.0; K]);
            patch[dst..dst + K].copy_from_slice(row);
        }
    }
}

/// [`chw_interior`] for any kernel side.
#[inline(always)]
fn chw_interior_any(
    patch: &mut [f32],
    data: &[f32],
    side: usize,
    channels: usize,
    k: usize,
    at: usize,
) {
    for c in 0..channels {
        for ky in 0..k {
            let src = c * side * side + at + ky * side;
            let dst = (c * k + ky) * k;
            patch[dst..dst + k].copy_from_slice(&data[src..src + k]);
        }
    }
}

/// A `K x K` patch wholly inside an RGB image, top-left pixel `(x, y)`: each row's `3K` bytes
/// read once and spread over the three channel rows, scaled by 1/255 as
/// `env::hwc_to_chw_f32` does.
#[inline(always)]
fn rgb_interior<const K: usize>(
    patch: &mut [f32],
    pixels: &[u8],
    width: usize,
    y: usize,
    x: usize,
) {
    for ky in 0..K {
        let at = ((y + ky) * width + x) * 3;
        let Some(src) = pixels.get(at..at + 3 * K) else {
            return;
        };
        for c in 0..3 {
            let dst = &mut patch[(c * K + ky) * K..(c * K + ky + 1) * K];
            for j in 0..K {
                dst[j] = src[3 * j + c] as f32 * (1.0 / 255.0);
            }
        }
    }
}

/// [`rgb_interior`] for any kernel side.
#[inline(always)]
fn rgb_interior_any(patch: &mut [f32], pixels: &[u8], width: usize, k: usize, y: usize, x: usize) {
    for ky in 0..k {
        let at = ((y + ky) * width + x) * 3;
        let src = &pixels[at..at + 3 * k];
        for c in 0..3 {
            let dst = &mut patch[(c * k + ky) * k..(c * k + ky + 1) * k];
            for (j, d) in dst.iter_mut().enumerate() {
                *d = src[3 * j + c] as f32 * (1.0 / 255.0);
            }
        }
    }
}

/// What follows a convolution's bias, on each output element `y`.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Epilogue<'a> {
    /// `relu(y)`.
    Relu,
    /// `y` as is (a ResNet convolution whose output meets the residual add).
    Identity,
    /// `relu(y + skip)`, `skip` of the output's shape: the residual add that ends a ResNet
    /// BasicBlock, fused into its second convolution.
    AddRelu(&'a [f32]),
}

multiversion! { K =>
    /// `out = epilogue(conv(input, w) + b)`, `out` `[out_channels, out_side, out_side]`;
    /// `patches` holds at least `out_side * in * k * k` floats (one output row's patches; a
    /// multiple of that lets each pass over the weights serve that many rows).
    ///
    /// `packed`: the layer's weights packed by `nn::packed_conv::pack`, or empty. Where the
    /// path has a packed kernel and the layer can use it, it runs from them (`nn::packed_conv`).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn conv2d_packed(
        layer: &ConvLayer,
        input: &Input<'_>,
        packed: &[f32],
        w: Tensor<'_>,
        b: Tensor<'_>,
        epilogue: Epilogue<'_>,
        patches: &mut [f32],
        out: &mut [f32],
    ) {
        if K::PACKED_CONV && packed_conv::runs(layer, input, packed, patches.len()) {
            with_elem!(w.dtype(), E => {
                packed_conv::conv::<E, K>(layer, input, packed, b.bytes(), epilogue, patches, out)
            })
        } else {
            // Through `conv2d`, not a copy of its body: one copy of the im2col layer per path
            // (a second cost the Cortex-M4F firmware 17 KB of flash).
            conv2d(layer, input, w, b, epilogue, patches, out)
        }
    }
}

multiversion! { K =>
    /// `out = epilogue(conv(input, w) + b)`, as [`conv2d_packed`] without packed weights.
    pub(crate) fn conv2d(
        layer: &ConvLayer,
        input: &Input<'_>,
        w: Tensor<'_>,
        b: Tensor<'_>,
        epilogue: Epilogue<'_>,
        patches: &mut [f32],
        out: &mut [f32],
    ) {
        let (wb, bb) = (w.bytes(), b.bytes());
        with_elem!(w.dtype(), E => conv_e::<E, K>(layer, input, wb, bb, epilogue, patches, out))
    }
}

/// f32 values a convolution of `kk`-long weight rows needs beyond its patches to widen f16
/// rows once per pass ([`conv2d`]): one tile's `CONV_MR` rows.
pub(crate) const fn widened_len(kk: usize) -> usize {
    CONV_MR * kk
}

/// Output rows per pass over the weights that `len` f32 of patches hold (at least one).
fn rows_per_pass(len: usize, os: usize, kk: usize) -> usize {
    (len / (os * kk).max(1)).clamp(1, os.max(1))
}

#[inline(always)]
fn conv_e<E: Elem, K: Kernels>(
    layer: &ConvLayer,
    input: &Input<'_>,
    w: &[u8],
    b: &[u8],
    epilogue: Epilogue<'_>,
    patches: &mut [f32],
    out: &mut [f32],
) {
    let os = layer.out_size(input.side());
    let kk = layer.in_channels * layer.kernel * layer.kernel;
    // As many output rows per pass as `patches` holds: each pass streams all the weights once,
    // which dominates the small maps of deep layers (ResNet-18's 6x6 and 3x3). A dot product's
    // bits do not depend on its tile, so the result does not depend on the row count.
    let passes_rows = rows_per_pass(patches.len(), os, kk);
    // f16 rows widened once per pass into the end of `patches` (on the paths that set
    // `Kernels::WIDEN_F16`), where that costs no pass: the tiles then load f32 as the f32 layer
    // does, instead of converting each weight once per tile of positions (ResNet-18's 3x3
    // layers at 21x21: 147 times a pass on AVX2). Widening is exact: the bits do not change.
    let widen = K::WIDEN_F16
        && E::SIZE == 2
        && patches.len() >= os * kk + widened_len(kk)
        && rows_per_pass(patches.len() - widened_len(kk), os, kk) == passes_rows;
    let (patches, wide) = if widen {
        let at = patches.len() - widened_len(kk);
        patches.split_at_mut(at)
    } else {
        (patches, &mut [][..])
    };
    let oc = layer.out_channels;
    let mut oy = 0;
    while oy < os {
        let rows = passes_rows.min(os - oy);
        let group = &mut patches[..rows * os * kk];
        for (r, row_patches) in group.chunks_exact_mut(os * kk).enumerate() {
            fill_patches(layer, input, oy + r, os, row_patches);
        }
        let rows = Rows {
            w,
            b,
            kk,
            patches: group,
            positions: rows * os,
            first: oy * os,
            plane: os * os,
            epilogue,
        };
        oy += passes_rows;
        let mut o = 0;
        while o + CONV_MR <= oc {
            if widen {
                rows.run_widened::<E, K>(o, wide, out);
            } else {
                rows.run::<E, K, CONV_MR>(o, out);
            }
            o += CONV_MR;
        }
        while o < oc {
            rows.run::<E, K, 1>(o, out);
            o += 1;
        }
    }
}

/// Consecutive output rows of a convolution: the weights, and the patches of their
/// `positions` positions, the first at flat position `first` of each `plane`-long output plane.
struct Rows<'a> {
    w: &'a [u8],
    b: &'a [u8],
    kk: usize,
    patches: &'a [f32],
    positions: usize,
    first: usize,
    plane: usize,
    epilogue: Epilogue<'a>,
}

impl Rows<'_> {
    /// Output channels `o0..o0 + MR` at every position of the rows.
    #[inline(always)]
    fn run<E: Elem, K: Kernels, const MR: usize>(&self, o0: usize, out: &mut [f32]) {
        let row = self.kk * E::SIZE;
        let w: [&[u8]; MR] = core::array::from_fn(|m| &self.w[(o0 + m) * row..(o0 + m + 1) * row]);
        self.tiles::<E, K, MR>(w, self.bias::<E, MR>(o0), o0, out);
    }

    /// [`Rows::run`] of `CONV_MR` channels from their rows widened to f32 into `wide`
    /// (`widened_len(kk)` values) first.
    #[inline(always)]
    fn run_widened<E: Elem, K: Kernels>(&self, o0: usize, wide: &mut [f32], out: &mut [f32]) {
        let (kk, row) = (self.kk, self.kk * E::SIZE);
        let wide = &mut wide[..CONV_MR * kk];
        K::widen::<E>(&self.w[o0 * row..(o0 + CONV_MR) * row], wide);
        let bytes: &[u8] = bytemuck::cast_slice(wide);
        let w: [&[u8]; CONV_MR] = core::array::from_fn(|m| &bytes[m * kk * 4..(m + 1) * kk * 4]);
        self.tiles::<F32, K, CONV_MR>(w, self.bias::<E, CONV_MR>(o0), o0, out);
    }

    /// The biases of channels `o0..o0 + MR`.
    #[inline(always)]
    fn bias<E: Elem, const MR: usize>(&self, o0: usize) -> [f32; MR] {
        core::array::from_fn(|m| E::load(&self.b[(o0 + m) * E::SIZE..]))
    }

    /// The `MR` channels of rows `w` at every position, `K::CONV_NR` positions per tile (then
    /// one smaller tile for the rest).
    #[inline(always)]
    fn tiles<E: Elem, K: Kernels, const MR: usize>(
        &self,
        w: [&[u8]; MR],
        bias: [f32; MR],
        o0: usize,
        out: &mut [f32],
    ) {
        let mut ox = 0;
        while ox < self.positions {
            let left = self.positions - ox;
            ox += match left.min(K::CONV_NR) {
                1 => self.put::<E, K, MR, 1>(w, bias, o0, ox, out),
                2 => self.put::<E, K, MR, 2>(w, bias, o0, ox, out),
                3 => self.put::<E, K, MR, 3>(w, bias, o0, ox, out),
                _ => self.put::<E, K, MR, 4>(w, bias, o0, ox, out),
            };
        }
    }

    /// One `MR x NR` tile at positions `ox..ox + NR`: bias, epilogue, stored; returns `NR`.
    #[inline(always)]
    fn put<E: Elem, K: Kernels, const MR: usize, const NR: usize>(
        &self,
        w: [&[u8]; MR],
        bias: [f32; MR],
        o0: usize,
        ox: usize,
        out: &mut [f32],
    ) -> usize {
        let kk = self.kk;
        let xs: [&[f32]; NR] =
            core::array::from_fn(|n| &self.patches[(ox + n) * kk..(ox + n + 1) * kk]);
        let r = K::dot_tile::<E, 8, MR, NR>(w, xs);
        for m in 0..MR {
            let at = (o0 + m) * self.plane + self.first + ox;
            let out = &mut out[at..at + NR];
            match self.epilogue {
                Epilogue::Relu => {
                    for n in 0..NR {
                        out[n] = relu(r[m][n] + bias[m]);
                    }
                }
                Epilogue::Identity => {
                    for n in 0..NR {
                        out[n] = r[m][n] + bias[m];
                    }
                }
                Epilogue::AddRelu(skip) => {
                    let skip = &skip[at..at + NR];
                    for n in 0..NR {
                        out[n] = relu(r[m][n] + bias[m] + skip[n]);
                    }
                }
            }
        }
        NR
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::nn::input::Window;
    use crate::nn::input::fixture::TestImage;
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

    #[test]
    fn identity_and_residual_epilogues_skip_or_add_before_the_relu() {
        // A 1x1 convolution of one channel with weight 1 and bias -1 on [0.5, 2, 3, 0]:
        // y = [-0.5, 1, 2, -1]; Identity keeps y; AddRelu with skip [1, -2, 0, 0.25] gives
        // relu([0.5, -1, 2, -0.75]) = [0.5, 0, 2, 0].
        let layer = ConvLayer::new(1, 1, 1, 1);
        let (wb, bb) = (bytes(&[1.0]), bytes(&[-1.0]));
        let wt = crate::weights::Tensor::test_new(crate::weights::DType::F32, &wb);
        let bt = crate::weights::Tensor::test_new(crate::weights::DType::F32, &bb);
        let x = [0.5, 2.0, 3.0, 0.0];
        let input = Input::Chw { data: &x, side: 2 };
        let mut patches = [0.0; 2];
        let mut out = [f32::NAN; 4];
        conv2d(
            &layer,
            &input,
            wt,
            bt,
            Epilogue::Identity,
            &mut patches,
            &mut out,
        );
        assert_eq!(out, [-0.5, 1.0, 2.0, -1.0]);
        let skip = [1.0, -2.0, 0.0, 0.25];
        conv2d(
            &layer,
            &input,
            wt,
            bt,
            Epilogue::AddRelu(&skip),
            &mut patches,
            &mut out,
        );
        assert_eq!(out, [0.5, 0.0, 2.0, 0.0]);
        conv2d_packed(
            &layer,
            &input,
            &[],
            wt,
            bt,
            Epilogue::Relu,
            &mut patches,
            &mut out,
        );
        assert_eq!(out, [0.0, 1.0, 2.0, 0.0]);
    }

    /// Random f32 weights and bias of `layer` in [-0.5, 0.5), as values and as file bytes.
    fn random_layer(layer: &ConvLayer, rng: &mut Rng) -> (Vec<f32>, Vec<f32>, Vec<u8>, Vec<u8>) {
        let w: Vec<f32> = (0..layer.weight_len())
            .map(|_| rng.next_f32() - 0.5)
            .collect();
        let b: Vec<f32> = (0..layer.out_channels)
            .map(|_| rng.next_f32() - 0.5)
            .collect();
        let (wb, bb) = (bytes(&w), bytes(&b));
        (w, b, wb, bb)
    }

    fn bytes(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|f| f.to_le_bytes()).collect()
    }

    #[test]
    fn conv_matches_the_reference_with_padding_and_from_a_scene_window() {
        crate::nn::kernel::for_each_path("f32 conv", |_| conv_matches_the_reference());
    }

    #[test]
    fn packed_conv_matches_the_reference_from_planes_and_from_a_scene_window() {
        // 16 channels, no padding: packed on the paths that have the kernel; two output rows'
        // patches of room (a pass of several rows).
        let layer = ConvLayer::new(3, 16, 4, 2);
        crate::nn::kernel::for_each_path("packed conv", |_| matches_the_reference(layer, 12, 2));
    }

    /// f16 rows widened once per pass (room for them after the patches, on the paths that
    /// widen) give the bits of converting them in every tile (no room), with each epilogue;
    /// and the output is the reference convolution of the f16-rounded weights.
    #[test]
    fn f16_rows_widened_once_per_pass_give_the_bits_of_converting_in_the_tile() {
        crate::nn::kernel::for_each_path("f16 conv, widened rows", |_| widened_equals_tiled());
    }

    fn widened_equals_tiled() {
        // 9 output channels: two 4-channel tiles from widened rows, one channel as before.
        let layer = ConvLayer {
            in_channels: 6,
            out_channels: 9,
            kernel: 3,
            stride: 1,
            padding: 1,
        };
        let (side, mut rng) = (7, Rng::seed(21));
        let x: Vec<f32> = (0..6 * side * side).map(|_| rng.next_f32() - 0.5).collect();
        let w: Vec<f32> = (0..layer.weight_len())
            .map(|_| rng.next_f32() - 0.5)
            .collect();
        let b: Vec<f32> = (0..9).map(|_| rng.next_f32() - 0.5).collect();
        let skip: Vec<f32> = (0..9 * side * side).map(|_| rng.next_f32() - 0.5).collect();
        let half = |v: &[f32]| -> Vec<u8> {
            v.iter()
                .flat_map(|&f| half::f16::from_f32(f).to_bits().to_le_bytes())
                .collect()
        };
        let (wb, bb) = (half(&w), half(&b));
        let wt = crate::weights::Tensor::test_new(crate::weights::DType::F16, &wb);
        let bt = crate::weights::Tensor::test_new(crate::weights::DType::F16, &bb);
        let input = Input::Chw { data: &x, side };
        let (os, kk) = (side, 6 * 9);
        for epilogue in [Epilogue::Relu, Epilogue::Identity, Epilogue::AddRelu(&skip)] {
            let run = |room: usize| {
                let mut patches = vec![f32::NAN; room];
                let mut out = vec![f32::NAN; 9 * os * os];
                conv2d(&layer, &input, wt, bt, epilogue, &mut patches, &mut out);
                out
            };
            // Two rows a pass either way; the second has room for the widened rows.
            let tiled = run(2 * os * kk);
            let widened = run(2 * os * kk + widened_len(kk));
            let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&widened), bits(&tiled), "{epilogue:?}");
        }
        // And the layer is the convolution (weights as f16 rounds them).
        let w16: Vec<f32> = w.iter().map(|&v| half::f16::from_f32(v).to_f32()).collect();
        let b16: Vec<f32> = b.iter().map(|&v| half::f16::from_f32(v).to_f32()).collect();
        let expected = conv_ref(&layer, &x, side, &w16, &b16);
        let mut patches = vec![f32::NAN; 2 * os * kk + widened_len(kk)];
        let mut out = vec![f32::NAN; expected.len()];
        conv2d(
            &layer,
            &input,
            wt,
            bt,
            Epilogue::Relu,
            &mut patches,
            &mut out,
        );
        for (a, e) in out.iter().zip(&expected) {
            assert!((a - e).abs() <= 1e-5 * e.abs().max(1.0), "{a} vs {e}");
        }
    }

    fn conv_matches_the_reference() {
        let layer = ConvLayer {
            in_channels: 3,
            out_channels: 5,
            kernel: 4,
            stride: 2,
            padding: 1,
        };
        matches_the_reference(layer, 11, 1);
    }

    /// `layer` (3 input channels; packed where it can be) on a 17x17 window over the top-left
    /// corner of a 40x30 image, as planes and read in place, against [`conv_ref`]; `rows`
    /// output rows' patches of scratch.
    fn matches_the_reference(layer: ConvLayer, seed: u64, rows: usize) {
        let mut rng = Rng::seed(seed);
        let image = TestImage::random(&mut rng);
        let window = image.window();
        let side = window.side;
        let chw: Vec<f32> = image
            .planes()
            .iter()
            .map(|&v| v as f32 * (1.0 / 255.0))
            .collect();
        let (w, b, wb, bb) = random_layer(&layer, &mut rng);
        let wt = crate::weights::Tensor::test_new(crate::weights::DType::F32, &wb);
        let bt = crate::weights::Tensor::test_new(crate::weights::DType::F32, &bb);
        let mut packed = vec![f32::NAN; packed_conv::packed_len(&layer)];
        packed_conv::pack(&layer, wt, &mut packed);
        let expected = conv_ref(&layer, &chw, side, &w, &b);
        let os = layer.out_size(side);
        let mut patches = vec![f32::NAN; rows * os * 48];
        for input in [Input::Chw { data: &chw, side }, Input::Hwc(window)] {
            let mut out = vec![f32::NAN; expected.len()];
            let relu = Epilogue::Relu;
            conv2d_packed(
                &layer,
                &input,
                &packed,
                wt,
                bt,
                relu,
                &mut patches,
                &mut out,
            );
            for (a, e) in out.iter().zip(&expected) {
                assert!((a - e).abs() <= 1e-5 * e.abs().max(1.0), "{a} vs {e}");
            }
        }
    }

    /// A padded 16-channel layer (ResNet-18's 3x3 pad 1, stride 1 and 2; its 7x7/2 pad-3
    /// stem) from packed weights, with each epilogue, against the im2col layer: from planes,
    /// and from a window that is the whole image (its padding ring outside the image). On the
    /// paths with the packed kernel it runs packed.
    #[test]
    fn padded_packed_conv_matches_im2col_with_each_epilogue() {
        crate::nn::kernel::for_each_path("padded packed conv", |_| padded_packed_matches());
    }

    fn padded_packed_matches() {
        let layers = [
            ConvLayer {
                in_channels: 3,
                out_channels: 16,
                kernel: 3,
                stride: 1,
                padding: 1,
            },
            ConvLayer {
                in_channels: 3,
                out_channels: 32,
                kernel: 3,
                stride: 2,
                padding: 1,
            },
            ConvLayer {
                in_channels: 3,
                out_channels: 16,
                kernel: 7,
                stride: 2,
                padding: 3,
            },
        ];
        let mut rng = Rng::seed(31);
        let side = 13;
        let pixels: Vec<u8> = (0..side * side * 3).map(|_| rng.below(256) as u8).collect();
        let window = Window {
            pixels: &pixels,
            width: side,
            height: side,
            x0: 0,
            y0: 0,
            side,
        };
        assert!(window.padded(3).is_some());
        let chw: Vec<f32> = (0..3 * side * side)
            .map(|i| {
                let (c, p) = (i / (side * side), i % (side * side));
                pixels[p * 3 + c] as f32 * (1.0 / 255.0)
            })
            .collect();
        for layer in layers {
            let (_, _, wb, bb) = random_layer(&layer, &mut rng);
            let wt = crate::weights::Tensor::test_new(crate::weights::DType::F32, &wb);
            let bt = crate::weights::Tensor::test_new(crate::weights::DType::F32, &bb);
            let mut packed = vec![f32::NAN; packed_conv::packed_len(&layer)];
            packed_conv::pack(&layer, wt, &mut packed);
            let os = layer.out_size(side);
            let n = layer.out_channels * os * os;
            let skip: Vec<f32> = (0..n).map(|_| rng.next_f32() - 0.5).collect();
            let room = 3 * (side + 2 * layer.padding).pow(2) + os * 3 * layer.kernel.pow(2);
            for input in [Input::Chw { data: &chw, side }, Input::Hwc(window)] {
                for epilogue in [Epilogue::Relu, Epilogue::Identity, Epilogue::AddRelu(&skip)] {
                    assert!(packed_conv::runs(&layer, &input, &packed, room));
                    let mut patches = vec![f32::NAN; room];
                    let mut im2col = vec![f32::NAN; n];
                    conv2d(&layer, &input, wt, bt, epilogue, &mut patches, &mut im2col);
                    let mut out = vec![f32::NAN; n];
                    let (p, w) = (&packed[..], wt);
                    conv2d_packed(&layer, &input, p, w, bt, epilogue, &mut patches, &mut out);
                    for (a, e) in out.iter().zip(&im2col) {
                        assert!(
                            (a - e).abs() <= 1e-5 * e.abs().max(1.0),
                            "{layer:?}: {a} vs {e}"
                        );
                    }
                }
            }
        }
        // A window whose padding ring would read image pixels is not padded in place.
        let inner = Window {
            x0: 1,
            side: side - 1,
            ..window
        };
        assert!(inner.padded(1).is_none() && inner.padded(0).is_some());
    }
}
