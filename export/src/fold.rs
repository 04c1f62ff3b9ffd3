//! BatchNorm folded into the preceding convolution (the `paper` preset's ResNet-18).
//!
//! In inference mode a BatchNorm after a convolution is an affine map per output channel `o`:
//!
//! ```text
//! bn(y)_o = gamma_o * (y_o - mean_o) / sqrt(var_o + eps) + beta_o
//! s_o     = gamma_o / sqrt(var_o + eps)
//! w'_o    = s_o * w_o                         (every weight of output channel o)
//! b'_o    = s_o * (b_o - mean_o) + beta_o     (b_o = 0 for a convolution without bias)
//! ```
//!
//! so `bn(conv(x; w, b)) = conv(x; w', b')`. The arithmetic is done in f64 and rounded once.

/// A BatchNorm's inference-mode parameters, one entry per channel.
#[derive(Clone, Debug, PartialEq)]
pub struct BatchNormStats {
    /// Scale `gamma`.
    pub gamma: Vec<f32>,
    /// Shift `beta`.
    pub beta: Vec<f32>,
    /// Running mean.
    pub mean: Vec<f32>,
    /// Running (biased) variance.
    pub var: Vec<f32>,
    /// The epsilon added to the variance.
    pub epsilon: f64,
}

/// Fold `bn` into a convolution with `weight` (`[out, ...]` row-major, `out = bn.gamma.len()`)
/// and optional `bias` (`[out]`): returns the folded weight and bias.
///
/// # Panics
///
/// When the lengths disagree (the caller takes them from one module).
pub fn fold_batch_norm(
    weight: &[f32],
    bias: Option<&[f32]>,
    bn: &BatchNormStats,
) -> (Vec<f32>, Vec<f32>) {
    let out = bn.gamma.len();
    assert!(
        out > 0 && weight.len().is_multiple_of(out),
        "weight is not [out, ...]"
    );
    assert!(bn.beta.len() == out && bn.mean.len() == out && bn.var.len() == out);
    let per = weight.len() / out;
    let mut w = Vec::with_capacity(weight.len());
    let mut b = Vec::with_capacity(out);
    for o in 0..out {
        let s = bn.gamma[o] as f64 / (bn.var[o] as f64 + bn.epsilon).sqrt();
        w.extend(
            weight[o * per..(o + 1) * per]
                .iter()
                .map(|&v| (v as f64 * s) as f32),
        );
        let b0 = bias.map_or(0.0, |b| b[o] as f64);
        b.push((s * (b0 - bn.mean[o] as f64) + bn.beta[o] as f64) as f32);
    }
    (w, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn folding_scales_each_output_channel_and_shifts_its_bias() {
        // eps 1. Channel 0: gamma 2, var 3: s = 2 / sqrt(4) = 1; mean 1, beta 0.5, no bias:
        //   w' = w, b' = 1 * (0 - 1) + 0.5 = -0.5.
        // Channel 1: gamma 6, var 8: s = 6 / sqrt(9) = 2; mean -1, beta 0, no bias:
        //   w' = 2w, b' = 2 * (0 + 1) = 2.
        let bn = BatchNormStats {
            gamma: vec![2.0, 6.0],
            beta: vec![0.5, 0.0],
            mean: vec![1.0, -1.0],
            var: vec![3.0, 8.0],
            epsilon: 1.0,
        };
        let (w, b) = fold_batch_norm(&[1.0, -2.0, 3.0, 4.0], None, &bn);
        assert_eq!(w, [1.0, -2.0, 6.0, 8.0]);
        assert_eq!(b, [-0.5, 2.0]);
        // With a conv bias 1 on channel 1: b' = 2 * (1 + 1) = 4.
        let (_, b) = fold_batch_norm(&[1.0, -2.0, 3.0, 4.0], Some(&[0.0, 1.0]), &bn);
        assert_eq!(b, [-0.5, 4.0]);
    }

    #[test]
    fn a_folded_conv_computes_conv_then_batch_norm() {
        // One 1x1 convolution with 2 inputs, 3 outputs on one pixel: y = W x + b, then BN.
        let weight = [0.5f32, -1.0, 2.0, 0.25, -0.75, 1.5];
        let bias = [0.1f32, -0.2, 0.3];
        let bn = BatchNormStats {
            gamma: vec![1.5, 0.5, -2.0],
            beta: vec![0.0, 1.0, -1.0],
            mean: vec![0.2, -0.3, 0.7],
            var: vec![0.5, 2.0, 0.1],
            epsilon: 1e-5,
        };
        let x = [0.8f32, -1.7];
        let (w, b) = fold_batch_norm(&weight, Some(&bias), &bn);
        for o in 0..3 {
            let y = weight[2 * o] * x[0] + weight[2 * o + 1] * x[1] + bias[o];
            let bn_y = bn.gamma[o] * (y - bn.mean[o]) / (bn.var[o] + 1e-5).sqrt() + bn.beta[o];
            let folded = w[2 * o] * x[0] + w[2 * o + 1] * x[1] + b[o];
            assert!(
                (folded - bn_y).abs() < 1e-5,
                "channel {o}: {folded} vs {bn_y}"
            );
        }
    }
}
