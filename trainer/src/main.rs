//! `cawm-train`: the CaWM-rs command-line tool.
//!
//! One subcommand per variant of [`Command`]; each one's arguments and logic live in its own
//! library module, and `main` only dispatches and turns an error into a message on stderr and a
//! non-zero exit status.

use std::error::Error;
use std::io::{self, Write};
use std::process::ExitCode;

use cawm_trainer::{render, replicate, scanpath, train};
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
    /// Run recorded scanpaths through the exact Multi-FoE rules: one JSON line per step.
    Replay(scanpath::ReplayArgs),
    /// Write one generated scanpath (CSV, as `replay` reads it) to standard output.
    Scanpath(scanpath::ScanpathArgs),
    /// Draw a task's scene with the grid, the target and a scanpath, as PNG.
    Render(render::RenderArgs),
    /// Train an agent (BYOL-Explore world model + recurrent PPO) into a run folder.
    Train(train::TrainArgs),
    /// Run the paper's experiment: variants x seeds of `train` in parallel, then the summary
    /// and figures in --out (resumable).
    Replicate(replicate::ReplicateArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let (stdout, stderr) = (io::stdout(), io::stderr());
    let (mut out, mut err) = (stdout.lock(), stderr.lock());
    let result: Result<(), Box<dyn Error>> = match &cli.command {
        Command::Replay(args) => {
            scanpath::replay_command(args, &mut out, &mut err).map_err(Into::into)
        }
        Command::Scanpath(args) => scanpath::scanpath_command(args, &mut out).map_err(Into::into),
        Command::Render(args) => render::run(args, &mut err).map_err(Into::into),
        Command::Train(args) => train::run(args, &mut err).map_err(Into::into),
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
