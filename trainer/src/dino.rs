//! DINO's cluster-contrastive loss for the context module (the paper's eq. 1; Caron et al.
//! 2021), read top to bottom: pairs, sharpening and centering, the loss, the center update, the
//! teacher's EMA schedule.
//!
//! ```text
//! P_s(n)  = softmax(s_n / tau_s)                       student, temperature 0.1
//! P_t(m)  = softmax((t_m - C) / tau_t)                 teacher, centred and sharpened (0.04)
//! H(m, n) = - sum_k P_t(m)_k log P_s(n)_k
//! L       = mean over pairs (m, n), m != n, same group of a round, of H(m, n)
//! C      <- mu C + (1 - mu) mean_m t_m                 mu = 0.9, after each step
//! lambda_j = 1 - (1 - lambda_0) (cos(pi j / J) + 1) / 2   teacher EMA, 0.996 -> 1 over J steps
//! ```
//!
//! Choices written down here:
//! - Positive pairs are the initial observations `o_0` of the episodes of one group of a round
//!   (the `envs_per_task` episodes that share the group's task; they differ in start cell, which
//!   is DINO's "two views"). Pairs never cross groups, even when two groups drew the same task:
//!   the module cannot know it, and never sees a task id.
//! - The paper's eq. 1 sums over pairs; this takes the mean, so that `dino_coef` and the
//!   learning rate do not depend on the group size.
//! - No further augmentation: the start cells are the views.

use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::{Device, Tensor, TensorData};

/// The pair mask of a batch: `mask[m * n + j] = 1` when samples `m != j` are in the same group.
///
/// # Example
///
/// Groups `[0, 0, 1]`: pairs (0, 1) and (1, 0) only; sample 2 has no partner.
pub fn pair_mask(groups: &[usize]) -> Vec<f32> {
    let n = groups.len();
    let mut mask = vec![0.0; n * n];
    for m in 0..n {
        for j in 0..n {
            if m != j && groups[m] == groups[j] {
                mask[m * n + j] = 1.0;
            }
        }
    }
    mask
}

/// Teacher probabilities: `softmax((t - center) / temp)`, detached (no gradient reaches the
/// teacher).
///
/// # Shapes
///
/// - `teacher_logits`: `[batch, K]`; `center`: `[K]`
/// - output: `[batch, K]`
pub fn teacher_probs(teacher_logits: Tensor<2>, center: Tensor<1>, temp: f64) -> Tensor<2> {
    let centred = teacher_logits.detach() - center.unsqueeze_dim(0);
    softmax(centred.div_scalar(temp), 1).detach()
}

/// Student log-probabilities: `log_softmax(s / temp)`.
///
/// # Shapes
///
/// - `student_logits`: `[batch, K]`; output: `[batch, K]`
pub fn student_log_probs(student_logits: Tensor<2>, temp: f64) -> Tensor<2> {
    log_softmax(student_logits.div_scalar(temp), 1)
}

/// The cluster-contrastive loss: the mean over the masked pairs `(m, n)` of
/// `H(P_t(m), P_s(n)) = -sum_k P_t(m)_k log P_s(n)_k`.
///
/// # Example (the unit test's hand computation)
///
/// `P_t = [[0.7311, 0.2689], [0.1192, 0.8808]]`, `log P_s = [[ln .5, ln .5], [ln .75, ln .25]]`,
/// pairs (0, 1) and (1, 0): `H(0, 1) = -(0.7311 ln .75 + 0.2689 ln .25) = 0.5831`,
/// `H(1, 0) = ln 2 = 0.6931`, loss `0.6381`.
///
/// # Shapes
///
/// - `teacher_probs`, `student_log_probs`: `[batch, K]`; `mask`: `[batch, batch]`
/// - output: `[1]`
pub fn dino_loss(
    teacher_probs: Tensor<2>,
    student_log_probs: Tensor<2>,
    mask: Tensor<2>,
) -> Tensor<1> {
    // h[m, n] = -sum_k P_t(m)_k log P_s(n)_k
    let h = teacher_probs.matmul(student_log_probs.transpose()).neg(); // [batch, batch]
    let pairs = mask.clone().sum().clamp_min(1.0);
    (h * mask).sum() / pairs
}

/// The center after one step: `mu * center + (1 - mu) * mean over the batch of t`.
///
/// # Example
///
/// Center `[0.5, 0]`, teacher logits `[[1, 0], [0.5, 1]]` (mean `[0.75, 0.5]`), `mu = 0.9`:
/// `[0.45 + 0.075, 0 + 0.05] = [0.525, 0.05]`.
pub fn update_center(center: &[f32], teacher_logits: &[f32], momentum: f64) -> Vec<f32> {
    let k = center.len();
    let n = teacher_logits.len() / k.max(1);
    let mut mean = vec![0.0f64; k];
    for row in teacher_logits.chunks_exact(k) {
        for (m, &v) in mean.iter_mut().zip(row) {
            *m += v as f64;
        }
    }
    center
        .iter()
        .zip(mean)
        .map(|(&c, m)| (momentum * c as f64 + (1.0 - momentum) * m / n.max(1) as f64) as f32)
        .collect()
}

/// The teacher's EMA momentum at step `step` of `total`: a cosine from `base` (step 0) to 1
/// (step `total`), as DINO's `cosine_scheduler(base, 1, ...)`.
///
/// # Example
///
/// `base = 0.996`: 0.996 at step 0, 0.998 half-way, 1 at the end.
pub fn teacher_momentum(step: u64, total: u64, base: f64) -> f64 {
    if total == 0 {
        return 1.0;
    }
    let x = (step.min(total) as f64 / total as f64) * std::f64::consts::PI;
    1.0 - (1.0 - base) * (x.cos() + 1.0) / 2.0
}

/// The loss of one batch from raw logits, for training: sharpening and centering of the teacher,
/// temperature of the student, the pair mask of `groups`.
///
/// # Shapes
///
/// - `student_logits`, `teacher_logits`: `[batch, K]`; `center`: `K` values; `groups`: `batch`
/// - output: `[1]`
pub fn batch_loss(
    student_logits: Tensor<2>,
    teacher_logits: Tensor<2>,
    center: &[f32],
    groups: &[usize],
    student_temp: f64,
    teacher_temp: f64,
    device: &Device,
) -> Tensor<1> {
    let n = groups.len();
    let c = Tensor::<1>::from_data(TensorData::new(center.to_vec(), [center.len()]), device);
    let mask = Tensor::<2>::from_data(TensorData::new(pair_mask(groups), [n, n]), device);
    dino_loss(
        teacher_probs(teacher_logits, c, teacher_temp),
        student_log_probs(student_logits, student_temp),
        mask,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollout::to_vec;

    fn t2(v: &[f32], r: usize, c: usize, d: &Device) -> Tensor<2> {
        Tensor::from_data(TensorData::new(v.to_vec(), [r, c]), d)
    }

    #[test]
    fn pairs_form_only_within_a_group() {
        assert_eq!(pair_mask(&[0, 0, 1]), [0., 1., 0., 1., 0., 0., 0., 0., 0.]);
        // Two groups of two (a round of 4 with envs_per_task 2): 2 pairs each, none across.
        let m = pair_mask(&[0, 0, 1, 1]);
        assert_eq!(m.iter().sum::<f32>(), 4.0);
        assert_eq!(
            (m[1], m[4], m[2 * 4 + 3], m[3 * 4 + 2]),
            (1.0, 1.0, 1.0, 1.0)
        );
        assert_eq!((m[2], m[3], m[4 + 2], m[2 * 4]), (0.0, 0.0, 0.0, 0.0));
        assert!(pair_mask(&[0, 1, 2]).iter().all(|&x| x == 0.0));
    }

    #[test]
    fn the_loss_matches_the_hand_computation() {
        let d = Device::flex();
        // Teacher logits [[1, 0], [0.5, 1]], center [0.5, 0], temperature 0.5:
        // (t - c) / 0.5 = [[1, 0], [0, 2]] -> P_t = [[e/(1+e), 1/(1+e)], [1/(1+e^2), e^2/(1+e^2)]]
        //                                        = [[0.7311, 0.2689], [0.1192, 0.8808]].
        // Student logits [[0, 0], [ln(3)/2, 0]], temperature 0.5: P_s = [[.5, .5], [.75, .25]].
        // A third sample in a group of its own adds nothing.
        let teacher = t2(&[1.0, 0.0, 0.5, 1.0, 9.0, -9.0], 3, 2, &d);
        let student = t2(&[0.0, 0.0, 3f32.ln() / 2.0, 0.0, -5.0, 5.0], 3, 2, &d);
        let loss = batch_loss(student, teacher, &[0.5, 0.0], &[7, 7, 8], 0.5, 0.5, &d);
        let h01 = -(0.731_058_6 * 0.75f64.ln() + 0.268_941_4 * 0.25f64.ln());
        let h10 = 2f64.ln();
        let expected = (h01 + h10) / 2.0; // 0.6381
        let got = loss.into_scalar::<f32>() as f64;
        assert!((got - expected).abs() < 1e-5, "{got} vs {expected}");
        assert!((expected - 0.6381).abs() < 1e-4);
    }

    #[test]
    fn sharpening_and_centering_shape_the_teacher() {
        let d = Device::flex();
        let t = t2(&[0.2, 0.1], 1, 2, &d);
        let c = Tensor::<1>::zeros([2], &d);
        // A temperature of 0.04 turns a 0.1 gap into odds of e^2.5.
        let p = to_vec(teacher_probs(t.clone(), c.clone(), 0.04));
        assert!((p[0] / p[1] - 2.5f32.exp()).abs() < 1e-3);
        // Centering by the logits themselves gives the uniform distribution.
        let p = to_vec(teacher_probs(t.clone(), t.reshape([2]), 0.04));
        assert!((p[0] - 0.5).abs() < 1e-6);
    }

    #[test]
    fn the_center_follows_the_teacher_mean() {
        let c = update_center(&[0.5, 0.0], &[1.0, 0.0, 0.5, 1.0], 0.9);
        assert!(
            (c[0] - 0.525).abs() < 1e-6 && (c[1] - 0.05).abs() < 1e-6,
            "{c:?}"
        );
        // Repeated steps converge to the mean.
        let mut c = vec![0.0, 0.0];
        for _ in 0..300 {
            c = update_center(&c, &[1.0, 0.0, 0.5, 1.0], 0.9);
        }
        assert!((c[0] - 0.75).abs() < 1e-4 && (c[1] - 0.5).abs() < 1e-4);
    }

    #[test]
    fn the_teacher_momentum_rises_from_base_to_one() {
        assert!((teacher_momentum(0, 100, 0.996) - 0.996).abs() < 1e-12);
        assert!((teacher_momentum(50, 100, 0.996) - 0.998).abs() < 1e-12);
        assert_eq!(teacher_momentum(100, 100, 0.996), 1.0);
        assert_eq!(teacher_momentum(500, 100, 0.996), 1.0);
    }

    #[test]
    fn only_the_student_gets_a_gradient() {
        let d = Device::flex().autodiff();
        let s = t2(&[0.3, -0.2, 0.1, 0.4], 2, 2, &d).require_grad();
        let t = t2(&[0.5, 0.1, -0.3, 0.2], 2, 2, &d).require_grad();
        let loss = batch_loss(s.clone(), t.clone(), &[0.0, 0.0], &[0, 0], 0.1, 0.04, &d);
        let grads = loss.backward();
        assert!(s.grad(&grads).is_some());
        assert!(
            t.grad(&grads).is_none(),
            "the teacher's logits are detached"
        );
    }
}
