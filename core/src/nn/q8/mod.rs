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
