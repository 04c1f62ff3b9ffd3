//! `cawm-export`: trained checkpoint -> safetensors for the inference core, and the tools
//! around the files (`inspect`, `verify`, `golden`). See the library docs of `cawm_export`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use cawm_core::assets::TaskSet;
use cawm_core::weights::Precision;
use cawm_export::inspect::{format_inspection, inspect};
use cawm_export::verify::{format_table, verify};
use cawm_export::{ExportError, Trained};
use clap::{Args, Parser, Subcommand};

/// Convert trained CaWM agents into safetensors files for cawm-core, and check them.
#[derive(Parser, Debug)]
#[command(name = "cawm-export", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Write one weight file from a run's newest checkpoint (or a given checkpoint).
    Export {
        #[command(flatten)]
        source: Source,
        /// f32, f16 or q8.
        #[arg(long, default_value = "f32")]
        precision: String,
        /// The safetensors file to write (atomically).
        #[arg(long)]
        out: PathBuf,
        /// Task manifest for q8 calibration (default: the run's).
        #[arg(long)]
        manifest: Option<PathBuf>,
    },
    /// Print a weight file's metadata and tensors, and whether the core accepts it (exit 1 if
    /// not).
    Inspect {
        /// The safetensors file.
        file: PathBuf,
    },
    /// Run burn and the core side by side on the run's evaluation starts of all tasks: logit
    /// error, action agreement, closed-loop success; exit 1 if a precision misses its bar.
    Verify {
        #[command(flatten)]
        source: Source,
        /// all, f32, f16 or q8.
        #[arg(long, default_value = "all")]
        precision: String,
        /// One JSON object per precision instead of a table.
        #[arg(long)]
        json: bool,
        /// Start cells per task (default: the run's final_eval_starts_per_task).
        #[arg(long)]
        starts_per_task: Option<usize>,
        /// Task manifest (default: the run's).
        #[arg(long)]
        manifest: Option<PathBuf>,
    },
    /// Write golden vectors of a weight file: DIR/NAME.safetensors (a copy) and
    /// DIR/NAME.golden.safetensors (observations, logits, actions).
    Golden {
        /// The weight file.
        #[arg(long)]
        weights: PathBuf,
        /// Output folder (created if absent).
        #[arg(long)]
        out: PathBuf,
        /// Task manifest whose scenes give the observations.
        #[arg(long, default_value = "assets/tasks.toml")]
        manifest: PathBuf,
    },
}

/// Where the trained agent comes from.
#[derive(Args, Debug)]
#[group(required = true, multiple = false)]
struct Source {
    /// A cawm-train run folder (its newest checkpoint).
    #[arg(long)]
    run: Option<PathBuf>,
    /// One checkpoint file (RUN/checkpoints/ckpt-*.bin).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
}

impl Source {
    fn path(&self) -> &Path {
        self.run
            .as_deref()
            .or(self.checkpoint.as_deref())
            .expect("clap requires one of --run and --checkpoint")
    }
}

fn precision(name: &str) -> Result<Precision, ExportError> {
    Precision::from_name(name).ok_or_else(|| {
        ExportError::Usage(format!(
            "--precision {}: expected f32, f16 or q8",
            cawm_core::excerpt::excerpt(name)
        ))
    })
}

fn read(path: &Path) -> Result<Vec<u8>, ExportError> {
    std::fs::read(path).map_err(|e| ExportError::file(path, format!("cannot read: {e}")))
}

fn run(cli: Cli) -> Result<ExitCode, ExportError> {
    match cli.command {
        Command::Export {
            source,
            precision: p,
            out,
            manifest,
        } => {
            let p = precision(&p)?;
            let trained = Trained::load(source.path())?;
            let bytes = cawm_export::weights::encode(&trained, p, manifest.as_deref())?;
            cawm_export::weights::write(&out, &bytes)?;
            eprintln!(
                "cawm-export: wrote {} ({} / {} / {p}, {} bytes) from {}",
                out.display(),
                trained.arch.preset,
                trained.arch.variant,
                bytes.len(),
                source.path().display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Inspect { file } => {
            let bytes = read(&file)?;
            let name = file.display().to_string();
            let i = inspect(&name, &bytes)?;
            print!("{}", format_inspection(&name, &i));
            Ok(if i.accepted() {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
        Command::Verify {
            source,
            precision: p,
            json,
            starts_per_task,
            manifest,
        } => {
            let trained = Trained::load(source.path())?;
            let precisions = if p == "all" {
                Precision::ALL.to_vec()
            } else {
                vec![precision(&p)?]
            };
            let set = trained.task_set(manifest.as_deref())?;
            let starts = starts_per_task.unwrap_or(trained.config.final_eval_starts_per_task);
            let reports = verify(
                &trained,
                &set.tasks(),
                &precisions,
                starts,
                manifest.as_deref(),
            )?;
            if json {
                for r in &reports {
                    println!("{}", serde_json::to_string(r).expect("a report serializes"));
                }
            } else {
                print!("{}", format_table(&reports));
            }
            Ok(if reports.iter().all(|r| r.pass) {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
        Command::Golden {
            weights,
            out,
            manifest,
        } => {
            let bytes = read(&weights)?;
            let name = weights
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let set = TaskSet::load(&manifest).map_err(|e| {
                ExportError::file(&manifest, format!("cannot load the task manifest: {e}"))
            })?;
            let golden = cawm_export::golden::golden(&name, &bytes, &set.tasks())?;
            let stem = name.strip_suffix(".safetensors").unwrap_or(&name);
            let copy = out.join(&name);
            let golden_path = out.join(format!("{stem}.golden.safetensors"));
            // Both outputs are checked before the folder is made: nothing is created in a run.
            for p in [&copy, &golden_path] {
                cawm_trainer::run::refuse_run_file(p).map_err(ExportError::Usage)?;
            }
            std::fs::create_dir_all(&out)
                .map_err(|e| ExportError::file(&out, format!("cannot create: {e}")))?;
            let same = std::fs::canonicalize(&copy).ok() == std::fs::canonicalize(&weights).ok();
            if !same {
                cawm_export::weights::write(&copy, &bytes)?;
            }
            cawm_export::weights::write(&golden_path, &golden)?;
            eprintln!(
                "cawm-export: wrote {} and {}",
                copy.display(),
                golden_path.display()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("cawm-export: {e}");
            ExitCode::FAILURE
        }
    }
}
