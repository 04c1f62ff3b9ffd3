//! Shared fixtures: a tiny run trained in a temporary folder, and the binary.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use cawm_core::model::{Preset, Variant};
use cawm_trainer::config::TrainConfig;
use cawm_trainer::train::{TrainOptions, train};

/// The shipped task manifest.
pub fn manifest() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/tasks.toml")
}

/// Train a tiny `byol` run into `dir/NAME` (a few seconds): 16 episodes on tasks 3 and 11,
/// a short final evaluation. Returns the run folder.
pub fn tiny_run(dir: &Path, name: &str) -> PathBuf {
    tiny_run_of(dir, name, Variant::Byol)
}

/// [`tiny_run`] of another variant.
pub fn tiny_run_of(dir: &Path, name: &str, variant: Variant) -> PathBuf {
    tiny_run_with(dir, name, variant, |_| {})
}

/// [`tiny_run_of`] with the config changed by `edit` first.
pub fn tiny_run_with(
    dir: &Path,
    name: &str,
    variant: Variant,
    edit: impl FnOnce(&mut TrainConfig),
) -> PathBuf {
    let mut c = TrainConfig::new(Preset::Tiny, variant);
    c.manifest = manifest();
    c.tasks = vec![3, 11];
    c.total_episodes = 16;
    c.num_envs = 8;
    c.envs_per_task = 4;
    c.rounds_per_update = 1;
    c.update_epochs = 1;
    c.minibatch_steps = 64;
    c.eval_every_episodes = 1000;
    c.eval_starts_per_task = 1;
    c.eval_min_episodes = 1;
    c.final_eval_starts_per_task = 50;
    c.checkpoint_every_episodes = 8;
    c.reference_episodes = 10;
    edit(&mut c);
    let out = dir.join(name);
    let opts = TrainOptions {
        config: c,
        out: out.clone(),
        resume: false,
        stop_after_episodes: None,
        stop_after_dino_steps: None,
        progress: false,
        manifest: None,
    };
    train(&opts, &mut std::io::sink()).expect("the tiny run trains");
    out
}

/// Run `cawm-export` with `args` (working directory: the repository root).
pub fn cawm_export(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cawm-export"))
        .args(args)
        .current_dir(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".."))
        .output()
        .expect("the binary runs")
}

/// stdout and stderr of `out`, as text.
pub fn text(out: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A path as a command-line argument.
pub fn arg(p: &Path) -> &str {
    p.to_str().expect("temporary paths are UTF-8")
}
