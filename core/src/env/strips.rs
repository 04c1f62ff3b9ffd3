//! A scene cut into column strips, so that a glimpse is one contiguous copy.
//!
//! [`foveate`](super::foveate()) reads 84 rows of 252 bytes, 3.6 KB apart, from the scene: when
//! many scenes do not fit in the cache (a vector environment over the 20 shipped scenes, 58 MB),
//! nearly every row is a cache and TLB miss, and the crop runs at about half the speed of a
//! sequential copy of the same bytes (docs/python.md, "Where the time goes"). Every glimpse of
//! grid column `c` has the same 84 pixel columns, so keeping, for each of the 33 grid columns,
//! the scene's 84-pixel-wide column from the first glimpse row to the last (padding included)
//! as consecutive rows makes every glimpse 84 consecutive rows of one strip: one copy of
//! [`OBS_LEN`] bytes. The price is memory: [`STRIPS_LEN`] bytes per scene (7.0 MB, 2.4x the
//! scene). The caller owns it, as everywhere in the core.

use super::foveate::{ROW_BYTES, crop};
use super::{Cell, EnvError, GRID_COLS, OBS_LEN, OBS_SIZE, Observation, Scene};

/// Scene row of a strip's first row: the top of the first grid row's glimpses (negative:
/// padding).
const TOP: i32 = Cell::TOP_LEFT.crop_origin().1;
/// Rows in one strip: from the first grid row's glimpse top to the last one's bottom.
pub const STRIP_ROWS: usize = (Cell::BOTTOM_RIGHT.crop_origin().1 + OBS_SIZE as i32 - TOP) as usize;
/// Bytes in one strip (`STRIP_ROWS` rows of `84 * 3`).
pub const STRIP_LEN: usize = STRIP_ROWS * ROW_BYTES;
/// Bytes of one scene's 33 strips.
pub const STRIPS_LEN: usize = GRID_COLS as usize * STRIP_LEN;

/// One scene's 33 column strips, borrowed; the length checked once at construction.
#[derive(Clone, Copy, Debug)]
pub struct Strips<'a> {
    bytes: &'a [u8],
}

impl<'a> Strips<'a> {
    /// Cut `scene` into its strips in `out` (exactly [`STRIPS_LEN`] bytes, else
    /// [`EnvError::BufferSize`]).
    ///
    /// ```
    /// use cawm_core::env::{foveate, Cell, Scene, Strips, OBS_LEN, SCENE_LEN, STRIPS_LEN};
    /// let pixels: Vec<u8> = (0..SCENE_LEN).map(|i| (i % 251) as u8).collect();
    /// let scene = Scene::new(&pixels)?;
    /// let mut buf = vec![0u8; STRIPS_LEN];
    /// let strips = Strips::cut(&scene, &mut buf)?;
    /// let (mut a, mut b) = ([0u8; OBS_LEN], [0u8; OBS_LEN]);
    /// let cell = Cell::new(0, 21)?;
    /// foveate(&scene, cell, &mut a);
    /// strips.foveate(cell, &mut b);
    /// assert_eq!(a, b);
    /// # Ok::<(), cawm_core::env::EnvError>(())
    /// ```
    pub fn cut(scene: &Scene<'_>, out: &'a mut [u8]) -> Result<Strips<'a>, EnvError> {
        if out.len() != STRIPS_LEN {
            return Err(EnvError::BufferSize {
                expected: STRIPS_LEN,
                got: out.len(),
            });
        }
        for (strip, cell) in out.chunks_exact_mut(STRIP_LEN).zip(Cell::all()) {
            // The first 33 cells are grid row 0: one per column.
            crop(scene, (cell.crop_origin().0, TOP), strip);
        }
        Ok(Strips { bytes: out })
    }

    /// Wrap strips cut earlier by [`Strips::cut`] (exactly [`STRIPS_LEN`] bytes, else
    /// [`EnvError::BufferSize`]).
    pub fn new(bytes: &'a [u8]) -> Result<Strips<'a>, EnvError> {
        if bytes.len() == STRIPS_LEN {
            Ok(Strips { bytes })
        } else {
            Err(EnvError::BufferSize {
                expected: STRIPS_LEN,
                got: bytes.len(),
            })
        }
    }

    /// Write the glimpse at `cell` into `out`: the bytes of
    /// [`foveate`](super::foveate()) on the scene the strips were cut from, in one copy.
    pub fn foveate(&self, cell: Cell, out: &mut Observation) {
        let first = (cell.crop_origin().1 - TOP) as usize * ROW_BYTES;
        let at = cell.col() as usize * STRIP_LEN + first;
        out.copy_from_slice(&self.bytes[at..at + OBS_LEN]);
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::super::{SCENE_LEN, foveate};
    use super::*;
    use std::vec;

    #[test]
    fn strips_span_every_glimpse_row() {
        assert_eq!(TOP, -24);
        assert_eq!(STRIP_ROWS, 847); // rows -24 ..= 822
        assert_eq!(STRIPS_LEN, 33 * 847 * 252);
        for cell in Cell::all() {
            let y0 = cell.crop_origin().1;
            assert!(y0 >= TOP && y0 + OBS_SIZE as i32 <= TOP + STRIP_ROWS as i32);
        }
    }

    #[test]
    fn every_glimpse_equals_foveate_on_the_scene() {
        // Every byte says where it came from, so a shifted row or column shows.
        let pixels: vec::Vec<u8> = (0..SCENE_LEN)
            .map(|i| (i % 251 + i / 3600 % 3) as u8)
            .collect();
        let scene = Scene::new(&pixels).unwrap();
        let mut buf = vec![0xAAu8; STRIPS_LEN]; // stale bytes must all be overwritten
        let strips = Strips::cut(&scene, &mut buf).unwrap();
        let (mut want, mut got) = ([0u8; OBS_LEN], [0x55u8; OBS_LEN]);
        for cell in Cell::all() {
            foveate(&scene, cell, &mut want);
            strips.foveate(cell, &mut got);
            assert!(want == got, "cell {cell}");
        }
    }

    #[test]
    fn wrong_buffer_sizes_are_errors() {
        let pixels = vec![0u8; SCENE_LEN];
        let scene = Scene::new(&pixels).unwrap();
        let mut short = vec![0u8; STRIPS_LEN - 1];
        let err = EnvError::BufferSize {
            expected: STRIPS_LEN,
            got: STRIPS_LEN - 1,
        };
        assert_eq!(Strips::cut(&scene, &mut short).unwrap_err(), err);
        assert_eq!(Strips::new(&short).unwrap_err(), err);
        assert!(Strips::new(&vec![0u8; STRIPS_LEN]).is_ok());
    }
}
