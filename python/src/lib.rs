//! `multifoe._native`: the Rust half of the `multifoe` Python package (the Python half, in
//! `python/multifoe/`, wraps it in Gymnasium's classes).
//!
//! Everything here calls into `cawm-core`, where the rules, the network and the weight format
//! are written once: [`tasks`] (the shipped or a user's task set), [`slot`] (one episode with
//! its own generator), [`glimpses`] (from the scenes or their strips), [`env`] (the single
//! environment), [`vector`] (the native vector environment), [`agent`] (the core's `Agent` on a
//! weight file). Bad input from Python is validated and raised as `ValueError` / `TypeError`
//! with the core's message ([`error`]).

mod agent;
mod array;
mod env;
mod error;
mod glimpses;
mod slot;
mod tasks;
mod vector;

use pyo3::prelude::*;

/// The module `multifoe._native`.
#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<tasks::Tasks>()?;
    m.add_class::<env::Env>()?;
    m.add_class::<vector::VectorEnv>()?;
    m.add_class::<agent::Agent>()?;
    m.add("NUM_ACTIONS", cawm_core::env::NUM_ACTIONS)?;
    m.add("MAX_STEPS", cawm_core::env::MAX_STEPS)?;
    m.add("GRID_COLS", cawm_core::env::GRID_COLS)?;
    m.add("GRID_ROWS", cawm_core::env::GRID_ROWS)?;
    m.add("OBS_SIZE", cawm_core::env::OBS_SIZE)?;
    Ok(())
}
