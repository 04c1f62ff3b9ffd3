//! Linear layers `y = W x + b` (`W` `[out, in]`), optionally followed by ReLU.

use super::activation::relu;
use super::elem::Elem;
use super::kernel::{Kernels, MATVEC_MR, multiversion};
use super::with_elem;
use crate::weights::Tensor;

multiversion! { K =>
    /// `y = W x + b` with `W` `[y.len(), x.len()]`, then ReLU when `relu_after`.
    pub(crate) fn linear(w: Tensor<'_>, b: Tensor<'_>, x: &[f32], y: &mut [f32], relu_after: bool) {
        let (wb, bb) = (w.bytes(), b.bytes());
        with_elem!(w.dtype(), E => linear_e::<E, K>(wb, bb, x, y, relu_after))
    }
}

#[inline(always)]
fn linear_e<E: Elem, K: Kernels>(w: &[u8], b: &[u8], x: &[f32], y: &mut [f32], relu_after: bool) {
    let row = x.len() * E::SIZE;
    let finish = |v: f32| if relu_after { relu(v) } else { v };
    let mut r = 0;
    // `MATVEC_MR` rows per pass over `x`, then the remaining rows one by one.
    while r + MATVEC_MR <= y.len() {
        let rows: [&[u8]; MATVEC_MR] =
            core::array::from_fn(|m| &w[(r + m) * row..(r + m + 1) * row]);
        let t = K::dot_tile::<E, 16, MATVEC_MR, 1>(rows, [x]);
        for m in 0..MATVEC_MR {
            y[r + m] = finish(t[m][0] + E::load(&b[(r + m) * E::SIZE..]));
        }
        r += MATVEC_MR;
    }
    while r < y.len() {
        let t = K::dot_tile::<E, 16, 1, 1>([&w[r * row..(r + 1) * row]], [x]);
        y[r] = finish(t[0][0] + E::load(&b[r * E::SIZE..]));
        r += 1;
    }
}

/// Row `row` of a `[rows, y.len()]` table into `y` as f32 (the action embedding lookup).
pub(crate) fn row(table: Tensor<'_>, row: usize, y: &mut [f32]) {
    with_elem!(table.dtype(), E => {
        let bytes = &table.bytes()[row * y.len() * E::SIZE..(row + 1) * y.len() * E::SIZE];
        for (v, b) in y.iter_mut().zip(bytes.chunks_exact(E::SIZE)) {
            *v = E::load(b);
        }
    })
}
