//! What an agent can refuse: a workspace too small, an unsupported network, a missing context,
//! an episode start of the wrong kind for the variant.

use crate::model::Variant;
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
    /// An episode start that does not give this variant its context (e.g. `begin_episode` of
    /// an `oracle` agent, which needs the task: `begin_episode_for_task`).
    EpisodeStart {
        /// The agent's variant.
        variant: Variant,
    },
    /// An `oracle` task id past the embedding table.
    TaskOutOfRange {
        /// The task given.
        task: u16,
        /// Rows of `context.oracle.w`.
        rows: usize,
    },
    /// A buffer of the wrong length for an [`efficientnet`](super::efficientnet) call (the
    /// image, the feature or the logits).
    BufferSize {
        /// What the buffer is (`image`, `features`, `logits`).
        what: &'static str,
        /// Length needed.
        needed: usize,
        /// Length given.
        got: usize,
    },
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
            AgentError::EpisodeStart { variant } => write!(
                f,
                "a {variant} agent starts its episodes with {}",
                match variant {
                    Variant::Byol => "begin_episode or begin_episode_without_context",
                    Variant::Cawm => "begin_episode(first observation), which infers the context",
                    Variant::Oracle => "begin_episode_for_task(task): its context is the task's",
                    Variant::Noise => "begin_episode_with_noise(rng): its context is fresh noise",
                }
            ),
            AgentError::TaskOutOfRange { task, rows } => write!(
                f,
                "task {task} is past the oracle's embedding table ({rows} rows)"
            ),
            AgentError::BufferSize { what, needed, got } => {
                write!(f, "{what} of {got} values, expected {needed}")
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
