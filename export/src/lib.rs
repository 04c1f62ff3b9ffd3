//! # cawm-export
//!
//! A trained `cawm-train` agent -> one safetensors file for `cawm-core`, and the checks that the
//! core runs it as burn does.
//!
//! ```text
//! run folder / checkpoint --[trained]--> burn Agent
//!   --[tensors]--> named f32 tensors in the core's layout (names and shapes from
//!                  cawm_core::model::ModelArch::for_each_tensor; BatchNorm folded: [fold])
//!   --[weights]--> f32 | f16 | q8 tensors + the core's metadata --[file]--> safetensors bytes
//! ```
//!
//! - [`weights::encode`] builds the file of a precision and checks that the core's loader
//!   accepts it before anything is written.
//! - [`inspect`] reports what a file holds and whether the core accepts it.
//! - [`record`] records the burn agent's evaluation trajectories (argmax actions, the trainer's
//!   fixed seeded start cells); [`verify`] feeds the same observations through the core and
//!   measures logit error, action agreement and the core's own closed-loop success.
//! - [`calibration`] gives the observations of evaluation rollouts that [`quantize`] (q8)
//!   calibrates on.
//! - [`golden`] writes golden vectors (observations, expected logits and actions) for the
//!   core's tests.
//!
//! Every error names the file and what was wrong ([`ExportError`]).

pub mod calibration;
mod error;
pub mod file;
pub mod fold;
pub mod golden;
pub mod inspect;
pub mod quantize;
pub mod record;
pub mod tensors;
pub mod trained;
pub mod verify;
pub mod weights;

pub use error::ExportError;
pub use tensors::NamedTensor;
pub use trained::Trained;
