//! Activations, with `libm` for the transcendental ones (the same bits on every target).

/// `max(x, 0)`.
#[inline(always)]
pub(crate) fn relu(x: f32) -> f32 {
    x.max(0.0)
}

/// `1 / (1 + e^-x)`.
#[inline]
pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + libm::expf(-x))
}

/// `tanh(x)`.
#[inline]
pub(crate) fn tanh(x: f32) -> f32 {
    libm::tanhf(x)
}
