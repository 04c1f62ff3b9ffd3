//! The glimpse: the 84x84x3 crop of the scene centred on the gaze cell.

use super::{Cell, EnvError, SCENE_HEIGHT, SCENE_LEN, SCENE_WIDTH};

/// Side of the square glimpse in pixels.
pub const OBS_SIZE: usize = 84;
/// Colour channels (RGB).
pub const OBS_CHANNELS: usize = 3;
/// Bytes in one observation (`84 * 84 * 3`).
pub const OBS_LEN: usize = OBS_SIZE * OBS_SIZE * OBS_CHANNELS;
/// One observation: RGB, row-major, HWC, `u8`.
pub type Observation = [u8; OBS_LEN];

/// Bytes in one row of a glimpse (`84 * 3`).
pub(super) const ROW_BYTES: usize = OBS_SIZE * OBS_CHANNELS;

/// A borrowed 1200x800 RGB scene (row-major, HWC), its length checked once at construction.
#[derive(Clone, Copy, Debug)]
pub struct Scene<'a> {
    rgb: &'a [u8],
}

impl<'a> Scene<'a> {
    /// Wrap `rgb` (exactly `SCENE_LEN` bytes), or [`EnvError::SceneSize`].
    ///
    /// ```
    /// use cawm_core::env::{Scene, SCENE_LEN};
    /// let pixels = vec![0u8; SCENE_LEN];
    /// assert!(Scene::new(&pixels).is_ok());
    /// assert!(Scene::new(&pixels[1..]).is_err());
    /// ```
    pub fn new(rgb: &'a [u8]) -> Result<Scene<'a>, EnvError> {
        if rgb.len() == SCENE_LEN {
            Ok(Scene { rgb })
        } else {
            Err(EnvError::SceneSize {
                expected: SCENE_LEN,
                got: rgb.len(),
            })
        }
    }

    /// The pixel bytes.
    pub fn rgb(&self) -> &'a [u8] {
        self.rgb
    }
}

/// Write the glimpse at `cell` into `out`: the 84x84 crop whose top-left pixel is
/// [`Cell::crop_origin`], pixels outside the scene set to 0. Infallible (both inputs are valid
/// by construction) and allocation-free: one `copy_from_slice` per row plus the padding.
///
/// ```
/// use cawm_core::env::{foveate, Cell, Scene, OBS_LEN, SCENE_LEN};
/// let pixels = vec![200u8; SCENE_LEN];
/// let mut obs = [0u8; OBS_LEN];
/// foveate(&Scene::new(&pixels)?, Cell::new(16, 11)?, &mut obs);
/// assert!(obs.iter().all(|&b| b == 200));          // fully inside the scene
/// foveate(&Scene::new(&pixels)?, Cell::new(0, 0)?, &mut obs);
/// assert_eq!(obs[0], 0);                            // top-left corner is padding
/// # Ok::<(), cawm_core::env::EnvError>(())
/// ```
pub fn foveate(scene: &Scene<'_>, cell: Cell, out: &mut Observation) {
    crop(scene, cell.crop_origin(), out);
}

/// Write the `out.len() / ROW_BYTES` rows of 84 pixels whose top-left pixel is `(x0, y0)` into
/// `out`, pixels outside the scene set to 0: a glimpse, or (in [`super::strips`]) the whole
/// column under one grid column's glimpses.
pub(super) fn crop(scene: &Scene<'_>, (x0, y0): (i32, i32), out: &mut [u8]) {
    let rows = (out.len() / ROW_BYTES) as i32;
    // Rows of the crop inside the scene: [top, bottom); the rest is padding.
    let top = (-y0).clamp(0, rows) as usize;
    let bottom = (SCENE_HEIGHT as i32 - y0).clamp(0, rows) as usize;
    out[..top * ROW_BYTES].fill(0);
    out[bottom * ROW_BYTES..].fill(0);
    // Valid pixel columns of the crop, as a byte range [left, left + len) of each row.
    let xs = x0.max(0);
    let xe = (x0 + OBS_SIZE as i32).min(SCENE_WIDTH as i32);
    let left = (xs - x0) as usize * OBS_CHANNELS;
    let len = (xe - xs).max(0) as usize * OBS_CHANNELS;
    if top >= bottom {
        return;
    }
    let first = ((y0 + top as i32) as usize * SCENE_WIDTH + xs as usize) * OBS_CHANNELS;
    let rows = out[top * ROW_BYTES..bottom * ROW_BYTES].chunks_exact_mut(ROW_BYTES);
    let srcs = scene.rgb[first..].chunks(SCENE_WIDTH * OBS_CHANNELS);
    if len == ROW_BYTES {
        // Interior columns (all but the two outer grid columns): fixed-size row copies, which
        // the compiler inlines as vector moves instead of one memcpy call per row.
        for (dst, src) in rows.zip(srcs) {
            let dst: &mut [u8; ROW_BYTES] = dst.try_into().expect("row of ROW_BYTES");
            *dst = src[..ROW_BYTES]
                .try_into()
                .expect("scene row holds a crop row");
        }
    } else {
        for (dst, src) in rows.zip(srcs) {
            dst[..left].fill(0);
            dst[left..left + len].copy_from_slice(&src[..len]);
            dst[left + len..].fill(0);
        }
    }
}

/// Convert observations from HWC `u8` to CHW `f32` in `[0, 1]` (`x / 255`, no mean or variance
/// normalization: the encoders learn their own input scale). `hwc` holds `n` observations of
/// `OBS_LEN` bytes, `chw` the same count of floats; the batch layout is `[n, 3, 84, 84]`.
pub fn hwc_to_chw_f32(hwc: &[u8], chw: &mut [f32]) -> Result<(), EnvError> {
    if !hwc.len().is_multiple_of(OBS_LEN) || chw.len() != hwc.len() {
        return Err(EnvError::BufferSize {
            expected: hwc.len() - hwc.len() % OBS_LEN,
            got: chw.len(),
        });
    }
    const PLANE: usize = OBS_SIZE * OBS_SIZE;
    for (src, dst) in hwc.chunks_exact(OBS_LEN).zip(chw.chunks_exact_mut(OBS_LEN)) {
        let (r, gb) = dst.split_at_mut(PLANE);
        let (g, b) = gb.split_at_mut(PLANE);
        for (i, px) in src.chunks_exact(OBS_CHANNELS).enumerate() {
            r[i] = px[0] as f32 * (1.0 / 255.0);
            g[i] = px[1] as f32 * (1.0 / 255.0);
            b[i] = px[2] as f32 * (1.0 / 255.0);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    /// A scene whose every byte tells where it came from: (x, y, channel) -> distinct values.
    fn coded_scene() -> Vec<u8> {
        let mut v = Vec::with_capacity(SCENE_LEN);
        for y in 0..SCENE_HEIGHT {
            for x in 0..SCENE_WIDTH {
                v.extend_from_slice(&[(x % 251) as u8, (y % 241) as u8, ((x + y) % 7 + 1) as u8]);
            }
        }
        v
    }

    /// Reference crop, pixel by pixel, straight from DESIGN.md's formula.
    fn reference(scene: &[u8], cell: Cell) -> Vec<u8> {
        let x0 = (2 * cell.col() as i32 + 1) * 1200 / 66 - 42;
        let y0 = (2 * cell.row() as i32 + 1) * 800 / 44 - 42;
        let mut out = Vec::new();
        for r in 0..84 {
            for c in 0..84 {
                let (x, y) = (x0 + c, y0 + r);
                for ch in 0..3 {
                    let inside = (0..1200).contains(&x) && (0..800).contains(&y);
                    out.push(if inside {
                        scene[(y as usize * 1200 + x as usize) * 3 + ch]
                    } else {
                        0
                    });
                }
            }
        }
        out
    }

    #[test]
    fn crop_matches_the_formula_on_every_cell_with_zero_padding() {
        let pixels = coded_scene();
        let scene = Scene::new(&pixels).unwrap();
        let mut obs = [0u8; OBS_LEN];
        for cell in Cell::all() {
            obs.fill(0xAA); // stale data must be overwritten, padding included
            foveate(&scene, cell, &mut obs);
            assert_eq!(&obs[..], &reference(&pixels, cell)[..], "cell {cell}");
        }
    }

    #[test]
    fn border_cells_are_padded_and_inner_cells_are_not() {
        let pixels = std::vec![255u8; SCENE_LEN];
        let scene = Scene::new(&pixels).unwrap();
        let mut obs = [0u8; OBS_LEN];
        foveate(&scene, Cell::new(0, 0).unwrap(), &mut obs);
        // crop origin (-24, -24): the first 24 rows and 24 columns are zero.
        assert_eq!(
            obs.iter().filter(|&&b| b == 0).count(),
            (84 * 84 - 60 * 60) * 3
        );
        assert_eq!(obs[(24 * 84 + 24) * 3], 255);
        assert_eq!(obs[(23 * 84 + 83) * 3], 0);
        foveate(&scene, Cell::new(1, 1).unwrap(), &mut obs);
        assert!(obs.iter().all(|&b| b == 255), "(1,1) fits inside the scene");
        foveate(&scene, Cell::new(32, 21).unwrap(), &mut obs);
        // origin (1139, 739): columns 1139..1200 (61) and rows 739..800 (61) are inside.
        assert_eq!(obs.iter().filter(|&&b| b == 255).count(), 61 * 61 * 3);
    }

    #[test]
    fn wrong_scene_size_is_an_error() {
        let v = std::vec![0u8; SCENE_LEN + 3];
        assert_eq!(
            Scene::new(&v).unwrap_err(),
            EnvError::SceneSize {
                expected: SCENE_LEN,
                got: SCENE_LEN + 3
            }
        );
        assert!(Scene::new(&[]).is_err());
    }

    #[test]
    fn chw_conversion_transposes_and_scales() {
        let mut hwc = std::vec![0u8; 2 * OBS_LEN];
        hwc[3 * 5] = 255; // obs 0, pixel 5, R
        hwc[OBS_LEN + 3 * 7 + 2] = 51; // obs 1, pixel 7, B
        let mut chw = std::vec![1.0f32; 2 * OBS_LEN];
        hwc_to_chw_f32(&hwc, &mut chw).unwrap();
        assert_eq!(chw[5], 1.0);
        assert!((chw[OBS_LEN + 2 * 84 * 84 + 7] - 0.2).abs() < 1e-7);
        assert_eq!(chw.iter().filter(|&&x| x != 0.0).count(), 2);
        assert!(hwc_to_chw_f32(&hwc, &mut chw[1..]).is_err());
        assert!(hwc_to_chw_f32(&hwc[1..], &mut chw[1..]).is_err());
    }
}
