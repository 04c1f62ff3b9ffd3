//! The BYOL-Explore world-model loss (paper eq. 2), its intrinsic reward and the reward
//! normalization.
//!
//! Index conventions (sequence layout `[batch, seq]`, as the world model sees it): `L[b, t, k-1]`
//! is the loss of the open-loop prediction of `o_{t+k}` from `b_t` (k = 1..=K), driven by the
//! actions `a_t .. a_{t+k-1}`. Transition `j` is `(o_j, a_j, o_{j+1})`, the step whose reward is
//! `rewards[b, j]`.
//!
//! - **Loss (eq. 2)**: `L = || p / |p| - sg(y / |y|) ||^2` per prediction (`p` = predictor output,
//!   `y` = EMA target embedding of `o_{t+k}`; each norm floored at 1e-6), averaged over the valid
//!   `(t, k)` pairs of the batch (for full sequences this is eq. 2's `1/K` sum, averaged over `t`).
//! - **Valid predictions**: `t + k < seq` and no episode starts in `o_{t+1} .. o_{t+k}`
//!   (a prediction never crosses an episode boundary).
//! - **Intrinsic reward (the paper's l_t, BYOL-Explore's)**: `r_int[b, j] = sum over k of
//!   L[b, j + 1 - k, k - 1]` for the valid ones: all the predictions whose target is `o_{j+1}`,
//!   i.e. whose last transition is transition `j` (`p + q = j + 1`). Predictions that pass
//!   through transition `j` earlier on their way are not counted, as in BYOL-Explore.
//! - **Normalization**: see [`IntrinsicRewardNormalizer`].

use burn::tensor::Tensor;

use crate::nn::shift_earlier;

/// Stacks the targets of the open-loop predictions: `out[:, t, k-1] = z[:, t + k]` (zeros past
/// the end), detached (stop-gradient).
///
/// # Shapes
///
/// - `z_target`: `[batch, seq, feature_dim]`
/// - output: `[batch, seq, horizon, feature_dim]`
pub fn open_loop_targets(z_target: Tensor<3>, horizon: usize) -> Tensor<4> {
    let z = z_target.detach();
    Tensor::stack(
        (1..=horizon).map(|k| shift_earlier(z.clone(), k)).collect(),
        2,
    )
}

/// Which open-loop predictions are valid: `out[(b * seq + t) * horizon + k - 1]` is 1 when
/// `t + k < seq` and `episode_start[b * seq + s] == 0` for every `s` in `t + 1 ..= t + k`.
///
/// # Example
///
/// One sequence of 4 steps with an episode starting at step 2, horizon 2:
/// `t=0: [1 (o_1), 0 (o_2 starts)]`, `t=1: [0, 0]`, `t=2: [1 (o_3), 0 (past the end)]`,
/// `t=3: [0, 0]`.
pub fn open_loop_valid_mask(
    episode_start: &[bool],
    batch: usize,
    seq: usize,
    horizon: usize,
) -> Vec<f32> {
    assert_eq!(episode_start.len(), batch * seq, "episode_start length");
    let mut out = vec![0.0; batch * seq * horizon];
    for b in 0..batch {
        for t in 0..seq {
            for k in 1..=horizon {
                if t + k >= seq || episode_start[b * seq + t + k] {
                    break; // every longer prediction crosses the same boundary
                }
                out[(b * seq + t) * horizon + k - 1] = 1.0;
            }
        }
    }
    out
}

/// `|| p / |p| - y / |y| ||^2` along the last dimension, with `y` detached.
///
/// # Example
///
/// `p = [2, 0]`, `y = [0, 3]`: unit vectors `[1, 0]` and `[0, 1]`, loss `1 + 1 = 2`;
/// `p = [1, 1]`, `y = [2, 2]`: loss 0.
///
/// # Shapes
///
/// - `predictions`, `targets`: `[batch, seq, horizon, feature_dim]`
/// - output: `[batch, seq, horizon]`
pub fn normalized_l2(predictions: Tensor<4>, targets: Tensor<4>) -> Tensor<3> {
    let unit = |x: Tensor<4>| {
        let norm = x.clone().square().sum_dim(3).sqrt().clamp_min(1e-6);
        x / norm
    };
    let diff = unit(predictions) - unit(targets.detach());
    diff.square().sum_dim(3).squeeze_dim(3)
}

/// The BYOL loss: the mean of `losses` over the valid predictions (`mask` 1).
///
/// # Shapes
///
/// - `losses`, `mask`: `[batch, seq, horizon]`
/// - output: `[1]`
pub fn byol_loss(losses: Tensor<3>, mask: Tensor<3>) -> Tensor<1> {
    (losses * mask.clone()).sum() / mask.sum().clamp_min(1.0)
}

/// The intrinsic reward of every transition: `r[b * seq + j] = sum_k losses[b, j + 1 - k, k - 1]`
/// over the valid predictions (`losses` and `mask` are `[batch, seq, horizon]` flattened).
///
/// # Example (the unit test's hand computation)
///
/// One sequence of 3 steps, horizon 2, all valid where `t + k < 3`, `L[t][k-1]`:
/// `[[1, 2], [3, 4], [5, 6]]`: `r_0 = L[0][0] = 1`, `r_1 = L[1][0] + L[0][1] = 3 + 2 = 5`,
/// `r_2 = 0` (nothing predicts `o_3`).
pub fn intrinsic_rewards(
    losses: &[f32],
    mask: &[f32],
    batch: usize,
    seq: usize,
    horizon: usize,
) -> Vec<f32> {
    assert_eq!(losses.len(), batch * seq * horizon, "losses length");
    assert_eq!(mask.len(), losses.len(), "mask length");
    let mut r = vec![0.0; batch * seq];
    for b in 0..batch {
        for j in 0..seq {
            let mut sum = 0.0;
            for k in 1..=horizon.min(j + 1) {
                let i = (b * seq + j + 1 - k) * horizon + k - 1;
                sum += losses[i] * mask[i];
            }
            r[b * seq + j] = sum;
        }
    }
    r
}

/// Normalizes intrinsic rewards batch by batch, as faithful BYOL-Explore reimplementations do.
///
/// For each batch of rewards `r` (the valid transitions of one update), with decay `d`:
///
/// ```text
/// n      <- n + 1
/// m1     <- d * m1 + (1 - d) * mean(r)          (EMA of the mean)
/// m2     <- d * m2 + (1 - d) * mean(r^2)        (EMA of the mean square)
/// mean^  = m1 / (1 - d^n);   sq^ = m2 / (1 - d^n)                  (bias correction)
/// std    = sqrt(max(sq^ - mean^^2, 0))
/// r'     = r / max(std, eps)
/// mu     <- d * mu + (1 - d) * mean(r');   mu^ = mu / (1 - d^n)   (EMA of the normalized mean)
/// out    = max(r' - mu^, 0)
/// ```
///
/// The statistics are updated with the batch before it is normalized.
#[derive(Clone, Debug, PartialEq)]
pub struct IntrinsicRewardNormalizer {
    /// EMA decay `d` (0.99).
    pub decay: f64,
    /// Floor of the standard deviation (1e-8).
    pub eps: f64,
    /// Batches seen `n`.
    pub count: u64,
    /// EMA of the mean `m1` (not bias-corrected).
    pub mean: f64,
    /// EMA of the mean square `m2` (not bias-corrected).
    pub mean_sq: f64,
    /// EMA of the normalized mean `mu` (not bias-corrected).
    pub norm_mean: f64,
}

impl IntrinsicRewardNormalizer {
    /// A fresh normalizer.
    pub fn new(decay: f64, eps: f64) -> Self {
        assert!((0.0..1.0).contains(&decay), "decay {decay} outside [0, 1)");
        IntrinsicRewardNormalizer {
            decay,
            eps,
            count: 0,
            mean: 0.0,
            mean_sq: 0.0,
            norm_mean: 0.0,
        }
    }

    /// The bias-corrected standard deviation after the last update (0 before any).
    pub fn std(&self) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let corr = self.correction();
        let (m, s) = (self.mean / corr, self.mean_sq / corr);
        (s - m * m).max(0.0).sqrt()
    }

    fn correction(&self) -> f64 {
        1.0 - self.decay.powi(self.count.min(i32::MAX as u64) as i32)
    }

    /// Updates the statistics with `rewards` and normalizes them in place. An empty batch
    /// changes nothing.
    ///
    /// # Example (the unit test's hand computation)
    ///
    /// Decay 0.5, first batch `[1, 3]`: mean 2, mean square 5; `m1 = 1`, `m2 = 2.5`, correction
    /// 0.5, so mean^ 2, sq^ 5, std 1; `r' = [1, 3]`, `mu = 1`, `mu^ = 2`, out `[0, 1]`.
    pub fn normalize(&mut self, rewards: &mut [f32]) {
        if rewards.is_empty() {
            return;
        }
        let n = rewards.len() as f64;
        let d = self.decay;
        let mean = rewards.iter().map(|&r| r as f64).sum::<f64>() / n;
        let mean_sq = rewards
            .iter()
            .map(|&r| (r as f64) * (r as f64))
            .sum::<f64>()
            / n;
        self.count += 1;
        self.mean = d * self.mean + (1.0 - d) * mean;
        self.mean_sq = d * self.mean_sq + (1.0 - d) * mean_sq;
        let scale = 1.0 / self.std().max(self.eps);
        let norm_mean = mean * scale;
        self.norm_mean = d * self.norm_mean + (1.0 - d) * norm_mean;
        let shift = self.norm_mean / self.correction();
        for r in rewards {
            *r = ((*r as f64) * scale - shift).max(0.0) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    #[test]
    fn valid_mask_stops_at_episode_starts_and_the_end() {
        let starts = [false, false, true, false];
        let m = open_loop_valid_mask(&starts, 1, 4, 2);
        assert_eq!(m, vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn normalized_l2_matches_the_hand_computation() {
        let device = Device::flex();
        let p = Tensor::<4>::from_floats([[[[2.0, 0.0], [1.0, 1.0]]]], &device);
        let y = Tensor::<4>::from_floats([[[[0.0, 3.0], [2.0, 2.0]]]], &device);
        let l: Vec<f32> = normalized_l2(p, y).into_data().try_into_vec().unwrap();
        assert!((l[0] - 2.0).abs() < 1e-6 && l[1].abs() < 1e-6, "{l:?}");
        let mask = Tensor::<3>::from_floats([[[1.0, 0.0]]], &device);
        let losses = Tensor::<3>::from_floats([[[2.0, 7.0]]], &device);
        assert_eq!(byol_loss(losses, mask).into_scalar::<f32>(), 2.0);
    }

    #[test]
    fn targets_are_the_later_embeddings() {
        let device = Device::flex();
        let z = Tensor::<3>::from_floats([[[1.0], [2.0], [3.0]]], &device);
        let t: Vec<f32> = open_loop_targets(z, 2).into_data().try_into_vec().unwrap();
        // t=0: [z1, z2], t=1: [z2, 0], t=2: [0, 0]
        assert_eq!(t, vec![2.0, 3.0, 3.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn intrinsic_reward_sums_the_predictions_of_each_next_observation() {
        let losses = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let mask = open_loop_valid_mask(&[false; 3], 1, 3, 2);
        assert_eq!(
            intrinsic_rewards(&losses, &mask, 1, 3, 2),
            vec![1.0, 5.0, 0.0]
        );
    }

    #[test]
    fn normalizer_matches_the_hand_computation() {
        let mut norm = IntrinsicRewardNormalizer::new(0.5, 1e-8);
        let mut r = [1.0, 3.0];
        norm.normalize(&mut r);
        assert_eq!(r, [0.0, 1.0]);
        assert!((norm.std() - 1.0).abs() < 1e-12);
        // Second batch [2, 2]: m1 = 0.5 + 1 = 1.5, m2 = 1.25 + 2 = 3.25, correction 0.75:
        // mean^ 2, sq^ 13/3, std sqrt(1/3); r' = 2 * sqrt(3) each; mu = 0.5 + 0.5 * 2 sqrt(3),
        // mu^ = mu / 0.75; out = max(2 sqrt(3) - mu^, 0).
        let mut r = [2.0, 2.0];
        norm.normalize(&mut r);
        let s3 = 3f64.sqrt();
        let expected = (2.0 * s3 - (0.5 + s3) / 0.75).max(0.0) as f32;
        assert!((r[0] - expected).abs() < 1e-5, "{r:?} vs {expected}");
    }
}
