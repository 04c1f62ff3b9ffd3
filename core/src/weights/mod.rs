//! Weight files: safetensors read without allocation, checked once against the architecture.
//!
//! # Format (version [`FORMAT_VERSION`])
//!
//! A standard safetensors file: 8 bytes little-endian `N`, `N` bytes of UTF-8 JSON (at most
//! [`MAX_HEADER_LEN`]; trailing spaces allowed), then the data section. The JSON maps each
//! tensor name to `{"dtype", "shape", "data_offsets": [start, end]}` (offsets relative to the data
//! section) and `__metadata__` to string key/values. This core accepts a file when:
//!
//! - `__metadata__` holds every key of [`for_each_metadata`] with exactly its value:
//!   `format_version` (`"1"`), `precision` (`f32` | `f16` | `q8`), `preset`, `variant`, `encoder` (e.g.
//!   `conv:32k8s4p0,64k4s2p0,64k3s1p0`) and the dimensions as decimal strings. Other keys are
//!   ignored.
//! - The tensors are exactly those of [`ModelArch::for_each_tensor`](crate::model::ModelArch)
//!   (decision and training-only ones), each once, with that exact name and shape, and the dtype
//!   of the precision (`F32` everywhere, or `F16` everywhere); for `q8`, exactly those of
//!   [`q8::for_each_q8_tensor`] (the decision path in integers, with its requantization
//!   multipliers: the layout is documented in [`q8`]), each value in its role's range.
//! - Each tensor's `data_offsets` span exactly `elements * dtype size` bytes inside the data
//!   section, no two tensors share a byte (holes and any order are allowed), and every weight is
//!   finite (no NaN, no infinity).
//!
//! Data need not be aligned: tensors are read as little-endian bytes straight from the caller's
//! buffer (`include_bytes!` works), never copied. Every size and offset is checked arithmetic, the
//! JSON scanner does not recurse, and any input gives a [`WeightsError`], never a panic. Lookups
//! rescan the header (a few KiB) and happen at load only; the decision path holds slices.

// `WeightsError` carries names and shapes inline (about 200 bytes, `Copy`, no allocation); it is
// returned once per load, never on the decision path.
#![allow(clippy::result_large_err)]

pub mod efficientnet;
mod error;
pub mod header;
pub mod json;
mod load;
pub(crate) use load::{ConvTensors, ResNetTensors};
pub mod metadata;
pub mod q8;
mod text;

pub use efficientnet::EfficientNetWeights;
pub use error::{Unsupported, WeightsError};
pub use header::{DType, Shape};
pub use json::{JsonError, JsonErrorKind};
pub use load::{Tensor, Weights};
pub use metadata::{FORMAT_VERSION, Precision, for_each_metadata};
pub use text::Text;

/// The longest JSON header accepted (1 MiB; a `paper` file's header is about 10 KiB).
pub const MAX_HEADER_LEN: usize = 1 << 20;
