//! AVX2 + FMA + F16C tile of dot products: 8 lanes, FMA accumulation, one accumulator per
//! product. Everything here is `#[inline(always)]` and only runs inlined into the
//! `#[target_feature(enable = "avx2,fma,f16c")]` copies of the layers (or, in the tests, on a
//! CPU checked to have them).

use super::checked_len;
use crate::nn::elem::Elem;
use crate::nn::packed_conv::{LANES, Taps};
use core::arch::x86_64::*;

/// 8 weights from `p` as f32: a plain load (`F32`) or 8 halves converted by `vcvtph2ps`.
///
/// # Safety
///
/// `p` points at `8 * E::SIZE` readable bytes.
#[inline(always)]
unsafe fn load_w<E: Elem>(p: *const u8) -> __m256 {
    // SAFETY: the caller guarantees 8 elements readable at `p`; both loads are unaligned.
    unsafe {
        if E::SIZE == 2 {
            _mm256_cvtph_ps(_mm_loadu_si128(p.cast()))
        } else {
            _mm256_loadu_ps(p.cast())
        }
    }
}

/// `Kernels::widen` by `vcvtph2ps` (`F16`) or a copy (`F32`), 8 values at a time, then the
/// rest one by one.
#[inline(always)]
pub(crate) fn widen<E: Elem>(src: &[u8], dst: &mut [f32]) {
    assert!(
        src.len() >= dst.len() * E::SIZE,
        "widen: source shorter than destination"
    );
    let blocks = dst.len() / 8;
    for b in 0..blocks {
        // SAFETY: `b < dst.len() / 8`: elements `8b..8b + 8` are inside `dst` and, by the
        // assert, inside `src`; both accesses are unaligned.
        unsafe {
            let v = load_w::<E>(src.as_ptr().add(b * 8 * E::SIZE));
            _mm256_storeu_ps(dst.as_mut_ptr().add(b * 8), v);
        }
    }
    for i in blocks * 8..dst.len() {
        dst[i] = E::load(&src[i * E::SIZE..]);
    }
}

/// Sum of the 8 lanes in a fixed order (halves, then quarters, ...).
#[inline(always)]
fn reduce(v: __m256) -> f32 {
    // SAFETY: register-only shuffles and adds (no memory access) of AVX and SSE3, which the
    // CPU has wherever this module runs (see the module doc).
    unsafe {
        let q = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
        let e = _mm_add_ps(q, _mm_movehl_ps(q, q));
        let s = _mm_add_ss(e, _mm_movehdup_ps(e));
        _mm_cvtss_f32(s)
    }
}

/// `out[m][n] = w[m] . xs[n]` (see `nn::kernel::dot_tile`): whole blocks of 8 by FMA into one
/// vector accumulator per product, the fixed lane reduction, then the tail in index order.
#[inline(always)]
pub(crate) fn dot_tile<E: Elem, const MR: usize, const NR: usize>(
    w: [&[u8]; MR],
    xs: [&[f32]; NR],
) -> [[f32; NR]; MR] {
    let len = checked_len(&w, &xs, E::SIZE);
    let blocks = len / 8;
    // SAFETY: a register constant (AVX, present wherever this module runs).
    let mut acc = [[unsafe { _mm256_setzero_ps() }; NR]; MR];
    for b in 0..blocks {
        // SAFETY: `b < len / 8`, so elements `8b..8b+8` are inside every `x` row (each `len`
        // floats) and every weight row (at least `len * E::SIZE` bytes, checked above).
        unsafe {
            // A loop, not `array::from_fn`: a closure does not inherit the caller's
            // `#[target_feature]`s, so an intrinsic inside one may be left uninlined.
            let mut xv = [_mm256_setzero_ps(); NR];
            for n in 0..NR {
                xv[n] = _mm256_loadu_ps(xs[n].as_ptr().add(b * 8));
            }
            for m in 0..MR {
                let wv = load_w::<E>(w[m].as_ptr().add(b * 8 * E::SIZE));
                for n in 0..NR {
                    acc[m][n] = _mm256_fmadd_ps(wv, xv[n], acc[m][n]);
                }
            }
        }
    }
    let mut out = [[0.0f32; NR]; MR];
    for m in 0..MR {
        for n in 0..NR {
            let mut s = reduce(acc[m][n]);
            for i in blocks * 8..len {
                s += E::load(&w[m][i * E::SIZE..]) * xs[n][i];
            }
            out[m][n] = s;
        }
    }
    out
}

/// `out[n][j] = sum over taps of w[tap][j] * x[bases[n] + offset(tap)]` (`nn::packed_conv`):
/// 16 channels in two vectors x `NR` positions, each tap broadcast once per position and fused
/// into both, in tap order.
#[inline(always)]
pub(crate) fn packed_tile<const NR: usize>(
    w: &[f32],
    x: &[f32],
    bases: [usize; NR],
    t: Taps,
) -> [[f32; LANES]; NR] {
    let taps = t.len();
    let reach = t.reach();
    assert!(
        w.len() >= taps * LANES,
        "packed weights shorter than the taps"
    );
    for b in bases {
        assert!(b + reach <= x.len(), "a tap outside the input");
    }
    let mut out = [[0.0f32; LANES]; NR];
    // SAFETY: every weight read is below `taps * 16` (checked above: one 16-value step per
    // tap); every input read is at `bases[n] + offset` with `offset < reach`, and
    // `bases[n] + reach <= x.len()` was checked for each `n`. Loads are unaligned.
    unsafe {
        let mut a0 = [_mm256_setzero_ps(); NR];
        let mut a1 = [_mm256_setzero_ps(); NR];
        let mut wp = w.as_ptr();
        let mut xp = [x.as_ptr(); NR];
        for n in 0..NR {
            xp[n] = x.as_ptr().add(bases[n]);
        }
        for c in 0..t.channels {
            for ky in 0..t.k {
                let row = c * t.c_stride + ky * t.y_stride;
                for kx in 0..t.cols {
                    let off = row + kx;
                    let w0 = _mm256_loadu_ps(wp);
                    let w1 = _mm256_loadu_ps(wp.add(8));
                    wp = wp.add(LANES);
                    for n in 0..NR {
                        let v = _mm256_broadcast_ss(&*xp[n].add(off));
                        a0[n] = _mm256_fmadd_ps(w0, v, a0[n]);
                        a1[n] = _mm256_fmadd_ps(w1, v, a1[n]);
                    }
                }
            }
        }
        for n in 0..NR {
            _mm256_storeu_ps(out[n].as_mut_ptr(), a0[n]);
            _mm256_storeu_ps(out[n].as_mut_ptr().add(8), a1[n]);
        }
    }
    out
}

/// The q8 packed tile (`nn::q8::packed_conv`): per tap pair, the two weight vectors (16
/// channels x 2 taps as `i16`) and, per position, one broadcast input pair; `vpmaddwd` adds
/// both taps' products into 8 `i32` lanes exactly (`|u8 x i8| < 2^15`), so the sums are the
/// reference's integers.
#[inline(always)]
pub(crate) fn packed_tile_q8<const NR: usize>(
    w: &[i16],
    x: &[u32],
    bases: [usize; NR],
    t: Taps,
) -> [[i32; LANES]; NR] {
    let taps = t.len();
    let reach = t.reach();
    assert!(
        w.len() >= taps * 2 * LANES,
        "packed weights shorter than the taps"
    );
    for b in bases {
        assert!(b + reach <= x.len(), "a tap outside the input");
    }
    let mut out = [[0i32; LANES]; NR];
    // SAFETY: every weight read is below `taps * 32` (checked above: one 32-value step per
    // tap pair); every input read is at `bases[n] + offset` with `offset < reach`, and
    // `bases[n] + reach <= x.len()` was checked for each `n`. Loads are unaligned.
    unsafe {
        let mut a0 = [_mm256_setzero_si256(); NR];
        let mut a1 = [_mm256_setzero_si256(); NR];
        let mut wp = w.as_ptr();
        let mut xp = [x.as_ptr(); NR];
        for n in 0..NR {
            xp[n] = x.as_ptr().add(bases[n]);
        }
        for c in 0..t.channels {
            for ky in 0..t.k {
                let row = c * t.c_stride + ky * t.y_stride;
                for kx in 0..t.cols {
                    let off = row + kx;
                    let w0 = _mm256_loadu_si256(wp.cast());
                    let w1 = _mm256_loadu_si256(wp.add(16).cast());
                    wp = wp.add(2 * LANES);
                    for n in 0..NR {
                        let v = _mm256_set1_epi32(xp[n].add(off).read() as i32);
                        a0[n] = _mm256_add_epi32(a0[n], _mm256_madd_epi16(v, w0));
                        a1[n] = _mm256_add_epi32(a1[n], _mm256_madd_epi16(v, w1));
                    }
                }
            }
        }
        for n in 0..NR {
            _mm256_storeu_si256(out[n].as_mut_ptr().cast(), a0[n]);
            _mm256_storeu_si256(out[n].as_mut_ptr().add(8).cast(), a1[n]);
        }
    }
    out
}
