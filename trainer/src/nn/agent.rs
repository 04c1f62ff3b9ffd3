//! The whole agent built from the core's architecture description: encoder, action embedding,
//! closed-loop LSTM, open-loop rollout + predictor, policy heads.

use burn::module::Module;
use burn::tensor::{Device, Int, Tensor};
use cawm_core::model::ModelArch;

use super::action_embed::{ActionEmbedding, ActionEmbeddingConfig};
use super::encoder::{Encoder, EncoderConfig};
use super::heads::{PolicyHeads, PolicyHeadsConfig};
use super::lstm::{FusedLstm, FusedLstmConfig, LstmSequence, LstmState};
use super::world_model::{OpenLoop, OpenLoopConfig};

/// The trainable agent (online networks). The EMA target encoder is kept beside it
/// (`nn::ema::ema_copy(EncoderConfig::from_arch(..).init(device), &agent.encoder)`).
#[derive(Module, Debug)]
pub struct Agent {
    /// Online encoder `f` (`encoder.*`).
    pub encoder: Encoder,
    /// Action embedding `e`, shared by both loops (`wm.action_embed`).
    pub action_embed: ActionEmbedding,
    /// Closed-loop LSTM `h` (`wm.lstm`).
    pub lstm: FusedLstm,
    /// Open-loop rollout and predictor (`wm.open_loop`, `wm.predictor`).
    pub open_loop: OpenLoop,
    /// Actor and critic (`policy.*`).
    pub heads: PolicyHeads,
    /// Size of `c_task` (0: no context input).
    pub context_dim: usize,
}

/// Everything a sequence forward pass gives.
#[derive(Clone, Debug)]
pub struct AgentOutput {
    /// Online embeddings `z_t`, `[batch, seq, feature_dim]`.
    pub z: Tensor<3>,
    /// Closed-loop states `b_t = h_t` and cells `c_t`, each `[batch, seq, hidden]`.
    pub belief: LstmSequence,
    /// Action logits, `[batch, seq, num_actions]`.
    pub logits: Tensor<3>,
    /// Values, `[batch, seq]`.
    pub values: Tensor<2>,
}

/// Builds an [`Agent`] for a [`ModelArch`].
pub fn init_agent(arch: &ModelArch, device: &Device) -> Agent {
    let encoder = EncoderConfig::from_arch(&arch.encoder, arch.obs_size).init(device);
    let action_embed = ActionEmbeddingConfig::new()
        .with_num_actions(arch.num_actions)
        .with_dim(arch.action_embed_dim)
        .init(device);
    let lstm = FusedLstmConfig::new(arch.lstm.input_dim, arch.lstm.hidden).init(device);
    let open_loop = OpenLoopConfig::new(
        arch.open_loop.input_dim,
        arch.open_loop.hidden,
        arch.predictor_hidden,
        arch.feature_dim(),
    )
    .with_horizon(arch.horizon)
    .init(device);
    let heads = PolicyHeadsConfig::new(arch.lstm.hidden)
        .with_num_actions(arch.num_actions)
        .init(device);
    Agent {
        encoder,
        action_embed,
        lstm,
        open_loop,
        heads,
        context_dim: arch.context_dim,
    }
}

impl Agent {
    /// Encodes a batch of observation sequences with the online encoder.
    ///
    /// # Shapes
    ///
    /// - `obs`: `[batch, seq, channels, height, width]`
    /// - output: `[batch, seq, feature_dim]`
    pub fn encode(&self, obs: Tensor<5>) -> Tensor<3> {
        encode_with(&self.encoder, obs)
    }

    /// Runs the closed loop and the heads over sequences.
    ///
    /// `prev_actions[:, t]` is `a_{t-1}` (the start token at an episode start);
    /// `episode_start[:, t] = 1` resets the state before step `t`; `context` is `c_task` per step
    /// (`None` when `context_dim` is 0).
    ///
    /// # Shapes
    ///
    /// - `obs`: `[batch, seq, channels, height, width]`
    /// - `prev_actions`: `[batch, seq]`
    /// - `episode_start`: `[batch, seq]`, 0 or 1
    /// - `context`: `[batch, seq, context_dim]`
    /// - output: see [`AgentOutput`], and the state after the last step
    pub fn forward(
        &self,
        obs: Tensor<5>,
        prev_actions: Tensor<2, Int>,
        episode_start: Tensor<2>,
        context: Option<Tensor<3>>,
        state: Option<LstmState>,
    ) -> (AgentOutput, LstmState) {
        let z = self.encode(obs);
        let e = self.action_embed.forward(prev_actions); // [batch, seq, embed]
        let mut parts = vec![z.clone(), e];
        match context {
            Some(c) => {
                assert_eq!(c.dims()[2], self.context_dim, "context size");
                parts.push(c);
            }
            None => assert_eq!(self.context_dim, 0, "this agent needs a context input"),
        }
        let x = Tensor::cat(parts, 2); // [batch, seq, feature + embed + context]
        let (belief, state) = self.lstm.forward_sequence(x, Some(episode_start), state);
        let logits = self.heads.logits(belief.h.clone());
        let values = self.heads.value(belief.h.clone()).squeeze_dim(2); // [batch, seq]
        (
            AgentOutput {
                z,
                belief,
                logits,
                values,
            },
            state,
        )
    }

    /// The open-loop predictions `z^_{t+k}` from every closed-loop state.
    ///
    /// # Shapes
    ///
    /// - `belief`: `[batch, seq, hidden]` each
    /// - `actions`: `[batch, seq]`, `a_t` taken at `o_t`
    /// - output: `[batch, seq, horizon, feature_dim]`
    pub fn predict(&self, belief: &LstmSequence, actions: Tensor<2, Int>) -> Tensor<4> {
        self.open_loop
            .forward(belief, self.action_embed.forward(actions))
    }
}

/// Encodes a batch of observation sequences with any encoder (online or EMA target).
///
/// # Shapes
///
/// - `obs`: `[batch, seq, channels, height, width]`
/// - output: `[batch, seq, feature_dim]`
pub fn encode_with(encoder: &Encoder, obs: Tensor<5>) -> Tensor<3> {
    let [batch, seq, channels, height, width] = obs.dims();
    let z = encoder.forward(obs.reshape([batch * seq, channels, height, width]));
    let [_, feature_dim] = z.dims();
    z.reshape([batch, seq, feature_dim])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::byol::{byol_loss, normalized_l2, open_loop_targets, open_loop_valid_mask};
    use crate::nn::ema::ema_copy;
    use crate::nn::resnet::ResNet18Config;
    use burn::tensor::Distribution;
    use cawm_core::model::{Preset, START_TOKEN, Variant};

    fn obs(b: usize, t: usize, device: &Device) -> Tensor<5> {
        crate::nn::init::drawing(|| {
            Tensor::random([b, t, 3, 84, 84], Distribution::Uniform(0.0, 1.0), device)
        })
    }

    #[test]
    fn every_tiny_module_has_the_documented_shapes() {
        let device = Device::flex();
        let arch = ModelArch::new(Preset::Tiny, Variant::Byol);
        let agent = crate::nn::init::module(|| init_agent(&arch, &device));
        let (b, t) = (2, 3);
        assert_eq!(
            agent
                .encoder
                .forward(obs(b, t, &device).reshape([b * t, 3, 84, 84]))
                .dims(),
            [6, 32]
        );
        let prev = Tensor::<2, Int>::full([b, t], START_TOKEN as i64, &device);
        assert_eq!(agent.action_embed.forward(prev.clone()).dims(), [b, t, 16]);
        let starts = Tensor::<2>::ones([b, t], &device);
        let (out, state) = agent.forward(obs(b, t, &device), prev.clone(), starts, None, None);
        assert_eq!(out.z.dims(), [b, t, 32]);
        assert_eq!(out.belief.h.dims(), [b, t, 32]);
        assert_eq!(out.logits.dims(), [b, t, 81]);
        assert_eq!(out.values.dims(), [b, t]);
        assert_eq!(state.c.dims(), [b, 32]);
        let preds = agent.predict(&out.belief, Tensor::zeros([b, t], &device));
        assert_eq!(preds.dims(), [b, t, arch.horizon, 32]);
    }

    #[test]
    fn a_context_variant_takes_the_context_input() {
        let device = Device::flex();
        let arch = ModelArch::new(Preset::Tiny, Variant::Noise);
        let agent = crate::nn::init::module(|| init_agent(&arch, &device));
        assert_eq!(agent.lstm.w_ih.val().dims(), [32 + 16 + 32, 4 * 32]);
        let ctx = crate::nn::init::drawing(|| {
            Tensor::<3>::random([1, 2, 32], Distribution::Default, &device)
        });
        let prev = Tensor::<2, Int>::full([1, 2], START_TOKEN as i64, &device);
        let (out, _) = agent.forward(
            obs(1, 2, &device),
            prev,
            Tensor::zeros([1, 2], &device),
            Some(ctx),
            None,
        );
        assert_eq!(out.logits.dims(), [1, 2, 81]);
    }

    #[test]
    fn resnet18_pools_84x84_to_512() {
        let device = Device::flex();
        let net = crate::nn::init::module(|| ResNet18Config::new().init(&device));
        assert_eq!(
            net.layers.iter().map(Vec::len).collect::<Vec<_>>(),
            [2, 2, 2, 2]
        );
        assert!(net.layers[0][0].down.is_none() && net.layers[1][0].down.is_some());
        let x = crate::nn::init::drawing(|| {
            Tensor::<4>::random([1, 3, 84, 84], Distribution::Default, &device)
        });
        assert_eq!(net.forward(x).dims(), [1, 512]);
    }

    #[test]
    fn module_parameter_counts_match_the_core() {
        // burn keeps the same numbers of weights as the file layout (no BatchNorm in conv presets).
        let device = Device::flex();
        for preset in [Preset::Tiny, Preset::Small] {
            let arch = ModelArch::new(preset, Variant::Byol);
            let agent = crate::nn::init::module(|| init_agent(&arch, &device));
            // The actor's factored terms (2 x [hidden, 9]) are folded into `policy.actor.w` at
            // export, so they are the only trainer-only weights.
            let factored = 2 * 9 * arch.lstm.hidden;
            assert_eq!(
                agent.num_params(),
                arch.num_params(false) + factored,
                "{preset}"
            );
        }
    }

    #[test]
    fn the_world_model_loss_trains_with_an_ema_target() {
        let device = Device::flex().autodiff();
        let arch = ModelArch::new(Preset::Tiny, Variant::Byol);
        let (mut agent, target) = crate::nn::init::seeded(&device, 3, || {
            let agent = crate::nn::init::materialize(init_agent(&arch, &device));
            let target = ema_copy(
                EncoderConfig::from_arch(&arch.encoder, arch.obs_size).init(&device),
                &agent.encoder,
            );
            (agent, target)
        });
        let (b, t, k) = (2, 5, arch.horizon);
        let o = obs(b, t, &device);
        let prev = Tensor::<2, Int>::from_ints([[81, 3, 4, 5, 6], [81, 7, 8, 81, 9]], &device);
        let actions = Tensor::<2, Int>::from_ints([[3, 4, 5, 6, 0], [7, 8, 1, 9, 0]], &device);
        let starts_b = [
            true, false, false, false, false, true, false, false, true, false,
        ];
        let starts = Tensor::<2>::from_floats(
            [[1.0, 0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 1.0, 0.0]],
            &device,
        );
        let mask =
            Tensor::<1>::from_floats(open_loop_valid_mask(&starts_b, b, t, k).as_slice(), &device)
                .reshape([b, t, k]);
        let loss_of = |agent: &Agent| {
            let (out, _) = agent.forward(o.clone(), prev.clone(), starts.clone(), None, None);
            let preds = agent.predict(&out.belief, actions.clone());
            let targets = open_loop_targets(encode_with(&target, o.clone()), k);
            byol_loss(normalized_l2(preds, targets), mask.clone())
        };
        let first: f32 = loss_of(&agent).into_scalar();
        let mut optim = burn::optim::AdamWConfig::new().init();
        for _ in 0..5 {
            let loss = loss_of(&agent);
            let grads = burn::optim::GradientsParams::from_grads(loss.backward(), &agent);
            agent = optim.step(1e-3, agent, grads);
        }
        let last: f32 = loss_of(&agent).into_scalar();
        assert!(last < first, "BYOL loss {first} -> {last}");
    }
}
