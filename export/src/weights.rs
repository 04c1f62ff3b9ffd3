//! A trained agent -> the bytes of its weight file at a precision, checked by the core's loader.

use std::path::Path;

use cawm_core::model::{ContextArch, ContextEncoderArch};
use cawm_core::weights::{Precision, Unsupported, Weights, for_each_metadata};

use crate::file::{StoredTensor, encode as encode_file};
use crate::tensors::agent_tensors_with_context;
use crate::{ExportError, NamedTensor, Trained};

/// Observations of evaluation rollouts that q8 calibrates its activation scales on.
pub const CALIBRATION_OBSERVATIONS: usize = 512;

/// Metadata key (ignored by the core) naming the tool that wrote a file.
pub const KEY_EXPORTER: &str = "exporter";
/// Metadata key (ignored by the core) naming the run folder or checkpoint a file came from.
pub const KEY_SOURCE: &str = "source";

/// The metadata of a weight file: exactly the core's required keys and values
/// ([`for_each_metadata`], in its order), then `extra` (keys the core ignores).
pub fn metadata(
    arch: &cawm_core::model::ModelArch,
    precision: Precision,
    extra: &[(&str, String)],
) -> Vec<(String, String)> {
    let mut meta = Vec::new();
    for_each_metadata(arch, precision, |k, v| {
        meta.push((k.to_string(), v.to_string()))
    });
    meta.extend(extra.iter().map(|(k, v)| (k.to_string(), v.clone())));
    meta
}

/// The weight file of `trained` at `precision`. q8 calibrates on evaluation rollouts of the
/// run's tasks (`manifest` overrides the config's task manifest). The result is checked by the
/// core's loader before it is returned, so a file this gives is one the core accepts.
pub fn encode(
    trained: &Trained,
    precision: Precision,
    manifest: Option<&Path>,
) -> Result<Vec<u8>, ExportError> {
    let tensors = agent_tensors_with_context(&trained.agent, &trained.context, &trained.arch)
        .map_err(|e| ExportError::file(&trained.source, e))?;
    let stored = match precision {
        Precision::F32 => tensors.iter().map(StoredTensor::f32).collect(),
        Precision::F16 => tensors.iter().map(StoredTensor::f16).collect(),
        Precision::Q8 => {
            if let Some(ContextArch {
                encoder: ContextEncoderArch::EfficientNet { .. },
                ..
            }) = trained.arch.context()
            {
                return Err(ExportError::file(
                    &trained.source,
                    format!("q8: {}", Unsupported::Q8Depthwise),
                ));
            }
            let set = trained.task_set(manifest)?;
            let calibration = crate::calibration::calibration_observations(
                trained,
                &set.tasks(),
                CALIBRATION_OBSERVATIONS,
            )?;
            quantize_q8(trained, &tensors, &calibration)?
        }
    };
    let extra = [
        (
            KEY_EXPORTER,
            format!("cawm-export {}", env!("CARGO_PKG_VERSION")),
        ),
        (KEY_SOURCE, trained.source.display().to_string()),
    ];
    let bytes = encode_file(&stored, &metadata(&trained.arch, precision, &extra));
    match Weights::from_bytes_for(&bytes, &trained.arch) {
        Ok(_) => Ok(bytes),
        Err(e) => Err(ExportError::Usage(format!(
            "{}: the core refuses the {precision} file this export would write: {e}",
            trained.source.display()
        ))),
    }
}

/// q8: [`crate::quantize::quantize`] on the f32 tensors and `calibration`
/// (`calibration.len() / OBS_LEN` HWC u8 observations of evaluation rollouts,
/// [`crate::calibration::calibration_observations`]).
fn quantize_q8(
    trained: &Trained,
    tensors: &[NamedTensor],
    calibration: &[u8],
) -> Result<Vec<StoredTensor>, ExportError> {
    let q = crate::quantize::quantize(
        &trained.arch,
        tensors
            .iter()
            .map(|t| (t.name.as_str(), t.shape.as_slice(), t.values.as_slice())),
        calibration,
    )
    .map_err(|e| ExportError::file(&trained.source, format!("q8: {e}")))?;
    Ok(q.into_iter()
        .map(|t| StoredTensor {
            name: t.name,
            dtype: t.dtype,
            shape: t.shape,
            data: t.data,
        })
        .collect())
}

/// Write `bytes` to `path` atomically (a temporary file beside it, then a rename). A path that
/// is one of a run's own files (its config, metrics, or anything in its `checkpoints/`) is
/// refused: the run would be lost.
pub fn write(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    cawm_trainer::run::refuse_run_file(path).map_err(ExportError::Usage)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
        && !dir.is_dir()
    {
        return Err(ExportError::file(
            path,
            format!("cannot write: folder {} does not exist", dir.display()),
        ));
    }
    cawm_trainer::run::write_atomic(path, bytes)
        .map_err(|e| ExportError::Train(cawm_trainer::train::TrainError::Run(e)))
}
