//! AVX-512F tile of dot products: 16 lanes, FMA accumulation, one accumulator per product.

use super::checked_len;
use crate::nn::elem::Elem;
use core::arch::x86_64::*;

/// 16 weights from `p` as f32: a plain load (`F32`) or 16 halves converted by `vcvtph2ps`.
///
/// # Safety
///
/// `p` points at `16 * E::SIZE` readable bytes.
#[inline(always)]
unsafe fn load_w<E: Elem>(p: *const u8) -> __m512 {
    // SAFETY: the caller guarantees 16 elements readable at `p`; both loads are unaligned.
    unsafe {
        if E::SIZE == 2 {
            _mm512_cvtph_ps(_mm256_loadu_si256(p.cast()))
        } else {
            _mm512_loadu_ps(p.cast())
        }
    }
}

/// Sum of the 16 lanes in a fixed order (halves, then quarters, ...).
#[inline(always)]
fn reduce(v: __m512) -> f32 {
    // SAFETY: register-only shuffles and adds (no memory access) of AVX-512F and its subsets,
    // which this module is only compiled with (`cfg(target_feature = "avx512f")`).
    unsafe {
        let hi = _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(v)));
        let h = _mm256_add_ps(_mm512_castps512_ps256(v), hi);
        let q = _mm_add_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps::<1>(h));
        let e = _mm_add_ps(q, _mm_movehl_ps(q, q));
        let s = _mm_add_ss(e, _mm_movehdup_ps(e));
        _mm_cvtss_f32(s)
    }
}

/// `out[m][n] = w[m] . xs[n]` (see `nn::kernel::dot_tile`): whole blocks of 16 by FMA into one
/// vector accumulator per product, the fixed lane reduction, then the tail in index order.
#[inline(always)]
pub(crate) fn dot_tile<E: Elem, const MR: usize, const NR: usize>(
    w: [&[u8]; MR],
    xs: [&[f32]; NR],
) -> [[f32; NR]; MR] {
    let len = checked_len(&w, &xs, E::SIZE);
    let blocks = len / 16;
    // SAFETY: a register constant (AVX-512F, enabled for this module).
    let mut acc = [[unsafe { _mm512_setzero_ps() }; NR]; MR];
    for b in 0..blocks {
        // SAFETY: `b < len / 16`, so elements `16b..16b+16` are inside every `x` row (each
        // `len` floats) and every weight row (at least `len * E::SIZE` bytes, checked above).
        unsafe {
            let xv: [__m512; NR] =
                core::array::from_fn(|n| _mm512_loadu_ps(xs[n].as_ptr().add(b * 16)));
            for m in 0..MR {
                let wv = load_w::<E>(w[m].as_ptr().add(b * 16 * E::SIZE));
                for n in 0..NR {
                    acc[m][n] = _mm512_fmadd_ps(wv, xv[n], acc[m][n]);
                }
            }
        }
    }
    let mut out = [[0.0f32; NR]; MR];
    for m in 0..MR {
        for n in 0..NR {
            let mut s = reduce(acc[m][n]);
            for i in blocks * 16..len {
                s += E::load(&w[m][i * E::SIZE..]) * xs[n][i];
            }
            out[m][n] = s;
        }
    }
    out
}
