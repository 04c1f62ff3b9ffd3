//! [`ExportError`]: why an export, inspection or verification could not be done.

use std::path::PathBuf;

use cawm_trainer::train::TrainError;

/// Why a command failed. Every variant names the file (or tensor) and what was wrong.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The run folder, its config or a checkpoint is unusable (the trainer's message).
    #[error(transparent)]
    Train(#[from] TrainError),
    /// A file could not be read, written or parsed.
    #[error("{path}: {reason}")]
    File {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
    /// The trained network does not have the layout the core's architecture describes.
    #[error("tensor {name}: {reason}")]
    Tensor {
        /// The tensor's name in the weight file.
        name: String,
        /// What was wrong.
        reason: String,
    },
    /// A request this tool cannot serve (a variant the core cannot run yet, a bad option).
    #[error("{0}")]
    Usage(String),
}

impl ExportError {
    /// A [`ExportError::File`] error.
    pub fn file(path: impl Into<PathBuf>, reason: impl ToString) -> ExportError {
        ExportError::File {
            path: path.into(),
            reason: reason.to_string(),
        }
    }
}
