//! Integer dot products, the inner loop of every q8 layer: `i8` weight rows against `i16`
//! activations (8-bit values widened once, or the Q15 state; [`dot_rows`]) or against `u8`
//! activation rows ([`dot_u8_tile`], the convolutions' GEMM tile, reading the weights and the
//! im2col patches as they are). Sums are exact in `i32` for every layer the loader accepts, so
//! every path gives the same bits.
//!
//! On x86_64, the portable path runs SSE2 (always present there) `pmaddwd`: eight `i16`
//! products summed in pairs into four `i32` lanes per instruction (`sse2`). The `avx2` and
//! `avx512` paths run its 256- and 512-bit forms on bytes widened to `i16` (exact: a product
//! of a `u8` and an `i8` fits `i16`'s pair sums in `i32`, unlike `vpmaddubsw`, whose `i16` pair
//! sums saturate), and `avx512vnni` runs the `u8 x i8` tile with `vpdpbusd`: 64 products summed
//! in fours into sixteen `i32` lanes per instruction, no widening. Elsewhere a portable loop in
//! fixed lanes. [`dot_rows`] and [`dot_u8_tile`] run the path `nn::kernel_path` chose; a
//! layer compiled per path (`multiversion!`) calls its path's [`Kernels`] directly. The shared
//! test checks every path the CPU has against the scalar reference, for equality.

#[cfg(target_arch = "x86_64")]
use crate::nn::kernel::KernelPath;
use crate::nn::kernel::kernel_path;

/// Elements per block: one 128-bit vector of `i16`.
const B: usize = 8;

/// `R` dot products of the `i8` rows `w` with `x` (each row at least `x.len()` long), on the
/// path [`kernel_path`] chose.
#[inline]
pub(crate) fn dot_rows<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
    match kernel_path() {
        #[cfg(target_arch = "x86_64")]
        KernelPath::Avx2 => tf::dot_rows_avx2(w, x),
        #[cfg(target_arch = "x86_64")]
        KernelPath::Avx512 => tf::dot_rows_avx512(w, x),
        #[cfg(target_arch = "x86_64")]
        KernelPath::Avx512Vnni => tf::dot_rows_avx512vnni(w, x),
        _ => dot_rows_baseline(w, x),
    }
}

/// The `MR x NR` dot products of the `i8` weight rows `w` with the `u8` rows `x` (all
/// `x[0].len()` long; each weight row at least that long), on the path [`kernel_path`] chose.
#[inline]
pub(crate) fn dot_u8_tile<const MR: usize, const NR: usize>(
    w: [&[i8]; MR],
    x: [&[u8]; NR],
) -> [[i32; NR]; MR] {
    match kernel_path() {
        #[cfg(target_arch = "x86_64")]
        KernelPath::Avx2 => tf::dot_u8_tile_avx2(w, x),
        #[cfg(target_arch = "x86_64")]
        KernelPath::Avx512 => tf::dot_u8_tile_avx512(w, x),
        #[cfg(target_arch = "x86_64")]
        KernelPath::Avx512Vnni => tf::dot_u8_tile_avx512vnni(w, x),
        _ => dot_u8_tile_baseline(w, x),
    }
}

/// The `#[target_feature]` entries of [`dot_rows`] and [`dot_u8_tile`] per path.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod tf {
    use crate::nn::kernel::Kernels;
    use crate::nn::simd::{Avx2, Avx512, Avx512Vnni};

    macro_rules! entries {
        ($rows:ident, $tile:ident, $k:ty, $features:literal) => {
            #[target_feature(enable = $features)]
            fn $rows<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
                <$k>::dot_rows(w, x)
            }
            #[target_feature(enable = $features)]
            fn $tile<const MR: usize, const NR: usize>(
                w: [&[i8]; MR],
                x: [&[u8]; NR],
            ) -> [[i32; NR]; MR] {
                <$k>::dot_u8_tile(w, x)
            }
        };
    }
    entries!(rows_avx2, tile_avx2, Avx2, "avx2,fma,f16c");
    entries!(rows_avx512, tile_avx512, Avx512, "avx512f,avx512bw,avx2");
    entries!(
        rows_vnni,
        tile_vnni,
        Avx512Vnni,
        "avx512f,avx512bw,avx512vnni,avx2"
    );

    macro_rules! safe {
        ($name:ident, $rows:ident, $tile_name:ident, $tile:ident) => {
            #[inline]
            pub(super) fn $name<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
                // SAFETY: only called when `kernel_path` chose this path, which it does only
                // on a CPU with its features.
                unsafe { $rows(w, x) }
            }
            #[inline]
            pub(super) fn $tile_name<const MR: usize, const NR: usize>(
                w: [&[i8]; MR],
                x: [&[u8]; NR],
            ) -> [[i32; NR]; MR] {
                // SAFETY: as above.
                unsafe { $tile(w, x) }
            }
        };
    }
    safe!(dot_rows_avx2, rows_avx2, dot_u8_tile_avx2, tile_avx2);
    safe!(
        dot_rows_avx512,
        rows_avx512,
        dot_u8_tile_avx512,
        tile_avx512
    );
    safe!(
        dot_rows_avx512vnni,
        rows_vnni,
        dot_u8_tile_avx512vnni,
        tile_vnni
    );
}

/// [`dot_rows`] of the portable path: SSE2 on x86_64, else the portable loop.
#[inline(always)]
pub(crate) fn dot_rows_baseline<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
    #[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
    {
        sse2::dot_rows(w, x)
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
    {
        dot_rows_portable(w, x)
    }
}

/// [`dot_u8_tile`] of the portable path: SSE2 on x86_64, else the portable loop.
#[inline(always)]
pub(crate) fn dot_u8_tile_baseline<const MR: usize, const NR: usize>(
    w: [&[i8]; MR],
    x: [&[u8]; NR],
) -> [[i32; NR]; MR] {
    #[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
    {
        sse2::dot_u8_tile(w, x)
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
    {
        dot_u8_tile_portable(w, x)
    }
}

/// The shape checks of every [`dot_u8_tile`] path: the common length of `x`'s rows.
#[inline(always)]
fn tile_len<const MR: usize, const NR: usize>(w: &[&[i8]; MR], x: &[&[u8]; NR]) -> usize {
    let len = x[0].len();
    for r in x {
        assert!(r.len() == len, "tile rows of unequal length");
    }
    for r in w {
        assert!(r.len() >= len, "weight row shorter than x");
    }
    len
}

/// The products of `k in from..len`, one at a time (the tails of the vector paths).
#[inline(always)]
#[allow(dead_code)]
fn tile_tail<const MR: usize, const NR: usize>(
    w: &[&[i8]; MR],
    x: &[&[u8]; NR],
    from: usize,
    out: &mut [[i32; NR]; MR],
) {
    let len = x[0].len();
    for m in 0..MR {
        for n in 0..NR {
            for k in from..len {
                out[m][n] += w[m][k] as i32 * x[n][k] as i32;
            }
        }
    }
}

/// Portable [`dot_rows`]: `B` lanes per row, then the tail.
#[inline(always)]
#[allow(dead_code)]
pub(crate) fn dot_rows_portable<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
    let len = x.len();
    let whole = len / B * B;
    let mut acc = [[0i32; B]; R];
    for (blk, xb) in x[..whole].chunks_exact(B).enumerate() {
        for (a, wr) in acc.iter_mut().zip(w) {
            let wb = &wr[blk * B..blk * B + B];
            for j in 0..B {
                a[j] += wb[j] as i32 * xb[j] as i32;
            }
        }
    }
    let mut out = [0i32; R];
    for r in 0..R {
        out[r] = acc[r].iter().sum();
        for i in whole..len {
            out[r] += w[r][i] as i32 * x[i] as i32;
        }
    }
    out
}

/// Portable [`dot_u8_tile`].
#[inline(always)]
#[allow(dead_code)]
pub(crate) fn dot_u8_tile_portable<const MR: usize, const NR: usize>(
    w: [&[i8]; MR],
    x: [&[u8]; NR],
) -> [[i32; NR]; MR] {
    let len = tile_len(&w, &x);
    let whole = len / B * B;
    let mut acc = [[[0i32; B]; NR]; MR];
    for blk in 0..whole / B {
        for m in 0..MR {
            let wb = &w[m][blk * B..blk * B + B];
            for n in 0..NR {
                let xb = &x[n][blk * B..blk * B + B];
                for j in 0..B {
                    acc[m][n][j] += wb[j] as i32 * xb[j] as i32;
                }
            }
        }
    }
    let mut out = [[0i32; NR]; MR];
    for m in 0..MR {
        for n in 0..NR {
            out[m][n] = acc[m][n].iter().sum();
        }
    }
    tile_tail(&w, &x, whole, &mut out);
    out
}

/// The scalar reference: one accumulator, in index order.
#[cfg(test)]
pub(crate) fn dot_ref(w: &[i32], x: &[i32]) -> i32 {
    w.iter().zip(x).map(|(a, b)| a * b).sum()
}

#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
#[allow(unsafe_code)]
mod sse2 {
    use super::B;
    use core::arch::x86_64::*;

    /// Eight `i8` at `p`, sign-extended to `i16`.
    ///
    /// # Safety
    ///
    /// `p` points at 8 readable bytes.
    #[inline(always)]
    unsafe fn load_i8x8(p: *const i8) -> __m128i {
        // SAFETY: the caller guarantees 8 readable bytes; the load is unaligned.
        unsafe {
            let v = _mm_loadl_epi64(p as *const __m128i);
            _mm_srai_epi16(_mm_unpacklo_epi8(v, v), 8)
        }
    }

    /// Eight `i16` at `p`.
    ///
    /// # Safety
    ///
    /// `p` points at 16 readable bytes.
    #[inline(always)]
    unsafe fn load_i16x8(p: *const i16) -> __m128i {
        // SAFETY: the caller guarantees 16 readable bytes; the load is unaligned.
        unsafe { _mm_loadu_si128(p as *const __m128i) }
    }

    #[inline(always)]
    fn hsum(v: __m128i) -> i32 {
        let mut lanes = [0i32; 4];
        // SAFETY: `lanes` is 16 writable bytes; the store is unaligned.
        unsafe { _mm_storeu_si128(lanes.as_mut_ptr() as *mut __m128i, v) };
        lanes[0]
            .wrapping_add(lanes[1])
            .wrapping_add(lanes[2])
            .wrapping_add(lanes[3])
    }

    #[inline(always)]
    pub(super) fn dot_rows<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
        let len = x.len();
        for r in &w {
            assert!(r.len() >= len, "weight row shorter than x");
        }
        let whole = len / B * B;
        // SAFETY: zeroing needs no memory access.
        let mut acc = [unsafe { _mm_setzero_si128() }; R];
        let mut i = 0;
        while i < whole {
            // SAFETY: `i + 8 <= whole <= len`, and every row holds `len` elements (asserted).
            unsafe {
                let xv = load_i16x8(x.as_ptr().add(i));
                for r in 0..R {
                    let wv = load_i8x8(w[r].as_ptr().add(i));
                    acc[r] = _mm_add_epi32(acc[r], _mm_madd_epi16(wv, xv));
                }
            }
            i += B;
        }
        let mut out = [0i32; R];
        for r in 0..R {
            out[r] = hsum(acc[r]);
            for k in whole..len {
                out[r] += w[r][k] as i32 * x[k] as i32;
            }
        }
        out
    }

    #[inline(always)]
    pub(super) fn dot_u8_tile<const MR: usize, const NR: usize>(
        w: [&[i8]; MR],
        x: [&[u8]; NR],
    ) -> [[i32; NR]; MR] {
        let len = super::tile_len(&w, &x);
        let whole = len / B * B;
        // SAFETY: zeroing needs no memory access.
        let mut acc = [[unsafe { _mm_setzero_si128() }; NR]; MR];
        let mut i = 0;
        while i < whole {
            // SAFETY: `i + 8 <= whole <= len`, and every row holds `len` elements (checked).
            unsafe {
                let mut xv = [_mm_setzero_si128(); NR];
                for n in 0..NR {
                    let v = _mm_loadl_epi64(x[n].as_ptr().add(i) as *const __m128i);
                    xv[n] = _mm_unpacklo_epi8(v, _mm_setzero_si128());
                }
                for m in 0..MR {
                    let wv = load_i8x8(w[m].as_ptr().add(i));
                    for n in 0..NR {
                        acc[m][n] = _mm_add_epi32(acc[m][n], _mm_madd_epi16(wv, xv[n]));
                    }
                }
            }
            i += B;
        }
        let mut out = [[0i32; NR]; MR];
        for m in 0..MR {
            for n in 0..NR {
                out[m][n] = hsum(acc[m][n]);
            }
        }
        super::tile_tail(&w, &x, whole, &mut out);
        out
    }
}

/// AVX2: only run inlined into `#[target_feature(enable = "avx2")]` code (see the module doc).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
pub(crate) mod avx2 {
    use core::arch::x86_64::*;

    /// Elements per block: one 256-bit vector of `i16`.
    const V: usize = 16;

    /// The sum of the 8 lanes (wrapping, so in any order the same bits): halves, then pairs.
    #[inline(always)]
    fn hsum(v: __m256i) -> i32 {
        // SAFETY: register-only AVX2 / SSE2 operations.
        unsafe {
            let s = _mm_add_epi32(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
            let s = _mm_add_epi32(s, _mm_shuffle_epi32::<0b01_00_11_10>(s));
            let s = _mm_add_epi32(s, _mm_shuffle_epi32::<0b10_11_00_01>(s));
            _mm_cvtsi128_si32(s)
        }
    }

    /// The lane sums of four vectors at once (`vphaddd`), as [`hsum`] of each gives them.
    #[inline(always)]
    fn hsum4(v: [__m256i; 4]) -> [i32; 4] {
        let mut out = [0i32; 4];
        // SAFETY: register-only AVX2 / SSE2 operations; `out` is 16 writable bytes.
        unsafe {
            let ab = _mm256_hadd_epi32(v[0], v[1]);
            let cd = _mm256_hadd_epi32(v[2], v[3]);
            let abcd = _mm256_hadd_epi32(ab, cd);
            let s = _mm_add_epi32(
                _mm256_castsi256_si128(abcd),
                _mm256_extracti128_si256::<1>(abcd),
            );
            _mm_storeu_si128(out.as_mut_ptr() as *mut __m128i, s);
        }
        out
    }

    /// [`hsum`] of every vector, four at a time by [`hsum4`].
    #[inline(always)]
    fn hsums<const N: usize>(v: &[__m256i; N]) -> [i32; N] {
        let mut out = [0i32; N];
        let mut n = 0;
        while n + 4 <= N {
            let s = hsum4([v[n], v[n + 1], v[n + 2], v[n + 3]]);
            out[n..n + 4].copy_from_slice(&s);
            n += 4;
        }
        while n < N {
            out[n] = hsum(v[n]);
            n += 1;
        }
        out
    }

    #[inline(always)]
    pub(crate) fn dot_rows<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
        let len = x.len();
        for r in &w {
            assert!(r.len() >= len, "weight row shorter than x");
        }
        let whole = len / V * V;
        // SAFETY: zeroing needs no memory access.
        let mut acc = [unsafe { _mm256_setzero_si256() }; R];
        let mut i = 0;
        while i < whole {
            // SAFETY: `i + 16 <= whole <= len`, and every row holds `len` elements (asserted);
            // the loads are unaligned.
            unsafe {
                let xv = _mm256_loadu_si256(x.as_ptr().add(i) as *const __m256i);
                for r in 0..R {
                    let wb = _mm_loadu_si128(w[r].as_ptr().add(i) as *const __m128i);
                    let wv = _mm256_cvtepi8_epi16(wb);
                    acc[r] = _mm256_add_epi32(acc[r], _mm256_madd_epi16(wv, xv));
                }
            }
            i += V;
        }
        let mut out = hsums(&acc);
        for r in 0..R {
            for k in whole..len {
                out[r] += w[r][k] as i32 * x[k] as i32;
            }
        }
        out
    }

    /// The `MR x NR` tile two weight rows at a time ([`rows2`]): a whole `4 x 4` tile's 16
    /// accumulators, 4 patch vectors and a weight vector would need 21 of AVX2's 16 registers
    /// and spill; two rows use 2 NR + NR + 1 (13 for NR = 4), at the cost of widening each patch
    /// block once per pair of rows. Integer sums: the grouping changes no bit.
    #[inline(always)]
    pub(crate) fn dot_u8_tile<const MR: usize, const NR: usize>(
        w: [&[i8]; MR],
        x: [&[u8]; NR],
    ) -> [[i32; NR]; MR] {
        let len = super::tile_len(&w, &x);
        let whole = len / V * V;
        let mut out = [[0i32; NR]; MR];
        let mut m = 0;
        while m + 2 <= MR {
            let pair = rows2::<2, NR>([w[m], w[m + 1]], x, whole);
            out[m] = pair[0];
            out[m + 1] = pair[1];
            m += 2;
        }
        if m < MR {
            out[m] = rows2::<1, NR>([w[m]], x, whole)[0];
        }
        super::tile_tail(&w, &x, whole, &mut out);
        out
    }

    /// The whole blocks (`..whole`) of `R <= 2` weight rows dotted with `NR` patches.
    #[inline(always)]
    fn rows2<const R: usize, const NR: usize>(
        w: [&[i8]; R],
        x: [&[u8]; NR],
        whole: usize,
    ) -> [[i32; NR]; R] {
        // SAFETY: zeroing needs no memory access.
        let mut acc = [[unsafe { _mm256_setzero_si256() }; NR]; R];
        let mut i = 0;
        while i < whole {
            // SAFETY: `i + V <= whole <= len`, and every row holds `len` elements (checked by
            // `tile_len` in the caller).
            unsafe {
                let mut xv = [_mm256_setzero_si256(); NR];
                for n in 0..NR {
                    let v = _mm_loadu_si128(x[n].as_ptr().add(i) as *const __m128i);
                    xv[n] = _mm256_cvtepu8_epi16(v);
                }
                for m in 0..R {
                    let wb = _mm_loadu_si128(w[m].as_ptr().add(i) as *const __m128i);
                    let wv = _mm256_cvtepi8_epi16(wb);
                    for n in 0..NR {
                        acc[m][n] = _mm256_add_epi32(acc[m][n], _mm256_madd_epi16(wv, xv[n]));
                    }
                }
            }
            i += V;
        }
        let mut out = [[0i32; NR]; R];
        for m in 0..R {
            out[m] = hsums(&acc[m]);
        }
        out
    }
}

/// AVX-512 F + BW (and VNNI where `VNNI`): only run inlined into `#[target_feature]` code
/// with those features (see the module doc).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
pub(crate) mod avx512 {
    use core::arch::x86_64::*;

    /// Elements per block: one 512-bit vector of `i16`.
    const V: usize = 32;

    /// `acc + pmaddwd(a, b)`: one `vpdpwssd` with VNNI.
    #[inline(always)]
    fn madd_add<const VNNI: bool>(acc: __m512i, a: __m512i, b: __m512i) -> __m512i {
        // SAFETY: register arithmetic only (VNNI only where the caller's path has it).
        unsafe {
            if VNNI {
                _mm512_dpwssd_epi32(acc, a, b)
            } else {
                _mm512_add_epi32(acc, _mm512_madd_epi16(a, b))
            }
        }
    }

    #[inline(always)]
    fn hsum(v: __m512i) -> i32 {
        let mut lanes = [0i32; 16];
        // SAFETY: `lanes` is 64 writable bytes; the store is unaligned.
        unsafe { _mm512_storeu_si512(lanes.as_mut_ptr() as *mut __m512i, v) };
        lanes.iter().fold(0i32, |s, &l| s.wrapping_add(l))
    }

    #[inline(always)]
    pub(crate) fn dot_rows<const VNNI: bool, const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
        let len = x.len();
        for r in &w {
            assert!(r.len() >= len, "weight row shorter than x");
        }
        let whole = len / V * V;
        // SAFETY: zeroing needs no memory access.
        let mut acc = [unsafe { _mm512_setzero_si512() }; R];
        let mut i = 0;
        while i < whole {
            // SAFETY: `i + 32 <= whole <= len`, and every row holds `len` elements (asserted);
            // the loads are unaligned.
            unsafe {
                let xv = _mm512_loadu_si512(x.as_ptr().add(i) as *const __m512i);
                for r in 0..R {
                    let wb = _mm256_loadu_si256(w[r].as_ptr().add(i) as *const __m256i);
                    let wv = _mm512_cvtepi8_epi16(wb);
                    acc[r] = madd_add::<VNNI>(acc[r], wv, xv);
                }
            }
            i += V;
        }
        let mut out = [0i32; R];
        for r in 0..R {
            out[r] = hsum(acc[r]);
            for k in whole..len {
                out[r] += w[r][k] as i32 * x[k] as i32;
            }
        }
        out
    }

    /// One block of [`dot_u8_tile`]: `acc += w . x` lane-wise over `V` (no VNNI: widened to
    /// `i16`, `vpmaddwd`) or `2 V` bytes (VNNI: `vpdpbusd`, `u8 x i8` as they are), both with
    /// `mask` selecting the valid bytes (the rest read as 0).
    ///
    /// # Safety
    ///
    /// The bytes `mask` selects at `w` and `x` are readable.
    #[inline(always)]
    unsafe fn block<const VNNI: bool>(
        acc: __m512i,
        w: *const i8,
        x: *const u8,
        mask: u64,
    ) -> __m512i {
        // SAFETY: masked loads read only the selected bytes (the caller's guarantee).
        unsafe {
            if VNNI {
                let xv = _mm512_maskz_loadu_epi8(mask, x as *const i8);
                let wv = _mm512_maskz_loadu_epi8(mask, w);
                _mm512_dpbusd_epi32(acc, xv, wv)
            } else {
                let xv = _mm512_cvtepu8_epi16(_mm256_maskz_loadu_epi8(mask as u32, x as *const i8));
                let wv = _mm512_cvtepi8_epi16(_mm256_maskz_loadu_epi8(mask as u32, w));
                madd_add::<false>(acc, wv, xv)
            }
        }
    }

    /// Bytes per [`block`].
    const fn block_len(vnni: bool) -> usize {
        if vnni { 2 * V } else { V }
    }

    /// The lane sums of 16 vectors, in their order, in one vector (a fixed tree: pairs of
    /// 32-bit lanes, of 64-bit lanes, then of 128-bit lanes).
    #[inline(always)]
    fn reduce16(v: &[__m512i; 16]) -> __m512i {
        // `#[inline(always)]` functions, not closures: a closure does not inherit the
        // caller's `#[target_feature]`s, so its intrinsics stay calls (measured: they took
        // over half of a `small` q8 decision).
        #[inline(always)]
        fn four(a: __m512i, b: __m512i, c: __m512i, d: __m512i) -> __m512i {
            // SAFETY: register shuffles and adds only, inlined into the AVX-512 caller.
            unsafe {
                let ab = _mm512_add_epi32(_mm512_unpacklo_epi32(a, b), _mm512_unpackhi_epi32(a, b));
                let cd = _mm512_add_epi32(_mm512_unpacklo_epi32(c, d), _mm512_unpackhi_epi32(c, d));
                // Per 128-bit lane: partial sums of a, b, c, d.
                _mm512_add_epi32(_mm512_unpacklo_epi64(ab, cd), _mm512_unpackhi_epi64(ab, cd))
            }
        }
        let q = [
            four(v[0], v[1], v[2], v[3]),
            four(v[4], v[5], v[6], v[7]),
            four(v[8], v[9], v[10], v[11]),
            four(v[12], v[13], v[14], v[15]),
        ];
        #[inline(always)]
        fn pair(a: __m512i, b: __m512i) -> __m512i {
            // SAFETY: as in `four`.
            unsafe {
                _mm512_add_epi32(
                    _mm512_shuffle_i64x2::<0b10_00_10_00>(a, b),
                    _mm512_shuffle_i64x2::<0b11_01_11_01>(a, b),
                )
            }
        }
        pair(pair(q[0], q[1]), pair(q[2], q[3]))
    }

    #[inline(always)]
    pub(crate) fn dot_u8_tile<const VNNI: bool, const MR: usize, const NR: usize>(
        w: [&[i8]; MR],
        x: [&[u8]; NR],
    ) -> [[i32; NR]; MR] {
        let len = super::tile_len(&w, &x);
        let block_bytes = block_len(VNNI);
        // SAFETY: zeroing needs no memory access.
        let mut acc = [[unsafe { _mm512_setzero_si512() }; NR]; MR];
        let mut i = 0;
        while i < len {
            let n_valid = (len - i).min(block_bytes);
            let mask = if n_valid == 64 {
                u64::MAX
            } else {
                (1u64 << n_valid) - 1
            };
            // SAFETY: the mask selects bytes `i..i + n_valid`, below `len`, and every row
            // holds `len` elements (checked).
            unsafe {
                for m in 0..MR {
                    for n in 0..NR {
                        let (wp, xp) = (w[m].as_ptr().add(i), x[n].as_ptr().add(i));
                        acc[m][n] = block::<VNNI>(acc[m][n], wp, xp, mask);
                    }
                }
            }
            i += block_bytes;
        }
        let mut out = [[0i32; NR]; MR];
        if MR * NR == 16 {
            // A loop, not `array::from_fn`: a closure does not inherit the caller's
            // `#[target_feature]`s, and would move the vectors through memory.
            let mut flat = [acc[0][0]; 16];
            for k in 0..16 {
                flat[k] = acc[k / NR][k % NR];
            }
            let mut sums = [0i32; 16];
            // SAFETY: `sums` is 64 writable bytes; the store is unaligned.
            unsafe { _mm512_storeu_si512(sums.as_mut_ptr() as *mut __m512i, reduce16(&flat)) };
            for (k, s) in sums.iter().enumerate() {
                out[k / NR][k % NR] = *s;
            }
        } else {
            for m in 0..MR {
                for n in 0..NR {
                    out[m][n] = hsum(acc[m][n]);
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::kernel::Kernels;
    use crate::rng::Rng;

    extern crate std;
    use std::vec::Vec;

    fn wide<T: Copy + Into<i32>>(v: &[T]) -> Vec<i32> {
        v.iter().map(|&x| x.into()).collect()
    }

    #[test]
    fn every_path_equals_the_scalar_reference_for_every_length_and_tile() {
        crate::nn::kernel::suite_on_each_path!("q8 dot tests", suite);
    }

    /// `K`'s kernels and the dispatching ones (on the path `for_each_path` chose) against the
    /// reference and the portable loops.
    #[allow(clippy::needless_range_loop)] // (row, column) indices read clearer here.
    fn suite<K: Kernels>() {
        let mut rng = Rng::seed(9);
        for len in [
            0usize, 1, 7, 8, 9, 15, 16, 17, 31, 63, 64, 65, 128, 192, 577, 3136,
        ] {
            let w: Vec<Vec<i8>> = (0..4)
                .map(|_| {
                    (0..len)
                        .map(|_| (rng.below(255) as i32 - 127) as i8)
                        .collect()
                })
                .collect();
            let x: Vec<Vec<i16>> = (0..3)
                .map(|_| {
                    (0..len)
                        .map(|_| (rng.below(65535) as i32 - 32767) as i16)
                        .collect()
                })
                .collect();
            let x: Vec<Vec<i16>> = x
                .iter()
                .enumerate()
                .map(|(n, r)| {
                    if n == 2 {
                        r.iter().map(|&v| v & 0xff).collect()
                    } else {
                        r.clone()
                    }
                })
                .collect();
            let rows = [&w[0][..], &w[1], &w[2], &w[3]];
            let xs = [&x[0][..], &x[1], &x[2]];
            let expect = |m: usize, n: usize| dot_ref(&wide(&w[m]), &wide(&x[n]));
            for n in 0..3 {
                let got = K::dot_rows(rows, xs[n]);
                assert_eq!(got, dot_rows(rows, xs[n]), "len {len}");
                assert_eq!(got, dot_rows_portable(rows, xs[n]), "len {len}");
                for m in 0..4 {
                    assert_eq!(got[m], expect(m, n), "len {len}");
                }
            }
            // u8 activations: every byte value, the extremes against the extreme weights.
            let x8: Vec<Vec<u8>> = (0..4)
                .map(|n| {
                    (0..len)
                        .map(|k| {
                            if n == 3 {
                                255
                            } else {
                                (x[n % 3][k] & 0xff) as u8
                            }
                        })
                        .collect()
                })
                .collect();
            let x8s = [&x8[0][..], &x8[1], &x8[2], &x8[3]];
            let expect8 = |m: usize, n: usize| dot_ref(&wide(&w[m]), &wide(&x8[n]));
            let tile = K::dot_u8_tile::<4, 4>(rows, x8s);
            assert_eq!(tile, dot_u8_tile::<4, 4>(rows, x8s));
            assert_eq!(tile, dot_u8_tile_portable::<4, 4>(rows, x8s));
            for m in 0..4 {
                for n in 0..4 {
                    assert_eq!(tile[m][n], expect8(m, n), "len {len}");
                }
            }
            let tile = K::dot_u8_tile::<4, 1>(rows, [x8s[3]]);
            assert_eq!(tile, dot_u8_tile_portable::<4, 1>(rows, [x8s[3]]));
            for m in 0..4 {
                assert_eq!(tile[m][0], expect8(m, 3), "len {len}");
            }
            assert_eq!(
                K::dot_u8_tile::<1, 1>([rows[1]], [x8s[2]])[0][0],
                expect8(1, 2)
            );
            // An odd row count (AVX2 tiles rows in pairs, then one).
            let three = K::dot_u8_tile::<3, 2>([rows[0], rows[1], rows[2]], [x8s[1], x8s[3]]);
            for m in 0..3 {
                assert_eq!(three[m], [expect8(m, 1), expect8(m, 3)], "len {len}");
            }
        }
    }
}
