//! The `q8` kernels: `i8` weights, 8-bit activations, `i32` accumulators, integer requantization.
//! The number formats and the file layout are in [`crate::weights::q8`]; nothing here uses float.
//!
//! Integer sums are exact and associative, so every kernel gives the same bits whatever its lane
//! width or summation order: the vector-friendly kernels are checked against the scalar
//! references (`*_ref`, test-only) for equality, not closeness.

pub(crate) mod conv;
pub(crate) mod dot;
pub(crate) mod linear;
pub(crate) mod lstm;
pub(crate) mod lut;
pub(crate) mod norm;
pub(crate) mod packed_conv;
pub(crate) mod resnet;

/// `round(v / 2^shift)`, halves away from zero (`1 <= shift <= 62`, `|v| < 2^63`).
#[inline(always)]
pub(crate) const fn round_shift(v: i64, shift: u32) -> i64 {
    let half = 1i64 << (shift - 1);
    if v >= 0 {
        (v + half) >> shift
    } else {
        -((half - v) >> shift)
    }
}

/// `round(sat32(acc) * m / 2^shift)`: the requantization of every layer. `acc` is saturated to
/// the `i32` range first, so with `0 <= m < 2^31` the product stays below `2^62`.
#[inline(always)]
pub(crate) const fn requant(acc: i64, m: i32, shift: u32) -> i64 {
    let a = if acc > i32::MAX as i64 {
        i32::MAX as i64
    } else if acc < i32::MIN as i64 {
        i32::MIN as i64
    } else {
        acc
    };
    round_shift(a * m as i64, shift)
}

/// The requantization of `N` accumulator lanes of a tile: bias, `M`, `2^(shift - 1)` and
/// shift per lane. `M` is kept as `i32`, so that the product of two sign-extended `i32`s
/// compiles to one widening multiply per pair of lanes (`vpmuldq` on AVX2) instead of an
/// emulated 64-bit one.
pub(crate) struct Lanes<const N: usize> {
    bias: [i64; N],
    mul: [i32; N],
    half: [i64; N],
    shift: [u64; N],
}

impl<const N: usize> Lanes<N> {
    /// Lane `k` requantizes output channel `channel(k)` of bias `b` (`[o]` `i32`) and `rq`
    /// (`[o, 2]`), file bytes; lanes past the last channel repeat it (their outputs are unused).
    #[inline(always)]
    pub(crate) fn new(b: &[u8], rq: &[u8], channel: impl Fn(usize) -> usize) -> Lanes<N> {
        let oc = b.len() / 4;
        let of = |k: usize| channel(k).min(oc - 1);
        Lanes {
            bias: core::array::from_fn(|k| i64::from(i32_at(b, of(k)))),
            mul: core::array::from_fn(|k| requant_row(rq, of(k)).0),
            half: core::array::from_fn(|k| 1i64 << (requant_row(rq, of(k)).1 - 1)),
            shift: core::array::from_fn(|k| u64::from(requant_row(rq, of(k)).1)),
        }
    }

    /// `requant(acc[k] + bias, M, shift).clamp(0, 255)` in every lane, branch-free (it compiles
    /// to vector code): a negative product rounds to at most 0, which the clamp makes 0, so
    /// `max(product, 0)` first gives the same result, only one rounding case remains, and the
    /// shift may be logical.
    #[inline(always)]
    pub(crate) fn requant_relu(&self, acc: &[i32; N]) -> [u8; N] {
        let mut out = [0u8; N];
        for k in 0..N {
            let a =
                (i64::from(acc[k]) + self.bias[k]).clamp(i64::from(i32::MIN), i64::from(i32::MAX));
            let v = (i64::from(a as i32) * i64::from(self.mul[k])).max(0);
            out[k] = (((v + self.half[k]) as u64) >> self.shift[k]).min(255) as u8;
        }
        out
    }

    /// Lane `k`'s requantization of one sum.
    #[inline(always)]
    pub(crate) fn one(&self, k: usize, acc: i32) -> u8 {
        requant(
            i64::from(acc) + self.bias[k],
            self.mul[k],
            self.shift[k] as u32,
        )
        .clamp(0, 255) as u8
    }
}

/// The residual epilogue ([`conv::Epilogue::AddRelu`]) of `N` lanes: bias, `M`, `M_s`,
/// `2^(shift - 1)` and shift per lane, from `rq` rows `(M, M_s, shift)`.
pub(crate) struct AddLanes<const N: usize> {
    bias: [i64; N],
    mul: [i32; N],
    mul_skip: [i32; N],
    half: [i64; N],
    shift: [u64; N],
}

impl<const N: usize> AddLanes<N> {
    /// Lane `k` is output channel `channel(k)` of `b` (`[o]` `i32`) and `rq` (`[o, 3]`), file
    /// bytes; lanes past the last channel repeat it (their outputs are unused).
    #[inline(always)]
    pub(crate) fn new(b: &[u8], rq: &[u8], channel: impl Fn(usize) -> usize) -> AddLanes<N> {
        let oc = b.len() / 4;
        let of = |k: usize| channel(k).min(oc - 1);
        let row = |k: usize, j: usize| i32_at(rq, 3 * of(k) + j);
        AddLanes {
            bias: core::array::from_fn(|k| i64::from(i32_at(b, of(k)))),
            mul: core::array::from_fn(|k| row(k, 0)),
            mul_skip: core::array::from_fn(|k| row(k, 1)),
            half: core::array::from_fn(|k| 1i64 << (row(k, 2) - 1)),
            shift: core::array::from_fn(|k| row(k, 2) as u64),
        }
    }

    /// `clamp(round((sat32(acc[k] + bias) * M + skip[k] * M_s) / 2^shift), 0, 255)` in every
    /// lane, branch-free as [`Lanes::requant_relu`] (a negative sum rounds to at most 0, so
    /// `max(sum, 0)` first gives the same result). Both products are of sign-extended `i32`s
    /// (`vpmuldq`); with `|M|, |M_s| < 2^31` and `|skip| <= 255` the sum stays below `2^63`.
    #[inline(always)]
    pub(crate) fn add_relu(&self, acc: &[i32; N], skip: &[i32; N]) -> [u8; N] {
        let mut out = [0u8; N];
        for k in 0..N {
            let a =
                (i64::from(acc[k]) + self.bias[k]).clamp(i64::from(i32::MIN), i64::from(i32::MAX));
            let v = i64::from(a as i32) * i64::from(self.mul[k])
                + i64::from(skip[k]) * i64::from(self.mul_skip[k]);
            out[k] = (((v.max(0) + self.half[k]) as u64) >> self.shift[k]).min(255) as u8;
        }
        out
    }
}

/// Element `i` of a little-endian `i32` tensor (file data need not be aligned).
#[inline(always)]
pub(crate) fn i32_at(bytes: &[u8], i: usize) -> i32 {
    let b = &bytes[4 * i..4 * i + 4];
    i32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

/// Element `i` of a little-endian `i64` tensor.
#[inline(always)]
pub(crate) fn i64_at(bytes: &[u8], i: usize) -> i64 {
    let b = &bytes[8 * i..8 * i + 8];
    i64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
}

/// Row `r` of a `[rows, 2]` requant tensor: `(M, shift)` (shift checked at load).
#[inline(always)]
pub(crate) fn requant_row(bytes: &[u8], r: usize) -> (i32, u32) {
    (i32_at(bytes, 2 * r), i32_at(bytes, 2 * r + 1) as u32)
}

/// `sums[c]` = the sum of plane `c` of `[sums.len(), n]` `u8` maps: the pooled mean up to its
/// scale and `1 / n` (the context's pooling, ResNet-18's global pool).
pub(crate) fn plane_sums(maps: &[u8], n: usize, sums: &mut [i32]) {
    for (s, plane) in sums.iter_mut().zip(maps.chunks_exact(n.max(1))) {
        *s = plane.iter().map(|&v| v as i32).sum();
    }
}

/// A weight tensor's bytes as `i8` (the same bits).
#[inline(always)]
pub(crate) fn as_i8(bytes: &[u8]) -> &[i8] {
    bytemuck::cast_slice(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounding_is_half_away_from_zero() {
        assert_eq!(round_shift(3, 1), 2); // 1.5 -> 2
        assert_eq!(round_shift(-3, 1), -2); // -1.5 -> -2
        assert_eq!(round_shift(5, 2), 1); // 1.25 -> 1
        assert_eq!(round_shift(-5, 2), -1);
        assert_eq!(round_shift(-6, 2), -2); // -1.5 -> -2
        assert_eq!(round_shift(0, 62), 0);
        assert_eq!(requant(i64::MAX, i32::MAX, 62), 1); // saturated, (2^31-1)^2 / 2^62 ~ 1
        assert_eq!(requant(-10, 3 << 29, 31), -8); // -7.5 -> -8
    }
}
