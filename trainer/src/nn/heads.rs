//! The policy heads on the LSTM state `b_t`: a linear actor (81 logits) and a linear critic.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Initializer, Linear, LinearConfig};
use burn::tensor::{Device, Tensor};
use cawm_core::env::NUM_ACTIONS;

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
    /// `b_t -> logits [num_actions]`.
    pub actor: Linear,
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
        let critic = LinearConfig::new(self.d_hidden, 1).init(device);
        PolicyHeads { actor, critic }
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
        self.actor.forward(b)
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
