//! # cawm-trainer
//!
//! Training of CaWM agents on Multi-FoE ([`train`], [`rollout`]), and the research tools around the environment:
//! [`scanpath`] (recorded scanpaths in, per-step JSON out) and [`render`] (a scene with its grid,
//! target and a scanpath, as PNG). The environment rules themselves live in `cawm-core`.

pub mod byol;
pub mod config;
pub mod context;
pub mod dino;
pub mod evaluate;
pub mod finite;
pub mod gae;
pub mod grad;
pub mod nn;
pub mod plot;
pub mod ppo;
pub mod probe;
pub mod render;
pub mod replicate;
pub mod rollout;
pub mod run;
pub mod scanpath;
pub mod shortcut;
pub mod strict_json;
pub mod train;
