//! Whether a saccade meets the hidden target, decided with exact integer arithmetic.
//!
//! Coordinates are doubled so that cell centres are odd integers and cell borders even: the
//! centre of `(c, r)` is `(2c + 1, 2r + 1)` and the target's closed square is
//! `[2tc, 2tc + 2] x [2tr, 2tr + 2]`. A segment and a convex set are disjoint iff some axis
//! separates them strictly (the separating-axis theorem); for a segment against an axis-aligned
//! square the axes to try are x, y and the segment's normal. Touching counts as meeting, so only
//! strict separation rejects: an edge or a corner grazed is a hit.

use super::Cell;

/// `true` when the straight segment from the centre of `from` to the centre of `to` meets the
/// closed square of `target` (edges and corners included). A zero-length saccade hits only when
/// it sits on the target.
///
/// ```
/// use cawm_core::env::{Cell, saccade_hits};
/// let c = |col, row| Cell::new(col, row).unwrap();
/// assert!(saccade_hits(c(0, 0), c(4, 0), c(2, 0)));   // straight through
/// assert!(saccade_hits(c(0, 0), c(2, 2), c(1, 0)));   // grazes the corner of (1, 0)
/// assert!(saccade_hits(c(5, 5), c(5, 5), c(5, 5)));   // (0, 0) on the target
/// assert!(!saccade_hits(c(5, 5), c(5, 5), c(6, 5)));
/// ```
pub fn saccade_hits(from: Cell, to: Cell, target: Cell) -> bool {
    let (px, py) = (2 * from.col() as i32 + 1, 2 * from.row() as i32 + 1);
    let (qx, qy) = (2 * to.col() as i32 + 1, 2 * to.row() as i32 + 1);
    let (x0, y0) = (2 * target.col() as i32, 2 * target.row() as i32);
    let (x1, y1) = (x0 + 2, y0 + 2);

    // Axes x and y: the segment's extent against the square's.
    if px.max(qx) < x0 || px.min(qx) > x1 || py.max(qy) < y0 || py.min(qy) > y1 {
        return false;
    }
    // The segment's normal: all four corners strictly on one side of its line means a miss.
    // (A zero-length segment gives all zeros: never separating, the extent test decided.)
    let (dx, dy) = (qx - px, qy - py);
    let side = |x: i32, y: i32| dx * (y - py) - dy * (x - px);
    let s = [side(x0, y0), side(x1, y0), side(x0, y1), side(x1, y1)];
    !(s.iter().all(|&v| v > 0) || s.iter().all(|&v| v < 0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn c(col: i32, row: i32) -> Cell {
        Cell::new(col, row).unwrap()
    }

    #[test]
    fn a_saccade_through_the_target_hits() {
        assert!(saccade_hits(c(3, 3), c(7, 3), c(5, 3)));
        assert!(saccade_hits(c(3, 3), c(7, 7), c(5, 5)));
        assert!(
            saccade_hits(c(3, 3), c(5, 3), c(5, 3)),
            "landing on it counts"
        );
        assert!(
            !saccade_hits(c(3, 3), c(7, 3), c(5, 4)),
            "passing beside it does not"
        );
        assert!(
            !saccade_hits(c(3, 3), c(4, 3), c(5, 3)),
            "stopping short does not"
        );
    }

    #[test]
    fn saccade_grazing_a_corner_hits() {
        // (0,0) -> (2,2) doubled: (1,1) -> (5,5), the diagonal y = x. It passes through the
        // corner (2,2) of cell (1,0) whose square is [2,4]x[0,2]: a touch, so a hit.
        assert!(saccade_hits(c(0, 0), c(2, 2), c(1, 0)));
        assert!(saccade_hits(c(0, 0), c(2, 2), c(0, 1)));
        // Cell (2,0) is [4,6]x[0,2]: the diagonal reaches x = 4 only at y = 4: a miss.
        assert!(!saccade_hits(c(0, 0), c(2, 2), c(2, 0)));
    }

    #[test]
    fn saccade_grazing_an_edge_hits() {
        // (0,0) -> (1,2) doubled: (1,1) -> (3,5), x = 1 + (y - 1) / 2. At y = 2, x = 1.5; at
        // y = 3, x = 2: it touches the left edge x = 2 of cell (1,1) ([2,4]x[2,4]) at (2,3)...
        // and enters it, so a hit. Cell (1,0) ([2,4]x[0,2]): at y <= 2 x <= 1.5 < 2: a miss.
        assert!(saccade_hits(c(0, 0), c(1, 2), c(1, 1)));
        assert!(!saccade_hits(c(0, 0), c(1, 2), c(1, 0)));
        // A knight's move (0,0) -> (2,1): doubled (1,1) -> (5,3), y = 1 + (x - 1) / 2. It crosses
        // row border y = 2 at x = 3, inside column 1: cells (0,0),(1,0),(1,1),(2,1) are met;
        // (0,1) ([0,2]x[2,4]: y <= 1.5 there) and (2,0) ([4,6]x[0,2]: y >= 2.5 there) are not.
        for t in [c(0, 0), c(1, 0), c(1, 1), c(2, 1)] {
            assert!(saccade_hits(c(0, 0), c(2, 1), t), "{t}");
        }
        assert!(!saccade_hits(c(0, 0), c(2, 1), c(0, 1)));
        assert!(!saccade_hits(c(0, 0), c(2, 1), c(2, 0)));
    }

    #[test]
    fn stay_on_the_target_hits_and_elsewhere_misses() {
        for t in Cell::all() {
            assert!(saccade_hits(t, t, t));
        }
        assert!(!saccade_hits(c(4, 4), c(4, 4), c(5, 5)));
    }

    #[test]
    fn every_saccade_from_the_target_hits() {
        let t = c(16, 11);
        for a in crate::env::Action::all() {
            assert!(saccade_hits(t, a.apply(t), t));
        }
    }

    /// Independent reference: the segment meets the closed square iff an endpoint lies in it or
    /// the segment meets one of the four edges (orientation tests with collinear cases).
    fn brute_force(p: (i64, i64), q: (i64, i64), t: (i64, i64)) -> bool {
        let (x0, y0, x1, y1) = (2 * t.0, 2 * t.1, 2 * t.0 + 2, 2 * t.1 + 2);
        let inside = |(x, y): (i64, i64)| x0 <= x && x <= x1 && y0 <= y && y <= y1;
        if inside(p) || inside(q) {
            return true;
        }
        fn orient(a: (i64, i64), b: (i64, i64), c: (i64, i64)) -> i64 {
            ((b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0)).signum()
        }
        fn on_seg(a: (i64, i64), b: (i64, i64), c: (i64, i64)) -> bool {
            c.0 >= a.0.min(b.0) && c.0 <= a.0.max(b.0) && c.1 >= a.1.min(b.1) && c.1 <= a.1.max(b.1)
        }
        let meets = |a, b, c, d| {
            let (o1, o2, o3, o4) = (
                orient(a, b, c),
                orient(a, b, d),
                orient(c, d, a),
                orient(c, d, b),
            );
            (o1 != o2 && o3 != o4)
                || (o1 == 0 && on_seg(a, b, c))
                || (o2 == 0 && on_seg(a, b, d))
                || (o3 == 0 && on_seg(c, d, a))
                || (o4 == 0 && on_seg(c, d, b))
        };
        let corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)];
        (0..4).any(|i| meets(p, q, corners[i], corners[(i + 1) % 4]))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(20_000))]
        #[test]
        fn matches_brute_force_geometry(
            col in 0i32..33, row in 0i32..22, a in 0u32..81, tc in 0i32..33, tr in 0i32..22,
        ) {
            let from = c(col, row);
            let to = crate::env::Action::new(a).unwrap().apply(from);
            let target = c(tc, tr);
            let p = (2 * col as i64 + 1, 2 * row as i64 + 1);
            let q = (2 * to.col() as i64 + 1, 2 * to.row() as i64 + 1);
            prop_assert_eq!(saccade_hits(from, to, target), brute_force(p, q, (tc as i64, tr as i64)));
        }

        // Targets near the gaze, where grazing cases live, sampled densely.
        #[test]
        fn matches_brute_force_near_the_gaze(
            col in 5i32..28, row in 5i32..17, a in 0u32..81, dtc in -5i32..=5, dtr in -5i32..=5,
        ) {
            let from = c(col, row);
            let to = crate::env::Action::new(a).unwrap().apply(from);
            let target = c(col + dtc, row + dtr);
            let p = (2 * col as i64 + 1, 2 * row as i64 + 1);
            let q = (2 * to.col() as i64 + 1, 2 * to.row() as i64 + 1);
            prop_assert_eq!(
                saccade_hits(from, to, target),
                brute_force(p, q, ((col + dtc) as i64, (row + dtr) as i64))
            );
        }
    }
}
