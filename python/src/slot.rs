//! One environment slot: an episode of the core's [`Episode`] with its own generator, reset by
//! the core's [`draw_round`] (a round of one), so that a single environment and each slot of
//! the vector environment draw exactly the same tasks and start cells from the same seed.

use cawm_core::env::{Action, Cell, EnvError, Episode, Observation, Step, TaskId, draw_round};
use cawm_core::rng::Rng;

use crate::glimpses::Glimpses;
use crate::tasks::task_parts;

/// An episode, its task and the generator that draws its next task and start.
#[derive(Clone, Debug)]
pub(crate) struct Slot {
    rng: Rng,
    episode: Option<Episode>,
    task: TaskId,
}

impl Slot {
    /// A slot whose draws come from `Rng::seed(seed)`; it holds no episode until [`Slot::reset`].
    pub(crate) fn new(seed: u64) -> Slot {
        Slot {
            rng: Rng::seed(seed),
            episode: None,
            task: 0,
        }
    }

    /// Restart the generator from `seed`.
    pub(crate) fn seed(&mut self, seed: u64) {
        self.rng = Rng::seed(seed);
    }

    /// Start a new episode on a task drawn uniformly from `active` and a uniform start cell
    /// (`start` replaces the drawn one; the draw is still made, so the stream stays the same),
    /// and write its first observation.
    pub(crate) fn reset(
        &mut self,
        g: Glimpses<'_>,
        active: &[TaskId],
        start: Option<Cell>,
        obs: &mut Observation,
    ) -> Result<(), EnvError> {
        let (mut task, mut cell) = ([0; 1], [Cell::default(); 1]);
        draw_round(&mut self.rng, active, 1, &mut task, &mut cell)?;
        let start = start.unwrap_or(cell[0]);
        self.task = task[0];
        self.episode = Some(Episode::new(task_parts(g.set, task[0]).1, start));
        g.foveate(task[0], start, obs);
        Ok(())
    }

    /// One saccade by the core's rules, writing the new observation.
    pub(crate) fn step(
        &mut self,
        g: Glimpses<'_>,
        action: Action,
        obs: &mut Observation,
    ) -> Result<Step, String> {
        let episode = self
            .episode
            .as_mut()
            .ok_or("step() before the first reset()")?;
        let step = episode.step(action).map_err(|e| match e {
            EnvError::EpisodeOver => "the episode has already ended: call reset()".to_string(),
            e => e.to_string(),
        })?;
        g.foveate(self.task, step.cell, obs);
        Ok(step)
    }

    /// The running (or just ended) episode; `None` before the first reset.
    pub(crate) fn episode(&self) -> Option<&Episode> {
        self.episode.as_ref()
    }

    /// The task of the current episode.
    pub(crate) fn task(&self) -> TaskId {
        self.task
    }
}

/// The core's action for a Python integer: `ValueError`s carry the core's message.
pub(crate) fn action(index: i64) -> Result<Action, String> {
    match u32::try_from(index) {
        Ok(i) => Action::new(i).map_err(|e| e.to_string()),
        Err(_) => Err(format!("action index {index} is out of range (0..81)")),
    }
}

/// The core's cell for a Python `(col, row)`.
pub(crate) fn cell((col, row): (i64, i64)) -> Result<Cell, String> {
    let fit = |v: i64| i32::try_from(v).unwrap_or(if v < 0 { i32::MIN } else { i32::MAX });
    Cell::new(fit(col), fit(row)).map_err(|e| e.to_string())
}
