//! `cawm-export`: trained checkpoint -> safetensors for the inference core.
//!
//! The export itself arrives with the trainer's checkpoints (see the export issue); for now the
//! binary parses its command line so that scripts and CI can depend on its name.

use clap::Parser;

/// Convert a trained CaWM checkpoint into a safetensors file for cawm-core.
#[derive(Parser, Debug)]
#[command(name = "cawm-export", version, about)]
struct Cli {
    /// Trained checkpoint (a cawm-train run folder or checkpoint file).
    checkpoint: Option<std::path::PathBuf>,
}

fn main() {
    let cli = Cli::parse();
    match cli.checkpoint {
        None => {
            eprintln!("cawm-export: no checkpoint given (see --help)");
            std::process::exit(2);
        }
        Some(path) => {
            eprintln!(
                "cawm-export: cannot export {}: checkpoint export is not implemented yet",
                path.display()
            );
            std::process::exit(1);
        }
    }
}
