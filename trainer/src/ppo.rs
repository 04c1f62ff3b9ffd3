//! The PPO objective (CleanRL's `ppo_atari_lstm.py`, as differentiable burn functions).
//!
//! For a minibatch of steps with new logits and values under the current parameters:
//!
//! ```text
//! logratio  = log pi(a|s) - old_logprob;   ratio = exp(logratio)
//! approx_kl = mean((ratio - 1) - logratio)                  (Schulman's k3 estimator)
//! clip_frac = mean(|ratio - 1| > clip_coef)
//! A         = (A - mean(A)) / (std(A) + 1e-8)               when norm_adv (std unbiased)
//! pg_loss   = mean(max(-A * ratio, -A * clamp(ratio, 1 - clip_coef, 1 + clip_coef)))
//! v_clipped = old_v + clamp(v - old_v, -clip_coef, clip_coef)
//! v_loss    = 0.5 * mean(max((v - R)^2, (v_clipped - R)^2))   (0.5 * mean((v - R)^2) unclipped)
//! entropy   = mean(-sum_a pi(a|s) log pi(a|s))
//! loss      = pg_loss - ent_coef * entropy + vf_coef * v_loss
//! ```
//!
//! Means run over the steps whose `mask` is 1 (padding of unequal sequences is 0).

use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::{Int, Tensor};

/// The coefficients of [`ppo_loss`] (CleanRL's names).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PpoCoefs {
    /// Surrogate clipping coefficient (0.2).
    pub clip_coef: f32,
    /// Value-loss coefficient (0.5).
    pub vf_coef: f32,
    /// Entropy coefficient (0.01).
    pub ent_coef: f32,
    /// Clip the value loss around the old values.
    pub clip_vloss: bool,
    /// Normalize advantages over the minibatch.
    pub norm_adv: bool,
}

impl Default for PpoCoefs {
    /// The paper's values (Appendix A) and CleanRL's switches.
    fn default() -> Self {
        PpoCoefs {
            clip_coef: 0.2,
            vf_coef: 0.5,
            ent_coef: 0.01,
            clip_vloss: true,
            norm_adv: true,
        }
    }
}

/// One minibatch of steps, flattened.
#[derive(Clone, Debug)]
pub struct PpoBatch {
    /// New action logits `[steps, num_actions]`.
    pub logits: Tensor<2>,
    /// New values `[steps]`.
    pub values: Tensor<1>,
    /// Actions taken `[steps]`.
    pub actions: Tensor<1, Int>,
    /// Log-probabilities of the actions when they were taken `[steps]`.
    pub old_logprobs: Tensor<1>,
    /// Values when the actions were taken `[steps]`.
    pub old_values: Tensor<1>,
    /// GAE advantages `[steps]`.
    pub advantages: Tensor<1>,
    /// GAE returns `[steps]`.
    pub returns: Tensor<1>,
    /// 1 for real steps, 0 for padding `[steps]` (`None`: all real).
    pub mask: Option<Tensor<1>>,
}

/// The loss and its parts; each a one-element tensor (`into_scalar` for logging).
#[derive(Clone, Debug)]
pub struct PpoLoss {
    /// The total loss to minimize.
    pub loss: Tensor<1>,
    /// Clipped surrogate policy loss.
    pub policy_loss: Tensor<1>,
    /// (Clipped) value loss, including the 0.5.
    pub value_loss: Tensor<1>,
    /// Mean policy entropy.
    pub entropy: Tensor<1>,
    /// Approximate KL(old || new), detached.
    pub approx_kl: Tensor<1>,
    /// Fraction of steps whose ratio was clipped, detached.
    pub clip_frac: Tensor<1>,
}

fn masked_mean(x: Tensor<1>, mask: &Option<Tensor<1>>) -> Tensor<1> {
    match mask {
        Some(m) => (x * m.clone()).sum() / m.clone().sum().clamp_min(1.0),
        None => x.mean(),
    }
}

/// Log-probabilities of `actions` and the entropies of the categorical policies.
///
/// # Shapes
///
/// - `logits`: `[steps, num_actions]`, `actions`: `[steps]`
/// - output: `([steps], [steps])`
pub fn logprob_entropy(logits: Tensor<2>, actions: Tensor<1, Int>) -> (Tensor<1>, Tensor<1>) {
    let logp = log_softmax(logits, 1); // [steps, actions]
    let p = softmax(logp.clone(), 1);
    let entropy = (p * logp.clone()).sum_dim(1).neg().squeeze_dim(1);
    let chosen = logp.gather(1, actions.unsqueeze_dim(1)).squeeze_dim(1);
    (chosen, entropy)
}

/// The PPO loss of a minibatch (see the module docs for the formulas).
///
/// # Example (the unit test's hand computation)
///
/// Two steps, two actions, logits `[0, 0]` (pi = 0.5, entropy ln 2), advantages `[1, 1]` (not
/// normalized), old log-probs `ln(1/3)` and `ln(1)`, so ratios 1.5 and 0.5; clip 0.2:
///
/// ```text
/// pg     = mean(max(-1.5, -1.2), max(-0.5, -0.8)) = mean(-1.2, -0.5) = -0.85
/// kl     = mean(0.5 - ln 1.5, -0.5 - ln 0.5) = mean(0.094535, 0.193147) = 0.143841
/// values [1, 0], old [0.5, 0], returns [2, 1]:
///   max((1-2)^2, (0.7-2)^2) = 1.69;  max((0-1)^2, (0-1)^2) = 1;  v_loss = 0.5 * 1.345 = 0.6725
/// loss   = -0.85 - 0.01 * 0.693147 + 0.5 * 0.6725 = -0.520681
/// ```
pub fn ppo_loss(batch: PpoBatch, coefs: &PpoCoefs) -> PpoLoss {
    let PpoBatch {
        logits,
        values,
        actions,
        old_logprobs,
        old_values,
        advantages,
        returns,
        mask,
    } = batch;
    let (logprob, entropy) = logprob_entropy(logits, actions);
    let logratio = logprob - old_logprobs;
    let ratio = logratio.clone().exp();

    let approx_kl = masked_mean((ratio.clone() - 1.0) - logratio, &mask).detach();
    let clipped = (ratio.clone() - 1.0)
        .abs()
        .greater_elem(coefs.clip_coef)
        .float();
    let clip_frac = masked_mean(clipped, &mask).detach();

    let advantages = if coefs.norm_adv {
        normalize(advantages, &mask)
    } else {
        advantages
    };
    let pg1 = advantages.clone().neg() * ratio.clone();
    let pg2 = advantages.neg() * ratio.clamp(1.0 - coefs.clip_coef, 1.0 + coefs.clip_coef);
    let policy_loss = masked_mean(pg1.max_pair(pg2), &mask);

    let unclipped = (values.clone() - returns.clone()).square();
    let value_loss = if coefs.clip_vloss {
        let v_clipped =
            old_values.clone() + (values - old_values).clamp(-coefs.clip_coef, coefs.clip_coef);
        let clipped = (v_clipped - returns).square();
        masked_mean(unclipped.max_pair(clipped), &mask).mul_scalar(0.5)
    } else {
        masked_mean(unclipped, &mask).mul_scalar(0.5)
    };
    let entropy = masked_mean(entropy, &mask);
    let loss = policy_loss.clone() - entropy.clone().mul_scalar(coefs.ent_coef)
        + value_loss.clone().mul_scalar(coefs.vf_coef);
    PpoLoss {
        loss,
        policy_loss,
        value_loss,
        entropy,
        approx_kl,
        clip_frac,
    }
}

/// `(x - mean) / (std + 1e-8)` over the masked entries, `std` unbiased (as `torch.std`).
fn normalize(x: Tensor<1>, mask: &Option<Tensor<1>>) -> Tensor<1> {
    let n = match mask {
        Some(m) => m.clone().sum(),
        None => Tensor::full([1], x.dims()[0] as f32, &x.device()),
    };
    let mean = masked_mean(x.clone(), mask);
    let centered = x - mean;
    let sq = match mask {
        Some(m) => (centered.clone().square() * m.clone()).sum(),
        None => centered.clone().square().sum(),
    };
    let std = (sq / (n - 1.0).clamp_min(1.0)).sqrt();
    centered / (std + 1e-8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grad::clip_grad_norm;
    use crate::nn::init_agent;
    use burn::optim::{AdamWConfig, GradientsParams};
    use burn::tensor::{Device, Distribution};
    use cawm_core::model::{ModelArch, Preset, START_TOKEN, Variant};

    fn scalar(t: Tensor<1>) -> f32 {
        t.into_scalar()
    }

    fn hand_batch(device: &Device) -> PpoBatch {
        PpoBatch {
            logits: Tensor::zeros([2, 2], device),
            values: Tensor::from_floats([1.0, 0.0], device),
            actions: Tensor::from_ints([0, 1], device),
            old_logprobs: Tensor::from_floats([(1.0f32 / 3.0).ln(), 0.0], device),
            old_values: Tensor::from_floats([0.5, 0.0], device),
            advantages: Tensor::from_floats([1.0, 1.0], device),
            returns: Tensor::from_floats([2.0, 1.0], device),
            mask: None,
        }
    }

    #[test]
    fn loss_matches_the_hand_computation() {
        let device = Device::flex();
        let coefs = PpoCoefs {
            norm_adv: false,
            ..PpoCoefs::default()
        };
        let out = ppo_loss(hand_batch(&device), &coefs);
        let close = |a: f32, b: f32| assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        close(scalar(out.policy_loss), -0.85);
        close(scalar(out.approx_kl), 0.143841);
        close(scalar(out.clip_frac), 1.0);
        close(scalar(out.value_loss), 0.6725);
        close(scalar(out.entropy), std::f32::consts::LN_2);
        close(scalar(out.loss), -0.520681);
    }

    #[test]
    fn masked_steps_do_not_count() {
        // Step 1 masked out: pg = -1.2, v_loss = 0.5 * 1.69, clip_frac 1.
        let device = Device::flex();
        let mut batch = hand_batch(&device);
        batch.mask = Some(Tensor::from_floats([1.0, 0.0], &device));
        let coefs = PpoCoefs {
            norm_adv: false,
            ..PpoCoefs::default()
        };
        let out = ppo_loss(batch, &coefs);
        assert!((scalar(out.policy_loss) + 1.2).abs() < 1e-5);
        assert!((scalar(out.value_loss) - 0.845).abs() < 1e-5);
    }

    #[test]
    fn normalized_advantages_have_zero_mean_unit_std() {
        // [1, 2, 3]: mean 2, unbiased std 1 -> [-1, 0, 1].
        let device = Device::flex();
        let x = normalize(Tensor::from_floats([1.0, 2.0, 3.0], &device), &None);
        let v: Vec<f32> = x.into_data().try_into_vec().unwrap();
        for (a, b) in v.iter().zip([-1.0, 0.0, 1.0]) {
            assert!((a - b).abs() < 1e-6, "{v:?}");
        }
    }

    #[test]
    fn a_few_adamw_steps_lower_the_loss_on_a_fixed_batch() {
        let device = Device::flex().autodiff();
        let arch = ModelArch::new(Preset::Tiny, Variant::Byol);
        let (b, t) = (2, 4);
        let (mut agent, obs) = crate::nn::init::seeded(&device, 7, || {
            let agent = crate::nn::init::materialize(init_agent(&arch, &device));
            let obs =
                Tensor::<5>::random([b, t, 3, 84, 84], Distribution::Uniform(0.0, 1.0), &device);
            (agent, obs)
        });
        let mut prev = [[START_TOKEN as i64; 4]; 2];
        prev[0][1] = 3;
        prev[0][2] = 40;
        prev[1][3] = 80;
        let prev_actions = Tensor::<2, Int>::from_ints(prev, &device);
        let starts =
            Tensor::<2>::from_floats([[1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 1.0]], &device);
        let actions = Tensor::<1, Int>::from_ints([3, 40, 7, 1, 9, 11, 80, 2], &device);
        let advantages =
            Tensor::<1>::from_floats([1.0, -1.0, 0.5, 2.0, -0.5, 1.0, -2.0, 0.3], &device);
        let returns = Tensor::<1>::from_floats([1.0, 0.0, 0.5, 1.0, 0.0, 1.0, 0.0, 0.2], &device);

        let run = |agent: &crate::nn::Agent| {
            let (out, _) = agent.forward(
                obs.clone(),
                prev_actions.clone(),
                starts.clone(),
                None,
                None,
            );
            (out.logits.reshape([b * t, 81]), out.values.reshape([b * t]))
        };
        let (logits0, values0) = run(&agent);
        let (old_logprobs, _) = logprob_entropy(logits0.detach(), actions.clone());
        let old_values = values0.detach();
        let coefs = PpoCoefs::default();
        let loss_of = |agent: &crate::nn::Agent| {
            let (logits, values) = run(agent);
            ppo_loss(
                PpoBatch {
                    logits,
                    values,
                    actions: actions.clone(),
                    old_logprobs: old_logprobs.clone(),
                    old_values: old_values.clone(),
                    advantages: advantages.clone(),
                    returns: returns.clone(),
                    mask: None,
                },
                &coefs,
            )
        };
        let first = scalar(loss_of(&agent).loss);
        let mut optim = AdamWConfig::new().with_weight_decay(1e-4).init();
        for _ in 0..5 {
            let loss = loss_of(&agent).loss;
            let grads = GradientsParams::from_grads(loss.backward(), &agent);
            let (grads, norm) = clip_grad_norm(&agent, grads, 0.5);
            assert!(norm.is_finite() && norm > 0.0);
            agent = optim.step(3e-4, agent, grads);
        }
        let last = scalar(loss_of(&agent).loss);
        assert!(last < first, "loss {first} -> {last}");
    }
}
