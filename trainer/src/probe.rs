//! Is the context any good? Measurements of `c_task` against the true task, for the
//! `context/*` metrics only: the task ids used here never reach training.
//!
//! - [`nearest_centroid_accuracy`]: one centroid per task from the probe's "fit" observations,
//!   then the share of held-out observations whose nearest centroid (Euclidean) is their task's.
//!   Near 1 for a context that separates the tasks, near 1 / tasks for one that does not.
//! - [`nmi`]: normalized mutual information between two labelings (the teacher's prototype
//!   assignment and the true task), `2 I(A; B) / (H(A) + H(B))` (the arithmetic normalization,
//!   scikit-learn's default), 0 when both are constant. A collapse onto one prototype gives 0.
//! - [`distinct`]: how many prototypes are in use.

use std::collections::BTreeMap;

/// Accuracy of a nearest-centroid classifier fit on `(fit, fit_labels)` and scored on
/// `(test, test_labels)`; rows of `dim` values. Ties go to the smallest label; a test label
/// without fit rows counts as an error.
///
/// # Example
///
/// Fit rows `[0], [2]` (task 0) and `[10]` (task 1): centroids 1 and 10; test rows `[4]`
/// (task 0) and `[6]` (task 1) are both nearer 1 and 10 respectively: accuracy 1.
pub fn nearest_centroid_accuracy(
    fit: &[f32],
    fit_labels: &[u16],
    test: &[f32],
    test_labels: &[u16],
    dim: usize,
) -> f64 {
    let mut sums: BTreeMap<u16, (Vec<f64>, usize)> = BTreeMap::new();
    for (row, &l) in fit.chunks_exact(dim).zip(fit_labels) {
        let e = sums.entry(l).or_insert_with(|| (vec![0.0; dim], 0));
        for (s, &v) in e.0.iter_mut().zip(row) {
            *s += v as f64;
        }
        e.1 += 1;
    }
    let centroids: Vec<(u16, Vec<f64>)> = sums
        .into_iter()
        .map(|(l, (s, n))| (l, s.into_iter().map(|v| v / n as f64).collect()))
        .collect();
    if test_labels.is_empty() || centroids.is_empty() {
        return 0.0;
    }
    let mut correct = 0usize;
    for (row, &l) in test.chunks_exact(dim).zip(test_labels) {
        let mut best = (f64::INFINITY, u16::MAX);
        for (c, centroid) in &centroids {
            let d: f64 = row
                .iter()
                .zip(centroid)
                .map(|(&x, &m)| (x as f64 - m).powi(2))
                .sum();
            if d < best.0 {
                best = (d, *c);
            }
        }
        correct += usize::from(best.1 == l);
    }
    correct as f64 / test_labels.len() as f64
}

fn entropy(counts: impl Iterator<Item = usize>, n: f64) -> f64 {
    counts
        .filter(|&c| c > 0)
        .map(|c| {
            let p = c as f64 / n;
            -p * p.ln()
        })
        .sum()
}

/// Normalized mutual information `2 I(A; B) / (H(A) + H(B))` of two labelings of the same
/// items (natural logarithms; the ratio does not depend on the base).
///
/// # Example
///
/// `a = [0, 0, 1, 1]`, `b = [5, 5, 7, 7]`: the same partition, NMI 1. `b = [5, 7, 5, 7]`:
/// independent, NMI 0.
pub fn nmi(a: &[usize], b: &[usize]) -> f64 {
    assert_eq!(a.len(), b.len(), "two labelings of the same items");
    let n = a.len() as f64;
    if a.is_empty() {
        return 0.0;
    }
    let mut ca: BTreeMap<usize, usize> = BTreeMap::new();
    let mut cb: BTreeMap<usize, usize> = BTreeMap::new();
    let mut cab: BTreeMap<(usize, usize), usize> = BTreeMap::new();
    for (&x, &y) in a.iter().zip(b) {
        *ca.entry(x).or_default() += 1;
        *cb.entry(y).or_default() += 1;
        *cab.entry((x, y)).or_default() += 1;
    }
    let (ha, hb) = (
        entropy(ca.values().copied(), n),
        entropy(cb.values().copied(), n),
    );
    let hab = entropy(cab.values().copied(), n);
    let mi = (ha + hb - hab).max(0.0);
    if ha + hb <= 0.0 {
        return 0.0;
    }
    (2.0 * mi / (ha + hb)).clamp(0.0, 1.0)
}

/// Number of distinct values (prototypes in use).
pub fn distinct(assignments: &[usize]) -> usize {
    let mut v = assignments.to_vec();
    v.sort_unstable();
    v.dedup();
    v.len()
}

/// Index of the largest value of each row of `k` values.
pub fn argmax_rows(values: &[f32], k: usize) -> Vec<usize> {
    values
        .chunks_exact(k)
        .map(|row| {
            let mut best = 0;
            for (i, &v) in row.iter().enumerate() {
                if v > row[best] {
                    best = i;
                }
            }
            best
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use cawm_core::rng::Rng;

    /// `per` rows of `dim` values for each of `tasks` tasks: task mean `spread * one-hot`, plus
    /// uniform noise in `[-0.5, 0.5)`.
    fn synthetic(
        tasks: u16,
        per: usize,
        dim: usize,
        spread: f32,
        rng: &mut Rng,
    ) -> (Vec<f32>, Vec<u16>) {
        let mut x = Vec::new();
        let mut y = Vec::new();
        for t in 0..tasks {
            for _ in 0..per {
                for j in 0..dim {
                    let mean = if j == t as usize % dim { spread } else { 0.0 };
                    x.push(mean + rng.next_f32() - 0.5);
                }
                y.push(t);
            }
        }
        (x, y)
    }

    #[test]
    fn the_probe_is_near_perfect_on_separable_inputs_and_at_chance_on_identical_ones() {
        let mut rng = Rng::seed(4);
        let (fit, fl) = synthetic(20, 8, 32, 5.0, &mut rng);
        let (test, tl) = synthetic(20, 8, 32, 5.0, &mut rng);
        let acc = nearest_centroid_accuracy(&fit, &fl, &test, &tl, 32);
        assert!(acc > 0.98, "{acc}");
        // Identical inputs: every test row ties, the tie goes to task 0: exactly chance, 1/20.
        let same = vec![0.25f32; fit.len()];
        let acc = nearest_centroid_accuracy(&same, &fl, &same, &tl, 32);
        assert!((acc - 1.0 / 20.0).abs() < 1e-12, "{acc}");
        // Pure noise (no task signal): near chance.
        let (fit, fl) = synthetic(20, 8, 32, 0.0, &mut rng);
        let (test, tl) = synthetic(20, 8, 32, 0.0, &mut rng);
        let acc = nearest_centroid_accuracy(&fit, &fl, &test, &tl, 32);
        assert!(acc < 0.2, "{acc}");
        // The doc example.
        let acc = nearest_centroid_accuracy(&[0.0, 2.0, 10.0], &[0, 0, 1], &[4.0, 6.0], &[0, 1], 1);
        assert_eq!(acc, 1.0);
    }

    #[test]
    fn nmi_is_one_for_the_same_partition_and_zero_for_independent_or_collapsed_ones() {
        assert!((nmi(&[0, 0, 1, 1], &[5, 5, 7, 7]) - 1.0).abs() < 1e-12);
        assert!(nmi(&[0, 0, 1, 1], &[5, 7, 5, 7]).abs() < 1e-12);
        assert_eq!(nmi(&[0, 0, 1, 1], &[3, 3, 3, 3]), 0.0);
        // Hand computation: a = [0,0,1,1], b = [0,0,0,1]: H(a) = ln 2, H(b) = H(.75,.25),
        // H(a,b) = H(.5,.25,.25); I = H(a)+H(b)-H(a,b).
        let (ha, hb) = (2f64.ln(), -(0.75 * 0.75f64.ln() + 0.25 * 0.25f64.ln()));
        let hab = -(0.5 * 0.5f64.ln() + 2.0 * 0.25 * 0.25f64.ln());
        let expected = 2.0 * (ha + hb - hab) / (ha + hb);
        assert!((nmi(&[0, 0, 1, 1], &[0, 0, 0, 1]) - expected).abs() < 1e-12);
        assert_eq!(distinct(&[3, 1, 3, 9]), 3);
        assert_eq!(argmax_rows(&[0.1, 0.5, 0.2, 0.9, 0.0, 0.3], 3), [1, 0]);
    }
}
