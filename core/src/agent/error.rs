//! What an agent can refuse: a workspace too small, an unsupported network, a missing context.

use crate::weights::Unsupported;
use core::fmt;

/// Why an [`Agent`](super::Agent) call failed. Small and `Copy`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AgentError {
    /// The workspace is shorter than [`workspace_len`](super::workspace_len).
    WorkspaceSize {
        /// f32s needed.
        needed: usize,
        /// f32s given.
        got: usize,
    },
    /// The network needs something this core does not run yet.
    Unsupported(Unsupported),
    /// A context vector of the wrong length.
    ContextSize {
        /// The architecture's `context_dim`.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// A variant with context decided before any context was given for the episode.
    ContextMissing,
}

impl fmt::Display for AgentError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            AgentError::WorkspaceSize { needed, got } => {
                write!(f, "workspace of {got} f32, expected at least {needed}")
            }
            AgentError::Unsupported(u) => write!(f, "{u}"),
            AgentError::ContextSize { expected, got } => {
                write!(f, "context of {got} values, expected {expected}")
            }
            AgentError::ContextMissing => {
                f.write_str("no context given for this episode (variant with context)")
            }
        }
    }
}

impl core::error::Error for AgentError {}

impl From<Unsupported> for AgentError {
    fn from(u: Unsupported) -> Self {
        AgentError::Unsupported(u)
    }
}
