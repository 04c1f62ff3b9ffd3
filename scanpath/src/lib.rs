//! # cawm-scanpath
//!
//! The Multi-FoE research tools that need no neural network, and so no burn: recorded scanpaths
//! in ([`input`]: CSV or JSON lines, every error naming the file and the line), run through the
//! core's exact rules ([`replay`](mod@replay)), drawn over their scene ([`render`](mod@render)),
//! and random scanpaths ([`random`]). The binary `cawm-scanpath` has the subcommands `replay`,
//! `scanpath` and `render` ([`cli`]); `cawm-train` keeps the same three as aliases of these.
//!
//! # Library
//!
//! The entry points for other tools (the Python package among them) are [`replay()`] (a task, a
//! start cell and saccades in; one [`StepRecord`] per step out, the fields of `replay`'s JSON
//! lines) and [`render()`] (the same picture as `render`, as an [`image::RgbImage`], e.g. for a
//! Gymnasium `render_mode="rgb_array"`). Tasks come from the manifest through
//! [`cawm_core::assets::read_manifest`]; files of scanpaths through [`input::read_scanpaths`].
//!
//! ```
//! use cawm_core::env::{Action, Cell};
//! let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/tasks.toml");
//! let tasks = cawm_core::assets::read_manifest(manifest.as_ref())?;
//! let start = Cell::new(7, 13)?;
//! let right4 = Action::from_offset(4, 0)?;
//! let steps = cawm_scanpath::replay(&tasks, 0, start, &[right4, right4])?;
//! // Step 0 is the start; task 0's target (15, 13) is met by the second saccade.
//! assert_eq!(steps.iter().map(|s| s.col).collect::<Vec<_>>(), [7, 11, 15]);
//! assert!(steps[2].terminated && steps[2].reward == 1.0);
//! let picture = cawm_scanpath::render(&tasks, 0, Some((start, &[right4, right4][..])))?;
//! assert_eq!(picture.dimensions(), (1200, 800));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::io;
use std::path::PathBuf;

use cawm_core::assets::AssetError;

pub mod cli;
pub mod csv;
pub mod input;
pub mod json;
pub mod lines;
pub mod random;
pub mod render;
pub mod replay;

pub use input::{Format, InputError, Scanpath};
pub use render::render;
pub use replay::{Replay, StepRecord, replay};

/// Why a scanpath tool failed. Every message is one line.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Bad scanpath input (the message names file, line and field).
    #[error(transparent)]
    Input(#[from] InputError),
    /// The task manifest or a scene could not be read.
    #[error(transparent)]
    Asset(#[from] AssetError),
    /// A task index past the manifest's end (library calls; the commands name the manifest).
    #[error("task {task} out of range (0..{tasks})")]
    Task {
        /// The task asked for.
        task: usize,
        /// How many tasks there are.
        tasks: usize,
    },
    /// A command-line value that does not fit (e.g. `--task` past the manifest's end).
    #[error("{option}: {message}")]
    Option {
        /// The option, as typed (`--task`).
        option: &'static str,
        /// What is wrong with its value.
        message: String,
    },
    /// Standard output could not be written.
    #[error("cannot write the output: {0}")]
    Output(#[source] io::Error),
    /// A file (the PNG) could not be written.
    #[error("{path}: cannot write: {message}")]
    Write {
        /// The output file.
        path: PathBuf,
        /// The OS's or the encoder's message.
        message: String,
    },
}
