//! `cawm-train`: the CaWM-rs command-line tool.
//!
//! One subcommand per variant of [`Command`]; each one's arguments and logic live in its own
//! library module, and `main` only dispatches and turns an error into a message on stderr and a
//! non-zero exit status.

use std::error::Error;
use std::io::{self, Write};
use std::process::ExitCode;

use cawm_trainer::{replicate, train};
use clap::{Parser, Subcommand};

/// CaWM-rs: context-aware world models on the Multi-FoE gaze-search benchmark.
#[derive(Debug, Parser)]
#[command(name = "cawm-train", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// `replay`, `scanpath` and `render`: aliases of `cawm-scanpath`'s.
    #[command(flatten)]
    Scanpath(cawm_scanpath::cli::Command),
    /// Train an agent (BYOL-Explore world model + recurrent PPO) into a run folder.
    Train(train::TrainArgs),
    /// Run the paper's experiment: variants x seeds of `train` in parallel, then the summary
    /// and figures in --out (resumable).
    Replicate(replicate::ReplicateArgs),
}

fn main() -> ExitCode {
    // Before any tensor: burn's per-step buffers stay mapped instead of faulting in again.
    cawm_trainer::heap::keep_freed_memory();
    let cli = Cli::parse();
    let (stdout, stderr) = (io::stdout(), io::stderr());
    let (mut out, mut err) = (stdout.lock(), stderr.lock());
    let result: Result<(), Box<dyn Error>> = match &cli.command {
        Command::Scanpath(command) => {
            cawm_scanpath::cli::run(command, &mut out, &mut err).map_err(Into::into)
        }
        Command::Train(args) => train::run(args, &mut out, &mut err).map_err(Into::into),
        Command::Replicate(args) => replicate::run(args, &mut err)
            .map(|_| ())
            .map_err(Into::into),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let _ = writeln!(err, "error: {e}");
            ExitCode::FAILURE
        }
    }
}
