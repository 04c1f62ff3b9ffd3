//! Linear layers `y = W x + b` (`W` `[out, in]`), optionally followed by ReLU.

use super::activation::relu;
use super::dot::dot;
use super::elem::Elem;
use super::with_elem;
use crate::weights::Tensor;

/// `y = W x + b` with `W` `[y.len(), x.len()]`, then ReLU when `relu_after`.
pub(crate) fn linear(w: Tensor<'_>, b: Tensor<'_>, x: &[f32], y: &mut [f32], relu_after: bool) {
    with_elem!(w.dtype(), E => linear_e::<E>(w.bytes(), b.bytes(), x, y, relu_after))
}

fn linear_e<E: Elem>(w: &[u8], b: &[u8], x: &[f32], y: &mut [f32], relu_after: bool) {
    let row = x.len() * E::SIZE;
    for (r, (yr, wr)) in y.iter_mut().zip(w.chunks_exact(row)).enumerate() {
        let v = dot::<E>(wr, x) + E::load(&b[r * E::SIZE..]);
        *yr = if relu_after { relu(v) } else { v };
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
