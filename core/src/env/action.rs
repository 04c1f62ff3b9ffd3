//! The 81 saccades: offsets `(dx, dy)` in `-4..=4` on each axis, and the clipped transition.

use super::{Cell, EnvError};

/// Offsets per axis (`-4 ..= 4`): the neighbourhood is `ACTION_SIDE` x `ACTION_SIDE`.
pub const ACTION_SIDE: usize = 9;

/// Number of actions (a 9x9 neighbourhood).
pub const NUM_ACTIONS: usize = ACTION_SIDE * ACTION_SIDE;

/// A saccade, valid by construction. Index `a <-> (dx, dy) = (a % 9 - 4, a / 9 - 4)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Action(u8);

impl Action {
    /// The `(0, 0)` action: keep fixating the same cell (index 40).
    pub const STAY: Action = Action(40);

    /// The action with this index, or [`EnvError::ActionOutOfRange`].
    ///
    /// ```
    /// use cawm_core::env::Action;
    /// assert_eq!(Action::new(40)?.offset(), (0, 0));
    /// assert_eq!(Action::new(0)?.offset(), (-4, -4));
    /// assert!(Action::new(81).is_err());
    /// # Ok::<(), cawm_core::env::EnvError>(())
    /// ```
    pub fn new(index: u32) -> Result<Action, EnvError> {
        if (index as usize) < NUM_ACTIONS {
            Ok(Action(index as u8))
        } else {
            Err(EnvError::ActionOutOfRange { index })
        }
    }

    /// The action moving the gaze by `(dx, dy)` cells, or [`EnvError::OffsetOutOfRange`].
    pub fn from_offset(dx: i32, dy: i32) -> Result<Action, EnvError> {
        if (-4..=4).contains(&dx) && (-4..=4).contains(&dy) {
            Ok(Action(((dy + 4) * 9 + dx + 4) as u8))
        } else {
            Err(EnvError::OffsetOutOfRange { dx, dy })
        }
    }

    /// Index in `0..81`.
    pub const fn index(self) -> usize {
        self.0 as usize
    }

    /// Offset `(dx, dy)` in cells.
    pub const fn offset(self) -> (i32, i32) {
        (self.0 as i32 % 9 - 4, self.0 as i32 / 9 - 4)
    }

    /// Every action, in index order.
    pub fn all() -> impl Iterator<Item = Action> {
        (0..NUM_ACTIONS as u8).map(Action)
    }

    /// Where the gaze lands: `clip(cell + (dx, dy))`, each axis clipped to the grid separately.
    pub fn apply(self, cell: Cell) -> Cell {
        let (dx, dy) = self.offset();
        Cell::clipped(cell.col() as i32 + dx, cell.row() as i32 + dy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_and_offset_round_trip_for_all_81() {
        for a in Action::all() {
            let (dx, dy) = a.offset();
            assert_eq!(Action::from_offset(dx, dy), Ok(a));
            assert_eq!(a.index() as i32, (dy + 4) * 9 + dx + 4);
        }
        assert_eq!(Action::all().count(), 81);
        assert_eq!(Action::STAY.offset(), (0, 0));
        assert_eq!(Action::new(80).unwrap().offset(), (4, 4));
        assert_eq!(Action::new(8).unwrap().offset(), (4, -4));
    }

    #[test]
    fn out_of_range_actions_are_errors() {
        assert_eq!(
            Action::new(81),
            Err(EnvError::ActionOutOfRange { index: 81 })
        );
        assert_eq!(
            Action::new(u32::MAX),
            Err(EnvError::ActionOutOfRange { index: u32::MAX })
        );
        assert_eq!(
            Action::from_offset(5, 0),
            Err(EnvError::OffsetOutOfRange { dx: 5, dy: 0 })
        );
        assert!(Action::from_offset(0, -5).is_err());
    }

    #[test]
    fn transitions_clip_each_axis_at_the_borders() {
        let corner = Cell::new(0, 0).unwrap();
        assert_eq!(Action::new(0).unwrap().apply(corner), corner);
        // Off the left edge only: the row still moves.
        let a = Action::from_offset(-4, 3).unwrap();
        assert_eq!(
            a.apply(Cell::new(2, 10).unwrap()),
            Cell::new(0, 13).unwrap()
        );
        let far = Cell::new(31, 20).unwrap();
        assert_eq!(
            Action::new(80).unwrap().apply(far),
            Cell::new(32, 21).unwrap()
        );
        assert_eq!(Action::STAY.apply(far), far);
        // Inside the grid the move is exact.
        let mid = Cell::new(16, 11).unwrap();
        assert_eq!(
            Action::from_offset(3, -2).unwrap().apply(mid),
            Cell::new(19, 9).unwrap()
        );
    }
}
