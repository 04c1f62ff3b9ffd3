//! Explicit x86_64 SIMD kernels (`core::arch`), compiled only when the build enables their
//! target features (see `nn::kernel` for which one a build runs). The `unsafe` of the crate
//! lives here: raw-pointer vector loads after one bounds check per call.
#![allow(unsafe_code)]

#[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
pub(crate) mod avx512;

#[cfg(all(
    target_arch = "x86_64",
    target_feature = "avx2",
    target_feature = "fma",
    target_feature = "f16c",
    not(target_feature = "avx512f")
))]
pub(crate) mod avx2;

/// The length every row of a tile has, after checking that each weight row holds `len`
/// elements of `size` bytes and each `x` row `len` floats (a layer bug, not a file error:
/// the loader checked every shape).
#[inline(always)]
#[allow(dead_code)]
pub(crate) fn checked_len<const MR: usize, const NR: usize>(
    w: &[&[u8]; MR],
    xs: &[&[f32]; NR],
    size: usize,
) -> usize {
    let len = xs[0].len();
    for x in xs {
        assert!(x.len() == len, "tile rows of unequal length");
    }
    for r in w {
        assert!(r.len() >= len * size, "weight row shorter than x");
    }
    len
}
