//! The BYOL-Explore open-loop rollout and predictor.
//!
//! From every closed-loop state `(h_t, c_t)` the open-loop LSTM is driven by the actions taken,
//! `e(a_t), e(a_{t+1}), ...`, and after `k` steps the predictor maps its hidden state to
//! `z^_{t+k}`, the prediction of the target embedding of `o_{t+k}` (k = 1..=horizon). All start
//! times of a batch of sequences roll out together: one cell step per `k` over `batch * seq` rows.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use super::lstm::{FusedLstm, FusedLstmConfig, LstmSequence, LstmState};

/// Configuration of a [`Predictor`].
#[derive(Config, Debug)]
pub struct PredictorConfig {
    /// Input size (the open-loop hidden size).
    pub d_input: usize,
    /// Hidden layer size.
    pub d_hidden: usize,
    /// Output size (the encoder's feature size).
    pub d_output: usize,
}

/// The predictor MLP `g`: linear, ReLU, linear (`wm.predictor.fc0`, `wm.predictor.fc1`).
#[derive(Module, Debug)]
pub struct Predictor {
    /// First layer.
    pub fc0: Linear,
    /// Output layer.
    pub fc1: Linear,
}

impl PredictorConfig {
    /// A new predictor (burn's default initialization).
    pub fn init(&self, device: &Device) -> Predictor {
        Predictor {
            fc0: LinearConfig::new(self.d_input, self.d_hidden).init(device),
            fc1: LinearConfig::new(self.d_hidden, self.d_output).init(device),
        }
    }
}

impl Predictor {
    /// `fc1(relu(fc0(x)))`.
    ///
    /// # Shapes
    ///
    /// - `x`: `[..., d_input]`
    /// - output: `[..., d_output]`
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        self.fc1.forward(relu(self.fc0.forward(x)))
    }
}

/// Configuration of an [`OpenLoop`] rollout.
#[derive(Config, Debug)]
pub struct OpenLoopConfig {
    /// Action-embedding size (the open-loop LSTM's input).
    pub d_action: usize,
    /// Hidden size, equal to the closed-loop LSTM's (the rollout starts from its state).
    pub d_hidden: usize,
    /// Predictor hidden size.
    pub predictor_hidden: usize,
    /// Encoder feature size (the predictor's output).
    pub feature_dim: usize,
    /// Open-loop horizon K.
    #[config(default = 8)]
    pub horizon: usize,
}

/// The open-loop LSTM (`wm.open_loop`) and the predictor (`wm.predictor`).
#[derive(Module, Debug)]
pub struct OpenLoop {
    /// The open-loop cell.
    pub lstm: FusedLstm,
    /// The predictor `g`.
    pub predictor: Predictor,
    /// Horizon K.
    pub horizon: usize,
}

impl OpenLoopConfig {
    /// A new rollout module.
    pub fn init(&self, device: &Device) -> OpenLoop {
        OpenLoop {
            lstm: FusedLstmConfig::new(self.d_action, self.d_hidden).init(device),
            predictor: PredictorConfig::new(self.d_hidden, self.predictor_hidden, self.feature_dim)
                .init(device),
            horizon: self.horizon,
        }
    }
}

/// `x` moved `n` steps earlier along dim 1 (`out[:, t] = x[:, t + n]`), zeros at the end.
///
/// # Shapes
///
/// - `x`: `[batch, seq, ...]`
/// - output: same
pub fn shift_earlier<const D: usize>(x: Tensor<D>, n: usize) -> Tensor<D> {
    let dims = x.dims();
    let seq = dims[1];
    if n == 0 {
        return x;
    }
    let mut pad = dims;
    pad[1] = n.min(seq);
    let zeros = Tensor::zeros(pad, &x.device());
    if n >= seq {
        return zeros;
    }
    Tensor::cat(vec![x.narrow(1, n, seq - n), zeros], 1)
}

impl OpenLoop {
    /// Predictions `z^_{t+k}` for every start `t` and `k = 1..=horizon`.
    ///
    /// `closed` holds the closed-loop `(h_t, c_t)`; `action_embeds[:, t] = e(a_t)`, the action
    /// taken at `o_t`. Entries whose `t + k` falls outside the sequence are computed from zero
    /// inputs and must be masked by the caller (`byol::open_loop_valid_mask`).
    ///
    /// # Shapes
    ///
    /// - `closed.h`, `closed.c`: `[batch, seq, d_hidden]`
    /// - `action_embeds`: `[batch, seq, d_action]`
    /// - output: `[batch, seq, horizon, feature_dim]`, index `k - 1` on dim 2
    pub fn forward(&self, closed: &LstmSequence, action_embeds: Tensor<3>) -> Tensor<4> {
        let [batch, seq, d_hidden] = closed.h.dims();
        let [_, _, d_action] = action_embeds.dims();
        let rows = batch * seq;
        let gates = 4 * d_hidden;
        // Input projection once, then shifted for each k.
        let proj = action_embeds
            .reshape([rows, d_action])
            .matmul(self.lstm.w_ih.val())
            + self.lstm.b.val().unsqueeze();
        let proj = proj.reshape([batch, seq, gates]);
        let mut state = LstmState {
            h: closed.h.clone().reshape([rows, d_hidden]),
            c: closed.c.clone().reshape([rows, d_hidden]),
        };
        let mut preds = Vec::with_capacity(self.horizon);
        for k in 1..=self.horizon {
            let x = shift_earlier(proj.clone(), k - 1).reshape([rows, gates]); // e(a_{t+k-1}) W_ih + b
            state = self.lstm.step_projected(x, state);
            let z = self.predictor.forward(state.h.clone()); // [rows, feature_dim]
            let [_, feature_dim] = z.dims();
            preds.push(z.reshape([batch, seq, feature_dim]));
        }
        Tensor::stack(preds, 2)
    }
}
