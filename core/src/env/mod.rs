//! Multi-FoE: a gaze moving over a 33x22 grid laid on a 1200x800 natural scene, searching for a
//! hidden target cell (paper Appendix B, DESIGN.md "Multi-FoE, exactly").
//!
//! One concept per module: [`grid`] (cells and geometry), [`action`] (the 81 saccades),
//! [`saccade`] (the exact integer hit test), [`episode`] (25-step budget, terminated vs truncated),
//! [`foveate`] (the 84x84x3 glimpse), [`strips`] (a scene laid out for one-copy glimpses),
//! [`schedule`] (which task each parallel episode gets), [`reference`] (random-policy and
//! known-target baselines) and, with `alloc`, [`vector`] (M episodes stepped in one call).

pub mod action;
pub mod episode;
pub mod error;
pub mod foveate;
pub mod grid;
pub mod reference;
pub mod saccade;
pub mod schedule;
pub mod strips;
#[cfg(feature = "alloc")]
pub mod vector;

pub use action::{ACTION_SIDE, Action, NUM_ACTIONS};
pub use episode::{Episode, MAX_STEPS, Status, Step};
pub use error::EnvError;
pub use foveate::{OBS_CHANNELS, OBS_LEN, OBS_SIZE, Observation, Scene, foveate, hwc_to_chw_f32};
pub use grid::{Cell, GRID_COLS, GRID_ROWS, NUM_CELLS, SCENE_HEIGHT, SCENE_LEN, SCENE_WIDTH};
pub use saccade::saccade_hits;
pub use schedule::{Task, TaskId, draw_round};
pub use strips::{STRIP_LEN, STRIP_ROWS, STRIPS_LEN, Strips};
#[cfg(feature = "alloc")]
pub use vector::{EnvStep, VecEnv};
