//! A task's scene as PNG, with the 33x22 grid drawn faintly, the target cell outlined and, where
//! given, a scanpath: numbered fixations, saccade arrows, and the step that met the target
//! highlighted. [`render`] gives the picture as an RGB image; the `render` subcommand writes it as PNG.
//!
//! What the picture shows (1200x800, the scene's own size):
//!
//! - the grid: 1-pixel lines, darkening bright parts of the scene and lightening dark ones;
//! - the target cell: a magenta ([`TARGET_COLOUR`]) outline between black edges;
//! - the start cell: a cyan disc marked `S`;
//! - each later fixation: a gold disc with its step number (the gaze cell after that saccade).
//!   A cell fixated more than once carries all its steps (`3,7`; `2,3..9` for many);
//! - each saccade: an arrow from cell centre to cell centre, its head halfway;
//! - the saccade that met the target, and the fixation it ended on, in magenta (the fixation
//!   with a white halo);
//! - a caption: task, target cell, and how the scanpath ended.
//!
//! Numbers and captions use an embedded 5x7 bitmap font, so no font file is needed.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use cawm_core::assets::{TaskSpec, load_scene};
use cawm_core::env::{
    Action, Cell, GRID_COLS, GRID_ROWS, MAX_STEPS, SCENE_HEIGHT, SCENE_WIDTH, Status,
};
use image::RgbImage;

use crate::Error;
use crate::input::Scanpath;
use crate::replay::{Replay, play};

/// The target outline, and the saccade and fixation that met the target.
pub const TARGET_COLOUR: [u8; 3] = [255, 0, 200];
/// The start fixation.
pub const START_COLOUR: [u8; 3] = [0, 200, 255];
/// The other fixations.
pub const FIXATION_COLOUR: [u8; 3] = [255, 210, 0];
/// Saccade arrows (those that did not meet the target).
pub const ARROW_COLOUR: [u8; 3] = [255, 255, 255];

const BLACK: [u8; 3] = [0, 0, 0];
const WHITE: [u8; 3] = [255, 255, 255];
/// Radius of a fixation disc, in pixels (a cell is about 36 pixels wide).
const DISC_RADIUS: f32 = 12.0;
/// Scale of the 5x7 font in fixation labels and captions (10x14-pixel glyphs).
const TEXT_SCALE: i32 = 2;

/// What [`draw`] puts over a scene.
#[derive(Clone, Debug)]
pub struct Figure<'a> {
    /// The target cell, outlined.
    pub target: Cell,
    /// The replayed scanpath, if any.
    pub replay: Option<&'a Replay>,
    /// Caption lines, drawn in a box in the corner that hides the fewest fixations and not the
    /// target. Upper-cased; characters outside the font show as `?`.
    pub caption: Vec<String>,
}

/// Draw the grid, the target, the scanpath and the caption over a 1200x800 scene, in place.
pub fn draw(scene: &mut RgbImage, figure: &Figure<'_>) {
    let mut c = Canvas(scene);
    c.grid();
    if !figure.caption.is_empty() {
        let cells: Vec<Cell> = figure
            .replay
            .map_or(Vec::new(), |r| r.steps.iter().map(|s| s.cell).collect());
        c.caption(&figure.caption, figure.target, &cells);
    }
    let (x0, y0, x1, y1) = cell_rect(figure.target);
    c.outline(x0, y0, x1, y1, 4, BLACK);
    c.outline(x0, y0, x1, y1, 2, TARGET_COLOUR);
    if let Some(r) = figure.replay {
        c.scanpath(r);
    }
}

/// A cell's square in whole pixels: `(x0, y0, x1, y1)`, its borders rounded.
fn cell_rect(cell: Cell) -> (i32, i32, i32, i32) {
    let x = |col: u8| (col as f32 * SCENE_WIDTH as f32 / GRID_COLS as f32).round() as i32;
    let y = |row: u8| (row as f32 * SCENE_HEIGHT as f32 / GRID_ROWS as f32).round() as i32;
    (
        x(cell.col()),
        y(cell.row()),
        x(cell.col() + 1),
        y(cell.row() + 1),
    )
}

/// One marker per fixated cell.
struct Mark {
    cell: Cell,
    steps: Vec<u8>,
    hit: bool,
}

impl Mark {
    fn label(&self) -> String {
        let name = |s: &u8| {
            if *s == 0 {
                "S".to_owned()
            } else {
                s.to_string()
            }
        };
        let names: Vec<String> = self.steps.iter().map(name).collect();
        match names.as_slice() {
            [a, b, _, _, .., z] => format!("{a},{b}..{z}"),
            all => all.join(","),
        }
    }
}

/// `(x, y)` in pixels, continuous: pixel `i` spans `[i, i + 1)`.
type Pt = (f32, f32);

fn centre(cell: Cell) -> Pt {
    cell.centre_px()
}

fn distance_to_segment(p: Pt, a: Pt, b: Pt) -> f32 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (qx, qy) = (a.0 + t * dx - p.0, a.1 + t * dy - p.1);
    (qx * qx + qy * qy).sqrt()
}

/// Drawing on the scene: shapes are shaded by their coverage of each pixel (anti-aliased).
struct Canvas<'a>(&'a mut RgbImage);

impl Canvas<'_> {
    fn blend(&mut self, x: i32, y: i32, colour: [u8; 3], alpha: f32) {
        let (w, h) = self.0.dimensions();
        if x < 0 || y < 0 || x >= w as i32 || y >= h as i32 || alpha <= 0.0 {
            return;
        }
        let a = alpha.min(1.0);
        let p = self.0.get_pixel_mut(x as u32, y as u32);
        for (v, c) in p.0.iter_mut().zip(colour) {
            *v = (*v as f32 * (1.0 - a) + c as f32 * a).round() as u8;
        }
    }

    /// Paint `colour` with alpha `coverage(x, y)` (at pixel centres) over the box `[lo, hi]`.
    fn shade(&mut self, lo: Pt, hi: Pt, colour: [u8; 3], coverage: impl Fn(Pt) -> f32) {
        for y in lo.1.floor() as i32..=hi.1.ceil() as i32 {
            for x in lo.0.floor() as i32..=hi.0.ceil() as i32 {
                let a = coverage((x as f32 + 0.5, y as f32 + 0.5)).clamp(0.0, 1.0);
                self.blend(x, y, colour, a);
            }
        }
    }

    /// A stroke of round ends: every point within `radius` of the segment `a`-`b`.
    fn capsule(&mut self, a: Pt, b: Pt, radius: f32, colour: [u8; 3]) {
        let m = radius + 1.0;
        let lo = (a.0.min(b.0) - m, a.1.min(b.1) - m);
        let hi = (a.0.max(b.0) + m, a.1.max(b.1) + m);
        self.shade(lo, hi, colour, |p| {
            radius + 0.5 - distance_to_segment(p, a, b)
        });
    }

    /// A filled triangle, grown by `grow` pixels on every side.
    fn triangle(&mut self, v: [Pt; 3], grow: f32, colour: [u8; 3]) {
        let cross = |o: Pt, a: Pt, b: Pt| (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0);
        let sign = cross(v[0], v[1], v[2]).signum();
        let m = grow + 1.0;
        let lo = (
            v.iter().map(|p| p.0).fold(f32::MAX, f32::min) - m,
            v.iter().map(|p| p.1).fold(f32::MAX, f32::min) - m,
        );
        let hi = (
            v.iter().map(|p| p.0).fold(f32::MIN, f32::max) + m,
            v.iter().map(|p| p.1).fold(f32::MIN, f32::max) + m,
        );
        self.shade(lo, hi, colour, |p| {
            // Signed distance to each edge's line, positive inside; the least decides.
            let inside = (0..3)
                .map(|i| {
                    let (a, b) = (v[i], v[(i + 1) % 3]);
                    let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt().max(1e-6);
                    sign * cross(a, b, p) / len
                })
                .fold(f32::MAX, f32::min);
            inside + grow + 0.5
        });
    }

    /// Fill the half-open box `[x0, x1) x [y0, y1)`.
    fn rect(&mut self, x0: i32, y0: i32, x1: i32, y1: i32, colour: [u8; 3], alpha: f32) {
        for y in y0..y1 {
            for x in x0..x1 {
                self.blend(x, y, colour, alpha);
            }
        }
    }

    /// A band `2 * half` pixels wide centred on the border of the box `(x0, y0)-(x1, y1)`.
    fn outline(&mut self, x0: i32, y0: i32, x1: i32, y1: i32, half: i32, colour: [u8; 3]) {
        let (l, r, t, b) = (x0 - half, x1 + half, y0 - half, y1 + half);
        self.rect(l, t, r, y0 + half, colour, 1.0);
        self.rect(l, y1 - half, r, b, colour, 1.0);
        self.rect(l, t, x0 + half, b, colour, 1.0);
        self.rect(x1 - half, t, r, b, colour, 1.0);
    }

    /// The grid's cell borders, 1 pixel, towards black on bright pixels and white on dark ones.
    fn grid(&mut self) {
        let (w, h) = (SCENE_WIDTH as i32, SCENE_HEIGHT as i32);
        for col in 1..GRID_COLS as i32 {
            let x = col * w / GRID_COLS as i32;
            (0..h).for_each(|y| self.faint(x, y));
        }
        for row in 1..GRID_ROWS as i32 {
            let y = row * h / GRID_ROWS as i32;
            (0..w).for_each(|x| self.faint(x, y));
        }
    }

    /// Move one pixel 30% towards black when it is bright, towards white when it is dark.
    fn faint(&mut self, x: i32, y: i32) {
        if let Some(p) = self.0.get_pixel_checked(x as u32, y as u32) {
            let [r, g, b] = p.0;
            let luma = 0.299 * r as f32 + 0.587 * g as f32 + 0.114 * b as f32;
            let ink = if luma > 140.0 { BLACK } else { WHITE };
            self.blend(x, y, ink, 0.3);
        }
    }

    /// Text in the 5x7 font at `TEXT_SCALE`, top-left corner at `(x, y)`.
    fn text(&mut self, x: i32, y: i32, text: &str, colour: [u8; 3]) {
        let s = TEXT_SCALE;
        for (i, ch) in text.chars().enumerate() {
            let rows = glyph(ch);
            let gx = x + i as i32 * 6 * s;
            for (j, bits) in rows.iter().enumerate() {
                for k in 0..5 {
                    if bits & (0b10000 >> k) != 0 {
                        let (px, py) = (gx + k * s, y + j as i32 * s);
                        self.rect(px, py, px + s, py + s, colour, 1.0);
                    }
                }
            }
        }
    }

    /// The caption box, in the corner where it hides the fewest fixations and never the target
    /// if it can help it (top left first, on ties).
    fn caption(&mut self, lines: &[String], target: Cell, cells: &[Cell]) {
        let (pad, line_h, margin) = (8, 9 * TEXT_SCALE, 8);
        let width = lines.iter().map(|l| text_width(l)).max().unwrap_or(0) + 2 * pad;
        let height = lines.len() as i32 * line_h - 2 * TEXT_SCALE + 2 * pad;
        let (right, bottom) = (
            SCENE_WIDTH as i32 - margin - width,
            SCENE_HEIGHT as i32 - margin - height,
        );
        let hidden = |(x, y): (i32, i32)| {
            let near = |cell: &Cell, reach: f32| {
                let (cx, cy) = cell.centre_px();
                cx + reach > x as f32
                    && cx - reach < (x + width) as f32
                    && cy + reach > y as f32
                    && cy - reach < (y + height) as f32
            };
            let fixations = cells.iter().filter(|c| near(c, DISC_RADIUS + 6.0)).count();
            fixations + if near(&target, 24.0) { 1000 } else { 0 }
        };
        let corners = [
            (margin, margin),
            (margin, bottom),
            (right, margin),
            (right, bottom),
        ];
        let (x, y) = corners
            .into_iter()
            .min_by_key(|&corner| hidden(corner))
            .unwrap_or((margin, margin));
        self.rect(x, y, x + width, y + height, BLACK, 0.6);
        for (i, line) in lines.iter().enumerate() {
            let upper = line.to_uppercase();
            self.text(x + pad, y + pad + i as i32 * line_h, &upper, WHITE);
        }
    }

    fn arrow(&mut self, from: Cell, to: Cell, colour: [u8; 3]) {
        let (p, q) = (centre(from), centre(to));
        let (dx, dy) = (q.0 - p.0, q.1 - p.1);
        let len = (dx * dx + dy * dy).sqrt();
        if len == 0.0 {
            return;
        }
        let (ux, uy) = (dx / len, dy / len);
        // The head sits halfway between the discs, pointing along the saccade.
        let (head_len, head_half) = (12.0, 6.0);
        let mid = ((p.0 + q.0) / 2.0, (p.1 + q.1) / 2.0);
        let tip = (mid.0 + ux * head_len / 2.0, mid.1 + uy * head_len / 2.0);
        let base = (mid.0 - ux * head_len / 2.0, mid.1 - uy * head_len / 2.0);
        let head = [
            tip,
            (base.0 - uy * head_half, base.1 + ux * head_half),
            (base.0 + uy * head_half, base.1 - ux * head_half),
        ];
        self.capsule(p, q, 3.0, BLACK);
        self.triangle(head, 1.5, BLACK);
        self.capsule(p, q, 1.5, colour);
        self.triangle(head, 0.0, colour);
    }

    fn mark(&mut self, mark: &Mark) {
        let label = mark.label();
        let (fill, ink) = if mark.hit {
            (TARGET_COLOUR, WHITE)
        } else if mark.steps.first() == Some(&0) {
            (START_COLOUR, BLACK)
        } else {
            (FIXATION_COLOUR, BLACK)
        };
        let (cx, cy) = centre(mark.cell);
        // A label wider than the disc stretches it into a pill.
        let half = (text_width(&label) as f32 / 2.0 - DISC_RADIUS + 4.0).max(0.0);
        // ... kept inside the picture (a disc always fits: a cell centre is 18 px in).
        let reach = half + DISC_RADIUS + 2.0;
        let cx = if cx < reach {
            reach
        } else {
            cx.min(SCENE_WIDTH as f32 - reach)
        };
        let (a, b) = ((cx - half, cy), (cx + half, cy));
        if mark.hit {
            // A halo that stands out from the target's outline, which the fixation often sits in.
            self.capsule(a, b, DISC_RADIUS + 7.0, BLACK);
            self.capsule(a, b, DISC_RADIUS + 5.0, WHITE);
        }
        self.capsule(a, b, DISC_RADIUS + 2.0, BLACK);
        self.capsule(a, b, DISC_RADIUS, fill);
        let x = (cx - text_width(&label) as f32 / 2.0).round() as i32;
        let y = (cy - 7.0 * TEXT_SCALE as f32 / 2.0).round() as i32;
        self.text(x, y, &label, ink);
    }

    fn scanpath(&mut self, replay: &Replay) {
        let steps = &replay.steps;
        let mut marks: Vec<Mark> = Vec::new();
        for s in steps {
            match marks.iter_mut().find(|m| m.cell == s.cell) {
                Some(m) => {
                    m.steps.push(s.step);
                    m.hit |= s.terminated;
                }
                None => marks.push(Mark {
                    cell: s.cell,
                    steps: vec![s.step],
                    hit: s.terminated,
                }),
            }
        }
        // Saccades in order, the one that met the target last (on top); then the markers.
        let mut hit = None;
        for w in steps.windows(2) {
            if w[1].terminated {
                hit = Some((w[0].cell, w[1].cell));
            } else {
                self.arrow(w[0].cell, w[1].cell, ARROW_COLOUR);
            }
        }
        if let Some((from, to)) = hit {
            self.arrow(from, to, TARGET_COLOUR);
        }
        marks.sort_by_key(|m| m.hit);
        for m in &marks {
            self.mark(m);
        }
    }
}

fn text_width(text: &str) -> i32 {
    (text.chars().count() as i32 * 6 - 1).max(0) * TEXT_SCALE
}

/// The 5x7 glyph of `ch` (upper case, digits, a little punctuation), 5 bits per row, most
/// significant bit on the left; `?` for anything else.
fn glyph(ch: char) -> [u8; 7] {
    let ch = ch.to_ascii_uppercase();
    FONT.iter()
        .find(|(c, _)| *c == ch)
        .or_else(|| FONT.iter().find(|(c, _)| *c == '?'))
        .map_or([0; 7], |(_, g)| *g)
}

#[rustfmt::skip]
const FONT: &[(char, [u8; 7])] = &[
    (' ', [0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b00000]),
    ('0', [0b01110, 0b10001, 0b10011, 0b10101, 0b11001, 0b10001, 0b01110]),
    ('1', [0b00100, 0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110]),
    ('2', [0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0b01000, 0b11111]),
    ('3', [0b11111, 0b00010, 0b00100, 0b00010, 0b00001, 0b10001, 0b01110]),
    ('4', [0b00010, 0b00110, 0b01010, 0b10010, 0b11111, 0b00010, 0b00010]),
    ('5', [0b11111, 0b10000, 0b11110, 0b00001, 0b00001, 0b10001, 0b01110]),
    ('6', [0b00110, 0b01000, 0b10000, 0b11110, 0b10001, 0b10001, 0b01110]),
    ('7', [0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b01000, 0b01000]),
    ('8', [0b01110, 0b10001, 0b10001, 0b01110, 0b10001, 0b10001, 0b01110]),
    ('9', [0b01110, 0b10001, 0b10001, 0b01111, 0b00001, 0b00010, 0b01100]),
    ('A', [0b01110, 0b10001, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001]),
    ('B', [0b11110, 0b10001, 0b10001, 0b11110, 0b10001, 0b10001, 0b11110]),
    ('C', [0b01110, 0b10001, 0b10000, 0b10000, 0b10000, 0b10001, 0b01110]),
    ('D', [0b11100, 0b10010, 0b10001, 0b10001, 0b10001, 0b10010, 0b11100]),
    ('E', [0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b11111]),
    ('F', [0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b10000]),
    ('G', [0b01110, 0b10001, 0b10000, 0b10111, 0b10001, 0b10001, 0b01111]),
    ('H', [0b10001, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001]),
    ('I', [0b01110, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110]),
    ('J', [0b00111, 0b00010, 0b00010, 0b00010, 0b00010, 0b10010, 0b01100]),
    ('K', [0b10001, 0b10010, 0b10100, 0b11000, 0b10100, 0b10010, 0b10001]),
    ('L', [0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b11111]),
    ('M', [0b10001, 0b11011, 0b10101, 0b10101, 0b10001, 0b10001, 0b10001]),
    ('N', [0b10001, 0b10001, 0b11001, 0b10101, 0b10011, 0b10001, 0b10001]),
    ('O', [0b01110, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110]),
    ('P', [0b11110, 0b10001, 0b10001, 0b11110, 0b10000, 0b10000, 0b10000]),
    ('Q', [0b01110, 0b10001, 0b10001, 0b10001, 0b10101, 0b10010, 0b01101]),
    ('R', [0b11110, 0b10001, 0b10001, 0b11110, 0b10100, 0b10010, 0b10001]),
    ('S', [0b01111, 0b10000, 0b10000, 0b01110, 0b00001, 0b00001, 0b11110]),
    ('T', [0b11111, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100]),
    ('U', [0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110]),
    ('V', [0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01010, 0b00100]),
    ('W', [0b10001, 0b10001, 0b10001, 0b10101, 0b10101, 0b10101, 0b01010]),
    ('X', [0b10001, 0b10001, 0b01010, 0b00100, 0b01010, 0b10001, 0b10001]),
    ('Y', [0b10001, 0b10001, 0b10001, 0b01010, 0b00100, 0b00100, 0b00100]),
    ('Z', [0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0b11111]),
    ('(', [0b00010, 0b00100, 0b01000, 0b01000, 0b01000, 0b00100, 0b00010]),
    (')', [0b01000, 0b00100, 0b00010, 0b00010, 0b00010, 0b00100, 0b01000]),
    (',', [0b00000, 0b00000, 0b00000, 0b00000, 0b01100, 0b00100, 0b01000]),
    ('.', [0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b01100, 0b01100]),
    (':', [0b00000, 0b01100, 0b01100, 0b00000, 0b01100, 0b01100, 0b00000]),
    (';', [0b00000, 0b01100, 0b01100, 0b00000, 0b01100, 0b00100, 0b01000]),
    ('-', [0b00000, 0b00000, 0b00000, 0b11111, 0b00000, 0b00000, 0b00000]),
    ('+', [0b00000, 0b00100, 0b00100, 0b11111, 0b00100, 0b00100, 0b00000]),
    ('=', [0b00000, 0b00000, 0b11111, 0b00000, 0b11111, 0b00000, 0b00000]),
    ('/', [0b00000, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0b00000]),
    ('_', [0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b00000, 0b11111]),
    ('#', [0b01010, 0b01010, 0b11111, 0b01010, 0b11111, 0b01010, 0b01010]),
    ('\'', [0b01100, 0b00100, 0b01000, 0b00000, 0b00000, 0b00000, 0b00000]),
    ('"', [0b01010, 0b01010, 0b01010, 0b00000, 0b00000, 0b00000, 0b00000]),
    ('?', [0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0b00000, 0b00100]),
];

/// Task `task` of `tasks` drawn as `render` draws it: its scene (read from the manifest's scene
/// file), the grid, the target and, where given, the scanpath `(start, actions)` so far with its
/// caption. For a Gymnasium `render_mode="rgb_array"`: `RgbImage::into_raw` is the 800x1200x3
/// array, row-major.
///
/// ```no_run
/// use cawm_core::env::{Action, Cell};
/// let tasks = cawm_core::assets::read_manifest("assets/tasks.toml".as_ref())?;
/// let right4 = Action::from_offset(4, 0)?;
/// let img = cawm_scanpath::render(&tasks, 0, Some((Cell::new(7, 13)?, &[right4][..])))?;
/// assert_eq!(img.dimensions(), (1200, 800));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn render(
    tasks: &[TaskSpec],
    task: usize,
    scanpath: Option<(Cell, &[Action])>,
) -> Result<RgbImage, Error> {
    let spec = tasks.get(task).ok_or(Error::Task {
        task,
        tasks: tasks.len(),
    })?;
    let mut img = scene_image(load_scene(&spec.scene)?);
    let path = scanpath.map(|(start, actions)| Scanpath {
        line: 0,
        task,
        start,
        actions: actions.to_vec(),
    });
    let replayed = path
        .as_ref()
        .map(|s| play(s.start, spec.target, &s.actions));
    draw_task(&mut img, task, spec, path.as_ref().zip(replayed.as_ref()));
    Ok(img)
}

/// A scene's pixels as an image to draw on; [`load_scene`] gives 1200x800 RGB or an error.
fn scene_image(pixels: Vec<u8>) -> RgbImage {
    RgbImage::from_raw(SCENE_WIDTH as u32, SCENE_HEIGHT as u32, pixels)
        .expect("a scene is 1200x800 RGB")
}

/// Draw task `task` (`spec`) over its scene `img` in place: the grid, the target, the caption and,
/// where given, the scanpath with its replay. A Gymnasium env that holds the scenes draws on a
/// copy of one with this, instead of decoding the scene file on every frame.
pub fn draw_task(
    img: &mut RgbImage,
    task: usize,
    spec: &TaskSpec,
    scanpath: Option<(&Scanpath, &Replay)>,
) {
    let target = spec.target;
    let mut caption = vec![format!(
        "task {task}: {}   target ({},{})",
        spec.name,
        target.col(),
        target.row()
    )];
    if let Some((s, r)) = scanpath {
        caption.push(describe(s, r));
    }
    draw(
        img,
        &Figure {
            target,
            replay: scanpath.map(|(_, r)| r),
            caption,
        },
    );
}

/// Write `img` as PNG to `path` atomically: to a temporary name beside it, then renamed.
pub fn write_png(img: &RgbImage, path: &Path) -> Result<(), Error> {
    let fail = |message: String| Error::Write {
        path: path.to_path_buf(),
        message,
    };
    let name = path
        .file_name()
        .ok_or_else(|| fail("not a file name".into()))?;
    let tmp = path.with_file_name(format!(
        ".{}.{}.tmp",
        name.to_string_lossy(),
        std::process::id()
    ));
    let written = (|| -> Result<(), String> {
        let file = File::create(&tmp).map_err(|e| e.to_string())?;
        let mut w = BufWriter::new(file);
        img.write_with_encoder(image::codecs::png::PngEncoder::new(&mut w))
            .map_err(|e| e.to_string())?;
        let file = w.into_inner().map_err(|e| e.error().to_string())?;
        file.sync_all().map_err(|e| e.to_string())?;
        std::fs::rename(&tmp, path).map_err(|e| e.to_string())
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written.map_err(fail)
}

/// The caption line of a replayed scanpath: where it stands and how it ended.
fn describe(s: &Scanpath, r: &Replay) -> String {
    let source = if s.line > 0 {
        format!("line {}", s.line)
    } else {
        "scanpath".to_owned()
    };
    let taken = r.steps.len() - 1;
    let outcome = match r.status {
        Status::Terminated => format!("target met at step {taken}"),
        Status::Truncated => format!("target not met in {MAX_STEPS} steps"),
        Status::Running => format!(
            "{taken} step{}, target not met",
            if taken == 1 { "" } else { "s" }
        ),
    };
    let ignored = match r.unplayed {
        0 => String::new(),
        n => format!(" ({n} more ignored)"),
    };
    format!("{source}: {outcome}{ignored}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use cawm_core::env::Action;
    use image::Rgb;

    fn c(col: i32, row: i32) -> Cell {
        Cell::new(col, row).unwrap()
    }

    /// A mid-grey scene, so that every drawn pixel shows.
    fn grey() -> RgbImage {
        RgbImage::from_pixel(
            SCENE_WIDTH as u32,
            SCENE_HEIGHT as u32,
            Rgb([128, 128, 128]),
        )
    }

    fn px(img: &RgbImage, x: i32, y: i32) -> [u8; 3] {
        img.get_pixel(x as u32, y as u32).0
    }

    #[test]
    fn target_outline_is_drawn_on_the_cell_border() {
        let mut img = grey();
        let t = c(15, 13);
        draw(
            &mut img,
            &Figure {
                target: t,
                replay: None,
                caption: vec![],
            },
        );
        let (x0, y0, x1, y1) = cell_rect(t);
        assert_eq!((x0, y0, x1, y1), (545, 473, 582, 509));
        let mid_y = (y0 + y1) / 2;
        assert_eq!(px(&img, x0, mid_y), TARGET_COLOUR);
        assert_eq!(px(&img, x1 - 1, mid_y), TARGET_COLOUR);
        assert_eq!(px(&img, (x0 + x1) / 2, y0), TARGET_COLOUR);
        assert_eq!(px(&img, x0 - 3, mid_y), BLACK, "black edge outside");
        assert_eq!(px(&img, x0 + 3, mid_y), BLACK, "black edge inside");
        // The cell's inside is the scene (with the faint grid nowhere near its middle).
        assert_eq!(px(&img, (x0 + x1) / 2, mid_y), [128, 128, 128]);
    }

    #[test]
    fn grid_lines_are_faint_and_fall_on_cell_borders() {
        let mut img = grey();
        Canvas(&mut img).grid();
        // Column 1's left border: x = 1200 / 33 = 36.4 -> pixel 36; mid-grey lightens by 30%.
        assert_eq!(px(&img, 36, 10), [166, 166, 166]);
        assert_eq!(px(&img, 35, 10), [128, 128, 128]);
        assert_eq!(px(&img, 10, 36), [166, 166, 166]);
        let bright = &mut RgbImage::from_pixel(1200, 800, Rgb([200, 200, 200]));
        Canvas(bright).grid();
        assert_eq!(px(bright, 36, 10), [140, 140, 140], "bright pixels darken");
    }

    #[test]
    fn scanpath_marks_start_fixations_and_the_hit() {
        let mut img = grey();
        let right4 = Action::from_offset(4, 0).unwrap();
        let r = play(c(7, 13), c(15, 13), &[right4, right4]);
        draw(
            &mut img,
            &Figure {
                target: c(15, 13),
                replay: Some(&r),
                caption: vec![],
            },
        );
        // Discs: just inside the radius, left of the label (labels sit in the middle).
        let at = |cell: Cell| {
            let (x, y) = cell.centre_px();
            px(&img, (x - DISC_RADIUS + 2.0) as i32, y as i32)
        };
        assert_eq!(at(c(7, 13)), START_COLOUR);
        assert_eq!(at(c(11, 13)), FIXATION_COLOUR);
        assert_eq!(at(c(15, 13)), TARGET_COLOUR);
        // The first saccade's arrow, a quarter of the way: white core.
        let (a, b) = (c(7, 13).centre_px(), c(11, 13).centre_px());
        assert_eq!(
            px(&img, ((3.0 * a.0 + b.0) / 4.0) as i32, a.1 as i32),
            ARROW_COLOUR
        );
        // The saccade that met the target is magenta.
        let (a, b) = (c(11, 13).centre_px(), c(15, 13).centre_px());
        assert_eq!(
            px(&img, ((3.0 * a.0 + b.0) / 4.0) as i32, a.1 as i32),
            TARGET_COLOUR
        );
    }

    #[test]
    fn revisited_cells_share_one_label() {
        let m = |steps: &[u8]| Mark {
            cell: c(0, 0),
            steps: steps.to_vec(),
            hit: false,
        };
        assert_eq!(m(&[0]).label(), "S");
        assert_eq!(m(&[0, 3]).label(), "S,3");
        assert_eq!(m(&[2, 5, 9]).label(), "2,5,9");
        assert_eq!(m(&[2, 3, 4, 5, 6]).label(), "2,3..6");
    }

    #[test]
    fn every_glyph_is_five_bits_wide_and_unknown_characters_show_as_a_question_mark() {
        for (ch, rows) in FONT {
            assert!(rows.iter().all(|r| *r < 32), "{ch:?}");
        }
        assert_eq!(glyph('a'), glyph('A'));
        assert_eq!(glyph('é'), glyph('?'));
        assert_eq!(text_width("25"), 22);
    }

    #[test]
    fn captions_describe_how_the_scanpath_ended() {
        let s = |line| Scanpath {
            line,
            task: 0,
            start: c(0, 0),
            actions: vec![],
        };
        let right4 = Action::from_offset(4, 0).unwrap();
        let r = play(c(7, 13), c(15, 13), &[right4; 3]);
        assert_eq!(
            describe(&s(4), &r),
            "line 4: target met at step 2 (1 more ignored)"
        );
        let r = play(c(0, 0), c(20, 20), &[Action::STAY; 25]);
        assert_eq!(describe(&s(0), &r), "scanpath: target not met in 25 steps");
        let r = play(c(0, 0), c(20, 20), &[Action::STAY]);
        assert_eq!(describe(&s(2), &r), "line 2: 1 step, target not met");
    }

    #[test]
    fn png_is_written_atomically_and_bad_paths_are_errors() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("x.png");
        let img = grey();
        write_png(&img, &out).unwrap();
        let back = image::open(&out).unwrap().into_rgb8();
        assert_eq!(back, img);
        let names: Vec<_> = std::fs::read_dir(d.path()).unwrap().collect();
        assert_eq!(names.len(), 1, "no temporary file left behind");
        let e = write_png(&img, &d.path().join("missing/x.png")).unwrap_err();
        assert!(e.to_string().contains("missing/x.png: cannot write"), "{e}");
    }
}
