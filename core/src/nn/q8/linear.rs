//! Linear layers `y = requant(W x + b)` with `i8` weights `[out, in]`, clamped to a range.

use super::dot::{dot_rows, dot_u8_tile};
use super::{as_i8, i32_at, requant, requant_row};

/// An input of a linear layer: `i16` (the Q15 state, widened values) or `u8` (the last
/// convolution's output, read as it is by the `u8 x i8` kernels).
pub(crate) trait LinearInput: Copy {
    /// `R` dot products of the `i8` rows `w` with `x`.
    fn dot<const R: usize>(w: [&[i8]; R], x: &[Self]) -> [i32; R];
}

impl LinearInput for i16 {
    #[inline(always)]
    fn dot<const R: usize>(w: [&[i8]; R], x: &[i16]) -> [i32; R] {
        dot_rows(w, x)
    }
}

impl LinearInput for u8 {
    #[inline(always)]
    fn dot<const R: usize>(w: [&[i8]; R], x: &[u8]) -> [i32; R] {
        dot_u8_tile::<R, 1>(w, [x]).map(|r| r[0])
    }
}

/// `y[r] = clamp(requant(W[r] . x + b[r]), lo, hi)`: `w` I8 `[y.len(), x.len()]`, `b` I32,
/// `rq` I32 `[y.len(), 2]` (file bytes); four rows per pass share each load of `x`.
pub(crate) fn linear_q8<X: LinearInput>(
    w: &[u8],
    b: &[u8],
    rq: &[u8],
    x: &[X],
    y: &mut [i32],
    (lo, hi): (i64, i64),
) {
    let (w, n) = (as_i8(w), x.len());
    let row = |r: usize| &w[r * n..(r + 1) * n];
    let out = |r: usize, acc: i32| {
        let (m, shift) = requant_row(rq, r);
        requant(acc as i64 + i32_at(b, r) as i64, m, shift).clamp(lo, hi) as i32
    };
    let mut r = 0;
    while r + 4 <= y.len() {
        let acc = X::dot([row(r), row(r + 1), row(r + 2), row(r + 3)], x);
        for (k, &a) in acc.iter().enumerate() {
            y[r + k] = out(r + k, a);
        }
        r += 4;
    }
    while r < y.len() {
        y[r] = out(r, X::dot([row(r)], x)[0]);
        r += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::q8::dot::dot_ref;

    #[test]
    fn linear_requantizes_each_row_with_its_own_multiplier() {
        // Row 0: 2*10 - 3*20 = -40, + bias 100 = 60, times 0.25 (M 2^30, shift 32) = 15.
        // Row 1: 1*10 + 1*20 = 30, + 0 = 30, times 1.5 (3 * 2^29, shift 30) = 45, clamped to 40.
        let w: [u8; 4] = [2, (-3i8) as u8, 1, 1];
        let b: [u8; 8] = [100, 0, 0, 0, 0, 0, 0, 0];
        let mut rq = [0u8; 16];
        rq[..4].copy_from_slice(&(1i32 << 30).to_le_bytes());
        rq[4..8].copy_from_slice(&32i32.to_le_bytes());
        rq[8..12].copy_from_slice(&(3i32 << 29).to_le_bytes());
        rq[12..].copy_from_slice(&30i32.to_le_bytes());
        let mut y = [0i32; 2];
        linear_q8(&w, &b, &rq, &[10i16, 20], &mut y, (0, 40));
        assert_eq!(y, [15, 40]);
        let mut y8 = [0i32; 2];
        linear_q8(&w, &b, &rq, &[10u8, 20], &mut y8, (0, 40));
        assert_eq!(y8, y);
        assert_eq!(dot_ref(&[2, -3], &[10, 20]), -40);
    }
}
