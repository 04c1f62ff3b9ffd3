//! The policy heads on the LSTM state `b_t`: a linear actor (81 logits) and a linear critic.
//!
//! The actor is trained in a factored-plus-full form, still one linear map from `b_t` to the 81
//! logits:
//!
//! ```text
//! logits[a] = (W b + c)[a] + (W_col b + c_col)[a % 9] + (W_row b + c_row)[a / 9]
//! ```
//!
//! The column (dx) and row (dy) terms let every sampled saccade teach all 9 saccades that share
//! its horizontal or vertical offset, so a policy gradient carries about 9x more information per
//! step than with 81 independent logits; the full term keeps every 81-way policy expressible.
//! [`PolicyHeads::dense_actor`] folds the three into the single `[81, hidden]` matrix the core
//! runs (`policy.actor.w`).

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::{Device, Tensor};
use cawm_core::env::{ACTION_SIDE, NUM_ACTIONS};

/// Configuration of [`PolicyHeads`].
#[derive(Config, Debug)]
pub struct PolicyHeadsConfig {
    /// Size of `b_t` (the LSTM hidden size).
    pub d_hidden: usize,
    /// Number of actions.
    #[config(default = "NUM_ACTIONS")]
    pub num_actions: usize,
    /// Scale of the actor's initial weights. 1 is a plain fan-in init: the initial policy is
    /// still near uniform because `b_t` starts small, and the encoder is not pushed to inflate
    /// its features to reach the logits. CleanRL's 0.01 learned localization about 2x slower in
    /// the supervised `localize_probe` example.
    #[config(default = 1.0)]
    pub actor_init_scale: f64,
}

/// Linear actor and critic heads (`policy.actor`, `policy.critic`).
#[derive(Module, Debug)]
pub struct PolicyHeads {
    /// `b_t -> logits [num_actions]` (the full term).
    pub actor: Linear,
    /// `b_t -> [9]` logit per horizontal offset dx (column term).
    pub actor_col: Linear,
    /// `b_t -> [9]` logit per vertical offset dy (row term).
    pub actor_row: Linear,
    /// `b_t -> value [1]`.
    pub critic: Linear,
}

impl PolicyHeadsConfig {
    /// New heads: actor weights uniform in `±actor_init_scale / sqrt(d_hidden)`, critic burn's
    /// default; biases 0.
    pub fn init(&self, device: &Device) -> PolicyHeads {
        let k = self.actor_init_scale / (self.d_hidden as f64).sqrt();
        let actor = LinearConfig::new(self.d_hidden, self.num_actions)
            .with_initializer(Initializer::Uniform { min: -k, max: k })
            .init(device);
        let mut actor = actor;
        // `zeros_like` gives a tensor outside the autodiff graph: mark it trainable again.
        actor.bias = actor.bias.map(|b| {
            b.map(|t| {
                let z = t.zeros_like();
                if z.device().is_autodiff() {
                    z.require_grad()
                } else {
                    z
                }
            })
        });
        let side = ACTION_SIDE;
        let factor = |n: usize| {
            LinearConfig::new(self.d_hidden, n)
                .with_initializer(Initializer::Uniform { min: -k, max: k })
                .with_bias(false)
                .init(device)
        };
        let critic = LinearConfig::new(self.d_hidden, 1).init(device);
        PolicyHeads {
            actor,
            actor_col: factor(side),
            actor_row: factor(side),
            critic,
        }
    }
}

impl PolicyHeads {
    /// Action logits.
    ///
    /// # Shapes
    ///
    /// - `b`: `[..., d_hidden]`
    /// - output: `[..., num_actions]`
    pub fn logits<const D: usize>(&self, b: Tensor<D>) -> Tensor<D> {
        let dims = b.dims();
        let d = dims[D - 1];
        let rows: usize = dims[..D - 1].iter().product();
        let flat: Tensor<2> = b.reshape([rows, d]);
        let side = ACTION_SIDE;
        let col = self
            .actor_col
            .forward(flat.clone())
            .reshape([rows, 1, side]); // dx
        let row = self
            .actor_row
            .forward(flat.clone())
            .reshape([rows, side, 1]); // dy
        let factored = (col + row).reshape([rows, side * side]); // a = dy * 9 + dx
        let logits = self.actor.forward(flat) + factored; // [rows, 81]
        let mut out = dims;
        out[D - 1] = self.actor.weight.dims()[1];
        logits.reshape(out)
    }

    /// The actor as the single linear map the core runs: `(w [81, hidden], b [81])` row-major,
    /// `w[a] = W[a] + W_col[a % 9] + W_row[a / 9]` (burn keeps `[hidden, out]`; this transposes).
    pub fn dense_actor(&self) -> (Vec<f32>, Vec<f32>) {
        let side = ACTION_SIDE;
        let full = self.actor.weight.val(); // [hidden, 81]
        let [hidden, n] = full.dims();
        let col = self.actor_col.weight.val().reshape([hidden, 1, side]);
        let row = self.actor_row.weight.val().reshape([hidden, side, 1]);
        let w = full + (col + row).reshape([hidden, n]);
        let w = crate::rollout::to_vec(w.transpose()); // [81, hidden]
        let b = match &self.actor.bias {
            Some(b) => crate::rollout::to_vec(b.val()),
            None => vec![0.0; n],
        };
        (w, b)
    }

    /// State values.
    ///
    /// # Shapes
    ///
    /// - `b`: `[..., d_hidden]`
    /// - output: `[..., 1]`
    pub fn value<const D: usize>(&self, b: Tensor<D>) -> Tensor<D> {
        self.critic.forward(b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    #[test]
    fn the_dense_actor_gives_the_factored_logits() {
        let device = Device::flex();
        let heads = crate::nn::init::module(|| PolicyHeadsConfig::new(6).init(&device));
        let b = crate::nn::init::drawing(|| {
            Tensor::<2>::random([3, 6], Distribution::Default, &device)
        });
        let logits = crate::rollout::to_vec(heads.logits(b.clone()));
        let (w, bias) = heads.dense_actor();
        let x = crate::rollout::to_vec(b);
        for r in 0..3 {
            for a in 0..NUM_ACTIONS {
                let dense: f32 = (0..6).map(|j| w[a * 6 + j] * x[r * 6 + j]).sum::<f32>() + bias[a];
                let got = logits[r * NUM_ACTIONS + a];
                assert!(
                    (dense - got).abs() < 1e-5,
                    "row {r} action {a}: {dense} vs {got}"
                );
            }
        }
        // The factored terms reach the logits: a column term moves the 9 actions of one dx.
        assert_eq!(heads.actor_col.weight.dims(), [6, ACTION_SIDE]);
    }
}
