//! Pooling on `[channels, side, side]` planes (f32; the max-pool also on q8's `u8`): the max-pool after the ResNet stem, and the
//! global average pooling that turns a feature map into one value per channel.

/// `out[c, oy, ox] = max` of the `kernel x kernel` window at `(oy * stride - padding,
/// ox * stride - padding)` of plane `c`, over the taps inside the plane (padded taps never win,
/// as with burn's `-inf` padding; every window holds at least one tap when
/// `padding < kernel`).
///
/// # Shapes
///
/// - `x`: `[channels, side, side]`
/// - `out`: `[channels, out_side, out_side]`, `out_side = (side + 2 * padding - kernel) / stride + 1`
pub(crate) fn max_pool2d<T: Copy + PartialOrd>(
    x: &[T],
    channels: usize,
    side: usize,
    (kernel, stride, padding): (usize, usize, usize),
    out: &mut [T],
) {
    let os = (side + 2 * padding - kernel) / stride + 1;
    // The valid taps `a..b` of the window starting at output index `o` on one axis.
    let taps = |o: usize| {
        let start = (o * stride) as isize - padding as isize;
        let a = start.max(0) as usize;
        let b = ((start + kernel as isize) as usize).min(side);
        (a, b)
    };
    for c in 0..channels {
        let plane = &x[c * side * side..(c + 1) * side * side];
        let dst = &mut out[c * os * os..(c + 1) * os * os];
        for oy in 0..os {
            let (ya, yb) = taps(oy);
            for ox in 0..os {
                let (xa, xb) = taps(ox);
                // The first tap inside, then the larger ones (f32 and the q8 path's u8 alike).
                let mut m = plane[ya * side + xa];
                for row in plane[ya * side..yb * side].chunks_exact(side) {
                    for &v in &row[xa..xb] {
                        if v > m {
                            m = v;
                        }
                    }
                }
                dst[oy * os + ox] = m;
            }
        }
    }
}

/// `out[c] = mean` of plane `c` (sum in order, then one division, as the conv context
/// encoder's pooling does).
///
/// # Shapes
///
/// - `x`: `[out.len(), n]` with `n = x.len() / out.len()` positions per plane
/// - `out`: `[channels]`
pub(crate) fn global_avg_pool(x: &[f32], out: &mut [f32]) {
    let n = x.len() / out.len().max(1);
    for (v, plane) in out.iter_mut().zip(x.chunks_exact(n.max(1))) {
        *v = plane.iter().sum::<f32>() / n as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_pool_with_padding_takes_the_max_over_the_taps_inside() {
        // One 4x4 plane 0..16 (row-major), 3x3 windows, stride 2, padding 1: outputs 2x2.
        // Window (0,0) covers rows -1..2, cols -1..2 -> inside rows 0..2, cols 0..2: max 5.
        // (0,1): rows 0..2, cols 1..4: max 7. (1,0): rows 1..4, cols 0..2: max 13. (1,1): 15.
        // A negative plane checks that padding is no zero tap: -(0..16) gives -0, -1, -4, -5 (the
        // top-left taps inside each window), where zero padding would give 0 everywhere.
        let x: [f32; 16] = core::array::from_fn(|i| i as f32);
        let mut out = [0.0; 4];
        max_pool2d(&x, 1, 4, (3, 2, 1), &mut out);
        assert_eq!(out, [5.0, 7.0, 13.0, 15.0]);
        let neg: [f32; 16] = core::array::from_fn(|i| -(i as f32));
        max_pool2d(&neg, 1, 4, (3, 2, 1), &mut out);
        assert_eq!(out, [-0.0, -1.0, -4.0, -5.0]);
        // The same on u8 planes (the q8 path).
        let x: [u8; 16] = core::array::from_fn(|i| 200 - 3 * i as u8);
        let mut out = [0u8; 4];
        max_pool2d(&x, 1, 4, (3, 2, 1), &mut out);
        assert_eq!(out, [200, 197, 188, 185]);
    }

    #[test]
    fn global_average_pool_is_the_mean_of_each_plane() {
        // Planes [1, 2, 3, 6] and [-4, 0, 0, 0]: means 3 and -1.
        let mut out = [0.0; 2];
        global_avg_pool(&[1.0, 2.0, 3.0, 6.0, -4.0, 0.0, 0.0, 0.0], &mut out);
        assert_eq!(out, [3.0, -1.0]);
    }
}
