//! What a weight file can be refused for: a small `Copy` enum naming the tensor or key.

use super::header::{DType, Shape};
use super::json::JsonError;
use super::text::Text;
use crate::model::TensorName;
use core::fmt;

/// A feature a file or architecture asks for that this core does not run yet.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Unsupported {
    /// A `q8` file for an architecture whose integer accumulators could overflow `i32` (no
    /// shipped preset; see `weights::q8`).
    Q8Precision,
    /// A `q8` file of a `cawm` agent with the EfficientNet context encoder: q8 of depthwise
    /// convolutions is not implemented (f32 and f16 run it).
    Q8Depthwise,
}

impl fmt::Display for Unsupported {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Unsupported::Q8Precision => {
                "q8 precision is not supported for this architecture (i32 accumulators could overflow)"
            }
            Unsupported::Q8Depthwise => {
                "q8 of the EfficientNet context encoder is not implemented (its depthwise convolutions); export it as f32 or f16"
            }
        })
    }
}

/// Why a weight file was refused. `Copy`; tensor names travel in a fixed buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightsError {
    /// Fewer than the 8 bytes of the header length.
    Truncated {
        /// Bytes in the file.
        file_len: usize,
    },
    /// The header length points past the end of the file (or above `MAX_HEADER_LEN`).
    HeaderLength {
        /// Header length read from the first 8 bytes.
        header_len: u64,
        /// Bytes in the file.
        file_len: usize,
    },
    /// The header is not UTF-8.
    HeaderUtf8 {
        /// Byte offset in the header of the first invalid byte.
        offset: usize,
    },
    /// The header is not the JSON of a safetensors file.
    Json(JsonError),
    /// A required `__metadata__` key is absent (or there is no `__metadata__`).
    MissingMetadata {
        /// The key.
        key: &'static str,
    },
    /// A `__metadata__` value differs from what the architecture implies.
    Metadata {
        /// The key.
        key: &'static str,
        /// Value in the file (raw, cut to 64 bytes).
        found: Text,
        /// Value expected.
        expected: Text,
    },
    /// The file asks for something this core does not run yet.
    Unsupported(Unsupported),
    /// A tensor the architecture does not have.
    UnexpectedTensor {
        /// Its name (cut to 48 bytes).
        name: TensorName,
    },
    /// A tensor given twice.
    DuplicateTensor {
        /// Its name.
        name: TensorName,
    },
    /// A tensor the architecture needs is absent.
    MissingTensor {
        /// Its name.
        name: TensorName,
    },
    /// A tensor of the wrong element type.
    Dtype {
        /// Its name.
        name: TensorName,
        /// Element type in the file.
        found: DType,
        /// Element type the precision implies.
        expected: DType,
    },
    /// A tensor of the wrong shape.
    Shape {
        /// Its name.
        name: TensorName,
        /// Shape in the file.
        found: Shape,
        /// Shape the architecture implies.
        expected: Shape,
    },
    /// `data_offsets` that do not span `elements * dtype size` bytes (or end before start).
    DataLength {
        /// Its name.
        name: TensorName,
        /// Bytes spanned (`end - start`, 0 when `end < start`).
        bytes: u64,
        /// Bytes its shape and dtype need.
        expected: u64,
    },
    /// Data past the end of the data section.
    OutOfBounds {
        /// Its name.
        name: TensorName,
        /// Start offset in the data section.
        start: u64,
        /// End offset.
        end: u64,
        /// Bytes in the data section.
        data_len: usize,
    },
    /// Two tensors share bytes.
    Overlap {
        /// The later tensor in the header.
        name: TensorName,
        /// The earlier one it overlaps.
        other: TensorName,
    },
    /// A NaN or infinite weight.
    NonFinite {
        /// Its name.
        name: TensorName,
        /// Flat index of the first such element.
        index: usize,
    },
    /// A q8 tensor's value outside the range its role allows (`weights::q8`).
    Q8Value {
        /// Its name.
        name: TensorName,
        /// Flat index of the first such element.
        index: usize,
        /// What is wrong with it.
        what: &'static str,
    },
}

impl From<JsonError> for WeightsError {
    fn from(e: JsonError) -> Self {
        WeightsError::Json(e)
    }
}

impl fmt::Display for WeightsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WeightsError::Truncated { file_len } => write!(
                f,
                "file of {file_len} bytes is shorter than the 8-byte header length"
            ),
            WeightsError::HeaderLength {
                header_len,
                file_len,
            } => write!(
                f,
                "header length {header_len} does not fit a file of {file_len} bytes (limit {} bytes)",
                super::MAX_HEADER_LEN
            ),
            WeightsError::HeaderUtf8 { offset } => {
                write!(f, "header byte {offset}: not UTF-8")
            }
            WeightsError::Json(e) => write!(f, "{e}"),
            WeightsError::MissingMetadata { key } => {
                write!(f, "metadata {key}: missing")
            }
            WeightsError::Metadata {
                key,
                found,
                expected,
            } => write!(f, "metadata {key}: {found:?}, expected {expected:?}"),
            WeightsError::Unsupported(u) => write!(f, "{u}"),
            WeightsError::UnexpectedTensor { name } => {
                write!(f, "tensor {name}: not part of the architecture")
            }
            WeightsError::DuplicateTensor { name } => write!(f, "tensor {name}: given twice"),
            WeightsError::MissingTensor { name } => write!(f, "tensor {name}: missing"),
            WeightsError::Dtype {
                name,
                found,
                expected,
            } => write!(f, "tensor {name}: dtype {found}, expected {expected}"),
            WeightsError::Shape {
                name,
                found,
                expected,
            } => write!(f, "tensor {name}: shape {found}, expected {expected}"),
            WeightsError::DataLength {
                name,
                bytes,
                expected,
            } => write!(
                f,
                "tensor {name}: data_offsets span {bytes} bytes, expected {expected}"
            ),
            WeightsError::OutOfBounds {
                name,
                start,
                end,
                data_len,
            } => write!(
                f,
                "tensor {name}: data [{start}, {end}) past the {data_len}-byte data section"
            ),
            WeightsError::Overlap { name, other } => {
                write!(f, "tensor {name}: data overlaps tensor {other}")
            }
            WeightsError::NonFinite { name, index } => {
                write!(f, "tensor {name}: element {index} is NaN or infinite")
            }
            WeightsError::Q8Value { name, index, what } => {
                write!(f, "tensor {name}: element {index}: {what}")
            }
        }
    }
}

impl core::error::Error for WeightsError {}
