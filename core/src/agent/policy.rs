//! From logits to an action: argmax, or a draw from the softmax with the core's PRNG.

use crate::rng::Rng;

/// Index of the largest logit; the lowest index among equal ones (NaN never wins).
pub(crate) fn argmax(logits: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in logits.iter().enumerate() {
        if v > logits[best] {
            best = i;
        }
    }
    best
}

/// A draw from `softmax(logits)`: `u = next_f32() * sum(exp(l - max))`, the first index whose
/// running sum exceeds `u` (one PRNG draw per call; the same seed gives the same actions).
pub(crate) fn sample(logits: &[f32], rng: &mut Rng) -> usize {
    let top = logits[argmax(logits)];
    let weight = |v: f32| libm::expf(v - top);
    let total: f32 = logits.iter().map(|&v| weight(v)).sum();
    let u = rng.next_f32() * total;
    let mut run = 0.0;
    let mut last = argmax(logits);
    for (i, &v) in logits.iter().enumerate() {
        let w = weight(v);
        run += w;
        if w > 0.0 {
            last = i;
        }
        if u < run {
            return i;
        }
    }
    last
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_takes_the_first_of_ties() {
        assert_eq!(argmax(&[1.0, 3.0, 3.0, -1.0]), 1);
        assert_eq!(argmax(&[f32::NAN, 0.0]), 0);
    }

    #[test]
    fn sampling_follows_the_softmax() {
        // logits ln 1, ln 3: probabilities 1/4 and 3/4.
        let logits = [0.0, libm::logf(3.0)];
        let mut rng = Rng::seed(5);
        let n = 40_000;
        let ones = (0..n).filter(|_| sample(&logits, &mut rng) == 1).count();
        let p = ones as f64 / n as f64;
        assert!((p - 0.75).abs() < 0.01, "{p}");
        assert_eq!(sample(&[0.0, -200.0], &mut Rng::seed(1)), 0);
    }
}
