//! The subcommands `replay`, `scanpath` and `render`: their arguments and their runs, shared by
//! the `cawm-scanpath` binary and `cawm-train`'s aliases (one [`Command`], flattened into both).

use std::io::{self, BufWriter, Write};
use std::path::PathBuf;

use cawm_core::assets::{load_scene, read_manifest};
use cawm_core::env::{Cell, SCENE_HEIGHT, SCENE_WIDTH};
use image::RgbImage;

use crate::Error;
use crate::input::{
    Format, InputError, Scanpath, fixations_to_actions, parse, parse_actions, parse_cell,
    parse_fixations, read_input, write_csv,
};
use crate::random::random_scanpath;
use crate::render::{draw_task, write_png};
use crate::replay::{overrun_warning, play, task_target, write_replay};

/// The task manifest read when `--manifest` is not given, relative to the current directory.
pub const DEFAULT_MANIFEST: &str = "assets/tasks.toml";

/// The scanpath subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Run recorded scanpaths through the exact Multi-FoE rules: one JSON line per step.
    Replay(ReplayArgs),
    /// Write one generated scanpath (CSV, as `replay` reads it) to standard output.
    Scanpath(ScanpathArgs),
    /// Draw a task's scene with the grid, the target and a scanpath, as PNG.
    Render(RenderArgs),
}

/// Run one subcommand: its output on `out`, warnings on `warn`.
pub fn run(command: &Command, out: &mut dyn Write, warn: &mut dyn Write) -> Result<(), Error> {
    match command {
        Command::Replay(args) => replay_command(args, out, warn),
        Command::Scanpath(args) => scanpath_command(args, out),
        Command::Render(args) => render_command(args, warn),
    }
}

/// `replay`: run recorded scanpaths through the exact rules.
#[derive(Clone, Debug, clap::Args)]
#[command(
    after_help = "Input: CSV with header task,start_col,start_row,actions (actions: \
space-separated indices 0..81; or a 'fixations' column of space-separated col:row cells after \
the start), or JSON lines {\"task\":3,\"start\":[col,row],\"actions\":[..]} (or \"fixations\":\
[[c,r],..]).\nOutput: one JSON object per step: line, task, step, col, row, reward, terminated, \
truncated; step 0 is the start cell (reward 0, both flags false)."
)]
pub struct ReplayArgs {
    /// Scanpath file (CSV or JSON lines); `-` reads standard input.
    #[arg(value_name = "FILE|-")]
    pub input: PathBuf,
    /// Task manifest (scene files and target cells).
    #[arg(long, default_value = DEFAULT_MANIFEST)]
    pub manifest: PathBuf,
    /// Input format; `auto` reads JSON lines when the input starts with `{`, CSV otherwise.
    #[arg(long, value_enum, default_value_t = Format::Auto)]
    pub format: Format,
}

/// Map a failed write: a closed pipe (`| head`) ends the output quietly.
fn output(result: io::Result<()>) -> Result<(), Error> {
    match result {
        Err(e) if e.kind() == io::ErrorKind::BrokenPipe => Ok(()),
        r => r.map_err(Error::Output),
    }
}

/// Run `replay`: every scanpath is parsed and checked before any output, so that a bad input
/// prints nothing on `out`. Warnings go to `warn`.
pub fn replay_command(
    args: &ReplayArgs,
    out: &mut dyn Write,
    warn: &mut dyn Write,
) -> Result<(), Error> {
    let tasks = read_manifest(&args.manifest)?;
    let (file, text) = read_input(&args.input)?;
    let scanpaths = parse(&text, args.format, &file)?;
    let targets = scanpaths
        .iter()
        .map(|s| {
            task_target(&tasks, s.task, &args.manifest)
                .map_err(|m| InputError::new(&file, s.line, Some("task"), m))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut out = BufWriter::new(out);
    output((|| {
        for (s, &target) in scanpaths.iter().zip(&targets) {
            let r = play(s.start, target, &s.actions);
            write_replay(&mut out, s, &r)?;
            if let Some(w) = overrun_warning(&file, s, &r) {
                out.flush()?;
                writeln!(warn, "warning: {w}")?;
            }
        }
        out.flush()
    })())
}

/// The policy that `scanpath` follows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Policy {
    /// Uniformly random actions.
    #[default]
    Random,
}

/// `scanpath`: write one generated scanpath, as CSV, to standard output.
#[derive(Clone, Debug, clap::Args)]
pub struct ScanpathArgs {
    /// Task index in the manifest (from 0).
    #[arg(long)]
    pub task: usize,
    /// Seed of the core's PRNG (start cell, if not given, then the actions).
    #[arg(long)]
    pub seed: u64,
    /// How actions are chosen.
    #[arg(long, value_enum, default_value_t = Policy::Random)]
    pub policy: Policy,
    /// Start cell `col,row`; drawn uniformly from the seed when not given.
    #[arg(long, value_name = "COL,ROW", value_parser = parse_cell)]
    pub start: Option<Cell>,
    /// Task manifest (scene files and target cells).
    #[arg(long, default_value = DEFAULT_MANIFEST)]
    pub manifest: PathBuf,
}

/// Run `scanpath`: one random scanpath until its episode ends, as CSV with the header.
pub fn scanpath_command(args: &ScanpathArgs, out: &mut dyn Write) -> Result<(), Error> {
    let tasks = read_manifest(&args.manifest)?;
    let target =
        task_target(&tasks, args.task, &args.manifest).map_err(|message| Error::Option {
            option: "--task",
            message,
        })?;
    let Policy::Random = args.policy;
    let s = random_scanpath(args.task, target, args.start, args.seed);
    output(write_csv(out, &[s]).and_then(|()| out.flush()))
}

/// `render`: a task's scene with grid, target and (optionally) a scanpath, as PNG.
#[derive(Clone, Debug, clap::Args)]
pub struct RenderArgs {
    /// Task index in the manifest (from 0); with --scanpath it defaults to the scanpath's task
    /// and, if given, must match it.
    #[arg(long, required_unless_present = "scanpath")]
    pub task: Option<usize>,
    /// Task manifest (scene files and target cells).
    #[arg(long, default_value = DEFAULT_MANIFEST)]
    pub manifest: PathBuf,
    /// Scanpath file (CSV or JSON lines, as `replay` reads); `-` reads standard input.
    #[arg(long, value_name = "FILE|-", conflicts_with_all = ["start", "actions", "fixations"])]
    pub scanpath: Option<PathBuf>,
    /// Which scanpath of the file to draw, counting from 0 [default: 0].
    #[arg(long, requires = "scanpath")]
    pub index: Option<usize>,
    /// Format of the --scanpath file.
    #[arg(long, value_enum, default_value_t = Format::Auto, requires = "scanpath")]
    pub format: Format,
    /// Start cell of a scanpath given on the command line.
    #[arg(long, value_name = "COL,ROW", value_parser = parse_cell)]
    pub start: Option<Cell>,
    /// Its actions, e.g. "44 44 40" (indices 0..81).
    #[arg(long, requires = "start", conflicts_with = "fixations")]
    pub actions: Option<String>,
    /// Or its fixations after the start, e.g. "11:13 15:13".
    #[arg(long, requires = "start")]
    pub fixations: Option<String>,
    /// The PNG to write (atomically: a temporary file, then renamed).
    #[arg(long)]
    pub out: PathBuf,
}

/// Run `render`. Warnings (a scanpath going on after its episode ended) go to `warn`.
pub fn render_command(args: &RenderArgs, warn: &mut dyn Write) -> Result<(), Error> {
    let option = |option: &'static str| move |message: String| Error::Option { option, message };
    if let Some(ext) = args.out.extension()
        && !ext.eq_ignore_ascii_case("png")
    {
        return Err(option("--out")(format!(
            "'{}': only PNG is written; name the file *.png",
            args.out.display()
        )));
    }
    let tasks = read_manifest(&args.manifest)?;

    // The scanpath and where it came from (for messages and the caption).
    let (task, target, path, file) = if let Some(input) = &args.scanpath {
        let (file, text) = read_input(input)?;
        let all = parse(&text, args.format, &file)?;
        let index = args.index.unwrap_or(0);
        let s = all.get(index).cloned().ok_or_else(|| {
            option("--index")(format!(
                "{index}: {file} holds {} scanpath{} (0..{})",
                all.len(),
                if all.len() == 1 { "" } else { "s" },
                all.len()
            ))
        })?;
        let at_task = |m: String| InputError::new(&file, s.line, Some("task"), m);
        if let Some(t) = args.task
            && t != s.task
        {
            return Err(at_task(format!(
                "the scanpath is of task {}, not --task {t}",
                s.task
            ))
            .into());
        }
        let target = task_target(&tasks, s.task, &args.manifest).map_err(at_task)?;
        (s.task, target, Some(s), file)
    } else {
        let task = args
            .task
            .ok_or_else(|| option("--task")("required without --scanpath".into()))?;
        let target = task_target(&tasks, task, &args.manifest).map_err(option("--task"))?;
        let path = match args.start {
            None => None,
            Some(start) => {
                let actions = match (&args.actions, &args.fixations) {
                    (Some(a), _) => parse_actions(a).map_err(option("--actions"))?,
                    (None, Some(f)) => parse_fixations(f)
                        .and_then(|cells| fixations_to_actions(start, &cells))
                        .map_err(option("--fixations"))?,
                    (None, None) => Vec::new(),
                };
                Some(Scanpath {
                    line: 0,
                    task,
                    start,
                    actions,
                })
            }
        };
        let file = if args.fixations.is_some() {
            "--fixations"
        } else {
            "--actions"
        };
        (task, target, path, file.to_owned())
    };

    let replayed = path.as_ref().map(|s| play(s.start, target, &s.actions));
    if let (Some(s), Some(r)) = (&path, &replayed)
        && let Some(w) = overrun_warning(&file, s, r)
    {
        // A failing stderr is no reason to fail the picture.
        let _ = writeln!(warn, "warning: {w}");
    }

    let spec = &tasks[task];
    let mut img = RgbImage::from_raw(
        SCENE_WIDTH as u32,
        SCENE_HEIGHT as u32,
        load_scene(&spec.scene)?,
    )
    .expect("load_scene returns 1200x800 RGB");
    draw_task(&mut img, task, spec, path.as_ref().zip(replayed.as_ref()));
    write_png(&img, &args.out)
}
