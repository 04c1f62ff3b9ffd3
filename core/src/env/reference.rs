//! The two reference figures reported beside every learned result: a uniformly random policy,
//! and the best an agent that knows the target can do (breadth-first search over cells).

use super::{Action, Cell, Episode, MAX_STEPS, NUM_ACTIONS, NUM_CELLS};
use crate::rng::Rng;

/// Fewest saccades from every start cell to meet `target` (index = `Cell::index`), capped at
/// [`MAX_STEPS`] (never reached on the 33x22 grid: the optimum is at most 8).
///
/// Computed backwards: cells from which one saccade meets the target need 1; otherwise one more
/// than the best cell reachable in one saccade (value iteration to the fixed point).
pub fn optimal_steps(target: Cell) -> [u8; NUM_CELLS] {
    let mut steps = [MAX_STEPS; NUM_CELLS];
    for cell in Cell::all() {
        if Action::all().any(|a| super::saccade_hits(cell, a.apply(cell), target)) {
            steps[cell.index()] = 1;
        }
    }
    loop {
        let mut changed = false;
        for cell in Cell::all() {
            let best = Action::all()
                .map(|a| steps[a.apply(cell).index()])
                .min()
                .unwrap_or(MAX_STEPS);
            let candidate = best.saturating_add(1).min(MAX_STEPS);
            if candidate < steps[cell.index()] {
                steps[cell.index()] = candidate;
                changed = true;
            }
        }
        if !changed {
            return steps;
        }
    }
}

/// Mean of [`optimal_steps`] over uniformly drawn start cells (all cells equally likely).
pub fn optimal_mean_steps(target: Cell) -> f64 {
    let steps = optimal_steps(target);
    steps.iter().map(|&s| s as f64).sum::<f64>() / NUM_CELLS as f64
}

/// What a batch of episodes scored.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Score {
    /// Episodes run.
    pub episodes: u32,
    /// Episodes that met the target.
    pub successes: u32,
    /// Sum of steps-to-target (failures count [`MAX_STEPS`]).
    pub total_steps: u32,
}

impl Score {
    /// Add one finished episode.
    pub fn record(&mut self, episode: &Episode) {
        if let Some(s) = episode.steps_to_target() {
            self.episodes += 1;
            self.total_steps += s as u32;
            self.successes += (episode.status() == super::Status::Terminated) as u32;
        }
    }

    /// Fraction of episodes that met the target (0 when none ran).
    pub fn success_rate(&self) -> f64 {
        if self.episodes == 0 {
            0.0
        } else {
            self.successes as f64 / self.episodes as f64
        }
    }

    /// Mean steps-to-target (failures count 25; 0 when none ran).
    pub fn mean_steps(&self) -> f64 {
        if self.episodes == 0 {
            0.0
        } else {
            self.total_steps as f64 / self.episodes as f64
        }
    }
}

/// Simulate a uniformly random policy (each of the 81 actions equally likely at every step)
/// for `episodes` episodes from uniform start cells.
pub fn random_policy(target: Cell, episodes: u32, rng: &mut Rng) -> Score {
    let mut score = Score::default();
    for _ in 0..episodes {
        let start = Cell::from_index(rng.below(NUM_CELLS as u32) as usize).unwrap_or_default();
        let mut e = Episode::new(target, start);
        while !e.is_done() {
            let a = Action::new(rng.below(NUM_ACTIONS as u32)).unwrap_or(Action::STAY);
            // The episode is running, so the step cannot fail.
            let _ = e.step(a);
        }
        score.record(&e);
    }
    score
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn optimum_is_one_next_to_the_target_and_grows_with_distance() {
        let t = Cell::new(16, 11).unwrap();
        let s = optimal_steps(t);
        assert_eq!(s[t.index()], 1);
        assert_eq!(s[Cell::new(20, 15).unwrap().index()], 1);
        // 5 cells away on one axis: no single saccade of at most 4 reaches it.
        assert_eq!(s[Cell::new(21, 11).unwrap().index()], 2);
        // 16 columns away: at least ceil((16 - 4) / 4) + 1 = 4 saccades.
        assert_eq!(s[Cell::new(0, 11).unwrap().index()], 4);
        assert!(s.iter().all(|&v| (1..=8).contains(&v)));
    }

    #[test]
    fn random_policy_is_far_from_optimal() {
        let t = Cell::new(10, 10).unwrap();
        let score = random_policy(t, 2000, &mut Rng::seed(0));
        assert_eq!(score.episodes, 2000);
        assert!(score.mean_steps() > 2.0 * optimal_mean_steps(t));
        assert!(score.success_rate() > 0.0 && score.success_rate() < 0.5);
    }
}
