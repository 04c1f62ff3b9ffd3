//! `cawm-train replicate --emit slurm DIR`: the grid as a Slurm job array, one array task per
//! run (variant x seed), instead of child processes on this machine.
//!
//! ```text
//! DIR/
//!   grid.sbatch            the job script: `sbatch DIR/grid.sbatch`
//!   grid.toml              the grid, for `cawm-train replicate --summarize DIR`
//!   slurm/%A_%a.out        Slurm's own output of each array task
//!   runs/{variant}-s{seed}/, runs/{variant}-s{seed}.log   as a local `replicate` makes them
//! ```
//!
//! Array task `i` runs cell `i` of the grid (variants in the order asked, seeds 0 .. N-1) with
//! the very `cawm-train train` command line a local `replicate` spawns
//! ([`crate::replicate::train_command`]), decided when the task starts: a run folder with a
//! `final_eval.json` exits at once, one with a `config.toml` goes on with `--resume`, any other
//! starts. So the script is resumable: submitting it again after a time limit or a node failure
//! continues the grid. Folders that hold a run of another config are refused when the script is
//! written (a job would otherwise resume them with their own config).
//!
//! The `#SBATCH` header comes from the flags (`--partition`, `--time`, `--cpus-per-task`,
//! `--mem`, `--sbatch OPTION` for anything else, `--jobs` as the array's throttle `%N`); edit
//! it in the file as well. Each run gets `RAYON_NUM_THREADS = $SLURM_CPUS_PER_TASK`. The
//! `cawm-train` the script calls is this executable, by absolute path (every node must see
//! it); `CAWM_TRAIN=/path/to/cawm-train` in the job's environment overrides it.

use std::ffi::OsString;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::grid::Grid;
use crate::replicate::{Plan, ReplicateArgs, ReplicateError, expected_config, plan, specs};
use crate::run::write_atomic;

/// The job script's name in the grid folder.
pub const SCRIPT_FILE: &str = "grid.sbatch";

/// Flags of `replicate --emit slurm` (the job script's `#SBATCH` header).
#[derive(Debug, Clone, clap::Args)]
#[command(next_help_heading = "Cluster job array (--emit slurm)")]
pub struct SlurmArgs {
    /// Write the grid as a job array for this scheduler (`slurm`) into the grid folder, with
    /// its grid.toml, instead of running it; submit it with `sbatch DIR/grid.sbatch`.
    #[arg(long, value_name = "SCHEDULER")]
    pub emit: Option<String>,
    /// sbatch --partition of every run.
    #[arg(long)]
    pub partition: Option<String>,
    /// sbatch --time: the wall-clock limit of each run (e.g. `04:00:00`).
    #[arg(long)]
    pub time: Option<String>,
    /// sbatch --cpus-per-task, and each run's RAYON_NUM_THREADS.
    #[arg(long, default_value_t = 2)]
    pub cpus_per_task: usize,
    /// sbatch --mem of each run (e.g. `4G`).
    #[arg(long)]
    pub mem: Option<String>,
    /// Any other sbatch option, one `#SBATCH` line each (e.g. `--account=lab`, `--gres=gpu:1`).
    #[arg(long = "sbatch", value_name = "OPTION", allow_hyphen_values = true)]
    pub sbatch: Vec<String>,
}

impl Default for SlurmArgs {
    fn default() -> Self {
        SlurmArgs {
            emit: None,
            partition: None,
            time: None,
            cpus_per_task: 2,
            mem: None,
            sbatch: Vec::new(),
        }
    }
}

/// Write `grid.sbatch` and `grid.toml` for the grid of `args` into `args.out` (which exists);
/// returns the script's path.
pub fn emit(
    args: &ReplicateArgs,
    scheduler: &str,
    log: &mut dyn Write,
) -> Result<PathBuf, ReplicateError> {
    let usage = |m: String| ReplicateError::Usage(m);
    if scheduler != "slurm" {
        return Err(usage(format!("--emit {scheduler}: expected slurm")));
    }
    if args.summary_only {
        return Err(usage(
            "--emit writes a grid and --summary-only collects one: give one of them".into(),
        ));
    }
    let s = &args.slurm;
    if s.cpus_per_task == 0 {
        return Err(usage("--cpus-per-task must be at least 1".into()));
    }
    for opt in &s.sbatch {
        if !opt.starts_with('-') || opt.contains('\n') {
            return Err(usage(format!(
                "--sbatch {opt:?}: expected one sbatch option, such as --qos=long"
            )));
        }
    }
    let out = std::fs::canonicalize(&args.out).map_err(|source| ReplicateError::Io {
        path: args.out.clone(),
        source,
    })?;
    let out_text = utf8(out.as_os_str())?;
    if out_text.contains(char::is_whitespace) || out_text.contains('%') {
        return Err(usage(format!(
            "{out_text}: a grid folder for Slurm must not contain spaces or % (the #SBATCH --output line takes it verbatim)"
        )));
    }
    let abs = ReplicateArgs {
        out: out.clone(),
        ..args.clone()
    };
    let cells = specs(&abs);
    let mut refused = Vec::new();
    let mut finished = 0;
    for spec in &cells {
        match plan(spec, &out, &expected_config(&abs, spec)?) {
            Plan::Refuse(why) => refused.push(why),
            Plan::Skip => finished += 1,
            Plan::Resume | Plan::Fresh => {}
        }
    }
    if !refused.is_empty() {
        return Err(usage(refused.join("; ")));
    }
    let bin = match &args.train_bin {
        Some(b) => b.clone(),
        None => std::env::current_exe()
            .map_err(|e| usage(format!("cannot find this executable: {e}")))?,
    };
    let bin = std::fs::canonicalize(&bin).unwrap_or(bin);
    let slurm_dir = out.join("slurm");
    std::fs::create_dir_all(&slurm_dir).map_err(|source| ReplicateError::Io {
        path: slurm_dir.clone(),
        source,
    })?;
    let text = script(&abs, &bin)?;
    let path = out.join(SCRIPT_FILE);
    write_atomic(&path, text.as_bytes())?;
    make_executable(&path)?;
    Grid::of(&abs).joined_with(Grid::read(&out)?).write(&out)?;
    let _ = writeln!(
        log,
        "replicate: wrote {} ({} array tasks, {finished} of them finished already); submit it with\n  sbatch {}\nand collect the grid with\n  cawm-train replicate --summarize {}",
        path.display(),
        cells.len(),
        path.display(),
        out.display()
    );
    Ok(path)
}

/// The job script of the grid of `args` (whose `out` is absolute), calling `bin`.
pub fn script(args: &ReplicateArgs, bin: &Path) -> Result<String, ReplicateError> {
    let cells = specs(args);
    let out = utf8(args.out.as_os_str())?;
    let s = &args.slurm;
    let name: String = args
        .out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
        .collect();
    let mut t = String::new();
    t.push_str("#!/bin/bash\n");
    t.push_str(&format!(
        "# The grid in {out} as a Slurm job array: array task i runs cell i (variant x seed) with the\n\
         # `cawm-train train` call a local `cawm-train replicate` makes. Written by\n\
         # `cawm-train replicate --emit slurm`; edit the #SBATCH lines for your cluster.\n\
         #   submit:   sbatch {out}/{SCRIPT_FILE}   (again after an interruption: finished runs\n\
         #             are skipped, interrupted ones resumed from their last checkpoint)\n\
         #   collect:  cawm-train replicate --summarize {out}\n"
    ));
    t.push_str(&format!("#SBATCH --job-name=cawm-{name}\n"));
    let throttle = args
        .jobs
        .map_or(String::new(), |j| format!("%{}", j.max(1)));
    t.push_str(&format!(
        "#SBATCH --array=0-{}{throttle}\n",
        cells.len().saturating_sub(1)
    ));
    t.push_str(&format!("#SBATCH --cpus-per-task={}\n", s.cpus_per_task));
    t.push_str(&format!("#SBATCH --output={out}/slurm/%A_%a.out\n"));
    for (flag, v) in [
        ("partition", &s.partition),
        ("time", &s.time),
        ("mem", &s.mem),
    ] {
        if let Some(v) = v {
            t.push_str(&format!("#SBATCH --{flag}={v}\n"));
        }
    }
    for opt in &s.sbatch {
        t.push_str(&format!("#SBATCH {opt}\n"));
    }
    t.push_str("set -euo pipefail\n\n");
    t.push_str("# The cawm-train executable (every node must see it); CAWM_TRAIN overrides it.\n");
    t.push_str(&format!(
        "DEFAULT_TRAIN={}\nCAWM_TRAIN=\"${{CAWM_TRAIN:-$DEFAULT_TRAIN}}\"\n",
        quote(utf8(bin.as_os_str())?)
    ));
    t.push_str(&format!("GRID={}\n", quote(out)));
    t.push_str("case \"${SLURM_ARRAY_TASK_ID:?run this script with sbatch, as a job array}\" in\n");
    for (i, spec) in cells.iter().enumerate() {
        let fresh = words(&crate::replicate::train_command(spec, args, false))?;
        let resume = words(&crate::replicate::train_command(spec, args, true))?;
        t.push_str(&format!(
            "  {i}) NAME={}\n     FRESH=({fresh})\n     RESUME=({resume}) ;;\n",
            quote(&format!("{}-s{}", spec.variant, spec.seed))
        ));
    }
    t.push_str(
        "  *) echo \"array task $SLURM_ARRAY_TASK_ID: the grid has no such run\" >&2; exit 2 ;;\n\
         esac\n\
         RUN=\"$GRID/runs/$NAME\"\n\
         export RAYON_NUM_THREADS=\"${SLURM_CPUS_PER_TASK:-1}\"\n\
         if [ -f \"$RUN/final_eval.json\" ]; then\n\
         \x20 echo \"$NAME: finished before\"\n\
         elif [ -f \"$RUN/config.toml\" ]; then\n\
         \x20 echo \"$NAME: resuming\"\n\
         \x20 \"$CAWM_TRAIN\" \"${RESUME[@]}\" >\"$GRID/runs/$NAME.log\" 2>&1\n\
         else\n\
         \x20 echo \"$NAME: starting\"\n\
         \x20 \"$CAWM_TRAIN\" \"${FRESH[@]}\" >\"$GRID/runs/$NAME.log\" 2>&1\n\
         fi\n\
         echo \"$NAME: done\"\n",
    );
    Ok(t)
}

fn utf8(s: &std::ffi::OsStr) -> Result<&str, ReplicateError> {
    s.to_str().ok_or_else(|| {
        ReplicateError::Usage(format!(
            "{}: a job script needs UTF-8 paths",
            s.to_string_lossy()
        ))
    })
}

/// The arguments as one line of shell words.
fn words(args: &[OsString]) -> Result<String, ReplicateError> {
    let quoted: Result<Vec<String>, _> = args.iter().map(|a| utf8(a).map(quote)).collect();
    Ok(quoted?.join(" "))
}

/// `s` as one shell word: bare when it is made of safe characters, else in single quotes.
fn quote(s: &str) -> String {
    let safe = |c: char| c.is_ascii_alphanumeric() || "_-./:=,+@".contains(c);
    if !s.is_empty() && s.chars().all(safe) {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

#[cfg(unix)]
fn make_executable(path: &Path) -> Result<(), ReplicateError> {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755)).map_err(|source| {
        ReplicateError::Io {
            path: path.to_path_buf(),
            source,
        }
    })
}

#[cfg(not(unix))]
fn make_executable(_: &Path) -> Result<(), ReplicateError> {
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replicate::{RunSpec, train_command};

    fn grid(out: &Path) -> ReplicateArgs {
        use clap::Parser;
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            r: ReplicateArgs,
        }
        let mut a = Cli::parse_from([
            "replicate",
            "--variants",
            "byol,noise",
            "--seeds",
            "2",
            "--episodes",
            "16",
            "--tasks",
            "3,5",
            "--preset",
            "tiny",
            "--set",
            "gamma=0.9",
            "--set",
            "noise:eval_every_episodes=8",
            "--emit",
            "slurm",
            "--partition",
            "short",
            "--time",
            "00:10:00",
            "--cpus-per-task",
            "1",
            "--sbatch",
            "--qos=test",
        ])
        .r;
        a.out = out.to_path_buf();
        a
    }

    /// The script run as array task `i` with a stand-in `cawm-train` that records its
    /// arguments, one a line.
    fn run_task(script: &Path, fake: &Path, record: &Path, i: usize) -> Vec<String> {
        let status = std::process::Command::new("bash")
            .arg(script)
            .env("SLURM_ARRAY_TASK_ID", i.to_string())
            .env("SLURM_CPUS_PER_TASK", "1")
            .env("CAWM_TRAIN", fake)
            .env("RECORD", record)
            .stdout(std::process::Stdio::null())
            .status()
            .unwrap();
        assert!(status.success(), "array task {i}: {status}");
        let text = std::fs::read_to_string(record).unwrap_or_default();
        let _ = std::fs::remove_file(record);
        text.lines().map(String::from).collect()
    }

    #[test]
    fn the_job_array_has_one_task_per_run_with_the_local_command_lines() {
        let d = tempfile::tempdir().unwrap();
        let out = d.path().join("grid");
        std::fs::create_dir_all(out.join("runs")).unwrap();
        let mut a = grid(&out);
        a.train_bin = Some(PathBuf::from("/bin/true"));
        let path = emit(&a, "slurm", &mut Vec::new()).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        for line in [
            "#SBATCH --array=0-3\n",
            "#SBATCH --cpus-per-task=1\n",
            "#SBATCH --partition=short\n",
            "#SBATCH --time=00:10:00\n",
            "#SBATCH --qos=test\n",
            "/slurm/%A_%a.out\n",
        ] {
            assert!(text.contains(line), "{line} in\n{text}");
        }
        assert_eq!(text.matches(" NAME=").count(), 4, "{text}");
        assert!(!text.contains("4) NAME="), "{text}");
        assert_eq!(
            Grid::read(&out).unwrap().unwrap(),
            Grid::of(&a),
            "grid.toml for --summarize"
        );

        // Each array task runs its cell's `train`, exactly as a local replicate spawns it.
        let fake = d.path().join("fake-train");
        std::fs::write(&fake, "#!/bin/sh\nprintf '%s\\n' \"$@\" > \"$RECORD\"\n").unwrap();
        make_executable(&fake).unwrap();
        let record = d.path().join("args.txt");
        let abs = ReplicateArgs {
            out: std::fs::canonicalize(&out).unwrap(),
            ..a.clone()
        };
        let strings = |v: Vec<OsString>| -> Vec<String> {
            v.into_iter().map(|s| s.into_string().unwrap()).collect()
        };
        for (i, spec) in specs(&abs).iter().enumerate() {
            let got = run_task(&path, &fake, &record, i);
            assert_eq!(got, strings(train_command(spec, &abs, false)), "task {i}");
        }
        let noise1 = RunSpec {
            variant: "noise".into(),
            seed: 1,
        };
        let cmd = strings(train_command(&noise1, &abs, false)).join(" ");
        assert!(
            cmd.contains("--variant noise --seed 1 --episodes 16 --tasks 3,5")
                && cmd.contains("--set gamma=0.9 --set eval_every_episodes=8"),
            "{cmd}"
        );
        // An interrupted run resumes, a finished one is left alone.
        let dir = noise1.dir(&abs.out);
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = expected_config(&abs, &noise1).unwrap();
        std::fs::write(dir.join("config.toml"), cfg.to_toml()).unwrap();
        assert_eq!(
            run_task(&path, &fake, &record, 3),
            strings(train_command(&noise1, &abs, true))
        );
        assert!(run_task(&path, &fake, &record, 3).contains(&"--resume".to_string()));
        std::fs::write(dir.join("final_eval.json"), "{}").unwrap();
        assert!(run_task(&path, &fake, &record, 3).is_empty());
        // A task number past the grid fails.
        let status = std::process::Command::new("bash")
            .arg(&path)
            .env("SLURM_ARRAY_TASK_ID", "4")
            .stderr(std::process::Stdio::null())
            .status()
            .unwrap();
        assert!(!status.success());

        // A folder of another config is refused when the script is written, naming it.
        let mut other = cfg.clone();
        other.seq_len += 1;
        std::fs::write(dir.join("config.toml"), other.to_toml()).unwrap();
        let err = emit(&a, "slurm", &mut Vec::new()).unwrap_err().to_string();
        assert!(err.contains("noise-s1") && err.contains("seq_len"), "{err}");
        assert!(
            emit(&a, "pbs", &mut Vec::new())
                .unwrap_err()
                .to_string()
                .contains("expected slurm")
        );
    }

    #[test]
    fn quoting_keeps_one_word() {
        assert_eq!(quote("--seed"), "--seed");
        assert_eq!(quote("a b"), "'a b'");
        assert_eq!(quote("it's"), r"'it'\''s'");
        assert_eq!(quote(""), "''");
        assert_eq!(quote("context_weights=\"w\""), "'context_weights=\"w\"'");
    }
}
