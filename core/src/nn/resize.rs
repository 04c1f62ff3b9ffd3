//! An input image (a glimpse, or a window of a scene) read into f32 planes, optionally resized
//! bilinearly ([`crate::model::efficientnet::bilinear_taps`]): the 84 x 84 glimpse upsampled to
//! EfficientNet's 224 x 224.

use super::conv::Input;
use crate::model::efficientnet::bilinear_taps;

/// Value of channel `c` at window pixel `(x, y)` in `[0, 1]` (`u8 / 255` as
/// `env::hwc_to_chw_f32`; 0 outside a scene).
#[inline]
fn sample(input: &Input<'_>, c: usize, y: usize, x: usize) -> f32 {
    match *input {
        Input::Chw { data, side } => data[(c * side + y) * side + x],
        Input::Hwc(window) => window.at(c, x, y) as f32 * (1.0 / 255.0),
    }
}

/// `dst[c, y, x] = f(v)` for the 3 channels and `y, x < side`, `v` the input resized from its
/// side to `side` (the input itself when the sides agree); `dst` holds planes of
/// `pitch x pitch` (`pitch >= side`), whose entries past `side` are set to 0 (padding).
///
/// # Shapes
///
/// - `input`: `[3, in, in]` (a glimpse or a window of a scene)
/// - `dst`: `[3, pitch, pitch]`
pub(crate) fn resize_into(
    input: &Input<'_>,
    side: usize,
    pitch: usize,
    f: impl Fn(f32) -> f32,
    dst: &mut [f32],
) {
    let src = input.side();
    dst[..3 * pitch * pitch].fill(0.0);
    for c in 0..3 {
        let plane = &mut dst[c * pitch * pitch..(c + 1) * pitch * pitch];
        for y in 0..side {
            let row = &mut plane[y * pitch..y * pitch + side];
            if src == side {
                for (x, v) in row.iter_mut().enumerate() {
                    *v = f(sample(input, c, y, x));
                }
                continue;
            }
            let (y0, y1, ty) = bilinear_taps(y, src, side);
            for (x, v) in row.iter_mut().enumerate() {
                let (x0, x1, tx) = bilinear_taps(x, src, side);
                let top = (1.0 - tx) * sample(input, c, y0, x0) + tx * sample(input, c, y0, x1);
                let bottom = (1.0 - tx) * sample(input, c, y1, x0) + tx * sample(input, c, y1, x1);
                *v = f((1.0 - ty) * top + ty * bottom);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upsampling_two_by_two_interpolates_between_the_pixel_centres() {
        // One channel of values [0, 1; 2, 3] (the other two zero), 2 -> 4: the row taps are
        // (0, 1, 0), (0, 1, .25), (0, 1, .75), (1, 1, .25) (see `bilinear_taps`), so row 1,
        // column 2 is 0.75 * (0.25 * 0 + 0.75 * 1) + 0.25 * (0.25 * 2 + 0.75 * 3) = 1.25.
        let mut data = [0.0f32; 12];
        data[..4].copy_from_slice(&[0.0, 1.0, 2.0, 3.0]);
        let input = Input::Chw {
            data: &data,
            side: 2,
        };
        let mut dst = [f32::NAN; 3 * 25];
        resize_into(&input, 4, 5, |v| v, &mut dst);
        assert!((dst[5 + 2] - 1.25).abs() < 1e-6);
        assert_eq!(dst[0], 0.0);
        assert_eq!(dst[3 * 5 + 3], 3.0);
        // The padding column and row are zero; the other channels too.
        assert_eq!(dst[4], 0.0);
        assert_eq!(dst[20], 0.0);
        assert!(dst[25..].iter().all(|&v| v == 0.0));
    }
}
