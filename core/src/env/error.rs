//! The environment's error type: small, `Copy`, with the offending numbers inside.

use core::fmt;

/// Everything the environment can refuse. Each variant carries the values that were wrong.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EnvError {
    /// A cell outside the 33x22 grid.
    CellOffGrid {
        /// Column given (valid: `0..33`).
        col: i32,
        /// Row given (valid: `0..22`).
        row: i32,
    },
    /// An action index outside `0..81`.
    ActionOutOfRange {
        /// Index given.
        index: u32,
    },
    /// A saccade offset outside the 9x9 neighbourhood (`-4..=4` on each axis).
    OffsetOutOfRange {
        /// Column offset given.
        dx: i32,
        /// Row offset given.
        dy: i32,
    },
    /// A scene buffer that is not 1200x800x3 bytes.
    SceneSize {
        /// Bytes expected (`SCENE_LEN`).
        expected: usize,
        /// Bytes given.
        got: usize,
    },
    /// A caller buffer of the wrong length.
    BufferSize {
        /// Elements expected.
        expected: usize,
        /// Elements given.
        got: usize,
    },
    /// `step` called on an episode that has already terminated or been truncated.
    EpisodeOver,
    /// A task set with no task in it.
    NoTasks,
    /// A task index outside the task set.
    TaskOutOfRange {
        /// Index given.
        task: u32,
        /// Number of tasks available.
        num_tasks: u32,
    },
    /// `num_envs` is zero or not a multiple of `envs_per_task`.
    GroupSize {
        /// Parallel environments requested.
        num_envs: u32,
        /// Episodes sharing one task.
        envs_per_task: u32,
    },
}

impl fmt::Display for EnvError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            EnvError::CellOffGrid { col, row } => {
                write!(
                    f,
                    "cell ({col}, {row}) is off the 33x22 grid (col 0..33, row 0..22)"
                )
            }
            EnvError::ActionOutOfRange { index } => {
                write!(f, "action index {index} is out of range (0..81)")
            }
            EnvError::OffsetOutOfRange { dx, dy } => {
                write!(
                    f,
                    "saccade offset ({dx}, {dy}) is outside the 9x9 neighbourhood (-4..=4)"
                )
            }
            EnvError::SceneSize { expected, got } => write!(
                f,
                "scene buffer holds {got} bytes, expected {expected} (1200x800 RGB)"
            ),
            EnvError::BufferSize { expected, got } => {
                write!(f, "buffer holds {got} elements, expected {expected}")
            }
            EnvError::EpisodeOver => write!(f, "the episode has already ended"),
            EnvError::NoTasks => write!(f, "the task set is empty"),
            EnvError::TaskOutOfRange { task, num_tasks } => {
                write!(f, "task {task} is out of range (0..{num_tasks})")
            }
            EnvError::GroupSize {
                num_envs,
                envs_per_task,
            } => write!(
                f,
                "num_envs ({num_envs}) must be a positive multiple of envs_per_task ({envs_per_task})"
            ),
        }
    }
}

impl core::error::Error for EnvError {}
