//! One search episode: a start cell, a hidden target, at most 25 saccades.
//!
//! Gymnasium's vocabulary: `terminated` on the rewarded step (a true end of the task, so no
//! bootstrapping past it), `truncated` when the 25-step budget runs out without a reward (a time
//! limit: learners bootstrap there). The 25th step can be either.

use super::{Action, Cell, EnvError, saccade_hits};

/// The step budget of an episode.
pub const MAX_STEPS: u8 = 25;

/// Where an episode stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Status {
    /// Still searching.
    Running,
    /// Ended on a rewarded step.
    Terminated,
    /// Ended at the step budget without a reward.
    Truncated,
}

/// What one step produced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    /// The gaze cell after the saccade.
    pub cell: Cell,
    /// `1.0` when the saccade met the target, else `0.0`.
    pub reward: f32,
    /// The target was met: the episode is over.
    pub terminated: bool,
    /// The budget ran out without the target: the episode is over.
    pub truncated: bool,
}

/// A running episode. Plain data (`Copy`), no allocation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Episode {
    target: Cell,
    cell: Cell,
    steps: u8,
    status: Status,
}

impl Episode {
    /// A new episode with the gaze on `start`. Starting on the target is allowed: no reward is
    /// given for the start itself, and the first saccade (whatever it is) then meets the target.
    pub fn new(target: Cell, start: Cell) -> Episode {
        Episode {
            target,
            cell: start,
            steps: 0,
            status: Status::Running,
        }
    }

    /// Move the gaze by `action`. Errors with [`EnvError::EpisodeOver`] once the episode ended.
    pub fn step(&mut self, action: Action) -> Result<Step, EnvError> {
        if self.status != Status::Running {
            return Err(EnvError::EpisodeOver);
        }
        let next = action.apply(self.cell);
        let hit = saccade_hits(self.cell, next, self.target);
        self.cell = next;
        self.steps += 1;
        self.status = if hit {
            Status::Terminated
        } else if self.steps >= MAX_STEPS {
            Status::Truncated
        } else {
            Status::Running
        };
        Ok(Step {
            cell: next,
            reward: if hit { 1.0 } else { 0.0 },
            terminated: hit,
            truncated: self.status == Status::Truncated,
        })
    }

    /// The current gaze cell.
    pub const fn cell(&self) -> Cell {
        self.cell
    }

    /// The hidden target.
    pub const fn target(&self) -> Cell {
        self.target
    }

    /// Steps taken so far.
    pub const fn steps(&self) -> u8 {
        self.steps
    }

    /// Running, terminated or truncated.
    pub const fn status(&self) -> Status {
        self.status
    }

    /// Whether the episode has ended (either way).
    pub fn is_done(&self) -> bool {
        self.status != Status::Running
    }

    /// Steps-to-target as the paper's protocol scores it: the steps taken when the target was
    /// found, [`MAX_STEPS`] for a failure. `None` while the episode runs.
    pub fn steps_to_target(&self) -> Option<u8> {
        match self.status {
            Status::Running => None,
            Status::Terminated => Some(self.steps),
            Status::Truncated => Some(MAX_STEPS),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(col: i32, row: i32) -> Cell {
        Cell::new(col, row).unwrap()
    }

    #[test]
    fn rewarded_step_terminates() {
        let mut e = Episode::new(c(10, 10), c(6, 10));
        let s = e.step(Action::from_offset(4, 0).unwrap()).unwrap();
        assert_eq!(
            s,
            Step {
                cell: c(10, 10),
                reward: 1.0,
                terminated: true,
                truncated: false
            }
        );
        assert_eq!(e.steps_to_target(), Some(1));
        assert_eq!(e.step(Action::STAY), Err(EnvError::EpisodeOver));
    }

    #[test]
    fn budget_truncates_on_the_25th_step() {
        let mut e = Episode::new(c(30, 20), c(0, 0));
        for i in 1..=24 {
            let s = e.step(Action::STAY).unwrap();
            assert!(!s.terminated && !s.truncated, "step {i}");
            assert_eq!(s.reward, 0.0);
        }
        let s = e.step(Action::STAY).unwrap();
        assert!(s.truncated && !s.terminated);
        assert_eq!(e.status(), Status::Truncated);
        assert_eq!(e.steps_to_target(), Some(25));
        assert_eq!(e.step(Action::STAY), Err(EnvError::EpisodeOver));
    }

    #[test]
    fn hit_on_the_25th_step_terminates_not_truncates() {
        let mut e = Episode::new(c(5, 5), c(0, 0));
        for _ in 0..24 {
            e.step(Action::STAY).unwrap();
        }
        let s = e.step(Action::from_offset(4, 4).unwrap()).unwrap();
        // (0,0) -> (4,4), doubled (1,1) -> (9,9), stops before (5,5)'s square [10,12]^2: a miss.
        assert!(s.truncated && !s.terminated);
        let mut e = Episode::new(c(4, 4), c(0, 0));
        for _ in 0..24 {
            e.step(Action::STAY).unwrap();
        }
        let s = e.step(Action::from_offset(4, 4).unwrap()).unwrap();
        assert!(
            s.terminated && !s.truncated,
            "... and landing on (4,4) is a hit"
        );
        assert_eq!(e.steps_to_target(), Some(25));
    }

    #[test]
    fn start_on_the_target_gives_no_reward_until_the_first_step() {
        let t = c(12, 7);
        let e = Episode::new(t, t);
        assert_eq!(e.status(), Status::Running);
        assert_eq!(e.steps_to_target(), None);
        for a in Action::all() {
            let mut e = e;
            let s = e.step(a).unwrap();
            assert!(s.terminated, "leaving the target still meets it ({a:?})");
        }
    }

    #[test]
    fn stay_on_the_target_counts() {
        let t = c(3, 3);
        let mut e = Episode::new(t, c(2, 3));
        assert!(
            e.step(Action::from_offset(1, 0).unwrap())
                .unwrap()
                .terminated
        );
        let mut e = Episode::new(t, t);
        assert!(e.step(Action::STAY).unwrap().terminated);
    }

    #[test]
    fn clipped_saccade_at_the_border_moves_along_it() {
        let mut e = Episode::new(c(0, 5), c(0, 1));
        // (-4, +4) from (0,1): x clipped to 0, y to 5 -> lands on the target.
        let s = e.step(Action::from_offset(-4, 4).unwrap()).unwrap();
        assert_eq!(s.cell, c(0, 5));
        assert!(s.terminated);
    }
}
