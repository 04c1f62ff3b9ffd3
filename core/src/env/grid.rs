//! The grid laid over a scene: 33 columns x 22 rows on 1200x800 pixels.

use super::EnvError;

/// Scene width in pixels.
pub const SCENE_WIDTH: usize = 1200;
/// Scene height in pixels.
pub const SCENE_HEIGHT: usize = 800;
/// Bytes of one RGB scene (`1200 * 800 * 3`).
pub const SCENE_LEN: usize = SCENE_WIDTH * SCENE_HEIGHT * 3;
/// Grid columns.
pub const GRID_COLS: u8 = 33;
/// Grid rows.
pub const GRID_ROWS: u8 = 22;
/// Cells in the grid (`33 * 22`).
pub const NUM_CELLS: usize = GRID_COLS as usize * GRID_ROWS as usize;

/// A grid cell `(col, row)`, valid by construction: `col < 33`, `row < 22`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub struct Cell {
    col: u8,
    row: u8,
}

impl Cell {
    /// The top-left cell, `(0, 0)`.
    pub const TOP_LEFT: Cell = Cell { col: 0, row: 0 };
    /// The bottom-right cell, `(32, 21)`.
    pub const BOTTOM_RIGHT: Cell = Cell {
        col: GRID_COLS - 1,
        row: GRID_ROWS - 1,
    };

    /// A cell, or [`EnvError::CellOffGrid`].
    ///
    /// ```
    /// use cawm_core::env::Cell;
    /// assert!(Cell::new(32, 21).is_ok());
    /// assert!(Cell::new(33, 0).is_err());
    /// ```
    pub fn new(col: i32, row: i32) -> Result<Cell, EnvError> {
        if (0..GRID_COLS as i32).contains(&col) && (0..GRID_ROWS as i32).contains(&row) {
            Ok(Cell {
                col: col as u8,
                row: row as u8,
            })
        } else {
            Err(EnvError::CellOffGrid { col, row })
        }
    }

    /// The cell nearest to `(col, row)`: each axis clipped to the grid separately.
    pub fn clipped(col: i32, row: i32) -> Cell {
        Cell {
            col: col.clamp(0, GRID_COLS as i32 - 1) as u8,
            row: row.clamp(0, GRID_ROWS as i32 - 1) as u8,
        }
    }

    /// The cell with row-major index `row * 33 + col`, or an error past `NUM_CELLS`.
    pub fn from_index(index: usize) -> Result<Cell, EnvError> {
        if index < NUM_CELLS {
            Ok(Cell {
                col: (index % GRID_COLS as usize) as u8,
                row: (index / GRID_COLS as usize) as u8,
            })
        } else {
            Err(EnvError::CellOffGrid {
                col: (index % GRID_COLS as usize) as i32,
                row: (index / GRID_COLS as usize).min(i32::MAX as usize) as i32,
            })
        }
    }

    /// Column, `0..33`.
    pub const fn col(self) -> u8 {
        self.col
    }

    /// Row, `0..22`.
    pub const fn row(self) -> u8 {
        self.row
    }

    /// Row-major index, `0..726`.
    pub const fn index(self) -> usize {
        self.row as usize * GRID_COLS as usize + self.col as usize
    }

    /// Every cell, in row-major order.
    pub fn all() -> impl Iterator<Item = Cell> {
        (0..NUM_CELLS).map(|i| Cell {
            col: (i % GRID_COLS as usize) as u8,
            row: (i / GRID_COLS as usize) as u8,
        })
    }

    /// Whether the cell touches the outer border of the grid.
    pub const fn on_border(self) -> bool {
        self.col == 0 || self.row == 0 || self.col == GRID_COLS - 1 || self.row == GRID_ROWS - 1
    }

    /// Centre in pixels, exactly: `((col + 0.5) * 1200 / 33, (row + 0.5) * 800 / 22)`.
    pub fn centre_px(self) -> (f32, f32) {
        (
            (self.col as f32 + 0.5) * SCENE_WIDTH as f32 / GRID_COLS as f32,
            (self.row as f32 + 0.5) * SCENE_HEIGHT as f32 / GRID_ROWS as f32,
        )
    }

    /// Top-left pixel of the 84x84 glimpse centred on this cell (floor of the centre minus 42).
    /// May be negative near the border: those pixels are padded with zeros.
    pub const fn crop_origin(self) -> (i32, i32) {
        (
            (2 * self.col as i32 + 1) * SCENE_WIDTH as i32 / (2 * GRID_COLS as i32) - 42,
            (2 * self.row as i32 + 1) * SCENE_HEIGHT as i32 / (2 * GRID_ROWS as i32) - 42,
        )
    }
}

impl core::fmt::Display for Cell {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "({}, {})", self.col, self.row)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_off_the_grid_are_errors() {
        for (c, r) in [(-1, 0), (0, -1), (33, 0), (0, 22), (i32::MAX, i32::MIN)] {
            assert_eq!(
                Cell::new(c, r),
                Err(EnvError::CellOffGrid { col: c, row: r })
            );
        }
        assert!(Cell::from_index(NUM_CELLS).is_err());
    }

    #[test]
    fn index_round_trips_for_every_cell() {
        for (i, c) in Cell::all().enumerate() {
            assert_eq!(c.index(), i);
            assert_eq!(Cell::from_index(i), Ok(c));
        }
        assert_eq!(Cell::all().count(), 726);
    }

    #[test]
    fn crop_origin_is_the_floor_of_the_centre_minus_42() {
        for c in Cell::all() {
            let (cx, cy) = c.centre_px();
            let (x0, y0) = c.crop_origin();
            // centres are multiples of 1/66 and 1/44 of the scene: floor() is exact in f64.
            let fx = ((c.col() as f64 + 0.5) * 1200.0 / 33.0).floor() as i32;
            let fy = ((c.row() as f64 + 0.5) * 800.0 / 22.0).floor() as i32;
            assert_eq!((x0, y0), (fx - 42, fy - 42), "cell {c}");
            assert!((cx - (fx as f32)).abs() < 1.0 && (cy - (fy as f32)).abs() < 1.0);
        }
        assert_eq!(Cell::new(0, 0).unwrap().crop_origin(), (18 - 42, 18 - 42));
        assert_eq!(
            Cell::new(32, 21).unwrap().crop_origin(),
            (1181 - 42, 781 - 42)
        );
    }

    #[test]
    fn clipping_is_per_axis() {
        assert_eq!(Cell::clipped(-3, 5), Cell::new(0, 5).unwrap());
        assert_eq!(Cell::clipped(40, -1), Cell::new(32, 0).unwrap());
        assert_eq!(Cell::clipped(7, 99), Cell::new(7, 21).unwrap());
    }
}
