//! Scanpaths through the exact Multi-FoE rules: stepping with the core's [`Episode`], and the
//! records `replay` writes.
//!
//! # Replay output
//!
//! One JSON object per line and step ([`StepRecord`]), with exactly these fields in this order:
//!
//! ```text
//! {"line":2,"task":0,"step":0,"col":7,"row":13,"reward":0.0,"terminated":false,"truncated":false}
//! {"line":2,"task":0,"step":1,"col":11,"row":13,"reward":0.0,"terminated":false,"truncated":false}
//! {"line":2,"task":0,"step":2,"col":15,"row":13,"reward":1.0,"terminated":true,"truncated":false}
//! ```
//!
//! `line` is the input line where the scanpath stands. Step 0 is the start cell (reward 0, both
//! flags false); step `k` is the gaze cell after the `k`-th saccade, with that saccade's reward
//! and the episode's flags, exactly as [`Episode::step`] gives them. A scanpath that goes on after
//! its episode ended (target met, or 25 steps taken) is cut there, with a warning on stderr.

use std::io::{self, Write};
use std::path::Path;

use cawm_core::assets::TaskSpec;
use cawm_core::env::{Action, Cell, Episode, MAX_STEPS, Status};
use serde::Serialize;

use crate::Error;
use crate::input::Scanpath;

/// The target of task `task`, or `task 20 out of range (0..20 in assets/tasks.toml)`.
pub fn task_target(tasks: &[TaskSpec], task: usize, manifest: &Path) -> Result<Cell, String> {
    tasks.get(task).map(|t| t.target).ok_or_else(|| {
        format!(
            "task {task} out of range (0..{} in {})",
            tasks.len(),
            manifest.display()
        )
    })
}

/// One step of a played scanpath, as the core's [`Episode`] gave it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    /// 0 for the start cell, `k` after the `k`-th saccade.
    pub step: u8,
    /// The gaze cell.
    pub cell: Cell,
    /// The step's reward (0 at step 0).
    pub reward: f32,
    /// The saccade met the target: the episode ended.
    pub terminated: bool,
    /// The step budget ran out without the target: the episode ended.
    pub truncated: bool,
}

/// A scanpath run through the rules.
#[derive(Clone, Debug, PartialEq)]
pub struct Replay {
    /// Step 0 (the start) and one record per saccade played.
    pub steps: Vec<Step>,
    /// How the episode stands after the last saccade played.
    pub status: Status,
    /// Saccades given after the episode ended, not played.
    pub unplayed: usize,
}

impl Replay {
    /// The step whose saccade met the target, if one did.
    pub fn hit_step(&self) -> Option<u8> {
        self.steps.iter().find(|s| s.terminated).map(|s| s.step)
    }

    /// The steps as `replay` writes them, for the scanpath at input `line` (0: not from a file)
    /// of task `task`.
    pub fn records(&self, line: usize, task: usize) -> Vec<StepRecord> {
        self.steps
            .iter()
            .map(|s| StepRecord {
                line,
                task,
                step: s.step,
                col: s.cell.col(),
                row: s.cell.row(),
                reward: s.reward,
                terminated: s.terminated,
                truncated: s.truncated,
            })
            .collect()
    }
}

/// One step of a replayed scanpath: one JSON line of `replay`'s output, its fields in the
/// documented order (see the [module docs](self)).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct StepRecord {
    /// Input line where the scanpath stands (1-based); 0 when it was not read from a file.
    pub line: usize,
    /// Index of the task in the manifest.
    pub task: usize,
    /// 0 for the start cell, `k` after the `k`-th saccade.
    pub step: u8,
    /// The gaze cell's column (0..33).
    pub col: u8,
    /// The gaze cell's row (0..22).
    pub row: u8,
    /// The step's reward (0 at step 0).
    pub reward: f32,
    /// The saccade met the target: the episode ended.
    pub terminated: bool,
    /// The step budget ran out without the target: the episode ended.
    pub truncated: bool,
}

/// Run `actions` from `start` with the core's [`Episode`] for the given target, stopping where
/// the episode ends.
///
/// ```
/// use cawm_core::env::{Action, Cell, Status};
/// use cawm_scanpath::replay::play;
/// let c = |col, row| Cell::new(col, row).unwrap();
/// let right4 = Action::from_offset(4, 0).unwrap();
/// let r = play(c(7, 13), c(15, 13), &[right4, right4, right4]);
/// assert_eq!(r.steps.len(), 3); // step 0, then (11,13), then (15,13): hit
/// assert_eq!((r.status, r.unplayed, r.hit_step()), (Status::Terminated, 1, Some(2)));
/// ```
pub fn play(start: Cell, target: Cell, actions: &[Action]) -> Replay {
    let mut episode = Episode::new(target, start);
    let mut steps = Vec::with_capacity(actions.len().min(MAX_STEPS as usize) + 1);
    steps.push(Step {
        step: 0,
        cell: start,
        reward: 0.0,
        terminated: false,
        truncated: false,
    });
    for &action in actions {
        // The only error is stepping past the end: that is where the replay stops.
        let Ok(s) = episode.step(action) else { break };
        steps.push(Step {
            step: episode.steps(),
            cell: s.cell,
            reward: s.reward,
            terminated: s.terminated,
            truncated: s.truncated,
        });
    }
    Replay {
        unplayed: actions.len() + 1 - steps.len(),
        steps,
        status: episode.status(),
    }
}

/// Replay `actions` from `start` in task `task` of `tasks` (a manifest's entries, as
/// [`cawm_core::assets::read_manifest`] gives them): step 0 and one record per saccade played,
/// with `line` 0. Saccades after the episode ended are not played (see [`play`] for how many).
///
/// ```
/// use cawm_core::env::{Action, Cell};
/// let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/../assets/tasks.toml");
/// let tasks = cawm_core::assets::read_manifest(manifest.as_ref()).unwrap();
/// let right4 = Action::from_offset(4, 0).unwrap();
/// // Task 0's target is (15, 13).
/// let steps = cawm_scanpath::replay(&tasks, 0, Cell::new(7, 13).unwrap(), &[right4; 2]).unwrap();
/// assert_eq!((steps.len(), steps[2].col, steps[2].reward, steps[2].terminated), (3, 15, 1.0, true));
/// assert!(cawm_scanpath::replay(&tasks, 20, Cell::new(0, 0).unwrap(), &[]).is_err());
/// ```
pub fn replay(
    tasks: &[TaskSpec],
    task: usize,
    start: Cell,
    actions: &[Action],
) -> Result<Vec<StepRecord>, Error> {
    let target = tasks.get(task).ok_or(Error::Task {
        task,
        tasks: tasks.len(),
    })?;
    Ok(play(start, target.target, actions).records(0, task))
}

/// [`replay`] of a parsed scanpath: its records carry the scanpath's input line.
pub fn replay_scanpath(tasks: &[TaskSpec], scanpath: &Scanpath) -> Result<Vec<StepRecord>, Error> {
    let mut records = replay(tasks, scanpath.task, scanpath.start, &scanpath.actions)?;
    for r in &mut records {
        r.line = scanpath.line;
    }
    Ok(records)
}

/// The warning for a scanpath that goes on after its episode ended, if it does.
pub fn overrun_warning(file: &str, scanpath: &Scanpath, replay: &Replay) -> Option<String> {
    if replay.unplayed == 0 {
        return None;
    }
    let last = replay.steps.len() - 1;
    let why = match replay.status {
        Status::Terminated => "the target was met",
        _ => "the 25-step budget ran out",
    };
    let n = replay.unplayed;
    let at = match scanpath.line {
        0 => file.to_owned(),
        line => format!("{file}:{line}"),
    };
    Some(format!(
        "{at}: the episode ended at step {last} ({why}); {n} more saccade{} ignored",
        if n == 1 { "" } else { "s" },
    ))
}

/// Write a replay as JSON lines, one per step (see the [module docs](self)).
pub fn write_replay(out: &mut dyn Write, scanpath: &Scanpath, replay: &Replay) -> io::Result<()> {
    for line in replay.records(scanpath.line, scanpath.task) {
        serde_json::to_writer(&mut *out, &line).map_err(io::Error::from)?;
        out.write_all(b"\n")?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::input::{Format, parse};

    fn c(col: i32, row: i32) -> Cell {
        Cell::new(col, row).unwrap()
    }

    const CSV: &str = "task,start_col,start_row,actions\n0,7,13,44 44\n3,0,0,\n";

    #[test]
    fn replay_records_step_zero_then_each_step_and_stops_at_the_end() {
        let right4 = Action::from_offset(4, 0).unwrap();
        let r = play(c(13, 13), c(15, 13), &[right4, right4]);
        // (13,13) -> (17,13) passes through (15,13): hit on step 1, one saccade left over.
        assert_eq!(r.steps.len(), 2);
        assert_eq!(
            r.steps[0],
            Step {
                step: 0,
                cell: c(13, 13),
                reward: 0.0,
                terminated: false,
                truncated: false
            }
        );
        assert_eq!(
            r.steps[1],
            Step {
                step: 1,
                cell: c(17, 13),
                reward: 1.0,
                terminated: true,
                truncated: false
            }
        );
        assert_eq!((r.unplayed, r.hit_step()), (1, Some(1)));
        let s = Scanpath {
            line: 7,
            task: 0,
            start: c(13, 13),
            actions: vec![right4; 2],
        };
        let w = overrun_warning("f", &s, &r).unwrap();
        assert!(
            w.starts_with("f:7: the episode ended at step 1 (the target was met)"),
            "{w}"
        );

        let r = play(c(0, 0), c(20, 20), &[Action::STAY; 30]);
        assert_eq!(
            (r.steps.len(), r.unplayed, r.status),
            (26, 5, Status::Truncated)
        );
        assert!(r.steps[25].truncated && !r.steps[24].truncated);
        assert!(overrun_warning("f", &s, &r).unwrap().contains("budget"));
        let r = play(c(0, 0), c(20, 20), &[]);
        assert_eq!(
            (r.steps.len(), r.status, r.unplayed),
            (1, Status::Running, 0)
        );
    }

    #[test]
    fn replay_writes_the_documented_json_lines() {
        let s = &parse(CSV, Format::Csv, "t.csv").unwrap()[0];
        let r = play(s.start, c(15, 13), &s.actions);
        let mut out = Vec::new();
        write_replay(&mut out, s, &r).unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "{\"line\":2,\"task\":0,\"step\":0,\"col\":7,\"row\":13,\"reward\":0.0,\"terminated\":false,\"truncated\":false}\n\
             {\"line\":2,\"task\":0,\"step\":1,\"col\":11,\"row\":13,\"reward\":0.0,\"terminated\":false,\"truncated\":false}\n\
             {\"line\":2,\"task\":0,\"step\":2,\"col\":15,\"row\":13,\"reward\":1.0,\"terminated\":true,\"truncated\":false}\n"
        );
    }
}
