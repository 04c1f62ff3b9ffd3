//! The kernels of a decision: convolution, pooling, the ResNet-18 trunk, linear, LSTM cell,
//! activations, on f32 activations with weights read straight from a file's bytes (`F32` or
//! `F16`, f32 accumulation).
//!
//! Every layer runs on one inner kernel, a register tile of dot products (`kernel`): explicit
//! `core::arch` SIMD on x86_64 CPUs with AVX-512 or AVX2/FMA/F16C (`simd`), chosen at run time
//! (`kernel_path`), else portable Rust written so that the compiler vectorizes it (fixed-width
//! lane accumulators, fixed reduction order, no fused multiply-add). Each path gives
//! bit-identical results run to run; the paths differ from one another in the last bits (see
//! `kernel` for how much and how the shared tests check it).

pub(crate) mod activation;
pub(crate) mod conv;
pub(crate) mod depthwise;
pub(crate) mod dot;
pub(crate) mod efficientnet;
pub(crate) mod elem;
pub(crate) mod input;
pub(crate) mod kernel;
pub(crate) mod kernel_path;
pub(crate) mod linear;
pub(crate) mod lstm;
pub(crate) mod norm;
pub(crate) mod packed_conv;
pub(crate) mod pool;
pub(crate) mod q8;
pub(crate) mod resize;
pub(crate) mod resnet;
pub(crate) mod simd;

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
