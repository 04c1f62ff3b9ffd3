//! Explicit x86_64 SIMD kernels (`core::arch`), compiled on every x86_64 build and run where
//! the CPU has their features (`nn::kernel_path`): each path's [`Kernels`] is only named inside
//! `nn::kernel::multiversion!`'s `#[target_feature]` copies, after the dispatch checked the
//! CPU, and in the tests behind `KernelPath::is_available`. The `unsafe` of the crate lives
//! here: raw-pointer vector loads after one bounds check per call.
//!
//! No intrinsic may be called inside a closure (`array::from_fn(|i| _mm512_...)`, `let f = |a|
//! ...`): a closure does not inherit the `#[target_feature]`s of the layer copy it sits in, so
//! its intrinsics are not inlined and every one becomes a call that moves its vectors through
//! memory. That made the AVX-512 paths 2.3x (f32) and 2.6x (q8) slower than they are
//! (docs/performance.md); plain loops and `#[inline(always)]` functions inline properly.
#![allow(unsafe_code)]

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx2;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512;

#[cfg(target_arch = "x86_64")]
pub(crate) use paths::{Avx2, Avx512, Avx512Vnni};

#[cfg(target_arch = "x86_64")]
mod paths {
    use crate::nn::elem::Elem;
    use crate::nn::kernel::{KernelPath, Kernels};
    use crate::nn::packed_conv::{LANES, Taps};
    use crate::nn::q8::dot as q8;

    /// AVX2 + FMA + F16C: 8 f32 lanes, a 4 x 3 convolution tile (the 16 registers hold 12
    /// accumulators, 3 patch vectors and a weight vector; 4 x 3 decided `small` f32 in 0.84x
    /// the time of 4 x 2, 4 x 4 spills: docs/performance.md); q8 widens to `i16` for `vpmaddwd`.
    pub(crate) struct Avx2;
    /// AVX-512 F + BW: 16 f32 lanes, 4 x 4 tiles; q8 widens to `i16` for `vpmaddwd`.
    pub(crate) struct Avx512;
    /// AVX-512 with VNNI: as [`Avx512`], q8 `u8 x i8` by `vpdpbusd`, `i16` by `vpdpwssd`.
    pub(crate) struct Avx512Vnni;

    impl Kernels for Avx2 {
        const PATH: KernelPath = KernelPath::Avx2;
        const WIDEN_F16: bool = true;
        #[inline(always)]
        fn widen<E: Elem>(src: &[u8], dst: &mut [f32]) {
            super::avx2::widen::<E>(src, dst)
        }
        const CONV_NR: usize = 3;
        #[inline(always)]
        fn dot_tile<E: Elem, const PL: usize, const MR: usize, const NR: usize>(
            w: [&[u8]; MR],
            xs: [&[f32]; NR],
        ) -> [[f32; NR]; MR] {
            super::avx2::dot_tile::<E, MR, NR>(w, xs)
        }
        #[inline(always)]
        fn dot_rows<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
            q8::avx2::dot_rows(w, x)
        }
        #[inline(always)]
        fn dot_u8_tile<const MR: usize, const NR: usize>(
            w: [&[i8]; MR],
            x: [&[u8]; NR],
        ) -> [[i32; NR]; MR] {
            q8::avx2::dot_u8_tile(w, x)
        }
        const PACKED_CONV: bool = true;
        #[inline(always)]
        fn packed_tile<const NR: usize>(
            w: &[f32],
            x: &[f32],
            bases: [usize; NR],
            taps: Taps,
        ) -> [[f32; LANES]; NR] {
            super::avx2::packed_tile(w, x, bases, taps)
        }
        #[inline(always)]
        fn packed_tile_q8<const NR: usize>(
            w: &[i16],
            x: &[u32],
            bases: [usize; NR],
            taps: Taps,
        ) -> [[i32; LANES]; NR] {
            super::avx2::packed_tile_q8(w, x, bases, taps)
        }
    }

    impl Kernels for Avx512 {
        const PATH: KernelPath = KernelPath::Avx512;
        const CONV_NR: usize = 4;
        #[inline(always)]
        fn dot_tile<E: Elem, const PL: usize, const MR: usize, const NR: usize>(
            w: [&[u8]; MR],
            xs: [&[f32]; NR],
        ) -> [[f32; NR]; MR] {
            super::avx512::dot_tile::<E, MR, NR>(w, xs)
        }
        #[inline(always)]
        fn dot_rows<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
            q8::avx512::dot_rows::<false, R>(w, x)
        }
        #[inline(always)]
        fn dot_u8_tile<const MR: usize, const NR: usize>(
            w: [&[i8]; MR],
            x: [&[u8]; NR],
        ) -> [[i32; NR]; MR] {
            q8::avx512::dot_u8_tile::<false, MR, NR>(w, x)
        }
    }

    impl Kernels for Avx512Vnni {
        const PATH: KernelPath = KernelPath::Avx512Vnni;
        const CONV_NR: usize = 4;
        #[inline(always)]
        fn dot_tile<E: Elem, const PL: usize, const MR: usize, const NR: usize>(
            w: [&[u8]; MR],
            xs: [&[f32]; NR],
        ) -> [[f32; NR]; MR] {
            super::avx512::dot_tile::<E, MR, NR>(w, xs)
        }
        #[inline(always)]
        fn dot_rows<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
            q8::avx512::dot_rows::<true, R>(w, x)
        }
        #[inline(always)]
        fn dot_u8_tile<const MR: usize, const NR: usize>(
            w: [&[i8]; MR],
            x: [&[u8]; NR],
        ) -> [[i32; NR]; MR] {
            q8::avx512::dot_u8_tile::<true, MR, NR>(w, x)
        }
    }
}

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
