//! `grid.toml`: which grid a results folder holds (variants, seeds, episodes, tasks, preset,
//! overrides, device), written by `replicate` and by `replicate --emit`, read by
//! `replicate --summarize DIR`, so that a grid is summarized the same way however it ran.
//!
//! ```toml
//! preset = "small"
//! variants = ["cawm", "byol"]
//! seeds = 3
//! episodes = 4000
//! tasks = []
//! set = ["cawm:dino_pretrain_steps=3000"]
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::replicate::{ReplicateArgs, ReplicateError};
use crate::run::write_atomic;

/// The file name in the results folder.
pub const GRID_FILE: &str = "grid.toml";

/// A grid: the `replicate` flags that decide which runs it holds and how they are configured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grid {
    /// Network size preset of every run.
    pub preset: String,
    /// Variants, in the order of the summary.
    pub variants: Vec<String>,
    /// Seeds per variant (0 .. N-1).
    pub seeds: u64,
    /// Training episodes per run.
    pub episodes: u64,
    /// Training tasks (empty: all).
    pub tasks: Vec<u16>,
    /// `[VARIANT:]KEY=VALUE` overrides (`replicate --set`).
    pub set: Vec<String>,
    /// Compute device (`--device`); absent: the runs' default, cpu.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<String>,
}

impl Grid {
    /// The grid of `args`.
    pub fn of(args: &ReplicateArgs) -> Grid {
        Grid {
            preset: args.preset.clone(),
            variants: args.variants.clone(),
            seeds: args.seeds,
            episodes: args.episodes,
            tasks: args.tasks.clone(),
            set: args.set.clone(),
            device: args.device.clone(),
        }
    }

    /// This grid joined with the one `dir` already holds, so that running part of a grid (fewer
    /// seeds, some of its variants) never shrinks what the folder describes: when both agree
    /// on everything but variants and seeds, the folder's variants in its order then this
    /// grid's new ones, and the larger seed count; otherwise (another grid) this one.
    pub fn joined_with(self, held: Option<Grid>) -> Grid {
        let Some(held) = held else {
            return self;
        };
        let same_runs = held.preset == self.preset
            && held.episodes == self.episodes
            && held.tasks == self.tasks
            && held.set == self.set
            && held.device == self.device;
        if !same_runs {
            return self;
        }
        let mut variants = held.variants;
        for v in self.variants {
            if !variants.contains(&v) {
                variants.push(v);
            }
        }
        Grid {
            variants,
            seeds: held.seeds.max(self.seeds),
            ..self
        }
    }

    /// Write `dir/grid.toml` (atomically).
    pub fn write(&self, dir: &Path) -> Result<(), ReplicateError> {
        let text = format!(
            "# The grid of this results folder (cawm-train replicate); `cawm-train replicate --summarize {}` reads it.\n{}",
            dir.display(),
            toml::to_string(self).expect("a grid serializes")
        );
        write_atomic(&dir.join(GRID_FILE), text.as_bytes())?;
        Ok(())
    }

    /// Read `dir/grid.toml`; `None` when there is none.
    pub fn read(dir: &Path) -> Result<Option<Grid>, ReplicateError> {
        let path = dir.join(GRID_FILE);
        if !path.is_file() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).map_err(|source| ReplicateError::Io {
            path: path.clone(),
            source,
        })?;
        toml::from_str(&text)
            .map(Some)
            .map_err(|e| ReplicateError::Usage(format!("{}: {e}", path.display())))
    }
}

/// `args` with the positional grid folder, if given, as `--out` (both given must agree).
pub fn with_dir(args: &ReplicateArgs) -> Result<ReplicateArgs, ReplicateError> {
    let mut a = args.clone();
    if let Some(dir) = &args.dir {
        let default_out = PathBuf::from("results");
        if args.out != default_out && args.out != *dir {
            return Err(ReplicateError::Usage(format!(
                "the grid folder {} and --out {} differ; give one of them",
                dir.display(),
                args.out.display()
            )));
        }
        a.out = dir.clone();
        a.dir = None;
    }
    Ok(a)
}

/// The arguments that summarize the grid in `dir` (`--summarize DIR`): its `grid.toml`'s grid,
/// or without one the grid of `args`; nothing is started.
pub fn summary_args(dir: &Path, args: &ReplicateArgs) -> Result<ReplicateArgs, ReplicateError> {
    if args.slurm.emit.is_some() {
        return Err(ReplicateError::Usage(
            "--summarize collects a grid and --emit writes one: give one of them".into(),
        ));
    }
    let mut a = args.clone();
    if let Some(g) = Grid::read(dir)? {
        a.preset = g.preset;
        a.variants = g.variants;
        a.seeds = g.seeds;
        a.episodes = g.episodes;
        a.tasks = g.tasks;
        a.set = g.set;
        a.device = g.device;
    }
    a.out = dir.to_path_buf();
    a.dir = None;
    a.summarize = None;
    a.summary_only = true;
    Ok(a)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grid_round_trips_and_a_damaged_one_is_named() {
        let d = tempfile::tempdir().unwrap();
        assert_eq!(Grid::read(d.path()).unwrap(), None);
        let g = Grid {
            preset: "tiny".into(),
            variants: vec!["byol".into(), "noise".into()],
            seeds: 2,
            episodes: 16,
            tasks: vec![3],
            set: vec!["noise:gamma=0.9".into()],
            device: Some("cpu".into()),
        };
        g.write(d.path()).unwrap();
        assert_eq!(Grid::read(d.path()).unwrap(), Some(g));
        std::fs::write(d.path().join(GRID_FILE), "seeds = \"two\"\n").unwrap();
        let err = Grid::read(d.path()).unwrap_err().to_string();
        assert!(err.contains("grid.toml"), "{err}");
    }

    #[test]
    fn part_of_a_grid_joins_the_folder_s_grid_and_another_grid_replaces_it() {
        let held = Grid {
            preset: "small".into(),
            variants: vec!["cawm".into(), "byol".into(), "oracle".into()],
            seeds: 6,
            episodes: 4000,
            tasks: vec![],
            set: vec!["eval_every_episodes=200".into()],
            device: None,
        };
        let part = Grid {
            variants: vec!["byol".into(), "noise".into()],
            seeds: 2,
            ..held.clone()
        };
        let joined = part.clone().joined_with(Some(held.clone()));
        assert_eq!(joined.variants, ["cawm", "byol", "oracle", "noise"]);
        assert_eq!(joined.seeds, 6);
        assert_eq!(part.clone().joined_with(None), part);
        let other = Grid {
            episodes: 1000,
            ..part.clone()
        };
        assert_eq!(other.clone().joined_with(Some(held)), other);
    }
}
