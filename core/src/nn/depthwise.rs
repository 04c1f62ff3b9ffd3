//! Depthwise convolution (one `k x k` filter per channel) with TensorFlow "same" padding,
//! bias, then ReLU6: EfficientNet's MBConv middle layer (`model::efficientnet`).
//!
//! The scalar reference, plain loops: each channel's filter is read once into f32 (F32 or F16
//! storage), then every output is `b + sum over the taps inside the input of w * x` in the
//! fixed order `ky`, `kx` (f32 accumulation). Taps in the padding count as zero.

use super::elem::Elem;
use super::with_elem;
use crate::model::efficientnet::{same_out_size, same_padding};
use crate::weights::Tensor;

/// The largest kernel side (Lite0 has 3 and 5).
pub(crate) const MAX_DEPTHWISE_KERNEL: usize = 7;

/// `out[c] = relu6(depthwise(x[c], w[c]) + b[c])` for every channel.
///
/// # Shapes
///
/// - `x`: `[channels, side, side]`
/// - `w`: `[channels, 1, kernel, kernel]`, `b`: `[channels]`
/// - `out`: `[channels, os, os]`, `os = ceil(side / stride)`
#[allow(clippy::too_many_arguments)]
pub(crate) fn depthwise_relu6(
    channels: usize,
    side: usize,
    kernel: usize,
    stride: usize,
    x: &[f32],
    w: Tensor<'_>,
    b: Tensor<'_>,
    out: &mut [f32],
) {
    let shape = Shape {
        channels,
        side,
        kernel: kernel.min(MAX_DEPTHWISE_KERNEL),
        stride: stride.max(1),
    };
    with_elem!(w.dtype(), E => depthwise_e::<E>(shape, x, w.bytes(), b.bytes(), out))
}

#[derive(Clone, Copy)]
struct Shape {
    channels: usize,
    side: usize,
    kernel: usize,
    stride: usize,
}

fn depthwise_e<E: Elem>(s: Shape, x: &[f32], w: &[u8], b: &[u8], out: &mut [f32]) {
    let (k, side, stride) = (s.kernel, s.side, s.stride);
    let os = same_out_size(side, stride);
    let (before, _) = same_padding(side, k, stride);
    let kk = k * k;
    for c in 0..s.channels {
        let mut filter = [0.0f32; MAX_DEPTHWISE_KERNEL * MAX_DEPTHWISE_KERNEL];
        for (t, f) in filter[..kk].iter_mut().enumerate() {
            *f = E::load(&w[(c * kk + t) * E::SIZE..]);
        }
        let bias = E::load(&b[c * E::SIZE..]);
        let plane = &x[c * side * side..(c + 1) * side * side];
        let dst = &mut out[c * os * os..(c + 1) * os * os];
        for oy in 0..os {
            let (ya, yb, iy0) = taps(oy, stride, before, k, side);
            for ox in 0..os {
                let (xa, xb, ix0) = taps(ox, stride, before, k, side);
                let mut acc = bias;
                for ky in ya..yb {
                    let row = &plane[(iy0 + ky - before) * side..];
                    let wrow = &filter[ky * k..ky * k + k];
                    for kx in xa..xb {
                        acc += wrow[kx] * row[ix0 + kx - before];
                    }
                }
                dst[oy * os + ox] = acc.clamp(0.0, 6.0);
            }
        }
    }
}

/// The kernel offsets `a..b` of output `o` whose input coordinate `o * stride + t - before`
/// lies in `0..side`, and `o * stride` (the input coordinate of tap `t` is
/// `o * stride + t - before`).
#[inline(always)]
fn taps(o: usize, stride: usize, before: usize, k: usize, side: usize) -> (usize, usize, usize) {
    let start = o * stride;
    let a = before.saturating_sub(start).min(k);
    let b = (side + before).saturating_sub(start).clamp(a, k);
    (a, b, start)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::rng::Rng;
    use std::vec;
    use std::vec::Vec;

    /// The textbook loop with explicit (before, after) zero padding, in f64.
    fn reference(
        c: usize,
        side: usize,
        k: usize,
        s: usize,
        x: &[f32],
        w: &[f32],
        b: &[f32],
    ) -> Vec<f32> {
        let os = side.div_ceil(s);
        let total = ((os - 1) * s + k).saturating_sub(side);
        let before = total / 2;
        let mut out = vec![0.0; c * os * os];
        for ch in 0..c {
            for oy in 0..os {
                for ox in 0..os {
                    let mut acc = b[ch] as f64;
                    for ky in 0..k {
                        for kx in 0..k {
                            let iy = (oy * s + ky) as isize - before as isize;
                            let ix = (ox * s + kx) as isize - before as isize;
                            if iy < 0 || ix < 0 || iy >= side as isize || ix >= side as isize {
                                continue;
                            }
                            let v = x[(ch * side + iy as usize) * side + ix as usize] as f64;
                            acc += w[(ch * k + ky) * k + kx] as f64 * v;
                        }
                    }
                    out[(ch * os + oy) * os + ox] = acc.clamp(0.0, 6.0) as f32;
                }
            }
        }
        out
    }

    fn bytes(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|f| f.to_le_bytes()).collect()
    }

    #[test]
    fn depthwise_matches_the_reference_at_both_strides_and_odd_and_even_sides() {
        let mut rng = Rng::seed(5);
        for (side, k, s) in [
            (8, 3, 2),
            (7, 3, 2),
            (9, 5, 2),
            (6, 5, 2),
            (5, 5, 1),
            (4, 3, 1),
        ] {
            let c = 3;
            let x: Vec<f32> = (0..c * side * side)
                .map(|_| 4.0 * rng.next_f32() - 2.0)
                .collect();
            let w: Vec<f32> = (0..c * k * k).map(|_| 2.0 * rng.next_f32() - 1.0).collect();
            let b: Vec<f32> = (0..c).map(|_| rng.next_f32() - 0.5).collect();
            let (wb, bb) = (bytes(&w), bytes(&b));
            let wt = Tensor::test_new(crate::weights::DType::F32, &wb);
            let bt = Tensor::test_new(crate::weights::DType::F32, &bb);
            let expected = reference(c, side, k, s, &x, &w, &b);
            let mut out = vec![f32::NAN; expected.len()];
            depthwise_relu6(c, side, k, s, &x, wt, bt, &mut out);
            for (i, (a, e)) in out.iter().zip(&expected).enumerate() {
                assert!(
                    (a - e).abs() <= 1e-5,
                    "side {side} k {k} s {s} [{i}]: {a} vs {e}"
                );
            }
        }
    }

    #[test]
    fn the_extra_padding_of_stride_two_is_at_the_bottom_right() {
        // One 2x2 plane [1, 2; 3, 4], 3x3 filter of ones, stride 2: same padding (0, 1), one
        // output whose window covers rows 0..3 and cols 0..3, i.e. the whole plane plus the
        // bottom/right zeros: 1 + 2 + 3 + 4 = 10, clamped by ReLU6 to 6; with bias -5: 5.
        let x = [1.0, 2.0, 3.0, 4.0];
        let (wb, bb) = (bytes(&[1.0; 9]), bytes(&[-5.0]));
        let wt = Tensor::test_new(crate::weights::DType::F32, &wb);
        let bt = Tensor::test_new(crate::weights::DType::F32, &bb);
        let mut out = [0.0];
        depthwise_relu6(1, 2, 3, 2, &x, wt, bt, &mut out);
        assert_eq!(out, [5.0]);
        // A top/left pad would drop the window to row/col -1..2: 1 + 2 + 3 + 4 as well on 2x2,
        // so check 3x3 [0..9]: pad (1, 1), windows at -1..2 and 1..4: output (0,0) sums rows
        // and cols 0..2 = 0 + 1 + 3 + 4 = 8 -> with bias -5: 3.
        let x: [f32; 9] = core::array::from_fn(|i| i as f32);
        let mut out = [0.0; 4];
        depthwise_relu6(1, 3, 3, 2, &x, wt, bt, &mut out);
        assert_eq!(out[0], 3.0);
    }
}
