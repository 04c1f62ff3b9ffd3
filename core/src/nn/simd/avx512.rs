//! AVX-512F tile of dot products: 16 lanes, FMA accumulation, one accumulator per product.
//! Everything here is `#[inline(always)]` and only runs inlined into the `#[target_feature]`
//! AVX-512 copies of the layers (or, in the tests, on a CPU checked to have AVX-512).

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
    // which the CPU has wherever this module runs (see the module doc).
    unsafe {
        let hi = _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(v)));
        let h = _mm256_add_ps(_mm512_castps512_ps256(v), hi);
        let q = _mm_add_ps(_mm256_castps256_ps128(h), _mm256_extractf128_ps::<1>(h));
        let e = _mm_add_ps(q, _mm_movehl_ps(q, q));
        let s = _mm_add_ss(e, _mm_movehdup_ps(e));
        _mm_cvtss_f32(s)
    }
}

/// The sums of 16 vectors at once, each bit for bit as [`reduce`] computes it (the same tree:
/// lane `i` + `i + 8`, then `+ 4`, `+ 2`, `+ 1`; IEEE addition commutes), by a transposing
/// tree of 45 shuffles and adds instead of 16 x 8. The sum of `v[i]` lands in element
/// `4 * (i % 4) + i / 4` of the result.
#[inline(always)]
fn reduce16(v: [__m512; 16]) -> [f32; 16] {
    // SAFETY: register-only shuffles and adds of AVX-512F (present wherever this module
    // runs), and one unaligned store into a local array of 16 floats.
    unsafe {
        // Plain loops, not `array::from_fn`: a closure does not inherit the caller's
        // `#[target_feature]`s, so intrinsics inside one are not inlined (measured: calls to
        // `_mm512_add_ps` and `_mm512_shuffle_f32x4` took 40% of a decision).
        let zero = _mm512_setzero_ps();
        // Lane i + lane i+8: [a.lo + a.hi | b.lo + b.hi].
        let mut l1 = [zero; 8];
        for k in 0..8 {
            let (a, b) = (v[2 * k], v[2 * k + 1]);
            l1[k] = _mm512_add_ps(
                _mm512_shuffle_f32x4::<0x44>(a, b),
                _mm512_shuffle_f32x4::<0xEE>(a, b),
            );
        }
        // + 4: one 128-bit quarter per product.
        let mut l2 = [zero; 4];
        for k in 0..4 {
            let (p, q) = (l1[2 * k], l1[2 * k + 1]);
            l2[k] = _mm512_add_ps(
                _mm512_shuffle_f32x4::<0x88>(p, q),
                _mm512_shuffle_f32x4::<0xDD>(p, q),
            );
        }
        // + 2, within each quarter.
        let mut l3 = [zero; 2];
        for k in 0..2 {
            let (r, s) = (l2[2 * k], l2[2 * k + 1]);
            l3[k] = _mm512_add_ps(
                _mm512_shuffle_ps::<0x44>(r, s),
                _mm512_shuffle_ps::<0xEE>(r, s),
            );
        }
        // + 1.
        let (t, u) = (l3[0], l3[1]);
        let sums = _mm512_add_ps(
            _mm512_shuffle_ps::<0x88>(t, u),
            _mm512_shuffle_ps::<0xDD>(t, u),
        );
        let mut out = [0.0f32; 16];
        _mm512_storeu_ps(out.as_mut_ptr(), sums);
        out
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
    // SAFETY: a register constant (AVX-512F, present wherever this module runs).
    let mut acc = [[unsafe { _mm512_setzero_ps() }; NR]; MR];
    for b in 0..blocks {
        // SAFETY: `b < len / 16`, so elements `16b..16b+16` are inside every `x` row (each
        // `len` floats) and every weight row (at least `len * E::SIZE` bytes, checked above).
        unsafe {
            // A loop, not `array::from_fn` (see `reduce16`).
            let mut xv = [_mm512_setzero_ps(); NR];
            for n in 0..NR {
                xv[n] = _mm512_loadu_ps(xs[n].as_ptr().add(b * 16));
            }
            for m in 0..MR {
                let wv = load_w::<E>(w[m].as_ptr().add(b * 16 * E::SIZE));
                for n in 0..NR {
                    acc[m][n] = _mm512_fmadd_ps(wv, xv[n], acc[m][n]);
                }
            }
        }
    }
    let mut out = [[0.0f32; NR]; MR];
    // Tiles of 16 products reduce together (the same bits as one by one).
    let joint: Option<[f32; 16]> = if MR * NR == 16 {
        // SAFETY: a register constant (AVX-512F, present wherever this module runs).
        let mut flat = [unsafe { _mm512_setzero_ps() }; 16];
        for i in 0..16 {
            flat[i] = acc[i / NR][i % NR];
        }
        Some(reduce16(flat))
    } else {
        None
    };
    for m in 0..MR {
        for n in 0..NR {
            let i = m * NR + n;
            let mut s = match joint {
                Some(sums) => sums[4 * (i % 4) + i / 4],
                None => reduce(acc[m][n]),
            };
            for i in blocks * 16..len {
                s += E::load(&w[m][i * E::SIZE..]) * xs[n][i];
            }
            out[m][n] = s;
        }
    }
    out
}
