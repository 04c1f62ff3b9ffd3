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

fn layer_norm_e<E: Elem>(w: &[u8], b: &[u8], x: &mut [f32]) {
    let n = x.len() as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|&v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let inv = 1.0 / libm::sqrtf(var + LAYER_NORM_EPS);
    for (i, v) in x.iter_mut().enumerate() {
        *v = (*v - mean) * inv * E::load(&w[i * E::SIZE..]) + E::load(&b[i * E::SIZE..]);
    }
}
