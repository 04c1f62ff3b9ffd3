//! Layer norm over one feature vector, in place.

use super::elem::Elem;
use super::with_elem;
use crate::model::LAYER_NORM_EPS;
use crate::weights::Tensor;

/// `x = (x - mean) / sqrt(var + eps) * w + b`, mean and biased variance over `x` (burn's
/// `LayerNorm`). Two passes in a fixed order, so the bits are the same on every run.
pub(crate) fn layer_norm(w: Tensor<'_>, b: Tensor<'_>, x: &mut [f32]) {
    with_elem!(w.dtype(), E => layer_norm_e::<E>(w.bytes(), b.bytes(), x))
}

/// `(x - mean) / sqrt(var + eps)` in place, without scale or shift: the context's norm
/// (`c_task` from the pooled feature).
pub(crate) fn normalize(x: &mut [f32]) {
    let (mean, inv) = mean_inv_std(x);
    for v in x.iter_mut() {
        *v = (*v - mean) * inv;
    }
}

/// The mean of `x` and `1 / sqrt(var + eps)` (biased variance), in a fixed order.
fn mean_inv_std(x: &[f32]) -> (f32, f32) {
    let n = x.len() as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|&v| (v - mean) * (v - mean)).sum::<f32>() / n;
    (mean, 1.0 / libm::sqrtf(var + LAYER_NORM_EPS))
}

fn layer_norm_e<E: Elem>(w: &[u8], b: &[u8], x: &mut [f32]) {
    let (mean, inv) = mean_inv_std(x);
    for (i, v) in x.iter_mut().enumerate() {
        *v = (*v - mean) * inv * E::load(&w[i * E::SIZE..]) + E::load(&b[i * E::SIZE..]);
    }
}
