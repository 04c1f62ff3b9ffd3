//! `cawm-export verify`: burn and the core side by side on the trainer's evaluation.
//!
//! 1. The burn agent runs the evaluation protocol with argmax actions on every task from the
//!    run's fixed, seeded start cells ([`crate::record`]); every step's logits and action are
//!    kept.
//! 2. For each precision, the exported file is loaded by the core and fed the same
//!    observations and previous actions step by step (teacher forcing: after a disagreement the
//!    core still sees burn's next glimpse and burn's action as `a_{t-1}`, so every step compares
//!    the two networks on the same history). Per step: the logit error relative to the
//!    logits' scale,
//!    `max_i |core_i - burn_i| / max(1, max_i |burn_i|)`, and whether the argmax agrees.
//!    Each episode starts as its variant does in the core ([`begin`]): `cawm` infers `c_task`
//!    from `o_0` with the exported context encoder, `oracle` reads its task's row; `noise` is
//!    fed burn's own draws (the core's are as random, but other numbers: parity needs the same
//!    noise, so the check gives it with `begin_episode_with_context`).
//! 3. The core then runs the same episodes closed loop on its own actions ([`Agent::step`]):
//!    success rate and mean steps-to-target (failures count 25), beside burn's, and the wall
//!    time of each decision (p50, p99, max; one thread, on whatever else the machine runs).
//!
//! Bars (issue 5): `f32` error at most 1e-4 (logits, and the episode's `c_task` where the core
//! holds one in f32: issue 12) and the same actions (a disagreement where burn's
//! two logits are within 1e-4 of the scale of each other is a tie, reported as such, and not a
//! failure); `f16` at least 99% agreement; `q8` at least 97% and a closed-loop success rate
//! within 2 points of the core's `f32`.

use std::path::Path;
use std::time::Instant;

use cawm_core::agent::{Agent, AgentError, workspace_len};
use cawm_core::env::reference::Score;
use cawm_core::env::{Action, Episode, NUM_ACTIONS, OBS_LEN, Observation, Task, TaskId, foveate};
use cawm_core::model::Variant;
use cawm_core::weights::{Precision, Weights};
use serde::Serialize;

use crate::record::{Recording, record};
use crate::{ExportError, Trained};

/// The f32 bar on the relative logit error.
pub const F32_MAX_REL_ERR: f64 = 1e-4;
/// The f16 bar on action agreement.
pub const F16_MIN_AGREEMENT: f64 = 0.99;
/// The q8 bar on action agreement.
pub const Q8_MIN_AGREEMENT: f64 = 0.97;
/// The q8 bar on the success rate's distance from the core's f32 (2 points).
pub const Q8_MAX_SUCCESS_GAP: f64 = 0.02;

/// One task's closed-loop figures, burn's and the core's.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TaskFigures {
    /// Task index.
    pub task: TaskId,
    /// burn's success rate (argmax).
    pub burn_success_rate: f64,
    /// The core's success rate at this precision (argmax, closed loop).
    pub core_success_rate: f64,
    /// burn's mean steps-to-target.
    pub burn_mean_steps: f64,
    /// The core's mean steps-to-target.
    pub core_mean_steps: f64,
}

/// What `verify` measured for one precision (one JSON object with `--json`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PrecisionReport {
    /// `f32`, `f16` or `q8`.
    pub precision: String,
    /// The run folder or checkpoint verified.
    pub source: String,
    /// Preset of the run.
    pub preset: String,
    /// Variant of the run.
    pub variant: String,
    /// Tasks evaluated.
    pub tasks: usize,
    /// Start cells per task.
    pub starts_per_task: usize,
    /// Episodes (tasks x starts).
    pub episodes: usize,
    /// Decisions compared (the steps of burn's episodes).
    pub steps: usize,
    /// Largest per-step logit error relative to the logits' scale.
    pub max_rel_logit_err: f64,
    /// Mean per-step relative logit error.
    pub mean_rel_logit_err: f64,
    /// Largest per-episode error of the core's `c_task` against burn's, relative to burn's
    /// scale as the logit error is (`cawm`: the context the core infers from `o_0`; `oracle`
    /// and `noise`: the row or draw it was given); `None` for `byol` and for q8, whose context
    /// is integer inside the core. Part of the f32 bar.
    pub max_rel_context_err: Option<f64>,
    /// Fraction of steps where the core's argmax is burn's.
    pub action_agreement: f64,
    /// Steps where they differ.
    pub disagreements: usize,
    /// Of those, steps where burn's logits of the two actions are within 1e-4 of the scale.
    pub tie_disagreements: usize,
    /// The core's closed-loop success rate on all tasks.
    pub core_success_rate: f64,
    /// The core's closed-loop mean steps-to-target.
    pub core_mean_steps: f64,
    /// burn's success rate (argmax) on the same episodes.
    pub burn_success_rate: f64,
    /// burn's mean steps-to-target.
    pub burn_mean_steps: f64,
    /// Median wall time of one core decision in the closed loop (`Agent::step`: glimpse,
    /// encoder, LSTM, actor), microseconds, one thread.
    pub core_decision_us_p50: f64,
    /// 99th percentile of the same.
    pub core_decision_us_p99: f64,
    /// Largest of the same.
    pub core_decision_us_max: f64,
    /// The core's kernel path that ran them (`cawm_core::kernel_path`: `avx2`, `portable`, ...).
    pub core_kernel_path: String,
    /// Per task.
    pub per_task: Vec<TaskFigures>,
    /// The bar this precision is held to.
    pub bar: String,
    /// Whether it met it.
    pub pass: bool,
}

/// Verify `trained` at each of `precisions` on every task of `tasks`, `starts_per_task` start
/// cells each (the run's `eval_seed`). A q8 check also computes f32's closed loop (its bar).
pub fn verify(
    trained: &Trained,
    tasks: &[Task<'_>],
    precisions: &[Precision],
    starts_per_task: usize,
    manifest: Option<&Path>,
) -> Result<Vec<PrecisionReport>, ExportError> {
    if starts_per_task == 0 {
        return Err(ExportError::Usage(
            "--starts-per-task must be at least 1".into(),
        ));
    }
    let ids: Vec<TaskId> = (0..tasks.len() as TaskId).collect();
    let seed = trained.config.eval_seed;
    let rec = record(trained, tasks, &ids, starts_per_task, seed)?;
    let mut f32_success = None;
    let mut reports = Vec::new();
    for &precision in precisions {
        let bytes = crate::weights::encode(trained, precision, manifest)?;
        let source = trained.source.display().to_string();
        let core_err = |e: String| {
            ExportError::Usage(format!(
                "{source}: the core cannot run the {precision} export: {e}"
            ))
        };
        let weights = Weights::from_bytes(&bytes).map_err(|e| core_err(e.to_string()))?;
        let parity = compare(weights, tasks, &rec).map_err(|e| core_err(e.to_string()))?;
        let (closed, mut micros) =
            closed_loop(weights, tasks, &rec).map_err(|e| core_err(e.to_string()))?;
        micros.sort_by(f64::total_cmp);
        let core_success = total(&closed).success_rate();
        if precision == Precision::F32 {
            f32_success = Some(core_success);
        }
        let f32_ref = match (precision, f32_success) {
            (Precision::Q8, None) => {
                let w = crate::weights::encode(trained, Precision::F32, manifest)?;
                let w = Weights::from_bytes(&w).map_err(|e| core_err(e.to_string()))?;
                let s = total(
                    &closed_loop(w, tasks, &rec)
                        .map_err(|e| core_err(e.to_string()))?
                        .0,
                )
                .success_rate();
                f32_success = Some(s);
                Some(s)
            }
            (_, s) => s,
        };
        let steps = rec.steps();
        let agreement = if steps == 0 {
            1.0
        } else {
            1.0 - parity.disagreements as f64 / steps as f64
        };
        let (bar, pass) = match precision {
            Precision::F32 => (
                format!(
                    "max rel logit (and context) err <= {F32_MAX_REL_ERR:e}, same actions \
                     (ties aside)"
                ),
                parity.max_rel_err <= F32_MAX_REL_ERR
                    && parity.max_context_err.is_none_or(|e| e <= F32_MAX_REL_ERR)
                    && parity.disagreements == parity.tie_disagreements,
            ),
            Precision::F16 => (
                format!("agreement >= {:.0}%", F16_MIN_AGREEMENT * 100.0),
                agreement >= F16_MIN_AGREEMENT,
            ),
            Precision::Q8 => {
                let gap = (core_success - f32_ref.unwrap_or(core_success)).abs();
                (
                    format!(
                        "agreement >= {:.0}%, success within {:.0} points of f32",
                        Q8_MIN_AGREEMENT * 100.0,
                        Q8_MAX_SUCCESS_GAP * 100.0
                    ),
                    agreement >= Q8_MIN_AGREEMENT && gap <= Q8_MAX_SUCCESS_GAP + 1e-12,
                )
            }
        };
        let all = total(&closed);
        reports.push(PrecisionReport {
            precision: precision.name().into(),
            source,
            preset: trained.arch.preset.name().into(),
            variant: trained.arch.variant.name().into(),
            tasks: ids.len(),
            starts_per_task,
            episodes: rec.episodes.len(),
            steps,
            max_rel_logit_err: parity.max_rel_err,
            mean_rel_logit_err: parity.sum_rel_err / steps.max(1) as f64,
            max_rel_context_err: parity.max_context_err,
            action_agreement: agreement,
            disagreements: parity.disagreements,
            tie_disagreements: parity.tie_disagreements,
            core_success_rate: all.success_rate(),
            core_mean_steps: all.mean_steps(),
            burn_success_rate: rec.report.success_rate,
            burn_mean_steps: rec.report.mean_steps,
            core_decision_us_p50: percentile(&micros, 0.5),
            core_decision_us_p99: percentile(&micros, 0.99),
            core_decision_us_max: micros.last().copied().unwrap_or(0.0),
            core_kernel_path: cawm_core::kernel_path().to_string(),
            per_task: rec
                .report
                .per_task
                .iter()
                .zip(&closed)
                .map(|(b, c)| TaskFigures {
                    task: b.task,
                    burn_success_rate: b.success_rate,
                    core_success_rate: c.success_rate(),
                    burn_mean_steps: b.mean_steps,
                    core_mean_steps: c.mean_steps(),
                })
                .collect(),
            bar,
            pass,
        });
    }
    Ok(reports)
}

/// Teacher-forced comparison of the core with burn's recorded logits.
#[derive(Clone, Copy, Debug, Default)]
struct Parity {
    max_rel_err: f64,
    max_context_err: Option<f64>,
    sum_rel_err: f64,
    disagreements: usize,
    tie_disagreements: usize,
}

/// `max_i |a_i - b_i| / max(1, max_i |b_i|)`: the error of `a` relative to `b`'s scale.
pub fn rel_err(a: &[f32], b: &[f32]) -> f64 {
    let scale = b.iter().fold(1.0f64, |m, &v| m.max((v as f64).abs()));
    let err = a
        .iter()
        .zip(b)
        .fold(0.0f64, |m, (&x, &y)| m.max((x as f64 - y as f64).abs()));
    err / scale
}

fn compare(
    weights: Weights<'_>,
    tasks: &[Task<'_>],
    rec: &Recording,
) -> Result<Parity, AgentError> {
    let mut ws = vec![0.0f32; workspace_len(weights.arch())];
    let mut agent = Agent::new(weights, &mut ws)?;
    let mut p = Parity::default();
    let mut failed = None;
    for e in &rec.episodes {
        e.replay(tasks, |t, obs| {
            if failed.is_some() {
                return;
            }
            let decided = if t == 0 {
                begin(&mut agent, obs, e.task, &e.context).and_then(|()| {
                    let core = agent.context();
                    if !core.is_empty() {
                        // A context of another length than burn's fails the bar, not the check.
                        let err = if core.len() == e.context.len() {
                            rel_err(core, &e.context)
                        } else {
                            f64::INFINITY
                        };
                        p.max_context_err = Some(p.max_context_err.map_or(err, |m| m.max(err)));
                    }
                    agent.decide(obs)
                })
            } else {
                agent.decide(obs)
            };
            let action = match decided {
                Ok(a) => a.index(),
                Err(err) => {
                    failed = Some(err);
                    return;
                }
            };
            // burn's action is the next step's a_{t-1}, so that every step compares the two
            // networks on the same history.
            agent.set_previous_action(Action::new(e.actions[t]).unwrap_or(Action::STAY));
            let burn = e.step_logits(t);
            let mut logits = [0.0f32; NUM_ACTIONS];
            agent.logits_f32_into(&mut logits);
            let err = rel_err(&logits, burn);
            p.max_rel_err = p.max_rel_err.max(err);
            p.sum_rel_err += err;
            let burn_action = e.actions[t] as usize;
            if action != burn_action {
                p.disagreements += 1;
                let scale = burn.iter().fold(1.0f32, |m, v| m.max(v.abs())) as f64;
                let gap = (burn[burn_action] - burn[action]) as f64;
                if gap <= F32_MAX_REL_ERR * scale {
                    p.tie_disagreements += 1;
                }
            }
        });
    }
    match failed {
        Some(e) => Err(e),
        None => Ok(p),
    }
}

/// The `q` quantile of sorted `v` (nearest rank; 0 when empty).
fn percentile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Start `agent`'s episode of task `task` as its variant does ([`Agent::begin_episode`] on
/// the first glimpse for `byol` and `cawm`, the task's row for `oracle`), except that `noise`
/// gets `burn_context`, burn's draws for the same episode.
pub fn begin(
    agent: &mut Agent<'_, '_>,
    first_obs: &Observation,
    task: TaskId,
    burn_context: &[f32],
) -> Result<(), AgentError> {
    match agent.arch().variant {
        Variant::Oracle => agent.begin_episode_for_task(task),
        Variant::Noise => agent.begin_episode_with_context(burn_context),
        Variant::Byol | Variant::Cawm => agent.begin_episode(first_obs),
    }
}

/// The core's own closed-loop evaluation of the recorded episodes (same tasks and start
/// cells, its own actions): one [`Score`] per task, in order, and the wall time of every
/// decision in microseconds.
fn closed_loop(
    weights: Weights<'_>,
    tasks: &[Task<'_>],
    rec: &Recording,
) -> Result<(Vec<Score>, Vec<f64>), AgentError> {
    let mut ws = vec![0.0f32; workspace_len(weights.arch())];
    let mut agent = Agent::new(weights, &mut ws)?;
    let mut obs = [0u8; OBS_LEN];
    let mut scores: Vec<Score> = Vec::new();
    let mut micros = Vec::new();
    let mut last_task = None;
    for e in &rec.episodes {
        if last_task != Some(e.task) {
            scores.push(Score::default());
            last_task = Some(e.task);
        }
        let task = &tasks[e.task as usize];
        let mut episode = Episode::new(task.target, e.start);
        foveate(&task.scene, e.start, &mut obs);
        begin(&mut agent, &obs, e.task, &e.context)?;
        while !episode.is_done() {
            let t0 = Instant::now();
            let a = agent.step(&task.scene, episode.cell())?;
            micros.push(t0.elapsed().as_secs_f64() * 1e6);
            // The episode is running, so the step cannot fail.
            let _ = episode.step(a);
        }
        if let Some(score) = scores.last_mut() {
            score.record(&episode);
        }
    }
    Ok((scores, micros))
}

fn total(scores: &[Score]) -> Score {
    scores.iter().fold(Score::default(), |mut t, s| {
        t.episodes += s.episodes;
        t.successes += s.successes;
        t.total_steps += s.total_steps;
        t
    })
}

/// The reports as a table (one row per precision, then success per task).
pub fn format_table(reports: &[PrecisionReport]) -> String {
    let mut s = String::new();
    let Some(first) = reports.first() else {
        return s;
    };
    s.push_str(&format!(
        "verify {} ({} / {}): {} tasks x {} starts = {} episodes, {} burn decisions (argmax); \
         core kernel path `{}`\n",
        first.source,
        first.preset,
        first.variant,
        first.tasks,
        first.starts_per_task,
        first.episodes,
        first.steps,
        first.core_kernel_path
    ));
    s.push_str(&format!(
        "{:<9} {:>11} {:>11} {:>10} {:>9} {:>8} {:>9} {:>8} {:>15}  bar\n",
        "precision",
        "max rel err",
        "mean rel",
        "agreement",
        "core succ",
        "core stp",
        "burn succ",
        "burn stp",
        "core us p50/p99"
    ));
    for r in reports {
        s.push_str(&format!(
            "{:<9} {:>11.2e} {:>11.2e} {:>9.2}% {:>9.3} {:>8.2} {:>9.3} {:>8.2} {:>15}  {} ({})\n",
            r.precision,
            r.max_rel_logit_err,
            r.mean_rel_logit_err,
            r.action_agreement * 100.0,
            r.core_success_rate,
            r.core_mean_steps,
            r.burn_success_rate,
            r.burn_mean_steps,
            format!(
                "{:.0}/{:.0}",
                r.core_decision_us_p50, r.core_decision_us_p99
            ),
            if r.pass { "PASS" } else { "FAIL" },
            r.bar
        ));
        if let Some(e) = r.max_rel_context_err {
            s.push_str(&format!("          c_task max rel err {e:.2e}\n"));
        }
        if r.disagreements > 0 {
            s.push_str(&format!(
                "          {} of {} steps disagree ({} at ties)\n",
                r.disagreements, r.steps, r.tie_disagreements
            ));
        }
    }
    s.push_str("success per task: burn");
    for r in reports {
        s.push_str(&format!(" | core {}", r.precision));
    }
    s.push('\n');
    for (i, t) in first.per_task.iter().enumerate() {
        s.push_str(&format!("  task {:>2}: {:.3}", t.task, t.burn_success_rate));
        for r in reports {
            s.push_str(&format!(" | {:.3}", r.per_task[i].core_success_rate));
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_logit_error_is_relative_to_the_larger_of_one_and_the_scale() {
        // Scale max(1, 4) = 4, largest difference 0.2: 0.05.
        assert!((rel_err(&[1.0, -4.2], &[1.0, -4.0]) - 0.05).abs() < 1e-6);
        // Small logits: the scale is 1, so the error is absolute.
        assert!((rel_err(&[0.1, 0.25], &[0.1, 0.2]) - 0.05).abs() < 1e-6);
        assert_eq!(rel_err(&[3.0; 81], &[3.0; 81]), 0.0);
    }
}
