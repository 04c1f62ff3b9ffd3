//! The fused LSTM cell of the world model (closed loop and open loop).
//!
//! Gate order **i, f, g, o** and one bias per gate, as `cawm_core::model::arch` documents:
//!
//! ```text
//! gates = x W_ih + h W_hh + b        [batch, 4 * hidden], blocks [i | f | g | o]
//! c'    = sigmoid(f) * c + sigmoid(i) * tanh(g)
//! h'    = sigmoid(o) * tanh(c')
//! ```
//!
//! The input projection `x W_ih + b` of a whole sequence is one matmul; each step then adds one
//! recurrent matmul `h W_hh` (2 matmuls per sequence step in all, against burn's `Lstm`, which
//! runs 8 small ones). Weights are stored input-major (`w_ih: [d_input, 4 * hidden]`, as burn's
//! `Linear`); the export tool transposes them into the core's `[4 * hidden, d_input]`. The
//! elementwise rest of a step is [`lstm_cell::cell`] (fused on the CPU backend).

use super::lstm_cell;
use burn::config::Config;
use burn::module::{Module, Param};
use burn::tensor::{Device, Distribution, Tensor, s};

/// Configuration of a [`FusedLstm`].
#[derive(Config, Debug)]
pub struct FusedLstmConfig {
    /// Input size per step.
    pub d_input: usize,
    /// Hidden (and cell) state size.
    pub d_hidden: usize,
    /// Initial value of the forget-gate bias (the other biases start at 0).
    #[config(default = 1.0)]
    pub forget_bias: f64,
}

/// A fused LSTM cell run over sequences. Stateless: the caller carries [`LstmState`].
#[derive(Module, Debug)]
pub struct FusedLstm {
    /// Input weights `[d_input, 4 * d_hidden]`, gate blocks i, f, g, o along the columns.
    pub w_ih: Param<Tensor<2>>,
    /// Recurrent weights `[d_hidden, 4 * d_hidden]`, same column blocks.
    pub w_hh: Param<Tensor<2>>,
    /// One bias per gate `[4 * d_hidden]`.
    pub b: Param<Tensor<1>>,
    /// Hidden size.
    pub d_hidden: usize,
}

/// The recurrent state `(h, c)`, each `[batch, d_hidden]`.
#[derive(Clone, Debug)]
pub struct LstmState {
    /// Hidden state.
    pub h: Tensor<2>,
    /// Cell state.
    pub c: Tensor<2>,
}

impl LstmState {
    /// The zero state of an episode start.
    pub fn zeros(batch: usize, d_hidden: usize, device: &Device) -> Self {
        LstmState {
            h: Tensor::zeros([batch, d_hidden], device),
            c: Tensor::zeros([batch, d_hidden], device),
        }
    }

    /// The state with the rows where `keep` is 0 reset to zero (`keep: [batch, 1]`, 0 or 1).
    pub fn masked(self, keep: Tensor<2>) -> Self {
        LstmState {
            h: self.h * keep.clone(),
            c: self.c * keep,
        }
    }

    /// The state detached from the autodiff graph (truncated backpropagation).
    pub fn detach(self) -> Self {
        LstmState {
            h: self.h.detach(),
            c: self.c.detach(),
        }
    }
}

/// Hidden and cell states at every step of a sequence, each `[batch, seq, d_hidden]`.
#[derive(Clone, Debug)]
pub struct LstmSequence {
    /// `h_t` for every step.
    pub h: Tensor<3>,
    /// `c_t` for every step.
    pub c: Tensor<3>,
}

impl FusedLstmConfig {
    /// A cell with weights uniform in `[-1/sqrt(d_hidden), 1/sqrt(d_hidden)]` (PyTorch's LSTM
    /// init), biases 0 except the forget gate's, which is [`forget_bias`](Self::forget_bias).
    pub fn init(&self, device: &Device) -> FusedLstm {
        let k = 1.0 / (self.d_hidden as f64).sqrt();
        let gates = 4 * self.d_hidden;
        let uniform = Distribution::Uniform(-k, k);
        let w_ih = Tensor::random([self.d_input, gates], uniform, device);
        let w_hh = Tensor::random([self.d_hidden, gates], uniform, device);
        let b = Tensor::zeros([gates], device).slice_fill(
            s![self.d_hidden..2 * self.d_hidden],
            self.forget_bias as f32,
        );
        FusedLstm {
            w_ih: Param::from_tensor(w_ih),
            w_hh: Param::from_tensor(w_hh),
            b: Param::from_tensor(b),
            d_hidden: self.d_hidden,
        }
    }
}

impl FusedLstm {
    /// Runs the cell over a sequence and returns `h_t` for every step.
    ///
    /// `episode_start[b, t] = 1` means `x[b, t]` begins an episode: the state is reset to zero
    /// before that step. `state` is the state before step 0 (zero when `None`).
    ///
    /// # Shapes
    ///
    /// - `x`: `[batch, seq, d_input]`
    /// - `episode_start`: `[batch, seq]`, 0 or 1
    /// - output: `[batch, seq, d_hidden]`, and the state after the last step
    pub fn forward(
        &self,
        x: Tensor<3>,
        episode_start: Option<Tensor<2>>,
        state: Option<LstmState>,
    ) -> (Tensor<3>, LstmState) {
        let (seq, state) = self.forward_sequence(x, episode_start, state);
        (seq.h, state)
    }

    /// As [`forward`](Self::forward), and also returns the cell state `c_t` of every step (the
    /// open-loop rollout starts from `(h_t, c_t)`).
    ///
    /// # Shapes
    ///
    /// - `x`: `[batch, seq, d_input]`
    /// - `episode_start`: `[batch, seq]`, 0 or 1
    /// - output: `h` and `c`, each `[batch, seq, d_hidden]`, and the state after the last step
    pub fn forward_sequence(
        &self,
        x: Tensor<3>,
        episode_start: Option<Tensor<2>>,
        state: Option<LstmState>,
    ) -> (LstmSequence, LstmState) {
        let [batch, seq, d_input] = x.dims();
        let device = x.device();
        // One input projection for the whole sequence.
        let proj =
            x.reshape([batch * seq, d_input]).matmul(self.w_ih.val()) + self.b.val().unsqueeze();
        let proj = proj.reshape([batch, seq, 4 * self.d_hidden]);
        let mut state = state.unwrap_or_else(|| LstmState::zeros(batch, self.d_hidden, &device));
        let keep = episode_start.map(|s| s.neg().add_scalar(1.0)); // [batch, seq]
        let mut hs = Vec::with_capacity(seq);
        let mut cs = Vec::with_capacity(seq);
        for t in 0..seq {
            if let Some(keep) = &keep {
                state = state.masked(keep.clone().slice(s![.., t..t + 1])); // [batch, 1]
            }
            let gates_x = proj
                .clone()
                .slice(s![.., t..t + 1, ..])
                .reshape([batch, 4 * self.d_hidden]);
            state = self.step_projected(gates_x, state);
            hs.push(state.h.clone());
            cs.push(state.c.clone());
        }
        let seq_out = LstmSequence {
            h: Tensor::stack(hs, 1),
            c: Tensor::stack(cs, 1),
        };
        (seq_out, state)
    }

    /// One step on a raw input (no reset).
    ///
    /// # Shapes
    ///
    /// - `x`: `[batch, d_input]`
    /// - state in and out: `[batch, d_hidden]` each
    pub fn step(&self, x: Tensor<2>, state: LstmState) -> LstmState {
        let gates_x = x.matmul(self.w_ih.val()) + self.b.val().unsqueeze();
        self.step_projected(gates_x, state)
    }

    /// One step given the projected input `x W_ih + b`.
    ///
    /// # Shapes
    ///
    /// - `gates_x`: `[batch, 4 * d_hidden]`
    /// - state in and out: `[batch, d_hidden]` each
    pub fn step_projected(&self, gates_x: Tensor<2>, state: LstmState) -> LstmState {
        let gates = gates_x + state.h.matmul(self.w_hh.val()); // [batch, 4h]
        let (h, c) = lstm_cell::cell(gates, state.c);
        LstmState { h, c }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    fn lstm(device: &Device) -> FusedLstm {
        crate::nn::init::module(|| FusedLstmConfig::new(3, 4).init(device))
    }

    #[test]
    fn shapes_follow_the_docs() {
        let device = Device::flex();
        let cell = lstm(&device);
        let x = crate::nn::init::drawing(|| {
            Tensor::<3>::random([2, 5, 3], Distribution::Default, &device)
        });
        let (seq, state) = cell.forward_sequence(x, None, None);
        assert_eq!(seq.h.dims(), [2, 5, 4]);
        assert_eq!(seq.c.dims(), [2, 5, 4]);
        assert_eq!(state.h.dims(), [2, 4]);
    }

    #[test]
    fn one_step_matches_the_equations() {
        // d_input 1, d_hidden 1: gates = x * w + h * u + b, computed by hand.
        let device = Device::flex();
        let cell = FusedLstm {
            w_ih: Param::from_data(TensorData::from([[0.5f32, -0.5, 1.0, 2.0]]), &device),
            w_hh: Param::from_data(TensorData::from([[0.1f32, 0.2, 0.3, 0.4]]), &device),
            b: Param::from_data(TensorData::from([0.0f32, 1.0, 0.0, -1.0]), &device),
            d_hidden: 1,
        };
        let state = LstmState {
            h: Tensor::from_floats([[1.0]], &device),
            c: Tensor::from_floats([[2.0]], &device),
        };
        let out = cell.step(Tensor::from_floats([[1.0]], &device), state);
        let sig = |v: f32| 1.0 / (1.0 + (-v).exp());
        // i = sig(0.6), f = sig(0.7), g = tanh(1.3), o = sig(1.4)
        let c = sig(0.7) * 2.0 + sig(0.6) * 1.3f32.tanh();
        let h = sig(1.4) * c.tanh();
        let got_c: f32 = out.c.into_scalar();
        let got_h: f32 = out.h.into_scalar();
        assert!((got_c - c).abs() < 1e-6, "{got_c} vs {c}");
        assert!((got_h - h).abs() < 1e-6, "{got_h} vs {h}");
    }

    #[test]
    fn episode_start_resets_the_state_before_the_step() {
        let device = Device::flex();
        let cell = lstm(&device);
        let x = crate::nn::init::drawing(|| {
            Tensor::<3>::random([2, 6, 3], Distribution::Default, &device)
        });
        let carried = LstmState {
            h: Tensor::ones([2, 4], &device),
            c: Tensor::ones([2, 4], &device),
        };
        // Row 0 starts an episode at step 3, row 1 never.
        let mut starts = [[0.0f32; 6]; 2];
        starts[0][3] = 1.0;
        let starts = Tensor::<2>::from_floats(starts, &device);
        let (h, _) = cell.forward(x.clone(), Some(starts), Some(carried.clone()));
        // Row 0 from step 3 equals a fresh run on x[0, 3..].
        let (fresh, _) = cell.forward(x.clone().slice(s![0..1, 3..6, ..]), None, None);
        let diff = (h.clone().slice(s![0..1, 3..6, ..]) - fresh)
            .abs()
            .max()
            .into_scalar::<f32>();
        assert!(diff < 1e-6, "reset row differs by {diff}");
        // Row 1 is the carried-state run throughout.
        let (row1, _) = cell.forward(
            x.slice(s![1..2, .., ..]),
            None,
            Some(LstmState {
                h: carried.h.slice(s![1..2, ..]),
                c: carried.c.slice(s![1..2, ..]),
            }),
        );
        let diff = (h.slice(s![1..2, .., ..]) - row1)
            .abs()
            .max()
            .into_scalar::<f32>();
        assert!(diff < 1e-6, "carried row differs by {diff}");
    }

    #[test]
    fn a_start_at_step_zero_ignores_the_given_state() {
        let device = Device::flex();
        let cell = lstm(&device);
        let x = crate::nn::init::drawing(|| {
            Tensor::<3>::random([1, 2, 3], Distribution::Default, &device)
        });
        let carried = LstmState {
            h: Tensor::ones([1, 4], &device),
            c: Tensor::ones([1, 4], &device),
        };
        let starts = Tensor::<2>::from_floats([[1.0, 0.0]], &device);
        let (a, _) = cell.forward(x.clone(), Some(starts), Some(carried));
        let (b, _) = cell.forward(x, None, None);
        assert!((a - b).abs().max().into_scalar::<f32>() < 1e-6);
    }
}
