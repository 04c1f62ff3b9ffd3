//! `cawm-train replicate`: the paper's experiment, variants x seeds, as parallel child
//! processes of `cawm-train train`, and the summary of `results/`.
//!
//! ```text
//! results/
//!   runs/{variant}-s{seed}/      one run folder per cell of the grid (`cawm-train train`)
//!   runs/{variant}-s{seed}.log   its stdout and stderr
//!   summary.md, summary.csv, summary.json   final success, mean steps and success AUC per
//!                                variant: mean and 95% CI over seeds (t distribution),
//!                                paired differences per seed, references, every failure
//!   curves.png                   learning curves of all variants with CI bands (Figure 1.d)
//!   final.png                    final success, mean steps and AUC per variant (Figure 1.c)
//!   context.png                  context quality (probe accuracy, NMI, prototypes in use)
//! ```
//!
//! `grid.toml` in the folder describes the grid (variants, seeds, episodes, tasks, preset,
//! overrides, device) for `--summarize DIR`, which collects a grid however it ran: here, or as
//! the Slurm job array that `--emit slurm` writes ([`crate::slurm`]; the same run folders and
//! the same `train` command lines). Running part of a grid (fewer seeds, some variants) into
//! its folder joins `grid.toml` rather than shrinking it ([`crate::grid::Grid::joined_with`]);
//! the summary a run writes covers the runs it was asked for, `--summarize DIR` the whole grid.
//!
//! Sample efficiency. Final success hides how fast a variant learns, so every finished run also
//! gets the area under its evaluation success curve, [`success_auc`]: the unweighted mean of its
//! evaluations, x-axis training episodes, namely every periodic evaluation in `metrics.csv`
//! (`eval/success_rate`, every `eval_every_episodes`; 200 makes a 4000-episode curve of 20
//! points) and the final one, which replaces the last periodic one when both are of the same
//! agent. The names, in `summary.json`:
//! - per run (`runs[]`): `auc` (`null` without a periodic evaluation) and `auc_evals`;
//! - per variant (`variants[]`): `auc_mean`, `auc_ci95` (95% CI half-width, t distribution over
//!   seeds, as `success_ci95`) and `auc_runs` (the runs they are over);
//! - `paired[]`: for every variant but byol, `variant - byol` on the same seed, then for every
//!   variant but byol and the oracle, `variant - oracle` (the paper's CaWM ~ oracle)
//!   ([`paired_difference`]): `variant`, `baseline`, `pairs`, `success_diff_mean`,
//!   `success_diff_ci95`, `auc_pairs`, `auc_diff_mean`, `auc_diff_ci95`, and `per_seed[]`
//!   (`seed`, `success`, `auc`).
//!
//! `summary.csv` has `auc_runs,auc_mean,auc_ci95` columns and one `VARIANT - BASELINE (paired)` row
//! per difference (`runs` = pairs, `success_*` and `auc_*` = the differences). A run without a
//! periodic evaluation (e.g. made with `eval_every_episodes` above its length) has no AUC; the
//! summary names it, and a variant's AUC over fewer runs than its final success says so. AUCs
//! compare only between runs of the same cadence and length (one grid).
//!
//! Resumable: a run folder with a `final_eval.json` is finished and skipped; one with a
//! `config.toml` but no final evaluation was interrupted and goes on with `--resume`; any other
//! is started. A folder whose saved config differs in any field from the one `train` resolves
//! for that cell (defaults changed since, other `--set`s) is refused and reported, so that a
//! summary never mixes configs. A run that fails is listed in the summary
//! with its exit status and the end of its log, never dropped. Each child gets
//! `RAYON_NUM_THREADS = max(1, cores / jobs)`, so that the jobs together use
//! the cores once.

use std::collections::BTreeMap;
use std::ffi::OsString;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use cawm_core::excerpt::excerpt;
use cawm_core::model::{Preset, Variant};
use serde::{Deserialize, Serialize};

use crate::config::TrainConfig;
use crate::plot::{Panel, Reference, Series};
use crate::run::{RunError, write_atomic};
use crate::train::FinalEval;

/// Arguments of `cawm-train replicate`.
#[derive(Debug, Clone, clap::Args)]
pub struct ReplicateArgs {
    /// Variants to run (comma-separated). A row label `VARIANT-NAME` (e.g. `cawm-imagenet`)
    /// runs VARIANT as a row of its own, with the overrides scoped to the label
    /// (`--set cawm-imagenet:context_encoder=efficientnet-lite0`).
    #[arg(long, value_delimiter = ',', default_value = "cawm,byol,oracle,noise")]
    pub variants: Vec<String>,
    /// Number of seeds per variant (seeds 0 .. N-1).
    #[arg(long, default_value_t = 6)]
    pub seeds: u64,
    /// Training episodes per run (the paper: 4000).
    #[arg(long, default_value_t = 4000)]
    pub episodes: u64,
    /// Train on these tasks only (comma-separated); default all.
    #[arg(long, value_delimiter = ',')]
    pub tasks: Vec<u16>,
    /// Runs at a time (default: the number of cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// The results folder.
    #[arg(long, default_value = "results")]
    pub out: PathBuf,
    /// Network size preset of every run.
    #[arg(long, default_value = "small")]
    pub preset: String,
    /// `key=value` config overrides passed to every run (`cawm-train train --set`);
    /// `variant:key=value` passes one to that variant's runs only.
    #[arg(long = "set", value_name = "[VARIANT:]KEY=VALUE")]
    pub set: Vec<String>,
    /// Compute device of every run (`cawm-train train --device`): cpu or wgpu.
    #[arg(long)]
    pub device: Option<String>,
    /// Write the summary of the runs already in --out, start nothing.
    #[arg(long)]
    pub summary_only: bool,
    /// Collect the grid in DIR, however it ran (here or on a cluster): the summary and figures
    /// of the runs its `grid.toml` lists, starting nothing (without a grid.toml: the grid of
    /// the other flags).
    #[arg(long, value_name = "DIR")]
    pub summarize: Option<PathBuf>,
    /// The grid folder (the same as --out).
    #[arg(value_name = "DIR")]
    pub dir: Option<PathBuf>,
    /// Writing the grid as a cluster job array instead of running it.
    #[command(flatten)]
    pub slurm: crate::slurm::SlurmArgs,
    /// The `cawm-train` executable to run (default: this one).
    #[arg(long, hide = true)]
    pub train_bin: Option<PathBuf>,
}

/// Why `replicate` could not go on (a failed run is not an error: it is reported).
#[derive(Debug, thiserror::Error)]
pub enum ReplicateError {
    /// A command-line value is unusable.
    #[error("{0}")]
    Usage(String),
    /// A results file could not be written.
    #[error(transparent)]
    Run(#[from] RunError),
    /// A folder could not be created.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// One cell of the grid.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct RunSpec {
    /// Variant name.
    pub variant: String,
    /// Seed.
    pub seed: u64,
}

/// The variant a row label runs: the label itself, or its part before the first `-`
/// (`cawm-imagenet` runs `cawm`); `None` when that is not a variant.
pub fn base_variant(label: &str) -> Option<Variant> {
    Variant::from_name(label).or_else(|| {
        let (base, name) = label.split_once('-')?;
        (!name.is_empty()).then_some(())?;
        Variant::from_name(base)
    })
}

impl RunSpec {
    /// The variant this run trains (its row label's base, [`base_variant`]).
    pub fn base(&self) -> String {
        base_variant(&self.variant)
            .map(|v| v.name().to_string())
            .unwrap_or_else(|| self.variant.clone())
    }

    /// The run folder under `out`.
    pub fn dir(&self, out: &Path) -> PathBuf {
        out.join("runs")
            .join(format!("{}-s{}", self.variant, self.seed))
    }

    /// The log file under `out`.
    pub fn log(&self, out: &Path) -> PathBuf {
        out.join("runs")
            .join(format!("{}-s{}.log", self.variant, self.seed))
    }
}

/// What to do with a run folder.
#[derive(Clone, Debug, PartialEq)]
pub enum Plan {
    /// Finished: skip.
    Skip,
    /// Interrupted: `train --resume`.
    Resume,
    /// Not started: `train`.
    Fresh,
    /// Unusable as asked (the reason): reported as a failure.
    Refuse(String),
}

/// Decide what to do with `spec`'s folder: finished (skip), interrupted (resume), or new. The
/// folder's saved config must be `expected` (the config `train` resolves for this cell of the
/// grid, every field): a run of another config is refused, naming the fields that differ, so
/// that a summary never mixes configs.
pub fn plan(spec: &RunSpec, out: &Path, expected: &TrainConfig) -> Plan {
    let dir = spec.dir(out);
    let config = dir.join("config.toml");
    if !config.is_file() {
        return if dir.join("final_eval.json").is_file() {
            Plan::Refuse(format!(
                "{}: a final_eval.json without a config.toml",
                dir.display()
            ))
        } else {
            Plan::Fresh
        };
    }
    let saved = match std::fs::read_to_string(&config)
        .map_err(|e| e.to_string())
        .and_then(|t| TrainConfig::from_toml(&t))
    {
        Ok(c) => c,
        Err(e) => return Plan::Refuse(format!("{}: {e}", config.display())),
    };
    let differ = differing_fields(&saved, expected);
    if !differ.is_empty() {
        return Plan::Refuse(format!(
            "{}: a run of another config (fields {}); move it away to rerun",
            config.display(),
            differ.join(", ")
        ));
    }
    if dir.join("final_eval.json").is_file() {
        Plan::Skip
    } else {
        Plan::Resume
    }
}

/// The names of the config fields whose values differ (manifests compared as absolute paths:
/// a run records its manifest absolutely, older runs as given).
pub fn differing_fields(a: &TrainConfig, b: &TrainConfig) -> Vec<String> {
    let table = |c: &TrainConfig| -> toml::Table {
        let mut c = c.clone();
        if let Ok(m) = std::path::absolute(&c.manifest) {
            c.manifest = m;
        }
        toml::from_str(&c.to_toml()).expect("a config parses")
    };
    let (ta, tb) = (table(a), table(b));
    let mut keys: Vec<&String> = ta.keys().chain(tb.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .filter(|k| ta.get(*k) != tb.get(*k))
        .cloned()
        .collect()
}

/// `variant:key=value` split into its variant and `key=value` (`None` for an override without
/// a variant). Only a `:` before the `=` counts, so values may contain one.
fn scoped(kv: &str) -> Option<(&str, &str)> {
    let key_end = kv.find('=').unwrap_or(kv.len());
    let colon = kv[..key_end].find(':')?;
    Some((&kv[..colon], &kv[colon + 1..]))
}

/// The `--set` overrides of one variant's runs: the unscoped ones and those scoped to it. A
/// scoped override (`cawm:dino_pretrain_steps=3000`) changes one variant and leaves the others'
/// configs those of runs made without it, so their finished runs are still skipped.
pub fn overrides_for(set: &[String], variant: &str) -> Vec<String> {
    set.iter()
        .filter_map(|kv| match scoped(kv) {
            None => Some(kv.clone()),
            Some((v, rest)) => (v == variant).then(|| rest.to_string()),
        })
        .collect()
}

/// The config `cawm-train train` resolves for one cell of the grid.
pub fn expected_config(
    args: &ReplicateArgs,
    spec: &RunSpec,
) -> Result<TrainConfig, ReplicateError> {
    let train_args = crate::train::TrainArgs {
        config: crate::train::ConfigFlags {
            preset: Some(args.preset.clone()),
            variant: Some(spec.base()),
            seed: Some(spec.seed),
            tasks: args.tasks.clone(),
            episodes: Some(args.episodes),
            config: None,
            device: args.device.clone(),
            set: overrides_for(&args.set, &spec.variant),
        },
        out: spec.dir(&args.out),
        resume: false,
        manifest: None,
        stop_after: None,
        quiet: true,
    };
    crate::train::resolve_config(&train_args).map_err(|e| ReplicateError::Usage(e.to_string()))
}

/// How one run ended, as the summary reports it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunOutcome {
    /// Variant name.
    pub variant: String,
    /// Seed.
    pub seed: u64,
    /// `finished`, `skipped` (finished before this call; a summary only says `finished`), or
    /// `failed`.
    pub status: String,
    /// Final success rate (finished runs).
    pub success_rate: Option<f64>,
    /// Final mean steps (finished runs).
    pub mean_steps: Option<f64>,
    /// Area under the evaluation success curve ([`success_auc`]); `None` for a failed run and
    /// for a finished one whose `metrics.csv` has no periodic evaluation (a run made before
    /// the summaries had AUC reads the same: its `metrics.csv` is read again).
    #[serde(default)]
    pub auc: Option<f64>,
    /// How many evaluations `auc` averages.
    #[serde(default)]
    pub auc_evals: usize,
    /// How the context encoder started (cawm).
    pub context_init: Option<String>,
    /// Why it failed (exit status and the end of its log).
    pub error: Option<String>,
}

/// Mean and 95% confidence half-width (t distribution, n - 1 degrees of freedom) of `x`;
/// the half-width is `None` below two values.
///
/// # Example
///
/// `[1, 2, 3]`: mean 2, sample sd 1, half-width `4.303 * 1 / sqrt(3) = 2.484`.
pub fn mean_ci95(x: &[f64]) -> (f64, Option<f64>) {
    let n = x.len();
    if n == 0 {
        return (f64::NAN, None);
    }
    let mean = x.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, None);
    }
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    (mean, Some(t975(n - 1) * var.sqrt() / (n as f64).sqrt()))
}

/// The 97.5% quantile of Student's t with `df` degrees of freedom (table to 30, then an
/// interpolation towards 1.96).
pub fn t975(df: usize) -> f64 {
    const T: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::NAN,
        1..=30 => T[df - 1],
        _ => 1.96 + (2.042 - 1.96) * 30.0 / df as f64,
    }
}

/// `(episode, success rate)` of every periodic evaluation in a run's `metrics.csv` (its
/// `episode` and `eval/success_rate` columns; rows with a missing or unparsable value are left
/// out).
fn periodic_success(cols: &Columns) -> Vec<(f64, f64)> {
    let (Some(x), Some(y)) = (cols.get("episode"), cols.get("eval/success_rate")) else {
        return Vec::new();
    };
    x.iter()
        .zip(y)
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .map(|(&x, &y)| (x, y))
        .collect()
}

/// Area under one run's evaluation success curve, as the mean of its evaluations, and how
/// many it averages; `None` without a periodic evaluation.
///
/// The evaluations that count: every periodic one (`periodic`, `(episodes trained, success)`
/// from `metrics.csv`, one every `eval_every_episodes` training episodes, taken at the first
/// PPO-update boundary past each multiple), and the final one (`final_eval`, `(episodes
/// trained, success)` from `final_eval.json`, >= 50 starts per task). The final evaluation is
/// of the same agent as the last periodic one when both sit at the same episode count (a run
/// whose length is a multiple of the cadence): then it replaces that one (the same agent, more
/// starts), so no agent counts twice; otherwise it is one more point. The mean is unweighted:
/// the points are evenly spaced in training episodes (to within one update), so it is the area
/// under the step curve over episodes divided by the span, in [0, 1], comparable between runs
/// of the same cadence and length only.
///
/// # Example
///
/// Periodic `(200, 0.1), (400, 0.3), (600, 0.5)`, final `(600, 0.6)`: the final replaces the
/// last, `(0.1 + 0.3 + 0.6) / 3 = 0.3333` over 3. Final `(700, 0.6)` instead: one more point,
/// `(0.1 + 0.3 + 0.5 + 0.6) / 4 = 0.375` over 4.
pub fn success_auc(periodic: &[(f64, f64)], final_eval: (f64, f64)) -> Option<(f64, usize)> {
    let (&(last_x, _), earlier) = periodic.split_last()?;
    let mut values: Vec<f64> = earlier.iter().map(|p| p.1).collect();
    if final_eval.0 > last_x {
        values.push(periodic[periodic.len() - 1].1);
    }
    values.push(final_eval.1);
    Some((
        values.iter().sum::<f64>() / values.len() as f64,
        values.len(),
    ))
}

/// One seed's difference `variant - baseline` (same seed): final success, and AUC where both
/// runs have one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedDifference {
    /// The seed.
    pub seed: u64,
    /// Final success rate of the variant minus that of the baseline.
    pub success: f64,
    /// AUC of the variant minus that of the baseline (`None` if either has none).
    pub auc: Option<f64>,
}

/// The paired differences `variant - baseline` over the seeds where both finished.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairedDifference {
    /// The variant.
    pub variant: String,
    /// The reference it is compared with (`byol` or `oracle`).
    pub baseline: String,
    /// Seeds with both runs finished (the final-success statistics are over these).
    pub pairs: usize,
    /// Mean over seeds of the final-success difference.
    pub success_diff_mean: Option<f64>,
    /// Its 95% CI half-width (t distribution, `pairs - 1` degrees of freedom; `None` below 2).
    pub success_diff_ci95: Option<f64>,
    /// Seeds where both runs have an AUC (the AUC statistics are over these).
    pub auc_pairs: usize,
    /// Mean over seeds of the AUC difference.
    pub auc_diff_mean: Option<f64>,
    /// Its 95% CI half-width.
    pub auc_diff_ci95: Option<f64>,
    /// The difference of every seed.
    pub per_seed: Vec<SeedDifference>,
}

/// The paired differences `variant - baseline` of `outcomes`: each seed that finished in both
/// gives one difference (a seed that failed in either is left out, not imputed), and the mean
/// and 95% CI are over those differences (a paired t interval, narrower than the two variants'
/// CIs whenever the seeds share luck).
///
/// # Example
///
/// Variant successes `0.5, 0.6, 0.7` and baseline `0.4, 0.4, 0.6` on seeds 0, 1, 2: differences
/// `0.1, 0.2, 0.1`, mean `0.1333`, sample sd `sqrt((2 * 0.0333^2 + 0.0667^2) / 2) = 0.05774`,
/// half-width `4.303 * 0.05774 / sqrt(3) = 4.303 / 30 = 0.1434`.
pub fn paired_difference(
    outcomes: &[RunOutcome],
    variant: &str,
    baseline: &str,
) -> PairedDifference {
    let finished = |v: &str, seed: u64| {
        outcomes
            .iter()
            .find(|o| o.variant == v && o.seed == seed && o.success_rate.is_some())
    };
    let mut seeds: Vec<u64> = outcomes
        .iter()
        .filter(|o| o.variant == variant)
        .map(|o| o.seed)
        .collect();
    seeds.sort_unstable();
    seeds.dedup();
    let per_seed: Vec<SeedDifference> = seeds
        .into_iter()
        .filter_map(|seed| {
            let (a, b) = (finished(variant, seed)?, finished(baseline, seed)?);
            Some(SeedDifference {
                seed,
                success: a.success_rate? - b.success_rate?,
                auc: a.auc.zip(b.auc).map(|(x, y)| x - y),
            })
        })
        .collect();
    let s: Vec<f64> = per_seed.iter().map(|d| d.success).collect();
    let a: Vec<f64> = per_seed.iter().filter_map(|d| d.auc).collect();
    let (sm, sc) = mean_ci95(&s);
    let (am, ac) = mean_ci95(&a);
    PairedDifference {
        variant: variant.into(),
        baseline: baseline.into(),
        pairs: s.len(),
        success_diff_mean: (!s.is_empty()).then_some(sm),
        success_diff_ci95: sc,
        auc_pairs: a.len(),
        auc_diff_mean: (!a.is_empty()).then_some(am),
        auc_diff_ci95: ac,
        per_seed,
    }
}

struct Running {
    spec: RunSpec,
    child: Child,
    started: Instant,
}

/// The arguments of the `cawm-train` call that runs `spec` into its folder: `train --out DIR
/// --quiet` and either `--resume` or the cell's flags. One definition for the local grid and
/// the cluster's job array, so that both make the same runs.
pub fn train_command(spec: &RunSpec, args: &ReplicateArgs, resume: bool) -> Vec<OsString> {
    let mut a: Vec<OsString> = vec!["train".into(), "--out".into()];
    a.push(spec.dir(&args.out).into_os_string());
    // Not --quiet: the run's log keeps its configuration and context lines for diagnosis (no
    // progress bar is drawn into a file).
    let mut push = |k: &str, v: String| a.extend([k.into(), v.into()]);
    if resume {
        a.push("--resume".into());
        return a;
    }
    push("--preset", args.preset.clone());
    push("--variant", spec.base());
    push("--seed", spec.seed.to_string());
    push("--episodes", args.episodes.to_string());
    if !args.tasks.is_empty() {
        let t: Vec<String> = args.tasks.iter().map(u16::to_string).collect();
        push("--tasks", t.join(","));
    }
    if let Some(d) = &args.device {
        push("--device", d.clone());
    }
    for kv in overrides_for(&args.set, &spec.variant) {
        push("--set", kv);
    }
    a
}

/// The cells of the grid, variant by variant in the order asked, seeds 0 .. N-1.
pub fn specs(args: &ReplicateArgs) -> Vec<RunSpec> {
    args.variants
        .iter()
        .flat_map(|v| {
            (0..args.seeds).map(move |seed| RunSpec {
                variant: v.clone(),
                seed,
            })
        })
        .collect()
}

fn spawn(
    bin: &Path,
    spec: &RunSpec,
    args: &ReplicateArgs,
    resume: bool,
    threads: usize,
) -> Result<Child, String> {
    let log = std::fs::File::create(spec.log(&args.out)).map_err(|e| e.to_string())?;
    let err = log.try_clone().map_err(|e| e.to_string())?;
    let mut cmd = Command::new(bin);
    cmd.args(train_command(spec, args, resume));
    cmd.env("RAYON_NUM_THREADS", threads.to_string())
        .stdin(Stdio::null())
        .stdout(log)
        .stderr(err);
    cmd.spawn()
        .map_err(|e| format!("cannot run {}: {e}", bin.display()))
}

fn log_tail(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().rev().take(5).collect();
    lines.into_iter().rev().collect::<Vec<_>>().join(" | ")
}

fn read_final(dir: &Path) -> Option<FinalEval> {
    let text = std::fs::read_to_string(dir.join("final_eval.json")).ok()?;
    crate::strict_json::from_str(&text).ok()
}

/// Run the grid (or only summarize it) and write the summary; progress lines go to `log`.
/// Returns the outcome of every run.
pub fn run(args: &ReplicateArgs, log: &mut dyn Write) -> Result<Vec<RunOutcome>, ReplicateError> {
    if let Some(dir) = &args.summarize {
        return run(&crate::grid::summary_args(dir, args)?, log);
    }
    let args = &crate::grid::with_dir(args)?;
    Preset::from_name(&args.preset).ok_or_else(|| {
        ReplicateError::Usage(format!(
            "--preset {}: expected tiny, small or paper",
            excerpt(&args.preset)
        ))
    })?;
    for v in &args.variants {
        if base_variant(v).is_none() {
            return Err(ReplicateError::Usage(format!(
                "--variants: {}: expected cawm, byol, oracle or noise, or a row label \
                 VARIANT-NAME (e.g. cawm-imagenet)",
                excerpt(v)
            )));
        }
    }
    for (v, _) in args.set.iter().filter_map(|kv| scoped(kv)) {
        if !args.variants.iter().any(|r| r == v) && Variant::from_name(v).is_none() {
            let v = excerpt(v);
            return Err(ReplicateError::Usage(format!(
                "--set {v}:...: {v} is neither a variant nor a row of --variants"
            )));
        }
    }
    if args.seeds == 0 || args.episodes == 0 {
        return Err(ReplicateError::Usage(
            "--seeds and --episodes must be at least 1".into(),
        ));
    }
    let runs_dir = args.out.join("runs");
    std::fs::create_dir_all(&runs_dir).map_err(|source| ReplicateError::Io {
        path: runs_dir.clone(),
        source,
    })?;
    if let Some(scheduler) = &args.slurm.emit {
        crate::slurm::emit(args, scheduler, log)?;
        return Ok(Vec::new());
    }
    if !args.summary_only {
        let held = crate::grid::Grid::read(&args.out)?;
        crate::grid::Grid::of(args)
            .joined_with(held)
            .write(&args.out)?;
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = args.jobs.unwrap_or(cores).max(1);
    let threads = (cores / jobs).max(1);
    let bin = match &args.train_bin {
        Some(b) => b.clone(),
        None => std::env::current_exe()
            .map_err(|e| ReplicateError::Usage(format!("cannot find this executable: {e}")))?,
    };
    let specs = specs(args);
    let mut outcomes: BTreeMap<(usize, u64), RunOutcome> = BTreeMap::new();
    let order = |spec: &RunSpec| {
        (
            args.variants
                .iter()
                .position(|v| *v == spec.variant)
                .unwrap_or(0),
            spec.seed,
        )
    };
    let mut queue: Vec<(RunSpec, bool)> = Vec::new();
    for spec in &specs {
        let outcome = |status: &str, error: Option<String>| RunOutcome {
            variant: spec.variant.clone(),
            seed: spec.seed,
            status: status.into(),
            success_rate: None,
            mean_steps: None,
            auc: None,
            auc_evals: 0,
            context_init: None,
            error,
        };
        let expected = expected_config(args, spec)?;
        match plan(spec, &args.out, &expected) {
            Plan::Skip => {
                let status = if args.summary_only {
                    "finished"
                } else {
                    "skipped"
                };
                outcomes.insert(order(spec), finished(spec, &args.out, status));
            }
            Plan::Refuse(why) => {
                outcomes.insert(order(spec), outcome("failed", Some(why)));
            }
            Plan::Resume if !args.summary_only => queue.push((spec.clone(), true)),
            Plan::Fresh if !args.summary_only => queue.push((spec.clone(), false)),
            Plan::Resume | Plan::Fresh => {
                outcomes.insert(
                    order(spec),
                    outcome(
                        "failed",
                        Some(
                            "not finished: no final_eval.json (summary only, nothing started)"
                                .into(),
                        ),
                    ),
                );
            }
        }
    }
    let skipped = outcomes.values().filter(|o| o.status == "skipped").count();
    let _ = writeln!(
        log,
        "replicate: {} runs ({} finished before, {} to run), {jobs} at a time, {threads} threads each",
        specs.len(),
        skipped,
        queue.len()
    );
    queue.reverse(); // pop from the end in grid order
    let total = queue.len();
    let mut done = 0usize;
    let mut running: Vec<Running> = Vec::new();
    while !queue.is_empty() || !running.is_empty() {
        while running.len() < jobs {
            let Some((spec, resume)) = queue.pop() else {
                break;
            };
            match spawn(&bin, &spec, args, resume, threads) {
                Ok(child) => {
                    let _ = writeln!(
                        log,
                        "start {} seed {}{}",
                        spec.variant,
                        spec.seed,
                        if resume { " (resume)" } else { "" }
                    );
                    running.push(Running {
                        spec,
                        child,
                        started: Instant::now(),
                    });
                }
                Err(e) => {
                    done += 1;
                    outcomes.insert(
                        order(&spec),
                        RunOutcome {
                            variant: spec.variant.clone(),
                            seed: spec.seed,
                            status: "failed".into(),
                            success_rate: None,
                            mean_steps: None,
                            auc: None,
                            auc_evals: 0,
                            context_init: None,
                            error: Some(e),
                        },
                    );
                }
            }
        }
        let mut i = 0;
        while i < running.len() {
            match running[i].child.try_wait() {
                Ok(None) => i += 1,
                result => {
                    let r = running.swap_remove(i);
                    done += 1;
                    let secs = r.started.elapsed().as_secs_f64();
                    let ok = matches!(result, Ok(Some(s)) if s.success());
                    let o = if ok {
                        finished(&r.spec, &args.out, "finished")
                    } else {
                        let status = match result {
                            Ok(Some(s)) => s.to_string(),
                            Ok(None) => unreachable!("handled above"),
                            Err(e) => e.to_string(),
                        };
                        RunOutcome {
                            variant: r.spec.variant.clone(),
                            seed: r.spec.seed,
                            status: "failed".into(),
                            success_rate: None,
                            mean_steps: None,
                            auc: None,
                            auc_evals: 0,
                            context_init: None,
                            error: Some(format!("{status}: {}", log_tail(&r.spec.log(&args.out)))),
                        }
                    };
                    let _ = writeln!(
                        log,
                        "[{done}/{total}] {} seed {}: {} in {secs:.0} s{}",
                        r.spec.variant,
                        r.spec.seed,
                        o.status,
                        o.success_rate
                            .map_or(String::new(), |s| format!(", final success {s:.3}"))
                    );
                    outcomes.insert(order(&r.spec), o);
                }
            }
        }
        if !running.is_empty() {
            std::thread::sleep(Duration::from_millis(200));
        }
    }
    let outcomes: Vec<RunOutcome> = outcomes.into_values().collect();
    write_summary(args, &outcomes)?;
    let _ = writeln!(log, "summary: {}", args.out.join("summary.md").display());
    Ok(outcomes)
}

fn finished(spec: &RunSpec, out: &Path, status: &str) -> RunOutcome {
    let dir = spec.dir(out);
    match read_final(&dir) {
        Some(f) => {
            let periodic = read_metrics(&dir.join("metrics.csv"))
                .map(|c| periodic_success(&c))
                .unwrap_or_default();
            let fin = (f.episodes_trained as f64, f.success_rate);
            let auc = success_auc(&periodic, fin);
            RunOutcome {
                variant: spec.variant.clone(),
                seed: spec.seed,
                status: status.into(),
                success_rate: Some(f.success_rate),
                mean_steps: Some(f.mean_steps),
                auc: auc.map(|a| a.0),
                auc_evals: auc.map_or(0, |a| a.1),
                context_init: f.context_init,
                error: None,
            }
        }
        None => RunOutcome {
            variant: spec.variant.clone(),
            seed: spec.seed,
            status: "failed".into(),
            success_rate: None,
            mean_steps: None,
            auc: None,
            auc_evals: 0,
            context_init: None,
            error: Some("exited without a readable final_eval.json".into()),
        },
    }
}

/// One variant's line of the summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VariantSummary {
    /// Variant name.
    pub variant: String,
    /// Finished runs (the statistics are over these).
    pub runs: usize,
    /// Failed runs.
    pub failed: usize,
    /// Mean final success rate over seeds (`None` without a finished run).
    pub success_mean: Option<f64>,
    /// 95% CI half-width of the success rate (`None` below 2 runs).
    pub success_ci95: Option<f64>,
    /// Mean final mean-steps over seeds.
    pub steps_mean: Option<f64>,
    /// 95% CI half-width of the mean steps.
    pub steps_ci95: Option<f64>,
    /// Finished runs with an AUC (the AUC statistics are over these; fewer than `runs` when
    /// some runs have no periodic evaluation).
    #[serde(default)]
    pub auc_runs: usize,
    /// Mean over seeds of the area under the evaluation success curve ([`success_auc`]).
    #[serde(default)]
    pub auc_mean: Option<f64>,
    /// 95% CI half-width of the AUC (t distribution, `auc_runs - 1` degrees of freedom).
    #[serde(default)]
    pub auc_ci95: Option<f64>,
    /// How the context encoder started (cawm), from the runs.
    pub context_init: Option<String>,
}

/// The whole `summary.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Summary {
    /// Preset of the runs.
    pub preset: String,
    /// Training episodes per run.
    pub episodes: u64,
    /// Tasks (empty: all).
    pub tasks: Vec<u16>,
    /// Config overrides given to every run.
    pub overrides: Vec<String>,
    /// Per variant, in the order asked.
    pub variants: Vec<VariantSummary>,
    /// Random-policy success rate and mean steps, and the known-target mean steps (from the
    /// runs' final evaluations; `None` when no run finished).
    pub random_success_rate: Option<f64>,
    /// See `random_success_rate`.
    pub random_mean_steps: Option<f64>,
    /// See `random_success_rate`.
    pub optimal_mean_steps: Option<f64>,
    /// Paired differences per seed: `variant - byol` for every other variant asked, then
    /// `variant - oracle` for every variant but those two (none for a reference not asked).
    #[serde(default)]
    pub paired: Vec<PairedDifference>,
    /// Every run.
    pub runs: Vec<RunOutcome>,
}

/// The paired baseline: every variant is compared with the same-seed run of this one.
pub const BASELINE: &str = "byol";

/// The paper's second reference: CaWM ~ oracle says a context variant should match the
/// same-seed run of the oracle, so every variant but the two references is compared with it too.
pub const ORACLE: &str = "oracle";

/// `variant - byol` for every asked variant but byol, then `variant - oracle` for every asked
/// variant but byol and the oracle, each in the order asked; a reference that was not asked
/// gives none.
fn paired_section(variants: &[String], outcomes: &[RunOutcome]) -> Vec<PairedDifference> {
    let asked = |r: &str| variants.iter().any(|v| v == r);
    let against = |reference: &str, skip: &[&str]| -> Vec<PairedDifference> {
        if !asked(reference) {
            return Vec::new();
        }
        variants
            .iter()
            .filter(|v| !skip.contains(&v.as_str()))
            .map(|v| paired_difference(outcomes, v, reference))
            .collect()
    };
    let mut section = against(BASELINE, &[BASELINE]);
    section.extend(against(ORACLE, &[BASELINE, ORACLE]));
    section
}

fn ci(x: Option<f64>) -> String {
    x.map_or("n/a".into(), |v| format!("{v:.3}"))
}

/// Summarize `outcomes` into `args.out`: `summary.{md,csv,json}` and the figures.
pub fn write_summary(args: &ReplicateArgs, outcomes: &[RunOutcome]) -> Result<(), ReplicateError> {
    let mut variants = Vec::new();
    for v in &args.variants {
        let ok: Vec<&RunOutcome> = outcomes
            .iter()
            .filter(|o| &o.variant == v && o.success_rate.is_some())
            .collect();
        let failed = outcomes
            .iter()
            .filter(|o| &o.variant == v && o.status == "failed")
            .count();
        let s: Vec<f64> = ok.iter().filter_map(|o| o.success_rate).collect();
        let m: Vec<f64> = ok.iter().filter_map(|o| o.mean_steps).collect();
        let (success_mean, success_ci95) = mean_ci95(&s);
        let (steps_mean, steps_ci95) = mean_ci95(&m);
        let a: Vec<f64> = ok.iter().filter_map(|o| o.auc).collect();
        let (auc_mean, auc_ci95) = mean_ci95(&a);
        let some = |m: f64| (!ok.is_empty()).then_some(m);
        variants.push(VariantSummary {
            variant: v.clone(),
            runs: ok.len(),
            failed,
            success_mean: some(success_mean),
            success_ci95,
            steps_mean: some(steps_mean),
            steps_ci95,
            auc_runs: a.len(),
            auc_mean: (!a.is_empty()).then_some(auc_mean),
            auc_ci95,
            context_init: ok.iter().find_map(|o| o.context_init.clone()),
        });
    }
    let refs = outcomes
        .iter()
        .filter(|o| o.success_rate.is_some())
        .find_map(|o| {
            read_final(
                &RunSpec {
                    variant: o.variant.clone(),
                    seed: o.seed,
                }
                .dir(&args.out),
            )
        })
        .map(|f| f.references);
    let summary = Summary {
        preset: args.preset.clone(),
        episodes: args.episodes,
        tasks: args.tasks.clone(),
        overrides: args.set.clone(),
        variants,
        random_success_rate: refs.as_ref().map(|r| r.random_success_rate),
        random_mean_steps: refs.as_ref().map(|r| r.random_mean_steps),
        optimal_mean_steps: refs.as_ref().map(|r| r.optimal_mean_steps),
        paired: paired_section(&args.variants, outcomes),
        runs: outcomes.to_vec(),
    };
    let out = &args.out;
    let json = serde_json::to_string_pretty(&summary).expect("a summary serializes");
    write_atomic(&out.join("summary.json"), json.as_bytes())?;
    write_atomic(&out.join("summary.csv"), summary_csv(&summary).as_bytes())?;
    write_atomic(&out.join("summary.md"), summary_md(&summary).as_bytes())?;
    draw_figures(args, &summary)?;
    Ok(())
}

fn summary_csv(s: &Summary) -> String {
    let mut t = String::from(
        "variant,runs,failed,success_mean,success_ci95,steps_mean,steps_ci95,auc_runs,auc_mean,auc_ci95\n",
    );
    let o = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v}"));
    for v in &s.variants {
        t.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{}\n",
            v.variant,
            v.runs,
            v.failed,
            o(v.success_mean),
            o(v.success_ci95),
            o(v.steps_mean),
            o(v.steps_ci95),
            v.auc_runs,
            o(v.auc_mean),
            o(v.auc_ci95)
        ));
    }
    t.push_str(&format!(
        "random policy,,,{},,{},,,,\n",
        o(s.random_success_rate),
        o(s.random_mean_steps)
    ));
    t.push_str(&format!(
        "known target,,,1,,{},,,,\n",
        o(s.optimal_mean_steps)
    ));
    for p in &s.paired {
        t.push_str(&format!(
            "{} - {} (paired),{},,{},{},,,{},{},{}\n",
            p.variant,
            p.baseline,
            p.pairs,
            o(p.success_diff_mean),
            o(p.success_diff_ci95),
            p.auc_pairs,
            o(p.auc_diff_mean),
            o(p.auc_diff_ci95)
        ));
    }
    t
}

fn summary_md(s: &Summary) -> String {
    let tasks = if s.tasks.is_empty() {
        "all tasks".to_string()
    } else {
        format!("tasks {:?}", s.tasks)
    };
    let mut t = format!(
        "# Replication: {} preset, {} training episodes per run, {tasks}\n\n",
        s.preset, s.episodes
    );
    if !s.overrides.is_empty() {
        t.push_str(&format!(
            "Config overrides: `{}`\n\n",
            s.overrides.join("`, `")
        ));
    }
    t.push_str("Final evaluation (>= 50 fixed starts per task); mean over seeds +- 95% CI (t distribution). \
        AUC: the area under the evaluation success curve, the mean of a run's evaluations (every periodic one, \
        the final one replacing the last periodic one when they are of the same agent), then mean over seeds.\n\n");
    t.push_str(
        "| variant | runs | failed | final success | mean steps | success AUC | context encoder |\n",
    );
    t.push_str("|---|---:|---:|---:|---:|---:|---|\n");
    let pm = |m: Option<f64>, c: Option<f64>| match m {
        None => "n/a".to_string(),
        Some(m) => format!("{m:.3} +- {}", ci(c)),
    };
    for v in &s.variants {
        // An AUC over fewer runs than the final success says so.
        let partial = if v.auc_runs < v.runs {
            format!(" ({} of {} runs)", v.auc_runs, v.runs)
        } else {
            String::new()
        };
        t.push_str(&format!(
            "| {} | {} | {} | {} | {} | {}{partial} | {} |\n",
            v.variant,
            v.runs,
            v.failed,
            pm(v.success_mean, v.success_ci95),
            pm(v.steps_mean, v.steps_ci95),
            pm(v.auc_mean, v.auc_ci95),
            v.context_init.as_deref().unwrap_or("-")
        ));
    }
    t.push_str(&format!(
        "| random policy | | | {} | {} | | |\n| known target | | | 1 | {} | | |\n",
        ci(s.random_success_rate),
        ci(s.random_mean_steps),
        ci(s.optimal_mean_steps)
    ));
    let no_auc: Vec<String> = s
        .runs
        .iter()
        .filter(|o| o.success_rate.is_some() && o.auc.is_none())
        .map(|o| format!("{} seed {}", o.variant, o.seed))
        .collect();
    if !no_auc.is_empty() {
        t.push_str(&format!(
            "\nNo AUC (no periodic evaluation in the run's metrics.csv: a run without one, or \
             `eval_every_episodes` above its length): {}.\n",
            no_auc.join(", ")
        ));
    }
    if !s.paired.is_empty() {
        t.push_str(
            "\n## Paired differences (same seed)\n\nEach seed finished in both variants gives one \
             difference; mean over seeds +- 95% CI (t distribution).\n\n\
             | difference | seeds | final success | seeds with AUC | success AUC |\n\
             |---|---:|---:|---:|---:|\n",
        );
        for p in &s.paired {
            t.push_str(&format!(
                "| {} - {} | {} | {} | {} | {} |\n",
                p.variant,
                p.baseline,
                p.pairs,
                pm(p.success_diff_mean, p.success_diff_ci95),
                p.auc_pairs,
                pm(p.auc_diff_mean, p.auc_diff_ci95)
            ));
        }
    }
    let failed: Vec<&RunOutcome> = s.runs.iter().filter(|o| o.status == "failed").collect();
    if !failed.is_empty() {
        t.push_str("\n## Failed runs\n\n");
        for o in failed {
            t.push_str(&format!(
                "- {} seed {}: {}\n",
                o.variant,
                o.seed,
                o.error.as_deref().unwrap_or("unknown")
            ));
        }
    }
    t.push_str("\n## Runs\n\n| variant | seed | status | final success | mean steps | success AUC (evaluations) |\n|---|---:|---|---:|---:|---:|\n");
    for o in &s.runs {
        t.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} |\n",
            o.variant,
            o.seed,
            o.status,
            ci(o.success_rate),
            o.mean_steps.map_or("n/a".into(), |v| format!("{v:.2}")),
            o.auc
                .map_or("n/a".into(), |a| format!("{a:.3} ({})", o.auc_evals))
        ));
    }
    t
}

/// A run's metrics.csv: the columns by name.
type Columns = BTreeMap<String, Vec<f64>>;

/// A run's metrics.csv as columns by name.
fn read_metrics(path: &Path) -> Option<Columns> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next()?.split(',').collect();
    let mut cols: BTreeMap<String, Vec<f64>> =
        header.iter().map(|h| (h.to_string(), Vec::new())).collect();
    for line in lines {
        for (h, v) in header.iter().zip(line.split(',')) {
            cols.get_mut(*h)?.push(v.parse().unwrap_or(f64::NAN));
        }
    }
    Some(cols)
}

/// Mean and 95% CI band over the runs of one column, at the episodes every run evaluated.
fn aggregate(runs: &[Columns], column: &str, label: &str, colour: usize) -> Option<Series> {
    let with: Vec<&Columns> = runs.iter().filter(|r| r.contains_key(column)).collect();
    if with.is_empty() {
        return None;
    }
    let n = with
        .iter()
        .map(|r| r["episode"].len().min(r[column].len()))
        .min()?;
    let mut points = Vec::new();
    let mut band = Vec::new();
    for i in 0..n {
        let x = with[0]["episode"][i];
        if with.iter().any(|r| r["episode"][i] != x) {
            break;
        }
        let vals: Vec<f64> = with.iter().map(|r| r[column][i]).collect();
        let (m, c) = mean_ci95(&vals);
        points.push((x, m));
        let c = c.unwrap_or(0.0);
        band.push((m - c, m + c));
    }
    Some(Series {
        label: format!("{label} (n={})", with.len()),
        points,
        band: (with.len() > 1).then_some(band),
        colour: Some(colour),
    })
}

/// A mean and its 95% CI half-width, either possibly missing.
type MeanCi = (Option<f64>, Option<f64>);

fn draw_figures(args: &ReplicateArgs, s: &Summary) -> Result<(), ReplicateError> {
    let mut by_variant: Vec<(String, Vec<Columns>)> = Vec::new();
    for v in &args.variants {
        let runs: Vec<_> = s
            .runs
            .iter()
            .filter(|o| &o.variant == v && o.success_rate.is_some())
            .filter_map(|o| {
                read_metrics(
                    &RunSpec {
                        variant: o.variant.clone(),
                        seed: o.seed,
                    }
                    .dir(&args.out)
                    .join("metrics.csv"),
                )
            })
            .collect();
        by_variant.push((v.clone(), runs));
    }
    let series = |col: &str| -> Vec<Series> {
        by_variant
            .iter()
            .enumerate()
            .filter_map(|(i, (v, runs))| aggregate(runs, col, v, i))
            .collect()
    };
    let refs = |random: Option<f64>, optimal: Option<f64>| -> Vec<Reference> {
        let mut r = Vec::new();
        if let Some(v) = random {
            r.push(Reference {
                label: "random policy".into(),
                value: v,
            });
        }
        if let Some(v) = optimal {
            r.push(Reference {
                label: "known target".into(),
                value: v,
            });
        }
        r
    };
    let title = format!(
        "{} preset, {} episodes, mean and 95% CI over seeds",
        s.preset, s.episodes
    );
    let out = &args.out;
    crate::plot::draw_panels(
        &out.join("curves.png"),
        &title,
        &[
            Panel {
                title: "evaluation success rate".into(),
                y_label: "success rate".into(),
                y_range: (0.0, 1.05),
                series: series("eval/success_rate"),
                references: refs(s.random_success_rate, Some(1.0)),
            },
            Panel {
                title: "evaluation mean steps (failures = 25)".into(),
                y_label: "steps".into(),
                y_range: (0.0, 26.0),
                series: series("eval/mean_steps"),
                references: refs(s.random_mean_steps, s.optimal_mean_steps),
            },
        ],
    )?;
    let bars = |f: &dyn Fn(&VariantSummary) -> MeanCi| -> Vec<crate::plot::Bar> {
        s.variants
            .iter()
            .enumerate()
            .filter(|(_, v)| v.runs > 0)
            .map(|(i, v)| {
                let (m, c) = f(v);
                crate::plot::Bar {
                    label: v.variant.clone(),
                    value: m.unwrap_or(0.0),
                    ci95: c,
                    colour: Some(i),
                }
            })
            .collect()
    };
    crate::plot::bar_panels(
        &out.join("final.png"),
        &format!(
            "final evaluation after {} episodes ({} preset)",
            s.episodes, s.preset
        ),
        &[
            crate::plot::BarPanel {
                title: "final success rate".into(),
                y_label: "success rate".into(),
                y_range: (0.0, 1.05),
                bars: bars(&|v| (v.success_mean, v.success_ci95)),
                references: refs(s.random_success_rate, None),
            },
            crate::plot::BarPanel {
                title: "final mean steps (failures = 25)".into(),
                y_label: "steps".into(),
                y_range: (0.0, 26.0),
                bars: bars(&|v| (v.steps_mean, v.steps_ci95)),
                references: refs(s.random_mean_steps, s.optimal_mean_steps),
            },
            crate::plot::BarPanel {
                title: "success AUC (mean of the evaluations)".into(),
                y_label: "success rate".into(),
                y_range: (0.0, 1.05),
                bars: bars(&|v| (v.auc_mean, v.auc_ci95)),
                references: refs(s.random_success_rate, None),
            },
        ],
    )?;
    let prototypes = series("context/prototypes_used");
    let k_max = prototypes
        .iter()
        .flat_map(|p| p.points.iter().map(|q| q.1))
        .fold(1.0f64, f64::max);
    crate::plot::draw_panels(
        &out.join("context.png"),
        "context quality on held-out initial observations (mean and 95% CI over seeds)",
        &[
            Panel {
                title: "nearest-centroid probe accuracy of c_task".into(),
                y_label: "accuracy".into(),
                y_range: (0.0, 1.05),
                series: series("context/probe_acc"),
                references: Vec::new(),
            },
            Panel {
                title: "NMI(teacher prototype, true task)".into(),
                y_label: "NMI".into(),
                y_range: (0.0, 1.05),
                series: series("context/nmi"),
                references: Vec::new(),
            },
            Panel {
                title: "prototypes in use".into(),
                y_label: "prototypes".into(),
                y_range: (0.0, k_max * 1.1),
                series: prototypes,
                references: Vec::new(),
            },
        ],
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(out: &Path) -> ReplicateArgs {
        ReplicateArgs {
            variants: vec!["byol".into(), "noise".into()],
            seeds: 2,
            episodes: 16,
            tasks: vec![3],
            jobs: Some(2),
            out: out.to_path_buf(),
            preset: "tiny".into(),
            set: Vec::new(),
            device: None,
            summary_only: false,
            summarize: None,
            dir: None,
            slurm: Default::default(),
            train_bin: None,
        }
    }

    #[test]
    fn a_row_label_runs_its_base_variant_with_its_own_overrides_and_folder() {
        assert_eq!(base_variant("cawm-imagenet"), Some(Variant::Cawm));
        assert_eq!(base_variant("byol"), Some(Variant::Byol));
        for bad in ["cawm-", "imagenet-cawm", "foo", ""] {
            assert_eq!(base_variant(bad), None, "{bad}");
        }
        let mut a = args(Path::new("out"));
        a.variants = vec!["cawm".into(), "cawm-imagenet".into()];
        a.set = vec![
            "cawm:dino_pretrain_steps=30".into(),
            "cawm-imagenet:context_encoder=efficientnet-lite0".into(),
        ];
        let spec = RunSpec {
            variant: "cawm-imagenet".into(),
            seed: 1,
        };
        assert_eq!(
            spec.dir(Path::new("out")),
            Path::new("out/runs/cawm-imagenet-s1")
        );
        let cmd: Vec<String> = train_command(&spec, &a, false)
            .into_iter()
            .map(|s| s.into_string().unwrap())
            .collect();
        let at = cmd.iter().position(|s| s == "--variant").unwrap();
        assert_eq!(cmd[at + 1], "cawm");
        assert!(cmd.contains(&"context_encoder=efficientnet-lite0".to_string()));
        assert!(!cmd.contains(&"dino_pretrain_steps=30".to_string()));
    }

    #[test]
    fn scoped_overrides_reach_their_variant_only() {
        let set: Vec<String> = [
            "eval_every_episodes=200",
            "cawm:dino_pretrain_steps=3000",
            "context_weights=C:/w.safetensors",
        ]
        .map(String::from)
        .to_vec();
        assert_eq!(
            overrides_for(&set, "cawm"),
            [
                "eval_every_episodes=200",
                "dino_pretrain_steps=3000",
                "context_weights=C:/w.safetensors"
            ]
        );
        assert_eq!(
            overrides_for(&set, "byol"),
            [
                "eval_every_episodes=200",
                "context_weights=C:/w.safetensors"
            ]
        );
        let dir = std::env::temp_dir().join(format!("cawm-scoped-{}", std::process::id()));
        let mut a = args(&dir);
        a.set = vec!["byol:dino_pretrain_steps=7".into()];
        let spec = |v: &str| RunSpec {
            variant: v.into(),
            seed: 0,
        };
        assert_eq!(
            expected_config(&a, &spec("byol"))
                .unwrap()
                .dino_pretrain_steps,
            7
        );
        assert_eq!(
            expected_config(&a, &spec("noise"))
                .unwrap()
                .dino_pretrain_steps,
            0
        );
        a.set = vec!["bayol:dino_pretrain_steps=7".into()];
        let err = run(&a, &mut std::io::sink()).unwrap_err().to_string();
        assert!(err.contains("bayol is neither a variant"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Hand computation in [`success_auc`]'s doc.
    #[test]
    fn the_auc_is_the_mean_of_the_evaluations_with_the_final_replacing_its_twin() {
        let periodic = [(200.0, 0.1), (400.0, 0.3), (600.0, 0.5)];
        let (a, n) = success_auc(&periodic, (600.0, 0.6)).unwrap();
        assert!((a - 1.0 / 3.0).abs() < 1e-12 && n == 3, "{a} {n}");
        let (a, n) = success_auc(&periodic, (700.0, 0.6)).unwrap();
        assert!((a - 0.375).abs() < 1e-12 && n == 4, "{a} {n}");
        // A lone final evaluation is not a curve.
        assert_eq!(success_auc(&[], (600.0, 0.6)), None);
    }

    fn outcome(variant: &str, seed: u64, success: Option<f64>, auc: Option<f64>) -> RunOutcome {
        RunOutcome {
            variant: variant.into(),
            seed,
            status: if success.is_some() {
                "finished"
            } else {
                "failed"
            }
            .into(),
            success_rate: success,
            mean_steps: success.map(|s| 25.0 * (1.0 - s)),
            auc,
            auc_evals: if auc.is_some() { 20 } else { 0 },
            context_init: None,
            error: None,
        }
    }

    /// Hand computation in [`paired_difference`]'s doc; seed 3 failed in byol and seed 2 has
    /// no cawm AUC.
    #[test]
    fn paired_differences_pair_seeds_and_skip_what_one_side_lacks() {
        let runs = [
            outcome("cawm", 0, Some(0.5), Some(0.30)),
            outcome("cawm", 1, Some(0.6), Some(0.45)),
            outcome("cawm", 2, Some(0.7), None),
            outcome("cawm", 3, Some(0.9), Some(0.9)),
            outcome("byol", 0, Some(0.4), Some(0.20)),
            outcome("byol", 1, Some(0.4), Some(0.25)),
            outcome("byol", 2, Some(0.6), Some(0.40)),
            outcome("byol", 3, None, None),
        ];
        let p = paired_difference(&runs, "cawm", "byol");
        assert_eq!(p.pairs, 3);
        assert!((p.success_diff_mean.unwrap() - 0.4 / 3.0).abs() < 1e-12);
        assert!((p.success_diff_ci95.unwrap() - 4.303 / 30.0).abs() < 1e-9);
        // AUC: seeds 0 and 1, differences 0.10 and 0.20: mean 0.15, sd 0.0707,
        // half-width 12.706 * 0.0707 / sqrt(2) = 12.706 * 0.05 = 0.6353.
        assert_eq!(p.auc_pairs, 2);
        assert!((p.auc_diff_mean.unwrap() - 0.15).abs() < 1e-12);
        assert!((p.auc_diff_ci95.unwrap() - 12.706 * 0.05).abs() < 1e-9);
        assert_eq!(
            p.per_seed.iter().map(|d| d.seed).collect::<Vec<_>>(),
            [0, 1, 2]
        );
        assert_eq!(p.per_seed[2].auc, None);
        let variants: Vec<String> = ["cawm", "byol", "oracle"].map(String::from).to_vec();
        let section = paired_section(&variants, &runs);
        let names: Vec<(&str, &str)> = section
            .iter()
            .map(|p| (p.variant.as_str(), p.baseline.as_str()))
            .collect();
        assert_eq!(
            names,
            [("cawm", "byol"), ("oracle", "byol"), ("cawm", "oracle")]
        );
        assert_eq!(section[1].pairs, 0);
        assert_eq!(section[1].success_diff_mean, None);
        assert!(paired_section(&variants[..1], &runs).is_empty());
        // Without byol, the oracle is still a reference; without either, no pairs.
        let no_byol: Vec<String> = ["cawm", "oracle", "noise"].map(String::from).to_vec();
        let names: Vec<(String, String)> = paired_section(&no_byol, &runs)
            .into_iter()
            .map(|p| (p.variant, p.baseline))
            .collect();
        assert_eq!(
            names,
            [("cawm", "oracle"), ("noise", "oracle")].map(|(a, b)| (a.into(), b.into()))
        );
        let neither: Vec<String> = ["cawm", "noise"].map(String::from).to_vec();
        assert!(paired_section(&neither, &runs).is_empty());
    }

    /// A finished run folder as `train` leaves it: config, final evaluation, and (unless
    /// `periodic` is empty) a metrics.csv with those `(episode, success)` rows.
    fn fake_run(a: &ReplicateArgs, spec: &RunSpec, success: f64, periodic: &[(f64, f64)]) {
        let dir = spec.dir(&a.out);
        std::fs::create_dir_all(&dir).unwrap();
        let cfg = expected_config(a, spec).unwrap();
        std::fs::write(dir.join("config.toml"), cfg.to_toml()).unwrap();
        let fin = FinalEval {
            episodes_trained: a.episodes,
            env_steps: 100,
            episodes: 50,
            success_rate: success,
            mean_steps: 25.0 * (1.0 - success),
            starts_per_task: 50,
            per_task: Vec::new(),
            references: crate::evaluate::References {
                per_task: Vec::new(),
                random_success_rate: 0.1,
                random_mean_steps: 23.5,
                optimal_mean_steps: 3.5,
            },
            context_init: None,
        };
        std::fs::write(
            dir.join("final_eval.json"),
            serde_json::to_string(&fin).unwrap(),
        )
        .unwrap();
        if !periodic.is_empty() {
            let rows: Vec<crate::run::MetricsRow> = periodic
                .iter()
                .map(|&(x, y)| {
                    vec![
                        ("episode".to_string(), x),
                        ("eval/success_rate".to_string(), y),
                        ("eval/mean_steps".to_string(), 25.0 * (1.0 - y)),
                    ]
                })
                .collect();
            crate::run::write_metrics_csv(&dir.join("metrics.csv"), &rows).unwrap();
        }
    }

    #[test]
    fn a_grid_with_runs_without_evaluations_summarizes_with_the_gaps_named() {
        let d = tempfile::tempdir().unwrap();
        let mut a = args(d.path());
        a.variants = vec!["byol".into(), "noise".into()];
        a.summary_only = true;
        let spec = |v: &str, seed| RunSpec {
            variant: v.into(),
            seed,
        };
        // episodes = 16: byol seed 0 evaluated at 8 and 16 (the final replaces the 16),
        // byol seed 1 never (an older run, or eval_every_episodes above its length).
        fake_run(&a, &spec("byol", 0), 0.5, &[(8.0, 0.1), (16.0, 0.4)]);
        fake_run(&a, &spec("byol", 1), 0.6, &[]);
        fake_run(&a, &spec("noise", 0), 0.2, &[(8.0, 0.1), (16.0, 0.1)]);
        fake_run(&a, &spec("noise", 1), 0.3, &[(8.0, 0.0), (16.0, 0.3)]);
        let outcomes = run(&a, &mut Vec::new()).unwrap();
        // A summary-only pass reports finished runs as finished (as `--summarize` does).
        assert!(
            outcomes.iter().all(|o| o.status == "finished"),
            "{outcomes:?}"
        );
        let json: Summary =
            serde_json::from_str(&std::fs::read_to_string(d.path().join("summary.json")).unwrap())
                .unwrap();
        let byol = &json.variants[0];
        // (0.1 + 0.5) / 2 = 0.3 over 1 run: no CI.
        assert_eq!((byol.runs, byol.auc_runs), (2, 1));
        assert!((byol.auc_mean.unwrap() - 0.3).abs() < 1e-12);
        assert_eq!(byol.auc_ci95, None);
        // noise: (0.1 + 0.2) / 2 = 0.15 and (0.0 + 0.3) / 2 = 0.15.
        assert!((json.variants[1].auc_mean.unwrap() - 0.15).abs() < 1e-12);
        assert!(json.variants[1].auc_ci95.unwrap() < 1e-12);
        let p = &json.paired[0];
        assert_eq!((p.variant.as_str(), p.pairs, p.auc_pairs), ("noise", 2, 1));
        // Same-seed final differences: 0.2 - 0.5 and 0.3 - 0.6, both -0.3.
        assert!((p.success_diff_mean.unwrap() + 0.3).abs() < 1e-12);
        assert!((p.auc_diff_mean.unwrap() + 0.15).abs() < 1e-12);
        let md = std::fs::read_to_string(d.path().join("summary.md")).unwrap();
        assert!(md.contains("(1 of 2 runs)"), "{md}");
        assert!(md.contains("No AUC") && md.contains("byol seed 1"), "{md}");
        assert!(md.contains("| noise - byol | 2 |"), "{md}");
        let csv = std::fs::read_to_string(d.path().join("summary.csv")).unwrap();
        assert!(
            csv.lines()
                .next()
                .unwrap()
                .ends_with(",auc_runs,auc_mean,auc_ci95")
        );
        assert!(csv.contains("\nnoise - byol (paired),2,,"), "{csv}");
        // A summary.json written before the AUC fields still reads.
        let mut old: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.path().join("summary.json")).unwrap())
                .unwrap();
        old.as_object_mut().unwrap().remove("paired");
        for v in old["variants"].as_array_mut().unwrap() {
            for k in ["auc_runs", "auc_mean", "auc_ci95"] {
                v.as_object_mut().unwrap().remove(k);
            }
        }
        let old: Summary = serde_json::from_value(old).unwrap();
        assert_eq!(old.variants[0].auc_mean, None);
    }

    #[test]
    fn the_ci_uses_the_t_distribution() {
        let (m, c) = mean_ci95(&[1.0, 2.0, 3.0]);
        assert_eq!(m, 2.0);
        assert!((c.unwrap() - 4.303 / 3f64.sqrt()).abs() < 1e-12);
        assert_eq!(mean_ci95(&[0.5]), (0.5, None));
        assert_eq!(t975(5), 2.571);
        assert!(t975(1000) > 1.96 && t975(1000) < 1.97);
    }

    #[test]
    fn finished_runs_are_skipped_interrupted_ones_resumed_others_refused() {
        let d = tempfile::tempdir().unwrap();
        let a = args(d.path());
        let spec = RunSpec {
            variant: "byol".into(),
            seed: 1,
        };
        let exp = expected_config(&a, &spec).unwrap();
        assert_eq!(
            (exp.seed, exp.total_episodes, exp.tasks.clone()),
            (1, 16, vec![3])
        );
        assert_eq!(plan(&spec, d.path(), &exp), Plan::Fresh);
        let dir = spec.dir(d.path());
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("config.toml"), exp.to_toml()).unwrap();
        assert_eq!(plan(&spec, d.path(), &exp), Plan::Resume);
        std::fs::write(dir.join("final_eval.json"), "{}").unwrap();
        assert_eq!(plan(&spec, d.path(), &exp), Plan::Skip);
        // Another config, even in a field replicate does not set, is refused and named.
        let mut other = exp.clone();
        other.dino_steps_per_update += 1;
        std::fs::write(dir.join("config.toml"), other.to_toml()).unwrap();
        let Plan::Refuse(why) = plan(&spec, d.path(), &exp) else {
            panic!("refused")
        };
        assert!(why.contains("dino_steps_per_update"), "{why}");
    }

    #[test]
    fn a_failing_run_is_reported_not_dropped() {
        let d = tempfile::tempdir().unwrap();
        let mut a = args(d.path());
        a.train_bin = Some(PathBuf::from("false")); // exits with status 1
        let outcomes = run(&a, &mut Vec::new()).unwrap();
        assert_eq!(outcomes.len(), 4);
        assert!(
            outcomes
                .iter()
                .all(|o| o.status == "failed" && o.error.is_some())
        );
        let md = std::fs::read_to_string(d.path().join("summary.md")).unwrap();
        assert!(
            md.contains("## Failed runs") && md.contains("noise seed 1"),
            "{md}"
        );
        let json: Summary =
            serde_json::from_str(&std::fs::read_to_string(d.path().join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(json.variants[0].failed, 2);
        assert_eq!(json.runs.len(), 4);
        for f in ["summary.csv", "curves.png", "final.png", "context.png"] {
            assert!(d.path().join(f).is_file(), "{f}");
        }
    }
}
