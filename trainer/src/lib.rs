//! # cawm-trainer
//!
//! Training of CaWM agents on Multi-FoE ([`train`], [`rollout`]) and the paper's experiment
//! ([`replicate`]). The environment rules live in `cawm-core`; the scanpath tools (replay, render,
//! random scanpaths) in `cawm-scanpath`, which `cawm-train` offers as aliases.

pub mod byol;
pub mod config;
pub mod context;
pub mod device;
pub mod dino;
pub mod evaluate;
pub mod finite;
pub mod gae;
pub mod grad;
pub mod grid;
pub mod heap;
pub mod nn;
pub mod plot;
pub mod ppo;
pub mod probe;
pub mod replicate;
pub mod rollout;
pub mod run;
pub mod shortcut;
pub mod shortcut_replay;
pub mod slurm;
pub mod strict_json;
pub mod train;
