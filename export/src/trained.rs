//! [`Trained`]: the burn agent of a `cawm-train` run, loaded for export.

use std::path::{Path, PathBuf};

use burn::module::Module;
use cawm_core::assets::TaskSet;
use cawm_core::model::ModelArch;
use cawm_trainer::config::TrainConfig;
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
    /// The run folder or checkpoint file it was loaded from.
    pub source: PathBuf,
}

impl Trained {
    /// Load a run folder (its newest checkpoint) or one checkpoint file
    /// (`RUN/checkpoints/ckpt-*.bin`); see `cawm_trainer::train::load_agent`.
    pub fn load(path: &Path) -> Result<Trained, ExportError> {
        let (config, arch, agent) = cawm_trainer::train::load_agent(path)?;
        Ok(Trained {
            config,
            arch,
            agent: agent.valid(),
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

    /// Refuse what the core cannot run yet: variants that need context inference.
    pub fn check_runnable(&self) -> Result<(), ExportError> {
        if self.arch.variant.has_context() {
            return Err(ExportError::Usage(format!(
                "{}: variant {} needs context inference, which the core does not run yet",
                self.source.display(),
                self.arch.variant
            )));
        }
        Ok(())
    }
}
