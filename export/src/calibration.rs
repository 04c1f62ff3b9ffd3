//! Observations for q8 calibration: what the agent sees on evaluation rollouts.

use cawm_core::env::{OBS_LEN, Task, TaskId};

use crate::record::record;
use crate::{ExportError, Trained};

/// Mixed into the run's `eval_seed` for the calibration start cells: q8 is calibrated on other
/// episodes than those `verify` measures it on.
pub const CALIBRATION_SEED_SALT: u64 = 0xca11_b4a7_e000_0008;

/// Up to `n` observations (HWC u8, `OBS_LEN` bytes each, concatenated) from argmax rollouts of
/// the burn agent on every task of `tasks`, from seeded start cells other than the
/// evaluation's, spread evenly over every step of every episode (the first glimpses and the
/// later ones alike). Deterministic: the same run gives the same observations.
pub fn calibration_observations(
    trained: &Trained,
    tasks: &[Task<'_>],
    n: usize,
) -> Result<Vec<u8>, ExportError> {
    let ids: Vec<TaskId> = (0..tasks.len() as TaskId).collect();
    if ids.is_empty() || n == 0 {
        return Ok(Vec::new());
    }
    // About 4 observations per episode on average keeps enough episodes for variety.
    let starts = n.div_ceil(4 * ids.len()).max(1);
    let seed = trained.config.eval_seed ^ CALIBRATION_SEED_SALT;
    let rec = record(trained, tasks, &ids, starts, seed)?;
    let total = rec.steps();
    let take = n.min(total);
    // Step k of the whole recording is kept when it is the first at or past j * total / take.
    let mut keep = (0..take).map(|j| j * total / take).peekable();
    let mut out = Vec::with_capacity(take * OBS_LEN);
    let mut k = 0;
    for episode in &rec.episodes {
        episode.replay(tasks, |_, obs| {
            if keep.peek() == Some(&k) {
                out.extend_from_slice(obs);
                keep.next();
            }
            k += 1;
        });
    }
    debug_assert_eq!(out.len(), take * OBS_LEN);
    Ok(out)
}
