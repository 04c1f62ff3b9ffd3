//! The kernels of a decision: convolution, linear, LSTM cell, activations, on f32 activations
//! with weights read straight from a file's bytes (`F32` or `F16`, f32 accumulation).
//!
//! Every kernel is portable Rust written so that the compiler vectorizes it (fixed-width lane
//! accumulators, fixed reduction order, no fused multiply-add), so results are bit-identical run
//! to run and across targets with IEEE f32. Explicit `core::arch` SIMD is not used yet; the scalar
//! references below (`*_ref`, test-only) are what a SIMD kernel would be checked against.

pub(crate) mod activation;
pub(crate) mod conv;
pub(crate) mod dot;
pub(crate) mod elem;
pub(crate) mod linear;
pub(crate) mod lstm;
pub(crate) mod norm;

/// Run `$body` with `$e` bound to the element type of `$dtype` (`F16`, else `F32`).
macro_rules! with_elem {
    ($dtype:expr, $e:ident => $body:expr) => {
        match $dtype {
            $crate::weights::DType::F16 => {
                type $e = $crate::nn::elem::F16;
                $body
            }
            _ => {
                type $e = $crate::nn::elem::F32;
                $body
            }
        }
    };
}
pub(crate) use with_elem;
