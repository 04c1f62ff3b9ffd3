//! Strided convolutions as space-to-depth + one matmul, for the conv stacks of `tiny`/`small`.
//!
//! Why: burn-flex 0.22.1 runs every 2-d convolution as a 3-d one, gathering each tile of 512
//! output positions element by element into a freshly zeroed patch matrix and writing the gemm's
//! result back with a stride (`ops/conv.rs`): that bookkeeping was a third of a training run on
//! a Zen 3 (`docs/performance.md`), as much as all the gemm. A `k x k` convolution of stride `s`
//! with `s | k` is, after folding each `s x s` block of pixels into channels (space to depth), a
//! `k/s x k/s` convolution of stride 1, i.e. the rows of `(k/s)^2` shifted views side by side
//! times one weight matrix. Written with burn's reshape, permute, select and matmul, autodiff
//! differentiates it and every backend runs it; the layers stay burn `Conv2d` modules, so
//! records, weight names and the export are unchanged. The sums run in another order than
//! burn's convolution: the same seed gives other (equally valid) numbers.
//!
//! Between layers the activations stay channels-last (`[batch, height, width, channels]`), so
//! that a matmul's rows are already the next layer's pixels; one permute at each end.

use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::tensor::activation::relu;
use burn::tensor::{Int, Tensor, TensorData};

/// Conv + ReLU for each layer of `convs`, in order.
///
/// # Shapes
///
/// - `x`: `[batch, channels, height, width]`
/// - output: `[batch, channels_out, height_out, width_out]`, as `Conv2d::forward` then ReLU per
///   layer would give (up to rounding)
pub fn conv_relu_stack(convs: &[Conv2d], x: Tensor<4>) -> Tensor<4> {
    let [_, _, mut h, mut w] = x.dims();
    let mut foldable = true;
    for conv in convs {
        match folded_shape(conv, h, w) {
            Some((ho, wo)) => (h, w) = (ho, wo),
            None => foldable = false,
        }
    }
    if !foldable {
        return convs.iter().fold(x, |x, conv| relu(conv.forward(x)));
    }
    let x = convs.iter().fold(x.permute([0, 2, 3, 1]), |x, conv| {
        relu(conv_channels_last(conv, x))
    });
    x.permute([0, 3, 1, 2])
}

/// The output side of `conv` on an `h x w` input, if the folded form computes it: one group, no
/// dilation, no padding, square kernel and stride with the stride dividing the kernel.
fn folded_shape(conv: &Conv2d, h: usize, w: usize) -> Option<(usize, usize)> {
    let [k, kx] = conv.kernel_size;
    let [s, sx] = conv.stride;
    let unpadded = matches!(
        conv.padding,
        PaddingConfig2d::Valid | PaddingConfig2d::Explicit(0, 0, 0, 0)
    );
    let ok = conv.groups == 1
        && conv.dilation == [1, 1]
        && unpadded
        && k == kx
        && s == sx
        && s >= 1
        && k % s == 0
        && h >= k
        && w >= k;
    ok.then(|| ((h - k) / s + 1, (w - k) / s + 1))
}

/// One convolution (no activation) on a channels-last input whose shape [`folded_shape`] accepts.
///
/// # Shapes
///
/// - `x`: `[batch, height, width, channels]`
/// - output: `[batch, height_out, width_out, channels_out]`
fn conv_channels_last(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let [b, h, w, c] = x.dims();
    let [o, _, k, _] = conv.weight.dims();
    let s = conv.stride[0];
    let (ho, wo) = ((h - k) / s + 1, (w - k) / s + 1);
    let taps = k / s; // per axis, after the fold
    let (hs, ws) = (ho + taps - 1, wo + taps - 1); // folded side the convolution reads
    let cs = s * s * c;
    // Crop to the pixels the convolution reads (a multiple of s), then fold each s x s block
    // into channels ordered (row in block, column in block, channel).
    let x = if (hs * s, ws * s) == (h, w) {
        x
    } else {
        x.slice([0..b, 0..hs * s, 0..ws * s, 0..c])
    };
    let x = if s == 1 {
        x
    } else {
        x.reshape([b, hs, s, ws, s, c])
            .permute([0, 1, 3, 2, 4, 5])
            .reshape([b, hs, ws, cs])
    };
    // The rows of each output pixel: the taps x taps shifted views side by side, (dy, dx) major,
    // gathered as rows of the folded image in one `select`. Why not slices + cat: burn-autodiff
    // differentiates each slice into its own zeroed full-size tensor (then summed), which was
    // 11.5% of a minibatch step; `select`'s backward is one zeroed tensor and one scatter-add.
    let patches = if taps == 1 {
        x.reshape([b * ho * wo, cs])
    } else {
        let rows = tap_rows([b, hs, ws], [ho, wo], taps);
        let n = rows.len();
        let rows = Tensor::<1, Int>::from_data(TensorData::new(rows, [n]), &x.device());
        x.reshape([b * hs * ws, cs]).select(0, rows)
    };
    let patches = patches.reshape([b * ho * wo, taps * taps * cs]);
    // weight[o, c, dy * s + sy, dx * s + sx] as the matrix [(dy, dx, sy, sx, c), o].
    let weight = conv
        .weight
        .val()
        .reshape([o, c, taps, s, taps, s])
        .permute([2, 4, 3, 5, 1, 0])
        .reshape([taps * taps * cs, o]);
    let mut y = patches.matmul(weight); // [b * ho * wo, o]
    if let Some(bias) = &conv.bias {
        y = y + bias.val().reshape([1, o]);
    }
    y.reshape([b, ho, wo, o])
}

/// For each output pixel `(image, oy, ox)` in order, the rows `(image, oy + dy, ox + dx)` of the
/// folded `[batch, hs, ws]` image it reads, `(dy, dx)` major: the stride-1 `taps x taps`
/// convolution's im2col as row indices.
fn tap_rows([b, hs, ws]: [usize; 3], [ho, wo]: [usize; 2], taps: usize) -> Vec<i64> {
    let mut rows = Vec::with_capacity(b * ho * wo * taps * taps);
    for image in 0..b {
        for oy in 0..ho {
            for ox in 0..wo {
                for dy in 0..taps {
                    for dx in 0..taps {
                        rows.push(((image * hs + oy + dy) * ws + ox + dx) as i64);
                    }
                }
            }
        }
    }
    rows
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::conv::Conv2dConfig;
    use burn::tensor::{Device, Distribution};

    fn stack(device: &Device, layers: &[[usize; 4]], padding: usize) -> Vec<Conv2d> {
        crate::nn::init::module(|| {
            layers
                .iter()
                .map(|&[i, o, k, s]| {
                    Conv2dConfig::new([i, o], [k, k])
                        .with_stride([s, s])
                        .with_padding(PaddingConfig2d::Explicit(
                            padding, padding, padding, padding,
                        ))
                        .init(device)
                })
                .collect()
        })
    }

    fn values(t: Tensor<4>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// burn's own convolutions, the reference.
    fn reference(convs: &[Conv2d], x: Tensor<4>) -> Tensor<4> {
        convs.iter().fold(x, |x, conv| relu(conv.forward(x)))
    }

    #[test]
    fn folded_stack_equals_burns_convolutions_forward_and_backward() {
        let device = Device::flex().autodiff();
        // small's observation encoder; a side (85, 86) the strides do not divide; a 1x1 layer.
        for (layers, side) in [
            (&[[3, 32, 8, 4], [32, 64, 4, 2], [64, 64, 3, 1]][..], 84),
            (&[[3, 8, 8, 4], [8, 16, 4, 2], [16, 5, 1, 1]][..], 86),
            (&[[2, 4, 4, 2], [4, 3, 2, 2]][..], 23),
        ] {
            let convs = stack(&device, layers, 0);
            let x = crate::nn::init::drawing(|| {
                Tensor::<4>::random(
                    [3, layers[0][0], side, side],
                    Distribution::Default,
                    &device,
                )
            })
            .require_grad();
            let ours = conv_relu_stack(&convs, x.clone());
            let theirs = reference(&convs, x.clone());
            assert_eq!(ours.dims(), theirs.dims());
            let d = max_diff(&values(ours.clone()), &values(theirs.clone()));
            assert!(d < 1e-5, "{layers:?}: forward differs by {d}");
            assert!(values(theirs.clone()).iter().any(|&v| v > 0.0));

            // Gradients of one loss through each: input, every weight and bias.
            let probe = crate::nn::init::drawing(|| {
                Tensor::<4>::random(theirs.dims(), Distribution::Default, &device)
            });
            let g_ours = (ours * probe.clone()).sum().backward();
            let g_theirs = (theirs * probe).sum().backward();
            let grad = |t: &Tensor<4>, g| values(t.grad(g).expect("a gradient"));
            let d = max_diff(&grad(&x, &g_ours), &grad(&x, &g_theirs));
            assert!(d < 1e-4, "{layers:?}: input gradient differs by {d}");
            for conv in &convs {
                let w = conv.weight.val();
                let d = max_diff(&grad(&w, &g_ours), &grad(&w, &g_theirs));
                assert!(d < 1e-3, "{layers:?}: weight gradient differs by {d}");
                let bias = conv.bias.as_ref().unwrap().val();
                let (a, b): (Vec<f32>, Vec<f32>) = (
                    bias.grad(&g_ours)
                        .unwrap()
                        .into_data()
                        .try_to_vec::<f32>()
                        .unwrap(),
                    bias.grad(&g_theirs)
                        .unwrap()
                        .into_data()
                        .try_to_vec::<f32>()
                        .unwrap(),
                );
                let d = max_diff(&a, &b);
                assert!(d < 1e-3, "{layers:?}: bias gradient differs by {d}");
            }
        }
    }

    #[test]
    fn layers_the_fold_cannot_take_run_burns_convolution() {
        // Padding, and a stride that does not divide the kernel: the whole stack falls back.
        let device = Device::flex();
        for (layers, padding) in [(&[[3, 4, 3, 1]][..], 1), (&[[3, 4, 3, 2]][..], 0)] {
            let convs = stack(&device, layers, padding);
            let x = crate::nn::init::drawing(|| {
                Tensor::<4>::random([2, 3, 9, 9], Distribution::Default, &device)
            });
            let a = values(conv_relu_stack(&convs, x.clone()));
            let b = values(reference(&convs, x));
            assert_eq!(a, b, "{layers:?} padding {padding}");
        }
    }
}
