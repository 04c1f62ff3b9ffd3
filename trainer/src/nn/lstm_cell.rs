//! The LSTM cell's elementwise part, fused: two burn-autodiff operations with their own
//! backward on the CPU backend (burn-flex), the composite of tensor ops elsewhere.
//!
//! ```text
//! c' = sigmoid(f) * c + sigmoid(i) * tanh(g)      (CellC: inputs gates, c)
//! h' = sigmoid(o) * tanh(c')                      (CellH: inputs gates, c')
//! tanh(x) = 2 sigmoid(2x) - 1                     (burn-flex's own tanh is scalar tanhf)
//! ```
//!
//! Why: as tensor ops, one step is 4 slices, 4 sigmoids, 6 scalar passes, 3 products and a sum,
//! each its own graph node and buffer; burn-autodiff's slice backward writes a zeroed
//! `[batch, 4h]` tensor per gate, and its sigmoid backward recomputes the sigmoid from the
//! input. Here a step is two nodes and one pass each way; the backward reuses the activations
//! saved by the forward.
//!
//! **The composite's arithmetic.** Every value is computed by the same f32 operations in the
//! same order as burn-flex runs the composite (its `sigmoid_f32`, `g * s * (1 - s)` for the
//! sigmoid backward, products as `grad * other`); the gate gradients of the two operations
//! have zeros where the other writes, so their sum is exact. Outputs and per-step gradients are
//! the composite's bit for bit (a test). What can differ is the order in which burn's backward
//! sums a tensor's gradients from three or more uses (the recurrent weights: one per step): it
//! follows the graph, which is smaller here, so those sums may differ in the last bits.

use burn::tensor::{DType, Shape, Tensor};
use burn_autodiff::Autodiff;
use burn_autodiff::checkpoint::base::Checkpointer;
use burn_autodiff::checkpoint::strategy::NoCheckpointing;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, Ops, OpsKind};
use burn_backend::tensor::FloatTensor;
use burn_flex::{Flex, FlexTensor};

type Ad = Autodiff<Flex, NoCheckpointing>;

/// `(h', c')` of one LSTM step from the pre-activation `gates` (`[batch, 4h]`, blocks
/// `i | f | g | o`) and the cell state `c` (`[batch, h]`).
pub fn cell(gates: Tensor<2>, c: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
    if let Some(out) = fused_autodiff(&gates, &c) {
        return out;
    }
    if let Some(out) = fused_plain(&gates, &c) {
        return out;
    }
    composite(gates, c)
}

/// The cell as burn tensor ops (any backend; the reference of the fused path).
pub fn composite(gates: Tensor<2>, c: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
    use burn::tensor::activation::sigmoid;
    use burn::tensor::s;
    let h = gates.dims()[1] / 4;
    let i = sigmoid(gates.clone().slice(s![.., 0..h]));
    let f = sigmoid(gates.clone().slice(s![.., h..2 * h]));
    let g = tanh(gates.clone().slice(s![.., 2 * h..3 * h]));
    let o = sigmoid(gates.slice(s![.., 3 * h..4 * h]));
    let c = f * c + i * g;
    let h = o * tanh(c.clone());
    (h, c)
}

/// `tanh(x) = 2 sigmoid(2x) - 1`, differentiable.
///
/// Why not burn's `tanh`: burn-flex runs it as libm's scalar `tanhf` (through `expm1f`), about
/// three times its `sigmoid` (`expf`). Off by at most a few ulps of 1 (absolute ~1e-7).
pub fn tanh(x: Tensor<2>) -> Tensor<2> {
    burn::tensor::activation::sigmoid(x.mul_scalar(2.0))
        .mul_scalar(2.0)
        .sub_scalar(1.0)
}

/// burn-flex's `sigmoid_f32`, the same expression (so the same bits).
#[inline(always)]
fn sig(x: f32) -> f32 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

/// `tanh` as [`tanh`] computes it, pass by pass.
#[inline(always)]
fn tanh_via_sig(x: f32) -> (f32, f32) {
    let s = sig(x * 2.0);
    (s * 2.0 - 1.0, s)
}

/// Both inputs on burn-flex with autodiff: the two fused operations.
fn fused_autodiff(gates: &Tensor<2>, c: &Tensor<2>) -> Option<(Tensor<2>, Tensor<2>)> {
    let g = gates.clone().try_into_primitive::<Ad>().ok()?;
    let cp = c.clone().try_into_primitive::<Ad>().ok()?;
    if g.primitive().dtype() != DType::F32 || cp.primitive().dtype() != DType::F32 {
        return None;
    }
    let c_new = cell_c(g.clone(), cp);
    let h_new = cell_h(g, c_new.clone());
    Some((
        Tensor::from_primitive::<Ad>(h_new),
        Tensor::from_primitive::<Ad>(c_new),
    ))
}

/// Both inputs plain burn-flex (no autodiff: rollouts): the forward in one pass.
fn fused_plain(gates: &Tensor<2>, c: &Tensor<2>) -> Option<(Tensor<2>, Tensor<2>)> {
    let g = gates.clone().try_into_primitive::<Flex>().ok()?;
    let cp = c.clone().try_into_primitive::<Flex>().ok()?;
    if g.dtype() != DType::F32 || cp.dtype() != DType::F32 {
        return None;
    }
    let f = forward_c(&g, &cp);
    let h = forward_h(&g, &f.c);
    Some((
        Tensor::from_primitive::<Flex>(h.h),
        Tensor::from_primitive::<Flex>(f.c),
    ))
}

/// The rows and hidden size of `[batch, 4h]` gates with a `[batch, h]` state.
fn dims(gates: &FlexTensor, c: &FlexTensor) -> (usize, usize) {
    let gs = gates.layout().shape();
    let cs = c.layout().shape();
    let (n, h) = (gs[0], gs[1] / 4);
    assert!(
        gs.num_dims() == 2 && cs.num_dims() == 2 && gs[1] == 4 * h && cs[0] == n && cs[1] == h,
        "lstm cell: gates {gs:?} and state {cs:?} do not match"
    );
    (n, h)
}

/// A contiguous f32 view of `t` (copied only if strided).
fn contiguous(t: &FlexTensor) -> FlexTensor {
    if t.as_slice::<f32>().is_some() {
        t.clone()
    } else {
        t.to_contiguous()
    }
}

fn empty(n: usize, cols: usize) -> FlexTensor {
    FlexTensor::empty(Shape::from(vec![n, cols]), DType::F32)
}

/// CellC's forward: `c'` and the activations its backward needs.
struct ForwardC {
    c: FlexTensor,
    /// `[batch, 3h]`: `sigmoid(i) | sigmoid(f) | sigmoid(2g)` (the last is `tanh(g)`'s inner).
    acts: FlexTensor,
}

fn forward_c(gates: &FlexTensor, c: &FlexTensor) -> ForwardC {
    let (n, h) = dims(gates, c);
    let (gates, c) = (contiguous(gates), contiguous(c));
    let (g, cv) = (
        gates.as_slice::<f32>().unwrap(),
        c.as_slice::<f32>().unwrap(),
    );
    let mut out = empty(n, h);
    let mut acts = empty(n, 3 * h);
    {
        let (o, a) = (out.storage_mut::<f32>(), acts.storage_mut::<f32>());
        for r in 0..n {
            let gr = &g[r * 4 * h..(r + 1) * 4 * h];
            let (ar, cr, or) = (
                &mut a[r * 3 * h..(r + 1) * 3 * h],
                &cv[r * h..(r + 1) * h],
                &mut o[r * h..(r + 1) * h],
            );
            for k in 0..h {
                let si = sig(gr[k]);
                let sf = sig(gr[h + k]);
                let (tg, s2) = tanh_via_sig(gr[2 * h + k]);
                or[k] = sf * cr[k] + si * tg;
                ar[k] = si;
                ar[h + k] = sf;
                ar[2 * h + k] = s2;
            }
        }
    }
    ForwardC { c: out, acts }
}

/// CellH's forward: `h'` and its activations.
struct ForwardH {
    h: FlexTensor,
    /// `[batch, 2h]`: `sigmoid(o) | sigmoid(2c')`.
    acts: FlexTensor,
}

fn forward_h(gates: &FlexTensor, c_new: &FlexTensor) -> ForwardH {
    let (n, h) = dims(gates, c_new);
    let (gates, c) = (contiguous(gates), contiguous(c_new));
    let (g, cv) = (
        gates.as_slice::<f32>().unwrap(),
        c.as_slice::<f32>().unwrap(),
    );
    let mut out = empty(n, h);
    let mut acts = empty(n, 2 * h);
    {
        let (o, a) = (out.storage_mut::<f32>(), acts.storage_mut::<f32>());
        for r in 0..n {
            let go = &g[r * 4 * h + 3 * h..(r + 1) * 4 * h];
            let (ar, cr, or) = (
                &mut a[r * 2 * h..(r + 1) * 2 * h],
                &cv[r * h..(r + 1) * h],
                &mut o[r * h..(r + 1) * h],
            );
            for k in 0..h {
                let so = sig(go[k]);
                let (tc, s2) = tanh_via_sig(cr[k]);
                or[k] = so * tc;
                ar[k] = so;
                ar[h + k] = s2;
            }
        }
    }
    ForwardH { h: out, acts }
}

/// burn-flex's sigmoid backward, `g * s * (1 - s)`.
#[inline(always)]
fn dsig(g: f32, s: f32) -> f32 {
    g * s * (1.0 - s)
}

/// The backward of `tanh` as [`tanh`] composes it, given its upstream gradient and the inner
/// sigmoid `s = sigmoid(2x)`: `mul_scalar(2)`, sigmoid, `mul_scalar(2)` in reverse.
#[inline(always)]
fn dtanh(g: f32, s: f32) -> f32 {
    dsig(g * 2.0, s) * 2.0
}

#[derive(Debug)]
struct CellC;

impl Backward<Flex, 2> for CellC {
    /// The input cell state `c` and the activations `sigmoid(i) | sigmoid(f) | sigmoid(2g)`.
    type State = (FlexTensor, FlexTensor);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_gates, node_c] = ops.parents;
        let grad = contiguous(&grads.consume::<Flex>(&ops.node));
        let (c, acts) = ops.state;
        let (n, h) = (c.layout().shape()[0], c.layout().shape()[1]);
        let (dc, cv, a) = (
            grad.as_slice::<f32>().unwrap(),
            c.as_slice::<f32>().unwrap(),
            acts.as_slice::<f32>().unwrap(),
        );
        if let Some(node) = node_gates {
            // The o block stays zero: CellH writes it.
            let mut dg = FlexTensor::zeros(Shape::from(vec![n, 4 * h]), DType::F32);
            let d = dg.storage_mut::<f32>();
            for r in 0..n {
                let (dr, dcr, cr, ar) = (
                    &mut d[r * 4 * h..r * 4 * h + 3 * h],
                    &dc[r * h..(r + 1) * h],
                    &cv[r * h..(r + 1) * h],
                    &a[r * 3 * h..(r + 1) * 3 * h],
                );
                for k in 0..h {
                    let (si, sf, s2) = (ar[k], ar[h + k], ar[2 * h + k]);
                    let tg = s2 * 2.0 - 1.0;
                    dr[k] = dsig(dcr[k] * tg, si);
                    dr[h + k] = dsig(dcr[k] * cr[k], sf);
                    dr[2 * h + k] = dtanh(dcr[k] * si, s2);
                }
            }
            grads.register::<Flex>(node.id, dg);
        }
        if let Some(node) = node_c {
            let mut dcp = empty(n, h);
            let d = dcp.storage_mut::<f32>();
            for r in 0..n {
                for k in 0..h {
                    d[r * h + k] = dc[r * h + k] * a[r * 3 * h + h + k];
                }
            }
            grads.register::<Flex>(node.id, dcp);
        }
    }
}

#[derive(Debug)]
struct CellH;

impl Backward<Flex, 2> for CellH {
    /// The activations `sigmoid(o) | sigmoid(2c')`.
    type State = FlexTensor;

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [node_gates, node_c] = ops.parents;
        let grad = contiguous(&grads.consume::<Flex>(&ops.node));
        let acts = ops.state;
        let (n, h) = (acts.layout().shape()[0], acts.layout().shape()[1] / 2);
        let (dh, a) = (
            grad.as_slice::<f32>().unwrap(),
            acts.as_slice::<f32>().unwrap(),
        );
        if let Some(node) = node_gates {
            // Only the o block: CellC writes the others.
            let mut dg = FlexTensor::zeros(Shape::from(vec![n, 4 * h]), DType::F32);
            let d = dg.storage_mut::<f32>();
            for r in 0..n {
                for k in 0..h {
                    let (so, s2) = (a[r * 2 * h + k], a[r * 2 * h + h + k]);
                    let tc = s2 * 2.0 - 1.0;
                    d[r * 4 * h + 3 * h + k] = dsig(dh[r * h + k] * tc, so);
                }
            }
            grads.register::<Flex>(node.id, dg);
        }
        if let Some(node) = node_c {
            let mut dc = empty(n, h);
            let d = dc.storage_mut::<f32>();
            for r in 0..n {
                for k in 0..h {
                    let (so, s2) = (a[r * 2 * h + k], a[r * 2 * h + h + k]);
                    d[r * h + k] = dtanh(dh[r * h + k] * so, s2);
                }
            }
            grads.register::<Flex>(node.id, dc);
        }
    }
}

/// `c'` as a graph node on `Autodiff<Flex>`.
fn cell_c(gates: FloatTensor<Ad>, c: FloatTensor<Ad>) -> FloatTensor<Ad> {
    let (g_prim, g_node) = gates.into_parts();
    let (c_prim, c_node) = c.into_parts();
    let fwd = forward_c(&g_prim, &c_prim);
    match CellC
        .prepare::<NoCheckpointing>([g_node, c_node])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish((contiguous(&c_prim), fwd.acts), fwd.c),
        OpsKind::UnTracked(prep) => prep.finish(fwd.c),
    }
}

/// `h'` as a graph node on `Autodiff<Flex>`.
fn cell_h(gates: FloatTensor<Ad>, c_new: FloatTensor<Ad>) -> FloatTensor<Ad> {
    let (g_prim, g_node) = gates.into_parts();
    let (c_prim, c_node) = c_new.into_parts();
    let fwd = forward_h(&g_prim, &c_prim);
    match CellH
        .prepare::<NoCheckpointing>([g_node, c_node])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish(fwd.acts, fwd.h),
        OpsKind::UnTracked(prep) => prep.finish(fwd.h),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, Distribution, TensorData};

    fn bits(t: Tensor<2>) -> Vec<u32> {
        let v = t.into_data().try_to_vec::<f32>().unwrap();
        v.into_iter().map(f32::to_bits).collect()
    }

    #[test]
    fn tanh_through_sigmoid_equals_tanh_and_its_derivative() {
        let device = Device::flex().autodiff();
        let xs: Vec<f32> = (-400..=400).map(|i| i as f32 * 0.05).collect();
        let n = xs.len();
        let x = Tensor::<2>::from_data(TensorData::new(xs.clone(), [1, n]), &device).require_grad();
        let y = tanh(x.clone());
        let grads = y.clone().sum().backward();
        let y = y.into_data().try_to_vec::<f32>().unwrap();
        let dy = x
            .grad(&grads)
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        for ((&x, y), dy) in xs.iter().zip(y).zip(dy) {
            let t = x.tanh();
            assert!((y - t).abs() < 3e-7, "tanh({x}) = {y}, libm {t}");
            assert!((dy - (1.0 - t * t)).abs() < 1e-6, "tanh'({x}) = {dy}");
        }
    }

    /// Values uniform in `[-6, 6]`, `[rows, cols]`.
    fn draw(rows: usize, cols: usize) -> TensorData {
        crate::nn::init::drawing(|| {
            Tensor::<2>::random(
                [rows, cols],
                Distribution::Uniform(-6.0, 6.0),
                &Device::flex(),
            )
        })
        .into_data()
    }

    /// `steps` chained steps (the cell state carried, `h` and `c` both in the loss) through
    /// `step`, returning the outputs and the gradients of the gates and the first state.
    fn chain(
        step: fn(Tensor<2>, Tensor<2>) -> (Tensor<2>, Tensor<2>),
        [g0, c0, w]: &[TensorData; 3],
        steps: usize,
    ) -> [Vec<u32>; 4] {
        let device = Device::flex().autodiff();
        let g0 = Tensor::<2>::from_data(g0.clone(), &device).require_grad();
        let c0 = Tensor::<2>::from_data(c0.clone(), &device).require_grad();
        let w = Tensor::<2>::from_data(w.clone(), &device);
        let (mut c, mut loss, mut hs) = (c0.clone(), None::<Tensor<1>>, Vec::new());
        for t in 0..steps {
            let gates = g0.clone().mul_scalar(1.0 + 0.5 * t as f32);
            let (h_t, c_t) = step(gates, c);
            let term = (h_t.clone() * w.clone()).sum();
            loss = Some(loss.map_or(term.clone(), |l| l + term));
            hs.push(h_t);
            c = c_t;
        }
        let loss = loss.unwrap() + (c.clone() * c.clone()).sum();
        let grads = loss.backward();
        [
            bits(Tensor::cat(hs, 1)),
            bits(c),
            bits(g0.grad(&grads).unwrap()),
            bits(c0.grad(&grads).unwrap()),
        ]
    }

    #[test]
    fn fused_cell_equals_the_composite_bit_for_bit_with_its_gradients() {
        let (n, h) = (5, 4);
        let inputs = [draw(n, 4 * h), draw(n, h), draw(n, h)];
        // Two steps: every gradient is a sum of at most two terms, so no order can differ.
        let fused = chain(cell, &inputs, 2);
        let reference = chain(composite, &inputs, 2);
        for (what, (a, b)) in ["h", "c", "d gates", "d c0"]
            .iter()
            .zip(fused.iter().zip(&reference))
        {
            assert_eq!(a, b, "{what} differs");
            assert!(a.iter().any(|&v| v != 0), "{what} is all zero");
        }
        // Longer chains: the gates' gradient sums one term per step, in the order burn's
        // backward visits the two graphs (not the same), so only the last bits may differ.
        let fused = chain(cell, &inputs, 6);
        let reference = chain(composite, &inputs, 6);
        assert_eq!(fused[..2], reference[..2], "outputs differ");
        for (what, (a, b)) in ["d gates", "d c0"]
            .iter()
            .zip(fused[2..].iter().zip(&reference[2..]))
        {
            for (&a, &b) in a.iter().zip(b) {
                let (a, b) = (f32::from_bits(a), f32::from_bits(b));
                assert!(
                    (a - b).abs() <= 1e-6 * b.abs().max(1.0),
                    "{what}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn fused_forward_without_autodiff_equals_the_composite() {
        let device = Device::flex();
        let gates = crate::nn::init::drawing(|| {
            Tensor::<2>::random([3, 8], Distribution::Uniform(-8.0, 8.0), &device)
        });
        let c = crate::nn::init::drawing(|| {
            Tensor::<2>::random([3, 2], Distribution::Uniform(-3.0, 3.0), &device)
        });
        // A strided state (a column slice) takes the copying path.
        let wide = Tensor::cat(vec![c.clone(), c.clone()], 1);
        let strided = wide.slice(burn::tensor::s![.., 1..3]);
        let (h1, c1) = cell(gates.clone(), c.clone());
        let (h2, c2) = composite(gates.clone(), c);
        assert_eq!(bits(h1), bits(h2.clone()));
        assert_eq!(bits(c1), bits(c2));
        let (h3, _) = cell(gates.clone(), strided.clone());
        let (h4, _) = composite(gates, strided);
        assert_eq!(bits(h3), bits(h4));
    }
}
