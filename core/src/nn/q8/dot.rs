//! Integer dot products of an `i8` weight row with 8- or 16-bit activations: the inner loop of
//! every q8 layer. Portable Rust in fixed-width lanes that the compiler vectorizes.

/// An activation type that widens exactly to `i32`.
pub(crate) trait Widen: Copy {
    /// The value as `i32`.
    fn widen(self) -> i32;
}

impl Widen for u8 {
    #[inline(always)]
    fn widen(self) -> i32 {
        self as i32
    }
}

impl Widen for i8 {
    #[inline(always)]
    fn widen(self) -> i32 {
        self as i32
    }
}

impl Widen for i16 {
    #[inline(always)]
    fn widen(self) -> i32 {
        self as i32
    }
}

/// Lanes per accumulator.
const L: usize = 16;

/// `N` dot products of one weight row with the rows `xs` (all `xs[0].len()` long), sharing each
/// weight load. Sums are exact in `i32` for the layer sizes the loader accepts.
#[inline(always)]
pub(crate) fn dotn<X: Widen, const N: usize>(w: &[i8], xs: [&[X]; N]) -> [i32; N] {
    let len = xs[0].len();
    let w = &w[..len];
    let mut acc = [[0i32; L]; N];
    let whole = len / L * L;
    for (blk, wb) in w[..whole].chunks_exact(L).enumerate() {
        for (a, x) in acc.iter_mut().zip(xs) {
            let xb = &x[blk * L..blk * L + L];
            for j in 0..L {
                a[j] += wb[j] as i32 * xb[j].widen();
            }
        }
    }
    let mut out = [0i32; N];
    for n in 0..N {
        out[n] = acc[n].iter().sum::<i32>();
        for i in whole..len {
            out[n] += w[i] as i32 * xs[n][i].widen();
        }
    }
    out
}

/// One dot product.
#[inline(always)]
pub(crate) fn dot<X: Widen>(w: &[i8], x: &[X]) -> i32 {
    dotn::<X, 1>(w, [x])[0]
}

/// The scalar reference: one accumulator, in index order.
#[cfg(test)]
pub(crate) fn dot_ref<X: Widen>(w: &[i8], x: &[X]) -> i32 {
    let mut s = 0i32;
    for (i, &xi) in x.iter().enumerate() {
        s += w[i] as i32 * xi.widen();
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    extern crate std;
    use std::vec::Vec;

    #[test]
    fn lane_dots_equal_the_scalar_reference_for_every_length_and_group() {
        let mut rng = Rng::seed(9);
        for len in [0usize, 1, 15, 16, 17, 31, 192, 577, 3136] {
            let w: Vec<i8> = (0..len)
                .map(|_| (rng.below(255) as i32 - 127) as i8)
                .collect();
            let xu: Vec<Vec<u8>> = (0..4)
                .map(|_| (0..len).map(|_| rng.below(256) as u8).collect())
                .collect();
            let xi: Vec<i8> = (0..len)
                .map(|_| (rng.below(255) as i32 - 127) as i8)
                .collect();
            let xh: Vec<i16> = (0..len)
                .map(|_| (rng.below(65535) as i32 - 32767) as i16)
                .collect();
            let four = dotn::<u8, 4>(&w, [&xu[0], &xu[1], &xu[2], &xu[3]]);
            for n in 0..4 {
                assert_eq!(four[n], dot_ref(&w, &xu[n]), "len {len}");
                assert_eq!(dot(&w, &xu[n]), four[n]);
            }
            assert_eq!(dot(&w, &xi), dot_ref(&w, &xi));
            assert_eq!(
                dot(&w, &xh[..len.min(512)]),
                dot_ref(&w, &xh[..len.min(512)])
            );
        }
    }
}
