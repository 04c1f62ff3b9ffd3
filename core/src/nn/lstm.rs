//! The fused LSTM cell, gates in the order i, f, g, o (see `model::arch`).

use super::activation::{sigmoid, tanh};
use super::elem::Elem;
use super::kernel::{Kernels, MATVEC_MR, multiversion};
use super::with_elem;
use crate::weights::Tensor;

multiversion! { K =>
    /// One step in place: `gates = W_ih x + W_hh h + b` (`[4 * hidden]`, blocks `[i | f | g | o]`),
    /// `c = sigmoid(f) * c + sigmoid(i) * tanh(g)`, `h = sigmoid(o) * tanh(c)`.
    ///
    /// # Shapes
    ///
    /// `w_ih` `[4H, x.len()]`, `w_hh` `[4H, H]`, `b` `[4H]`, `h` and `c` `[H]`, `gates` `[4H]`.
    pub(crate) fn lstm_cell(
        w_ih: Tensor<'_>,
        w_hh: Tensor<'_>,
        b: Tensor<'_>,
        x: &[f32],
        h: &mut [f32],
        c: &mut [f32],
        gates: &mut [f32],
    ) {
            let (wi, wh, bb) = (w_ih.bytes(), w_hh.bytes(), b.bytes());
        with_elem!(w_ih.dtype(), E => gates_e::<E, K>(wi, wh, bb, x, h, gates));
        let hidden = h.len();
        let (i, rest) = gates.split_at(hidden);
        let (f, rest) = rest.split_at(hidden);
        let (g, o) = rest.split_at(hidden);
        for j in 0..hidden {
            let cj = sigmoid(f[j]) * c[j] + sigmoid(i[j]) * tanh(g[j]);
            c[j] = cj;
            h[j] = sigmoid(o[j]) * tanh(cj);
        }
    }
}

#[inline(always)]
fn gates_e<E: Elem, K: Kernels>(
    w_ih: &[u8],
    w_hh: &[u8],
    b: &[u8],
    x: &[f32],
    h: &[f32],
    gates: &mut [f32],
) {
    let (ri, rh) = (x.len() * E::SIZE, h.len() * E::SIZE);
    let mut r = 0;
    // `MATVEC_MR` gate rows per pass over `x` and `h`, then the remaining rows one by one.
    while r + MATVEC_MR <= gates.len() {
        let a = K::dot_tile::<E, 16, MATVEC_MR, 1>(
            core::array::from_fn(|m| &w_ih[(r + m) * ri..(r + m + 1) * ri]),
            [x],
        );
        let bh = K::dot_tile::<E, 16, MATVEC_MR, 1>(
            core::array::from_fn(|m| &w_hh[(r + m) * rh..(r + m + 1) * rh]),
            [h],
        );
        for m in 0..MATVEC_MR {
            gates[r + m] = a[m][0] + bh[m][0] + E::load(&b[(r + m) * E::SIZE..]);
        }
        r += MATVEC_MR;
    }
    while r < gates.len() {
        let a = K::dot_tile::<E, 16, 1, 1>([&w_ih[r * ri..(r + 1) * ri]], [x]);
        let bh = K::dot_tile::<E, 16, 1, 1>([&w_hh[r * rh..(r + 1) * rh]], [h]);
        gates[r] = a[0][0] + bh[0][0] + E::load(&b[r * E::SIZE..]);
        r += 1;
    }
}
