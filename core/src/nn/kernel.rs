//! The one inner kernel of every f32 / f16 layer, a register tile of dot products, once per
//! kernel path ([`Kernels`]), and [`multiversion!`](crate::nn::kernel::multiversion), which
//! compiles a layer once per path and runs the one [`kernel_path`] picks at run time.
//!
//! | path | lanes | tile (conv) | reduction |
//! |------|------:|-------------|-----------|
//! | `avx512`, `avx512vnni` | 16 | 4 x 4 | FMA, then a fixed tree (16 at once) |
//! | `avx2` | 8 | 4 x 3; packed layers 16 channels x 6 (`nn::packed_conv`, q8 `nn::q8::packed_conv`) | FMA, then a fixed tree; packed: none (FMA in tap order; q8 `vpmaddwd`, exact) |
//! | `portable` | 8 / 16 | 4 x 4 | mul + add, pairwise |
//!
//! A plain build runs the best path of the CPU it runs on (`nn::kernel_path`); no
//! `-C target-cpu` is needed. Each SIMD layer is a `#[target_feature]` copy of the same generic
//! code, so every kernel of the layer inlines into it with the wide registers.
//!
//! # Bits
//!
//! Every path is deterministic: the same inputs give the same bits on every run, and a dot
//! product's result never depends on its place in a tile (every accumulator does the same
//! arithmetic). The paths differ from one another in the last bits (the SIMD ones fuse the
//! multiply and add and reduce more lanes), by about 1e-6 relative to the sum of `|w x|`; the
//! shared tests below check each path the CPU has exactly against itself and within that
//! tolerance against the scalar reference and the portable path. Golden f32 outputs are
//! therefore exact only for the path that wrote them (q8 is integer arithmetic and exact
//! everywhere).

use super::dot::dotn;
use super::elem::Elem;
pub(crate) use super::kernel_path::{KernelPath, kernel_path};
use super::packed_conv::{LANES, Taps};

/// The kernels of one path, as a type, so that a layer written once is compiled once per path
/// (`multiversion!`). The SIMD implementations (in `nn::simd`) may only run on a CPU that has
/// their features: they are only named inside `multiversion!`'s `#[target_feature]` copies,
/// which run after [`kernel_path`] checked the CPU, and in tests behind
/// [`KernelPath::is_available`].
pub(crate) trait Kernels {
    /// The path these kernels are.
    #[allow(dead_code)]
    const PATH: KernelPath;
    /// Output positions per convolution tile (patches sharing each weight load): 3 or 4.
    const CONV_NR: usize;
    /// `out[m][n] = w[m] . xs[n]`: `MR` weight rows (`xs[0].len()` elements of `E` each, read
    /// from little-endian bytes) dotted with `NR` f32 rows of one length. `PL` is the lane count
    /// of the portable kernel (8 for convolutions, 16 for linear layers); the SIMD kernels use
    /// their register width.
    fn dot_tile<E: Elem, const PL: usize, const MR: usize, const NR: usize>(
        w: [&[u8]; MR],
        xs: [&[f32]; NR],
    ) -> [[f32; NR]; MR];
    /// `R` dot products of `i8` rows with `i16` values (`nn::q8::dot::dot_rows`; off x86_64 that
    /// calls the baseline directly).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    fn dot_rows<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R];
    /// The `MR x NR` dot products of `i8` rows with `u8` rows (`nn::q8::dot::dot_u8_tile`).
    fn dot_u8_tile<const MR: usize, const NR: usize>(
        w: [&[i8]; MR],
        x: [&[u8]; NR],
    ) -> [[i32; NR]; MR];
    /// Whether f16 convolutions widen their weight rows once per pass ([`Kernels::widen`])
    /// instead of converting them in every tile (`nn::conv`): AVX2, where that measured 0.77x
    /// for `paper` f16. The portable path measured no gain, and AVX-512 (16-wide conversion,
    /// f16 already faster than f32 there) was not measured with it.
    const WIDEN_F16: bool = false;
    /// `dst[i]` = element `i` of `src` (little-endian `E`s, `dst.len()` of them) as f32,
    /// exactly: a layer's f16 weight rows widened once for many tiles (`nn::conv`).
    #[inline(always)]
    fn widen<E: Elem>(src: &[u8], dst: &mut [f32]) {
        let mut blocks = dst.chunks_exact_mut(8);
        let mut from = src.chunks_exact(8 * E::SIZE);
        for (d, s) in (&mut blocks).zip(&mut from) {
            d.copy_from_slice(&E::load_block::<8>(s));
        }
        let rest = from.remainder().chunks_exact(E::SIZE);
        for (d, s) in blocks.into_remainder().iter_mut().zip(rest) {
            *d = E::load(s);
        }
    }
    /// Whether the convolutions that can run packed (`nn::packed_conv`) do on this path.
    const PACKED_CONV: bool = false;
    /// `out[n][j] = sum over taps t of w[t][j] * x[bases[n] + offset(t)]`: 16 output channels
    /// (`w` packed `[taps][16]`) at `NR` positions (`nn::packed_conv`). The default is the
    /// scalar reference, for paths that do not set [`Kernels::PACKED_CONV`].
    #[inline(always)]
    fn packed_tile<const NR: usize>(
        w: &[f32],
        x: &[f32],
        bases: [usize; NR],
        taps: Taps,
    ) -> [[f32; LANES]; NR] {
        super::packed_conv::tile_ref(w, x, bases, taps)
    }
    /// The q8 packed tile (`nn::q8::packed_conv`): 16 output channels (`w` packed
    /// `[tap pairs][16][2]` `i16`) at `NR` positions of channel-pair words `x`, exact `i32`
    /// sums. The default is the scalar reference, for paths that do not set
    /// [`Kernels::PACKED_CONV`].
    #[inline(always)]
    fn packed_tile_q8<const NR: usize>(
        w: &[i16],
        x: &[u32],
        bases: [usize; NR],
        taps: Taps,
    ) -> [[i32; LANES]; NR] {
        super::q8::packed_conv::tile_ref(w, x, bases, taps)
    }
}

/// The portable kernels (fixed-width lanes, no fused multiply-add; SSE2 for q8 on x86_64).
pub(crate) struct Portable;

impl Kernels for Portable {
    const PATH: KernelPath = KernelPath::Portable;
    const CONV_NR: usize = 4;
    #[inline(always)]
    fn dot_tile<E: Elem, const PL: usize, const MR: usize, const NR: usize>(
        w: [&[u8]; MR],
        xs: [&[f32]; NR],
    ) -> [[f32; NR]; MR] {
        portable_tile::<E, PL, MR, NR>(w, xs)
    }
    #[inline(always)]
    fn dot_rows<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
        super::q8::dot::dot_rows_baseline(w, x)
    }
    #[inline(always)]
    fn dot_u8_tile<const MR: usize, const NR: usize>(
        w: [&[i8]; MR],
        x: [&[u8]; NR],
    ) -> [[i32; NR]; MR] {
        super::q8::dot::dot_u8_tile_baseline(w, x)
    }
}

/// Output channels per convolution tile (rows of weights sharing each patch load).
pub(crate) const CONV_MR: usize = 4;
/// Weight rows per matrix-vector tile (rows sharing each load of `x`).
pub(crate) const MATVEC_MR: usize = 4;

/// Define `fn $name(args) -> ret { body }` once per kernel path: `body` names the path's
/// [`Kernels`] as `$P`. On x86_64 the SIMD copies are `#[target_feature]` functions, so the
/// `#[inline(always)]` code `body` calls compiles with their registers; the function runs the
/// copy of [`kernel_path`]. Off x86_64 only the portable copy exists.
macro_rules! multiversion {
    ($P:ident => $(#[$meta:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?)
        $(-> $ret:ty)? $body:block) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            // `KernelPath` is named only by the x86_64 arms.
            #[allow(unused_imports)]
            use $crate::nn::kernel_path::{KernelPath, kernel_path};
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma,f16c")]
            #[allow(clippy::too_many_arguments)]
            fn avx2($($arg: $ty),*) $(-> $ret)? {
                type $P = $crate::nn::simd::Avx2;
                $body
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512bw,avx2,fma,f16c")]
            #[allow(clippy::too_many_arguments)]
            fn avx512($($arg: $ty),*) $(-> $ret)? {
                type $P = $crate::nn::simd::Avx512;
                $body
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512bw,avx512vnni,avx2,fma,f16c")]
            #[allow(clippy::too_many_arguments)]
            fn avx512vnni($($arg: $ty),*) $(-> $ret)? {
                type $P = $crate::nn::simd::Avx512Vnni;
                $body
            }
            match kernel_path() {
                // SAFETY: `kernel_path` returns only a path whose features this CPU (and its
                // OS) has, so each copy's instructions exist.
                #[cfg(target_arch = "x86_64")]
                #[allow(unsafe_code)]
                KernelPath::Avx2 => unsafe { avx2($($arg),*) },
                // SAFETY: as above.
                #[cfg(target_arch = "x86_64")]
                #[allow(unsafe_code)]
                KernelPath::Avx512 => unsafe { avx512($($arg),*) },
                // SAFETY: as above.
                #[cfg(target_arch = "x86_64")]
                #[allow(unsafe_code)]
                KernelPath::Avx512Vnni => unsafe { avx512vnni($($arg),*) },
                _ => {
                    type $P = $crate::nn::kernel::Portable;
                    $body
                }
            }
        }
    };
}
pub(crate) use multiversion;

/// The portable tile: each weight row through [`dotn`] (one weight load shared by `NR` rows).
#[inline(always)]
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

/// Run `f` once per kernel path this CPU has, on this thread with that path chosen
/// (`with_kernel_path`), and say loudly on stderr which paths `what` skipped.
#[cfg(test)]
pub(crate) fn for_each_path(what: &str, mut f: impl FnMut(KernelPath)) {
    extern crate std;
    for p in KernelPath::ALL {
        match super::kernel_path::with_kernel_path(p, || f(p)) {
            Ok(()) => std::eprintln!("{what}: path `{p}` checked"),
            Err(e) => std::eprintln!("{what}: path `{p}` SKIPPED: {e}"),
        }
    }
}

/// In a test: run the generic `fn $suite<K: Kernels>()` once per kernel path this CPU has,
/// each as that path's [`Kernels`] ([`for_each_path`] says which were skipped).
#[cfg(test)]
macro_rules! suite_on_each_path {
    ($what:expr, $suite:ident) => {
        $crate::nn::kernel::for_each_path($what, |p| match p {
            $crate::nn::kernel::KernelPath::Portable => $suite::<$crate::nn::kernel::Portable>(),
            #[cfg(target_arch = "x86_64")]
            $crate::nn::kernel::KernelPath::Avx2 => $suite::<$crate::nn::simd::Avx2>(),
            #[cfg(target_arch = "x86_64")]
            $crate::nn::kernel::KernelPath::Avx512 => $suite::<$crate::nn::simd::Avx512>(),
            #[cfg(target_arch = "x86_64")]
            $crate::nn::kernel::KernelPath::Avx512Vnni => $suite::<$crate::nn::simd::Avx512Vnni>(),
            #[cfg(not(target_arch = "x86_64"))]
            _ => unreachable!("only the portable path off x86_64"),
        })
    };
}
#[cfg(test)]
pub(crate) use suite_on_each_path;

#[cfg(test)]
mod tests {
    //! The shared kernel suite: every path this CPU has is checked against the scalar
    //! reference and the portable kernel, for both element types, every tile shape the layers
    //! use and lengths around every lane boundary; a path the CPU lacks is reported as skipped.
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
            "{what}: {a} vs {b} (scale {scale})"
        );
    }

    fn check<K: Kernels, E: Elem, const PL: usize, const MR: usize, const NR: usize>(
        bytes: &[Vec<u8>],
        c: &Case,
        tag: &str,
    ) {
        let tag = std::format!("{} {tag}", K::PATH);
        let w: [&[u8]; MR] = core::array::from_fn(|m| bytes[m].as_slice());
        let xs: [&[f32]; NR] = core::array::from_fn(|n| c.x[n].as_slice());
        let tile = K::dot_tile::<E, PL, MR, NR>(w, xs);
        let port = portable_tile::<E, PL, MR, NR>(w, xs);
        let again = K::dot_tile::<E, PL, MR, NR>(w, xs);
        for m in 0..MR {
            for n in 0..NR {
                let what = std::format!("{tag} {MR}x{NR} len {} ({m},{n})", c.x[0].len());
                assert_eq!(tile[m][n].to_bits(), again[m][n].to_bits(), "{what}: rerun");
                // A product's bits do not depend on its place or the tile's shape.
                let one = K::dot_tile::<E, PL, 1, 1>([w[m]], [xs[n]])[0][0];
                assert_eq!(tile[m][n].to_bits(), one.to_bits(), "{what}: grouping");
                let reference = dot_ref::<E>(w[m], xs[n]);
                assert_close(tile[m][n], reference, &c.w32[m], xs[n], &what);
                assert_close(port[m][n], reference, &c.w32[m], xs[n], &what);
            }
        }
    }

    fn suite<K: Kernels>() {
        let mut rng = Rng::seed(3);
        for len in LENS {
            let c = case(&mut rng, len);
            check::<K, F32, 8, 4, 4>(&c.b32, &c, "f32");
            check::<K, F32, 8, 4, 2>(&c.b32, &c, "f32");
            check::<K, F32, 8, 4, 3>(&c.b32, &c, "f32");
            check::<K, F32, 8, CONV_MR, 4>(&c.b32, &c, "f32");
            check::<K, F32, 16, 4, 1>(&c.b32, &c, "f32");
            check::<K, F32, 16, 1, 3>(&c.b32, &c, "f32");
            check::<K, F16, 8, 4, 4>(&c.b16, &c, "f16");
            check::<K, F16, 8, 4, 2>(&c.b16, &c, "f16");
            check::<K, F16, 8, 4, 3>(&c.b16, &c, "f16");
            check::<K, F16, 16, MATVEC_MR, 1>(&c.b16, &c, "f16");
            check::<K, F16, 16, 3, 1>(&c.b16, &c, "f16");
        }
        f16_exact::<K>();
        widen_exact::<K>();
    }

    /// `widen` gives every finite half's exact f32 (the tiles' own conversion), and f32s as
    /// they are, for lengths around the lane boundaries.
    fn widen_exact<K: Kernels>() {
        let halves: Vec<u16> = (0..=u16::MAX)
            .filter(|&h| half::f16::from_bits(h).is_finite())
            .collect();
        let bytes: Vec<u8> = halves.iter().flat_map(|h| h.to_le_bytes()).collect();
        let mut wide = std::vec![f32::NAN; halves.len()];
        K::widen::<F16>(&bytes, &mut wide);
        for (&h, &v) in halves.iter().zip(&wide) {
            let want = half::f16::from_bits(h).to_f32();
            assert_eq!(v.to_bits(), want.to_bits(), "{} {h:#06x}", K::PATH);
        }
        for len in LENS {
            let mut out = std::vec![f32::NAN; len];
            K::widen::<F16>(&bytes[2..2 + 2 * len], &mut out);
            assert_eq!(out, wide[1..1 + len], "{} f16 len {len}", K::PATH);
            let w: Vec<f32> = (0..len).map(|i| i as f32 - 0.5).collect();
            let b: Vec<u8> = w.iter().flat_map(|v| v.to_le_bytes()).collect();
            K::widen::<F32>(&b, &mut out);
            assert_eq!(out, w, "{} f32 len {len}", K::PATH);
        }
    }

    /// Unit activations: each product is the weight itself, so a wrong conversion shows.
    fn f16_exact<K: Kernels>() {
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
            let got = K::dot_tile::<F16, 16, 1, 1>([&w], [&x])[0][0];
            let want = half::f16::from_bits(h).to_f32();
            assert_eq!(
                got.to_bits(),
                (want + 0.0).to_bits(),
                "{} {h:#06x}",
                K::PATH
            );
        }
    }

    #[test]
    fn every_kernel_matches_the_scalar_reference_and_the_portable_path() {
        suite_on_each_path!("f32/f16 kernel tests", suite);
    }
}
