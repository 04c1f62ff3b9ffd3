//! Integer dot products, the inner loop of every q8 layer: `i16` activations (8-bit values
//! widened once, or the Q15 state) against `i8` weight rows ([`dot_rows`]) or against weight
//! rows widened to `i16` ([`dot_tile`], the convolutions' GEMM tile). Sums are exact in `i32`
//! for every layer the loader accepts, so every path gives the same bits.
//!
//! On x86_64, SSE2 (always present there) runs `pmaddwd`: eight `i16` products summed in
//! pairs into four `i32` lanes per instruction (`sse2`); a build with AVX2 or AVX-512BW enabled
//! (`-C target-cpu=native` on this machine) runs its 256- or 512-bit form (`avx2`, `avx512`);
//! elsewhere a portable loop in fixed lanes. The shared test checks the path a build runs and
//! the portable one against the scalar reference, for equality.

/// Elements per block: one 128-bit vector of `i16`.
const B: usize = 8;

/// `R` dot products of the `i8` rows `w` with `x` (each row at least `x.len()` long).
#[inline(always)]
pub(crate) fn dot_rows<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx512bw"))]
    {
        avx512::dot_rows(w, x)
    }
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "avx2",
        not(target_feature = "avx512bw")
    ))]
    {
        avx2::dot_rows(w, x)
    }
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "sse2",
        not(target_feature = "avx2")
    ))]
    {
        sse2::dot_rows(w, x)
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
    {
        dot_rows_portable(w, x)
    }
}

/// The `MR x NR` dot products of the `i16` rows `w` with the `i16` rows `x` (all `x[0].len()`
/// long).
#[inline(always)]
pub(crate) fn dot_tile<const MR: usize, const NR: usize>(
    w: [&[i16]; MR],
    x: [&[i16]; NR],
) -> [[i32; NR]; MR] {
    #[cfg(all(target_arch = "x86_64", target_feature = "avx512bw"))]
    {
        avx512::dot_tile(w, x)
    }
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "avx2",
        not(target_feature = "avx512bw")
    ))]
    {
        avx2::dot_tile(w, x)
    }
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "sse2",
        not(target_feature = "avx2")
    ))]
    {
        sse2::dot_tile(w, x)
    }
    #[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
    {
        dot_tile_portable(w, x)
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

/// Portable [`dot_tile`].
#[inline(always)]
#[allow(dead_code)]
pub(crate) fn dot_tile_portable<const MR: usize, const NR: usize>(
    w: [&[i16]; MR],
    x: [&[i16]; NR],
) -> [[i32; NR]; MR] {
    let len = x[0].len();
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
            for i in whole..len {
                out[m][n] += w[m][i] as i32 * x[n][i] as i32;
            }
        }
    }
    out
}

/// The scalar reference: one accumulator, in index order.
#[cfg(test)]
pub(crate) fn dot_ref(w: &[i32], x: &[i32]) -> i32 {
    w.iter().zip(x).map(|(a, b)| a * b).sum()
}

#[cfg(all(
    target_arch = "x86_64",
    target_feature = "sse2",
    not(target_feature = "avx2")
))]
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
    pub(super) fn dot_tile<const MR: usize, const NR: usize>(
        w: [&[i16]; MR],
        x: [&[i16]; NR],
    ) -> [[i32; NR]; MR] {
        let len = x[0].len();
        for r in &x {
            assert!(r.len() == len, "tile rows of unequal length");
        }
        for r in &w {
            assert!(r.len() >= len, "weight row shorter than x");
        }
        let whole = len / B * B;
        // SAFETY: zeroing needs no memory access.
        let mut acc = [[unsafe { _mm_setzero_si128() }; NR]; MR];
        let mut i = 0;
        while i < whole {
            // SAFETY: `i + 8 <= whole <= len`, and every row holds `len` elements (asserted).
            unsafe {
                let mut xv = [_mm_setzero_si128(); NR];
                for n in 0..NR {
                    xv[n] = load_i16x8(x[n].as_ptr().add(i));
                }
                for m in 0..MR {
                    let wv = load_i16x8(w[m].as_ptr().add(i));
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
                for k in whole..len {
                    out[m][n] += w[m][k] as i32 * x[n][k] as i32;
                }
            }
        }
        out
    }
}

#[cfg(all(
    target_arch = "x86_64",
    target_feature = "avx2",
    not(target_feature = "avx512bw")
))]
#[allow(unsafe_code)]
mod avx2 {
    use core::arch::x86_64::*;

    /// Elements per block: one 256-bit vector of `i16`.
    const V: usize = 16;

    #[inline(always)]
    fn hsum(v: __m256i) -> i32 {
        let mut lanes = [0i32; 8];
        // SAFETY: `lanes` is 32 writable bytes; the store is unaligned.
        unsafe { _mm256_storeu_si256(lanes.as_mut_ptr() as *mut __m256i, v) };
        lanes.iter().fold(0i32, |s, &l| s.wrapping_add(l))
    }

    #[inline(always)]
    pub(super) fn dot_rows<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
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
    pub(super) fn dot_tile<const MR: usize, const NR: usize>(
        w: [&[i16]; MR],
        x: [&[i16]; NR],
    ) -> [[i32; NR]; MR] {
        let len = x[0].len();
        for r in &x {
            assert!(r.len() == len, "tile rows of unequal length");
        }
        for r in &w {
            assert!(r.len() >= len, "weight row shorter than x");
        }
        let whole = len / V * V;
        // SAFETY: zeroing needs no memory access.
        let mut acc = [[unsafe { _mm256_setzero_si256() }; NR]; MR];
        let mut i = 0;
        while i < whole {
            // SAFETY: `i + 16 <= whole <= len`, and every row holds `len` elements (asserted);
            // the loads are unaligned.
            unsafe {
                let mut xv = [_mm256_setzero_si256(); NR];
                for n in 0..NR {
                    xv[n] = _mm256_loadu_si256(x[n].as_ptr().add(i) as *const __m256i);
                }
                for m in 0..MR {
                    let wv = _mm256_loadu_si256(w[m].as_ptr().add(i) as *const __m256i);
                    for n in 0..NR {
                        acc[m][n] = _mm256_add_epi32(acc[m][n], _mm256_madd_epi16(wv, xv[n]));
                    }
                }
            }
            i += V;
        }
        let mut out = [[0i32; NR]; MR];
        for m in 0..MR {
            for n in 0..NR {
                out[m][n] = hsum(acc[m][n]);
                for k in whole..len {
                    out[m][n] += w[m][k] as i32 * x[n][k] as i32;
                }
            }
        }
        out
    }
}

#[cfg(all(target_arch = "x86_64", target_feature = "avx512bw"))]
#[allow(unsafe_code)]
mod avx512 {
    use core::arch::x86_64::*;

    /// Elements per block: one 512-bit vector of `i16`.
    const V: usize = 32;

    #[inline(always)]
    fn hsum(v: __m512i) -> i32 {
        let mut lanes = [0i32; 16];
        // SAFETY: `lanes` is 64 writable bytes; the store is unaligned.
        unsafe { _mm512_storeu_si512(lanes.as_mut_ptr() as *mut __m512i, v) };
        lanes.iter().fold(0i32, |s, &l| s.wrapping_add(l))
    }

    #[inline(always)]
    pub(super) fn dot_rows<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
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
                    acc[r] = _mm512_add_epi32(acc[r], _mm512_madd_epi16(wv, xv));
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

    #[inline(always)]
    pub(super) fn dot_tile<const MR: usize, const NR: usize>(
        w: [&[i16]; MR],
        x: [&[i16]; NR],
    ) -> [[i32; NR]; MR] {
        let len = x[0].len();
        for r in &x {
            assert!(r.len() == len, "tile rows of unequal length");
        }
        for r in &w {
            assert!(r.len() >= len, "weight row shorter than x");
        }
        let whole = len / V * V;
        // SAFETY: zeroing needs no memory access.
        let mut acc = [[unsafe { _mm512_setzero_si512() }; NR]; MR];
        let mut i = 0;
        while i < whole {
            // SAFETY: `i + 32 <= whole <= len`, and every row holds `len` elements (asserted);
            // the loads are unaligned.
            unsafe {
                let mut xv = [_mm512_setzero_si512(); NR];
                for n in 0..NR {
                    xv[n] = _mm512_loadu_si512(x[n].as_ptr().add(i) as *const __m512i);
                }
                for m in 0..MR {
                    let wv = _mm512_loadu_si512(w[m].as_ptr().add(i) as *const __m512i);
                    for n in 0..NR {
                        acc[m][n] = _mm512_add_epi32(acc[m][n], _mm512_madd_epi16(wv, xv[n]));
                    }
                }
            }
            i += V;
        }
        let mut out = [[0i32; NR]; MR];
        for m in 0..MR {
            for n in 0..NR {
                out[m][n] = hsum(acc[m][n]);
                for k in whole..len {
                    out[m][n] += w[m][k] as i32 * x[n][k] as i32;
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    extern crate std;
    use std::vec::Vec;

    fn wide<T: Copy + Into<i32>>(v: &[T]) -> Vec<i32> {
        v.iter().map(|&x| x.into()).collect()
    }

    #[test]
    #[allow(clippy::needless_range_loop)] // (row, column) indices read clearer here.
    fn every_path_equals_the_scalar_reference_for_every_length_and_tile() {
        #[cfg(all(target_arch = "x86_64", target_feature = "avx512bw"))]
        std::eprintln!("q8 dot: AVX-512BW path checked against the portable one and the reference");
        #[cfg(all(
            target_arch = "x86_64",
            target_feature = "avx2",
            not(target_feature = "avx512bw")
        ))]
        std::eprintln!("q8 dot: AVX2 path checked against the portable one and the reference");
        #[cfg(all(
            target_arch = "x86_64",
            target_feature = "sse2",
            not(target_feature = "avx2")
        ))]
        std::eprintln!("q8 dot: SSE2 path checked against the portable one and the reference");
        #[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
        std::eprintln!("q8 dot: NO SIMD path on this target, the portable one only");
        let mut rng = Rng::seed(9);
        for len in [0usize, 1, 7, 8, 9, 15, 16, 17, 31, 192, 577, 3136] {
            let w: Vec<Vec<i8>> = (0..4)
                .map(|_| {
                    (0..len)
                        .map(|_| (rng.below(255) as i32 - 127) as i8)
                        .collect()
                })
                .collect();
            let w16: Vec<Vec<i16>> = w
                .iter()
                .map(|r| r.iter().map(|&v| v as i16).collect())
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
                let got = dot_rows(rows, xs[n]);
                assert_eq!(got, dot_rows_portable(rows, xs[n]), "len {len}");
                for m in 0..4 {
                    assert_eq!(got[m], expect(m, n), "len {len}");
                }
            }
            let w16 = [&w16[0][..], &w16[1], &w16[2], &w16[3]];
            let tile = dot_tile::<4, 3>(w16, xs);
            assert_eq!(tile, dot_tile_portable::<4, 3>(w16, xs));
            for m in 0..4 {
                for n in 0..3 {
                    assert_eq!(tile[m][n], expect(m, n), "len {len}");
                }
            }
            assert_eq!(dot_tile::<1, 1>([w16[1]], [xs[2]])[0][0], expect(1, 2));
        }
    }
}
