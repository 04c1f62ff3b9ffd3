//! `cawm-scanpath`: the Multi-FoE scanpath tools (`replay`, `scanpath`, `render`), without burn.
//!
//! `main` only dispatches to [`cawm_scanpath::cli`] and turns an error into one line on stderr
//! and a non-zero exit status.

use std::io::{self, Write};
use std::process::ExitCode;

use cawm_scanpath::cli;
use clap::Parser;

/// Multi-FoE scanpaths: replay recorded eye movements through the exact rules, draw them over
/// their scene, or generate random ones.
#[derive(Debug, Parser)]
#[command(name = "cawm-scanpath", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: cli::Command,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let (stdout, stderr) = (io::stdout(), io::stderr());
    let (mut out, mut err) = (stdout.lock(), stderr.lock());
    match cli::run(&cli.command, &mut out, &mut err) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let _ = writeln!(err, "error: {e}");
            ExitCode::FAILURE
        }
    }
}
