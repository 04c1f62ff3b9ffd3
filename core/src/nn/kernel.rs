//! The one inner kernel of every f32 / f16 layer: a register tile of dot products, chosen at
//! compile time among the explicit SIMD kernels and the portable one.
//!
//! | path | chosen when (compile time) | lanes | tile (conv) | reduction |
//! |------|----------------------------|------:|-------------|-----------|
//! | `avx512` | `target_feature = "avx512f"` (x86_64) | 16 | 4 x 4 | FMA, then a fixed tree (16 at once) |
//! | `avx2` | `avx2`, `fma` and `f16c`, no `avx512f` (x86_64) | 8 | 4 x 2 | FMA, then a fixed tree |
//! | `portable` | anything else (Cortex-M, plain x86_64 builds) | 8 / 16 | 4 x 4 | mul + add, pairwise |
//!
//! Build with `RUSTFLAGS="-C target-cpu=native"` (or `-C target-feature=+avx2,+fma,+f16c`) to get
//! a SIMD path on x86_64; a plain build stays portable. [`KERNEL_PATH`] says which one a build
//! runs.
//!
//! # Bits
//!
//! Every path is deterministic: the same inputs give the same bits on every run, and a dot
//! product's result never depends on its place in a tile (every accumulator does the same
//! arithmetic). The paths differ from one another in the last bits (the SIMD ones fuse the
//! multiply and add and reduce more lanes), by about 1e-6 relative to the sum of `|w x|`; the
//! shared tests below check each path exactly against itself and within that tolerance against
//! the scalar reference and the portable path. Golden f32 outputs are therefore exact only for
//! the path that wrote them (q8 is integer arithmetic and exact everywhere).

use super::dot::dotn;
use super::elem::Elem;

/// The kernel path of this build: `"avx512"`, `"avx2"` or `"portable"`.
pub const KERNEL_PATH: &str = if cfg!(all(target_arch = "x86_64", target_feature = "avx512f")) {
    "avx512"
} else if cfg!(all(
    target_arch = "x86_64",
    target_feature = "avx2",
    target_feature = "fma",
    target_feature = "f16c"
)) {
    "avx2"
} else {
    "portable"
};

/// Output channels per convolution tile (rows of weights sharing each patch load).
pub(crate) const CONV_MR: usize = 4;
/// Output positions per convolution tile (patches sharing each weight load).
pub(crate) const CONV_NR: usize = if cfg!(all(
    target_arch = "x86_64",
    target_feature = "avx2",
    not(target_feature = "avx512f")
)) {
    2
} else {
    4
};
/// Weight rows per matrix-vector tile (rows sharing each load of `x`).
pub(crate) const MATVEC_MR: usize = 4;

/// `out[m][n] = w[m] . xs[n]`: `MR` weight rows (`xs[0].len()` elements of `E` each, read from
/// little-endian bytes) dotted with `NR` f32 rows of one length, on this build's path. `PL` is
/// the lane count of the portable kernel (8 for convolutions, 16 for linear layers, as before
/// the SIMD paths existed); the SIMD kernels use their register width.
#[inline(always)]
pub(crate) fn dot_tile<E: Elem, const PL: usize, const MR: usize, const NR: usize>(
    w: [&[u8]; MR],
    xs: [&[f32]; NR],
) -> [[f32; NR]; MR] {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
    {
        super::simd::avx512::dot_tile::<E, MR, NR>(w, xs)
    }
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "avx2",
        target_feature = "fma",
        target_feature = "f16c",
        not(target_feature = "avx512f")
    ))]
    {
        super::simd::avx2::dot_tile::<E, MR, NR>(w, xs)
    }
    #[cfg(not(all(
        target_arch = "x86_64",
        any(
            target_feature = "avx512f",
            all(
                target_feature = "avx2",
                target_feature = "fma",
                target_feature = "f16c"
            )
        )
    )))]
    {
        portable_tile::<E, PL, MR, NR>(w, xs)
    }
}

/// The portable tile: each weight row through [`dotn`] (one weight load shared by `NR` rows).
/// Dead code in SIMD builds outside the tests, which compare against it.
#[inline(always)]
#[allow(dead_code)]
pub(crate) fn portable_tile<E: Elem, const PL: usize, const MR: usize, const NR: usize>(
    w: [&[u8]; MR],
    xs: [&[f32]; NR],
) -> [[f32; NR]; MR] {
    let mut out = [[0.0; NR]; MR];
    for m in 0..MR {
        out[m] = dotn::<E, PL, NR>(w[m], xs);
    }
    out
}

/// The scalar reference: one accumulator, in index order.
#[cfg(test)]
pub(crate) fn dot_ref<E: Elem>(w: &[u8], x: &[f32]) -> f32 {
    let mut s = 0.0;
    for (i, &xi) in x.iter().enumerate() {
        s += E::load(&w[i * E::SIZE..]) * xi;
    }
    s
}

#[cfg(test)]
mod tests {
    //! The shared kernel suite: whatever path this build runs is checked against the scalar
    //! reference and the portable kernel, for both element types, every tile shape the layers
    //! use and lengths around every lane boundary.
    extern crate std;
    use super::super::elem::{F16, F32};
    use super::*;
    use crate::rng::Rng;
    use std::vec::Vec;

    const LENS: [usize; 14] = [0, 1, 7, 8, 9, 15, 16, 17, 31, 48, 63, 192, 577, 3136];

    struct Case {
        w32: Vec<Vec<f32>>,
        b32: Vec<Vec<u8>>,
        b16: Vec<Vec<u8>>,
        x: Vec<Vec<f32>>,
    }

    fn case(rng: &mut Rng, len: usize) -> Case {
        let w32: Vec<Vec<f32>> = (0..4)
            .map(|_| (0..len).map(|_| rng.next_f32() - 0.5).collect())
            .collect();
        let b32 = w32
            .iter()
            .map(|r| r.iter().flat_map(|v| v.to_le_bytes()).collect())
            .collect();
        let b16 = w32
            .iter()
            .map(|r| {
                r.iter()
                    .flat_map(|&v| half::f16::from_f32(v).to_bits().to_le_bytes())
                    .collect()
            })
            .collect();
        let x = (0..4)
            .map(|_| (0..len).map(|_| rng.next_f32() * 2.0 - 1.0).collect())
            .collect();
        Case { w32, b32, b16, x }
    }

    /// `|a - b| <= 1e-5 * sum |w x|`: what reordering and fusing can change.
    fn assert_close(a: f32, b: f32, w: &[f32], x: &[f32], what: &str) {
        let scale: f32 = w.iter().zip(x).map(|(w, x)| (w * x).abs()).sum();
        assert!(
            (a - b).abs() <= 1e-5 * scale.max(1e-6),
            "{what}: {a} vs {b} (scale {scale}, path {KERNEL_PATH})"
        );
    }

    fn check<E: Elem, const PL: usize, const MR: usize, const NR: usize>(
        bytes: &[Vec<u8>],
        c: &Case,
        tag: &str,
    ) {
        let w: [&[u8]; MR] = core::array::from_fn(|m| bytes[m].as_slice());
        let xs: [&[f32]; NR] = core::array::from_fn(|n| c.x[n].as_slice());
        let tile = dot_tile::<E, PL, MR, NR>(w, xs);
        let port = portable_tile::<E, PL, MR, NR>(w, xs);
        let again = dot_tile::<E, PL, MR, NR>(w, xs);
        for m in 0..MR {
            for n in 0..NR {
                let what = std::format!("{tag} {MR}x{NR} len {} ({m},{n})", c.x[0].len());
                assert_eq!(tile[m][n].to_bits(), again[m][n].to_bits(), "{what}: rerun");
                // A product's bits do not depend on its place or the tile's shape.
                let one = dot_tile::<E, PL, 1, 1>([w[m]], [xs[n]])[0][0];
                assert_eq!(tile[m][n].to_bits(), one.to_bits(), "{what}: grouping");
                let reference = dot_ref::<E>(w[m], xs[n]);
                assert_close(tile[m][n], reference, &c.w32[m], xs[n], &what);
                assert_close(port[m][n], reference, &c.w32[m], xs[n], &what);
            }
        }
    }

    #[test]
    fn every_kernel_matches_the_scalar_reference_and_the_portable_path() {
        std::eprintln!("kernel tests: path `{KERNEL_PATH}`");
        if KERNEL_PATH == "portable" {
            std::eprintln!(
                "kernel tests: NO SIMD kernel is checked in this build (portable only); run \
                 them with RUSTFLAGS=\"-C target-cpu=native\" on x86_64"
            );
        }
        let mut rng = Rng::seed(3);
        for len in LENS {
            let c = case(&mut rng, len);
            check::<F32, 8, 4, 4>(&c.b32, &c, "f32");
            check::<F32, 8, 4, 2>(&c.b32, &c, "f32");
            check::<F32, 8, CONV_MR, CONV_NR>(&c.b32, &c, "f32");
            check::<F32, 16, 4, 1>(&c.b32, &c, "f32");
            check::<F32, 16, 1, 3>(&c.b32, &c, "f32");
            check::<F16, 8, 4, 4>(&c.b16, &c, "f16");
            check::<F16, 8, 4, 2>(&c.b16, &c, "f16");
            check::<F16, 16, MATVEC_MR, 1>(&c.b16, &c, "f16");
            check::<F16, 16, 3, 1>(&c.b16, &c, "f16");
        }
    }

    #[test]
    fn f16_weights_are_converted_exactly() {
        // Unit activations: each product is the weight itself, so a wrong conversion shows.
        let mut rng = Rng::seed(5);
        let halves: Vec<u16> = (0..64)
            .map(|_| {
                loop {
                    let h = rng.below(65536) as u16;
                    if half::f16::from_bits(h).is_finite() {
                        break h;
                    }
                }
            })
            .collect();
        for (i, &h) in halves.iter().enumerate() {
            let mut w = [0u8; 64 * 2];
            w[i * 2..i * 2 + 2].copy_from_slice(&h.to_le_bytes());
            let mut x = [0.0f32; 64];
            x[i] = 1.0;
            let got = dot_tile::<F16, 16, 1, 1>([&w], [&x])[0][0];
            let want = half::f16::from_bits(h).to_f32();
            assert_eq!(got.to_bits(), (want + 0.0).to_bits(), "{h:#06x}");
        }
    }
}
