//! [`Trained`]: the burn agent of a `cawm-train` run, loaded for export, with its context
//! source.

use std::path::{Path, PathBuf};

use burn::module::Module;
use cawm_core::assets::TaskSet;
use cawm_core::model::ModelArch;
use cawm_trainer::config::TrainConfig;
use cawm_trainer::context::InferenceContext;
use cawm_trainer::nn::Agent;

use crate::ExportError;

/// A trained agent in inference mode (`valid()`, plain device), with its run's config.
#[derive(Debug)]
pub struct Trained {
    /// The run's resolved config (`config.toml`).
    pub config: TrainConfig,
    /// The architecture of its preset and variant.
    pub arch: ModelArch,
    /// The online agent of the checkpoint, in inference mode.
    pub agent: Agent,
    /// Where its `c_task` comes from, in inference mode, as in the run's evaluations: the
    /// encoder that gives it (`cawm`, the teacher's unless `context_from_teacher` is false),
    /// the oracle's table, or the noise dimension.
    pub context: InferenceContext,
    /// The run folder or checkpoint file it was loaded from.
    pub source: PathBuf,
}

impl Trained {
    /// Load a run folder (its newest checkpoint) or one checkpoint file
    /// (`RUN/checkpoints/ckpt-*.bin`); see `cawm_trainer::train::load_agent`.
    pub fn load(path: &Path) -> Result<Trained, ExportError> {
        let (config, arch, agent, context) = cawm_trainer::train::load_agent(path)?;
        Ok(Trained {
            config,
            arch,
            agent: agent.valid(),
            context,
            source: path.to_path_buf(),
        })
    }

    /// The task set the run trained on: `manifest` when given, else the config's (a relative
    /// path there is relative to the working directory, as for `cawm-train`).
    pub fn task_set(&self, manifest: Option<&Path>) -> Result<TaskSet, ExportError> {
        let path = manifest.unwrap_or(&self.config.manifest);
        TaskSet::load(path).map_err(|e| {
            ExportError::file(
                path,
                format!("cannot load the task manifest: {e} (pass --manifest)"),
            )
        })
    }
}
