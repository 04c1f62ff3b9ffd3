//! # cawm-trainer
//!
//! Training of CaWM agents on Multi-FoE, and the research tools around the environment:
//! [`scanpath`] (recorded scanpaths in, per-step JSON out) and [`render`] (a scene with its grid,
//! target and a scanpath, as PNG). The environment rules themselves live in `cawm-core`.

pub mod render;
pub mod scanpath;
