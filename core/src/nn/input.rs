//! The input of a convolution, for every element kind: planes of the kind's values, or a
//! window of an HWC `u8` image read in place (a glimpse, or a crop of a scene), so that an
//! observation is never converted as a whole. One definition for the f32 kernels
//! (`nn::conv::Input`, `Input<'_, f32>`) and the q8 ones (`nn::q8::conv::Input`,
//! `Input<'_, u8>`).

/// A `side x side` window of an HWC `u8` image of `width x height` pixels: window pixel
/// `(x, y)` is image pixel `(x0 + x, y0 + y)`, 0 outside the image. The f32 kernels read its
/// values scaled by 1/255 (as `env::hwc_to_chw_f32` does), the q8 ones as they are.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Window<'a> {
    /// RGB bytes, row-major.
    pub(crate) pixels: &'a [u8],
    /// Image width.
    pub(crate) width: usize,
    /// Image height.
    pub(crate) height: usize,
    /// Window origin, image x.
    pub(crate) x0: i32,
    /// Window origin, image y.
    pub(crate) y0: i32,
    /// Window side.
    pub(crate) side: usize,
}

impl<'a> Window<'a> {
    /// The window grown by `p` pixels on every side, where that ring lies outside the image
    /// (so it reads zeros, as a convolution's zero padding does); `None` where it does not.
    #[inline(always)]
    pub(crate) fn padded(&self, p: usize) -> Option<Window<'a>> {
        let (x1, y1) = (
            self.x0 as isize + self.side as isize,
            self.y0 as isize + self.side as isize,
        );
        let outside =
            self.x0 <= 0 && self.y0 <= 0 && x1 >= self.width as isize && y1 >= self.height as isize;
        if p == 0 {
            return Some(*self);
        }
        outside.then_some(Window {
            x0: self.x0 - p as i32,
            y0: self.y0 - p as i32,
            side: self.side + 2 * p,
            ..*self
        })
    }

    /// The kernel offsets `(xa..xb, ya..yb)` of a `k x k` patch whose top-left tap is window
    /// pixel `(ix0, iy0)` (may be negative) that land inside both the window and the image.
    #[inline(always)]
    pub(crate) fn taps(
        &self,
        ix0: isize,
        iy0: isize,
        k: usize,
    ) -> ((usize, usize), (usize, usize)) {
        let (wx0, wy0) = (self.x0 as isize, self.y0 as isize);
        let x_hi = (self.side as isize).min(self.width as isize - wx0);
        let y_hi = (self.side as isize).min(self.height as isize - wy0);
        (
            valid_range(ix0, k, (-wx0).max(0), x_hi),
            valid_range(iy0, k, (-wy0).max(0), y_hi),
        )
    }

    /// The `[channels, k, k]` patch whose top-left tap is window pixel `(ix0, iy0)` into
    /// `patch`, each byte through `f` (f32: scaled by 1/255; q8: as it is), `T::default()` at
    /// the taps outside the window or the image. The general case of both kinds' patch
    /// gathering (their fast paths read interior patches without the bounds).
    #[inline(always)]
    pub(crate) fn fill_patch<T: Copy + Default>(
        &self,
        patch: &mut [T],
        channels: usize,
        (ix0, iy0): (isize, isize),
        k: usize,
        f: impl Fn(u8) -> T,
    ) {
        let ((xa, xb), (ya, yb)) = self.taps(ix0, iy0, k);
        let (wx0, wy0) = (self.x0 as isize, self.y0 as isize);
        for c in 0..channels {
            for ky in 0..k {
                let dst = &mut patch[(c * k + ky) * k..(c * k + ky + 1) * k];
                if ky < ya || ky >= yb || xa == xb {
                    dst.fill(T::default());
                    continue;
                }
                let y = (wy0 + iy0 + ky as isize) as usize;
                let x = (wx0 + ix0 + xa as isize) as usize;
                let first = (y * self.width + x) * 3 + c;
                dst[..xa].fill(T::default());
                for (d, px) in dst[xa..xb]
                    .iter_mut()
                    .zip(self.pixels[first..].iter().step_by(3))
                {
                    *d = f(*px);
                }
                dst[xb..].fill(T::default());
            }
        }
    }

    /// Window rows `y_first..y_first + rows` as f32 `[3, rows, side]` planes, scaled by 1/255
    /// as the patches are (0 outside the image), into `planes` (at least `3 * rows * side`).
    /// Inlined into each kernel path's copy of the layer, so that it vectorizes with its registers.
    #[inline(always)]
    pub(crate) fn band_f32(&self, y_first: usize, rows: usize, planes: &mut [f32]) {
        let side = self.side;
        let planes = &mut planes[..3 * rows * side];
        let (xa, xb) = valid_range(self.x0 as isize, side, 0, self.width as isize);
        for y in 0..rows {
            let iy = self.y0 as isize + (y_first + y) as isize;
            let row = |c: usize| (c * rows + y) * side;
            if iy < 0 || iy >= self.height as isize || xa == xb {
                for c in 0..3 {
                    planes[row(c)..row(c) + side].fill(0.0);
                }
                continue;
            }
            let first = (iy as usize * self.width + (self.x0 as isize + xa as isize) as usize) * 3;
            let src = &self.pixels[first..first + (xb - xa) * 3];
            for c in 0..3 {
                let dst = &mut planes[row(c)..row(c) + side];
                dst[..xa].fill(0.0);
                dst[xb..].fill(0.0);
                for (d, px) in dst[xa..xb].iter_mut().zip(src[c..].iter().step_by(3)) {
                    *d = *px as f32 * (1.0 / 255.0);
                }
            }
        }
    }

    /// The byte of channel `c` at window pixel `(x, y)` (0 outside the image).
    #[inline]
    pub(crate) fn at(&self, c: usize, x: usize, y: usize) -> u8 {
        let (ix, iy) = (self.x0 as isize + x as isize, self.y0 as isize + y as isize);
        if ix < 0 || iy < 0 || ix as usize >= self.width || iy as usize >= self.height {
            return 0;
        }
        self.pixels[(iy as usize * self.width + ix as usize) * 3 + c]
    }
}

/// The input of a convolution: one image of `side x side` pixels.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Input<'a, T> {
    /// `[channels, side, side]` values of the element kind.
    Chw {
        /// The planes.
        data: &'a [T],
        /// Side in pixels.
        side: usize,
    },
    /// A window of an RGB image.
    Hwc(Window<'a>),
}

impl<T> Input<'_, T> {
    /// Side in pixels.
    #[inline]
    pub(crate) fn side(&self) -> usize {
        match self {
            Input::Chw { side, .. } => *side,
            Input::Hwc(w) => w.side,
        }
    }
}

/// The `k` offsets `a..b` of a patch starting at `start` (may be negative) that land in the
/// valid coordinates `lo..hi` of an axis.
#[inline]
pub(crate) fn valid_range(start: isize, k: usize, lo: isize, hi: isize) -> (usize, usize) {
    let a = (lo - start).clamp(0, k as isize) as usize;
    let b = (hi - start).clamp(a as isize, k as isize) as usize;
    (a, b)
}

/// The shared fixture of the convolution tests (f32 and q8): a random image with a window
/// that hangs over its top-left corner.
#[cfg(test)]
pub(crate) mod fixture {
    extern crate std;
    use super::Window;
    use crate::rng::Rng;
    use std::vec::Vec;

    /// A 40x30 RGB image of random bytes.
    pub(crate) struct TestImage {
        pixels: Vec<u8>,
    }

    impl TestImage {
        /// The image's bytes drawn from `rng`, one `below(256)` each, row-major.
        pub(crate) fn random(rng: &mut Rng) -> TestImage {
            let pixels = (0..40 * 30 * 3).map(|_| rng.below(256) as u8).collect();
            TestImage { pixels }
        }

        /// Its 17x17 window from image pixel (-3, -5).
        pub(crate) fn window(&self) -> Window<'_> {
            Window {
                pixels: &self.pixels,
                width: 40,
                height: 30,
                x0: -3,
                y0: -5,
                side: 17,
            }
        }

        /// The window as `[3, 17, 17]` planes, by the textbook bounds test (not `Window::at`).
        pub(crate) fn planes(&self) -> Vec<u8> {
            let w = self.window();
            let side = w.side;
            let mut chw = std::vec![0u8; 3 * side * side];
            for c in 0..3 {
                for y in 0..side {
                    for x in 0..side {
                        let (ix, iy) = (x as i32 + w.x0, y as i32 + w.y0);
                        if ix >= 0 && iy >= 0 && (ix as usize) < w.width && (iy as usize) < w.height
                        {
                            chw[(c * side + y) * side + x] =
                                w.pixels[(iy as usize * w.width + ix as usize) * 3 + c];
                        }
                    }
                }
            }
            chw
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_taps_stop_at_the_image_edge_and_at_the_window_edge() {
        // A 4x3 image, a 5x5 window from (-1, 1): window x 1..5 and y 0..2 are in the image.
        let pixels = [0u8; 4 * 3 * 3];
        let w = Window {
            pixels: &pixels,
            width: 4,
            height: 3,
            x0: -1,
            y0: 1,
            side: 5,
        };
        // A 3x3 patch at window (-1, -1): x taps 2..3 (window x 1), y taps 1..3 (window y 0, 1).
        assert_eq!(w.taps(-1, -1, 3), ((2, 3), (1, 3)));
        // At window (3, 1): x taps 0..2 (window x 3, 4), y tap 0 (window y 1).
        assert_eq!(w.taps(3, 1, 3), ((0, 2), (0, 1)));
        assert_eq!(w.at(0, 0, 0), 0);
    }

    #[test]
    fn window_reads_rgb_bytes_and_zero_outside() {
        let pixels: [u8; 2 * 2 * 3] = core::array::from_fn(|i| i as u8 + 1);
        let w = Window {
            pixels: &pixels,
            width: 2,
            height: 2,
            x0: 1,
            y0: 0,
            side: 2,
        };
        // Window (0, 1) is image (1, 1): bytes 9..12.
        assert_eq!([w.at(0, 0, 1), w.at(1, 0, 1), w.at(2, 0, 1)], [10, 11, 12]);
        assert_eq!(w.at(0, 1, 0), 0);
    }
}
