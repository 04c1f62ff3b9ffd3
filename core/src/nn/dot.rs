//! The portable dot products of a stored weight row with f32 activations (the inner loop of
//! every layer where no SIMD path is built, see `nn::kernel`).

use super::elem::Elem;

/// Sum of `L` lanes in a fixed pairwise order (`L` a power of two).
#[inline(always)]
fn reduce<const L: usize>(mut acc: [f32; L]) -> f32 {
    let mut width = L;
    while width > 1 {
        width /= 2;
        for j in 0..width {
            acc[j] += acc[j + width];
        }
    }
    acc[0]
}

/// `acc += w * x`, lane by lane (one vector multiply and add when `L` fits a register).
#[inline(always)]
fn mul_acc<const L: usize>(acc: &mut [f32; L], w: &[f32; L], x: &[f32; L]) {
    for j in 0..L {
        acc[j] += w[j] * x[j];
    }
}

/// Block `blk` of `x` as a fixed-size array (the caller keeps `blk` in range).
#[inline(always)]
fn block<const L: usize>(x: &[f32], blk: usize) -> &[f32; L] {
    x[blk * L..(blk + 1) * L].try_into().unwrap_or(&[0.0; L])
}

/// `N` dot products of one weight row `w` (`xs[n].len()` elements of `E`) with the rows `xs`,
/// sharing each weight load: `L` lane accumulators per product over whole blocks of `L`
/// elements, reduced pairwise, then the tail added in order. Every product gets the same
/// arithmetic whatever `N` is, so grouping never changes a result.
#[inline(always)]
pub(crate) fn dotn<E: Elem, const L: usize, const N: usize>(w: &[u8], xs: [&[f32]; N]) -> [f32; N] {
    let len = xs[0].len();
    let w = &w[..len * E::SIZE];
    let blocks = len / L;
    let mut acc = [[0.0f32; L]; N];
    for (blk, wb) in w.chunks_exact(L * E::SIZE).enumerate() {
        let wv: [f32; L] = E::load_block(wb);
        for (a, x) in acc.iter_mut().zip(xs) {
            mul_acc(a, &wv, block(x, blk));
        }
    }
    let mut out = acc.map(reduce);
    for i in blocks * L..len {
        let wi = E::load(&w[i * E::SIZE..]);
        for n in 0..N {
            out[n] += wi * xs[n][i];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::super::elem::{F16, F32};
    use super::super::kernel::dot_ref;
    use super::*;
    use crate::rng::Rng;

    extern crate std;
    use std::vec::Vec;

    fn close(a: f32, b: f32, scale: f32) -> bool {
        (a - b).abs() <= 1e-5 * scale.max(1e-6)
    }

    #[test]
    fn vector_dots_match_the_scalar_reference_for_every_length_and_group() {
        let mut rng = Rng::seed(3);
        for len in [0usize, 1, 7, 8, 15, 16, 17, 63, 192, 577] {
            let x: Vec<Vec<f32>> = (0..4)
                .map(|_| (0..len).map(|_| rng.next_f32() * 2.0 - 1.0).collect())
                .collect();
            let w32: Vec<f32> = (0..len).map(|_| rng.next_f32() - 0.5).collect();
            let b32: Vec<u8> = w32.iter().flat_map(|v| v.to_le_bytes()).collect();
            let b16: Vec<u8> = w32
                .iter()
                .flat_map(|&v| half::f16::from_f32(v).to_bits().to_le_bytes())
                .collect();
            let scale = |n: usize| -> f32 { (0..len).map(|i| (w32[i] * x[n][i]).abs()).sum() };
            let r32 = dot_ref::<F32>(&b32, &x[0]);
            let r16 = dot_ref::<F16>(&b16, &x[0]);
            assert!(
                close(dotn::<F32, 16, 1>(&b32, [&x[0]])[0], r32, scale(0)),
                "len {len}"
            );
            assert!(
                close(dotn::<F16, 16, 1>(&b16, [&x[0]])[0], r16, scale(0)),
                "len {len}"
            );
            let four = dotn::<F32, 8, 4>(&b32, [&x[0], &x[1], &x[2], &x[3]]);
            for n in 0..4 {
                let one = dotn::<F32, 8, 1>(&b32, [&x[n]])[0];
                assert_eq!(
                    four[n].to_bits(),
                    one.to_bits(),
                    "grouping changed a result"
                );
                assert!(close(one, dot_ref::<F32>(&b32, &x[n]), scale(n)));
            }
        }
    }
}
