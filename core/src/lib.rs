//! # cawm-core
//!
//! The Multi-FoE environment and the CaWM inference core, `#![no_std]`: [`weights`] reads and
//! checks a safetensors weight file without allocating, [`agent`] runs decisions on it in a
//! caller-owned workspace.
//!
//! Everything here is deterministic and allocation-free on the decision path; the caller owns
//! every buffer. The rules follow `DESIGN.md` ("Multi-FoE, exactly") to the letter, and this crate
//! is the one place they are written: the trainer and the export tool call into it.
//!
//! ```
//! use cawm_core::env::{Action, Cell, Episode};
//!
//! let target = Cell::new(10, 5)?;
//! let mut episode = Episode::new(target, Cell::new(6, 5)?);
//! // Four cells to the right passes straight through the target: rewarded, terminated.
//! let step = episode.step(Action::from_offset(4, 0)?)?;
//! assert_eq!(step.reward, 1.0);
//! assert!(step.terminated && !step.truncated);
//! # Ok::<(), cawm_core::env::EnvError>(())
//! ```
//!
//! Features (additive): `alloc` (owned vectorized environment), `std` (implies `alloc`),
//! `assets` (host-side loading of scenes and the task manifest with `image` and `toml`).
#![no_std]
#![deny(missing_docs)]
#![deny(unsafe_code)]

#[cfg(feature = "alloc")]
extern crate alloc;
#[cfg(feature = "std")]
extern crate std;

pub mod agent;
pub mod env;
#[cfg(feature = "alloc")]
pub mod excerpt;
pub mod model;
pub(crate) mod nn;
#[cfg(feature = "std")]
pub use nn::kernel_path::with_kernel_path;
pub use nn::kernel_path::{
    KernelPath, KernelPathUnavailable, best_kernel_path, kernel_path, set_kernel_path,
};
pub mod rng;
pub mod weights;

#[cfg(feature = "assets")]
pub mod assets;
