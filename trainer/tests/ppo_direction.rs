//! The learner moves the policy the right way: on a fixed synthetic batch whose advantages
//! favour one action in some observations and another elsewhere, a few AdamW steps of the PPO
//! loss (through the full agent: encoder, LSTM, heads, global-norm clipping) raise the
//! probability of the favoured action in each, and the encoder's weights move.

use burn::optim::{AdamWConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::{Int, TensorData};
use cawm_core::env::{NUM_ACTIONS, OBS_LEN};
use cawm_core::model::arch::{ModelArch, Preset, Variant};
use cawm_trainer::grad::clip_grad_norm;
use cawm_trainer::nn::Encoder;
use cawm_trainer::nn::agent::{Agent, init_agent};
use cawm_trainer::ppo::{PpoBatch, PpoCoefs, logprob_entropy, ppo_loss};
use cawm_trainer::rollout::to_vec;

fn first_conv(agent: &Agent) -> Vec<f32> {
    match &agent.encoder {
        Encoder::Conv(e) => to_vec(e.conv[0].weight.val().flatten::<1>(0, 3)),
        Encoder::ResNet18(_) => unreachable!("tiny uses the conv encoder"),
    }
}

#[test]
fn ppo_steps_raise_the_favoured_action_per_observation_and_train_the_encoder() {
    let arch = ModelArch::new(Preset::Tiny, Variant::Byol);
    let device = Device::flex().autodiff();
    let mut agent = cawm_trainer::nn::init::seeded(&device, 3, || {
        cawm_trainer::nn::init::materialize(init_agent(&arch, &device))
    });
    let (nb, t) = (8usize, 4usize);
    // Bright observations favour action 10, dark ones action 70 (one episode-start step each).
    let mut obs = vec![0.0f32; nb * t * OBS_LEN];
    let mut actions = vec![0i64; nb * t];
    let mut advantages = vec![0.0f32; nb * t];
    for i in 0..nb * t {
        let bright = i % 2 == 0;
        obs[i * OBS_LEN..(i + 1) * OBS_LEN].fill(if bright { 0.9 } else { 0.1 });
        // Half the steps take the favoured action (advantage +1), half a wrong one (-1).
        let good = (i / 2) % 2 == 0;
        actions[i] = match (bright, good) {
            (true, true) => 10,
            (false, true) => 70,
            (true, false) => 70,
            (false, false) => 10,
        };
        advantages[i] = if good { 1.0 } else { -1.0 };
    }
    let starts = vec![1.0f32; nb * t]; // every step its own episode: no recurrence to learn
    let prev = vec![NUM_ACTIONS as i64; nb * t];
    let forward = |agent: &Agent| {
        let o = Tensor::<5>::from_data(TensorData::new(obs.clone(), [nb, t, 3, 84, 84]), &device);
        let p = Tensor::<2, Int>::from_data(TensorData::new(prev.clone(), [nb, t]), &device);
        let s = Tensor::<2>::from_data(TensorData::new(starts.clone(), [nb, t]), &device);
        agent.forward(o, p, s, None, None).0
    };
    let logp_of = |agent: &Agent, a: i64| {
        let out = forward(agent);
        let acts = Tensor::<1, Int>::from_data(TensorData::new(vec![a; nb * t], [nb * t]), &device);
        to_vec(logprob_entropy(out.logits.reshape([nb * t, NUM_ACTIONS]), acts).0)
    };
    // Summed log-probs of the favoured action: 10 on bright steps, 70 on dark ones.
    let favoured = |agent: &Agent| {
        let (l10, l70) = (logp_of(agent, 10), logp_of(agent, 70));
        (
            (0..nb * t).step_by(2).map(|i| l10[i]).sum::<f32>(),
            (1..nb * t).step_by(2).map(|i| l70[i]).sum::<f32>(),
        )
    };
    let (bright10, dark70) = favoured(&agent);
    let old = {
        let out = forward(&agent);
        let acts = Tensor::<1, Int>::from_data(TensorData::new(actions.clone(), [nb * t]), &device);
        to_vec(logprob_entropy(out.logits.reshape([nb * t, NUM_ACTIONS]), acts).0)
    };
    let conv_before = first_conv(&agent);
    let mut optim = AdamWConfig::new().with_weight_decay(1e-4).init();
    let coefs = PpoCoefs::default();
    for _ in 0..30 {
        let out = forward(&agent);
        let f1 = |v: &[f32]| Tensor::<1>::from_data(TensorData::new(v.to_vec(), [nb * t]), &device);
        let loss = ppo_loss(
            PpoBatch {
                logits: out.logits.reshape([nb * t, NUM_ACTIONS]),
                values: out.values.reshape([nb * t]),
                actions: Tensor::<1, Int>::from_data(
                    TensorData::new(actions.clone(), [nb * t]),
                    &device,
                ),
                old_logprobs: f1(&old),
                old_values: f1(&vec![0.0; nb * t]),
                advantages: f1(&advantages),
                returns: f1(&vec![0.0; nb * t]),
                mask: None,
            },
            &coefs,
        );
        let grads = GradientsParams::from_grads(loss.loss.backward(), &agent);
        let (grads, _) = clip_grad_norm(&agent, grads, 0.5);
        agent = optim.step(1e-3, agent, grads);
    }
    let (b_after, d_after) = favoured(&agent);
    eprintln!("bright->10: {bright10} -> {b_after}; dark->70: {dark70} -> {d_after}");
    assert!(
        b_after > bright10 + 0.5,
        "bright->10 {bright10} -> {b_after}"
    );
    assert!(d_after > dark70 + 0.5, "dark->70 {dark70} -> {d_after}");
    let conv_after = first_conv(&agent);
    let moved = conv_before
        .iter()
        .zip(&conv_after)
        .filter(|(a, b)| a != b)
        .count();
    assert!(
        moved > conv_before.len() / 2,
        "encoder weights moved: {moved}/{}",
        conv_before.len()
    );
}
