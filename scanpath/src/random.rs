//! Random scanpaths: uniformly random saccades from a seeded start, played until the episode ends
//! (a reference against which recorded scanpaths are read).

use cawm_core::env::{Action, Cell, Episode, GRID_COLS, NUM_ACTIONS, NUM_CELLS};
use cawm_core::rng::Rng;

use crate::input::Scanpath;

/// A uniformly random scanpath of task `task`, played until its episode ends.
///
/// Determined by `seed` alone: `Rng::seed(seed)` first draws the start cell as the row-major
/// index `below(726)` (only when `start` is `None`), then one action `below(81)` per step.
pub fn random_scanpath(task: usize, target: Cell, start: Option<Cell>, seed: u64) -> Scanpath {
    let mut rng = Rng::seed(seed);
    let start = start.unwrap_or_else(|| {
        let i = rng.below(NUM_CELLS as u32) as i32;
        Cell::clipped(i % GRID_COLS as i32, i / GRID_COLS as i32)
    });
    let mut episode = Episode::new(target, start);
    let mut actions = Vec::new();
    while !episode.is_done() {
        let action = Action::new(rng.below(NUM_ACTIONS as u32)).expect("below(81) is an action");
        actions.push(action);
        episode.step(action).expect("the episode is running");
    }
    Scanpath {
        line: 0,
        task,
        start,
        actions,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::input::{Format, parse, write_csv};
    use crate::replay::play;
    use cawm_core::env::Status;

    fn c(col: i32, row: i32) -> Cell {
        Cell::new(col, row).unwrap()
    }

    #[test]
    fn random_scanpath_is_seeded_plays_to_the_end_and_round_trips_through_csv() {
        let target = c(15, 13);
        let a = random_scanpath(0, target, None, 5);
        assert_eq!(a, random_scanpath(0, target, None, 5));
        assert_ne!(a, random_scanpath(0, target, None, 6));
        let r = play(a.start, target, &a.actions);
        assert_eq!(r.unplayed, 0);
        assert_ne!(r.status, Status::Running);
        let b = random_scanpath(0, target, Some(c(15, 13)), 5);
        assert_eq!(
            (b.start, b.actions.len()),
            (c(15, 13), 1),
            "from the target: one step"
        );

        let mut csv = Vec::new();
        write_csv(&mut csv, std::slice::from_ref(&a)).unwrap();
        let back = parse(std::str::from_utf8(&csv).unwrap(), Format::Auto, "x").unwrap();
        assert_eq!(back, [Scanpath { line: 2, ..a }]);
    }
}
