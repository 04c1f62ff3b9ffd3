//! [`Trained`]: the burn agent of a `cawm-train` run, loaded for export, with its context
//! source.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::tensor::Device;
use cawm_core::assets::TaskSet;
use cawm_core::model::{ModelArch, ORACLE_TABLE_ROWS};
use cawm_trainer::config::TrainConfig;
use cawm_trainer::context::{ContextLearner, InferenceContext};
use cawm_trainer::nn::Agent;
use cawm_trainer::run::{RunDir, decode_sections, unframe_checkpoint};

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
        let (config, arch, agent) = cawm_trainer::train::load_agent(path)?;
        let context = load_context(path, &config, &arch)?;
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

/// The context source of the checkpoint `load_agent` read (`InferenceContext::None` for
/// `byol`). `load_agent` returns the agent only, so the checkpoint is found and its `context`
/// section decoded again here, the way the trainer's `load_checkpoint` does.
fn load_context(
    path: &Path,
    cfg: &TrainConfig,
    arch: &ModelArch,
) -> Result<InferenceContext, ExportError> {
    if !arch.variant.has_context() {
        return Ok(InferenceContext::None);
    }
    let run_err = |e| ExportError::Train(cawm_trainer::train::TrainError::Run(e));
    let (ckpt, payload) = if path.is_file() {
        let bytes = std::fs::read(path).map_err(|e| ExportError::file(path, e))?;
        let payload = unframe_checkpoint(path, &bytes).map_err(run_err)?.to_vec();
        (path.to_path_buf(), payload)
    } else {
        match RunDir::existing(path)
            .and_then(|r| r.latest_checkpoint())
            .map_err(run_err)?
        {
            Some((_, p, payload)) => (p, payload),
            None => return Err(ExportError::file(path, "the run has no checkpoint yet")),
        }
    };
    let sections = decode_sections(&ckpt, &payload).map_err(run_err)?;
    let bytes = sections
        .iter()
        .find(|(n, _)| n == "context")
        .map(|(_, b)| b.as_slice())
        .ok_or_else(|| {
            ExportError::file(
                &ckpt,
                format!("no `context` section for the {} variant", arch.variant),
            )
        })?;
    // The trainer sizes the oracle's table with its own constant; the core's file format
    // fixes it too (the tensor shape check refuses a mismatch, naming `context.oracle.w`).
    let device = Device::default();
    let learner = ContextLearner::new(arch, cfg, ORACLE_TABLE_ROWS, &device)
        .from_bytes(&ckpt, bytes)
        .map_err(|e| ExportError::file(&ckpt, format!("context: {e}")))?;
    Ok(learner.inference(cfg))
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_oracle_table_has_the_rows_of_the_core_format() {
        assert_eq!(
            cawm_trainer::train::ORACLE_TABLE_ROWS,
            cawm_core::model::ORACLE_TABLE_ROWS
        );
    }
}
