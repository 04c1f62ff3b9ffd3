//! The single environment behind `multifoe.MultiFoEEnv`: one [`Slot`] over a task set, with
//! the scanpath of the current episode kept for rendering.

use std::sync::Arc;

use cawm_core::assets::TaskSet;
use cawm_core::env::{
    Action, Cell, OBS_CHANNELS, OBS_LEN, OBS_SIZE, Observation, SCENE_HEIGHT, SCENE_WIDTH, TaskId,
};
use cawm_scanpath::Scanpath;
use cawm_scanpath::render::draw_task;
use cawm_scanpath::replay::play;
use image::RgbImage;
use numpy::{PyArray1, PyArray3, PyArrayMethods};
use pyo3::prelude::*;

use crate::error::value_error;
use crate::glimpses::Glimpses;
use crate::slot::{self, Slot};
use crate::tasks::Tasks;

/// One Multi-FoE episode at a time (the rules are the core's; this only moves data).
#[pyclass(module = "multifoe._native")]
pub struct Env {
    set: Arc<TaskSet>,
    /// Tasks a reset draws from: every task, or the one the environment was made for.
    active: Vec<TaskId>,
    slot: Slot,
    /// Gaze cells of the current episode, start first.
    path: Vec<(u8, u8)>,
    /// The saccades of the current episode, for rendering.
    actions: Vec<Action>,
}

/// A new `(84, 84, 3)` uint8 array filled by `fill`.
fn new_obs<'py>(
    py: Python<'py>,
    fill: impl FnOnce(&mut Observation) -> PyResult<()>,
) -> PyResult<Bound<'py, PyArray3<u8>>> {
    let arr = PyArray3::<u8>::zeros(py, [OBS_SIZE, OBS_SIZE, OBS_CHANNELS], false);
    {
        let mut rw = arr.readwrite();
        let flat = rw.as_slice_mut().map_err(value_error)?;
        let obs: &mut Observation = (&mut flat[..OBS_LEN])
            .try_into()
            .map_err(|_| value_error("observation buffer of the wrong size"))?;
        fill(obs)?;
    }
    Ok(arr)
}

#[pymethods]
impl Env {
    /// An environment over `tasks`; `task` fixes the task of every episode (else each episode
    /// draws one uniformly).
    #[new]
    #[pyo3(signature = (tasks, task=None, seed=0))]
    fn new(tasks: &Tasks, task: Option<i64>, seed: u64) -> PyResult<Env> {
        let set = tasks.set.clone();
        let active = match task {
            Some(t) => vec![Tasks::check(&set, t)?],
            None => (0..set.len() as TaskId).collect(),
        };
        Ok(Env {
            set,
            active,
            slot: Slot::new(seed),
            path: Vec::new(),
            actions: Vec::new(),
        })
    }

    /// Restart the generator of task and start draws from `seed`.
    fn seed(&mut self, seed: u64) {
        self.slot.seed(seed);
    }

    /// Start an episode; `task` and `start` (`(col, row)`) override the draws. Returns the
    /// first observation.
    #[pyo3(signature = (task=None, start=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        task: Option<i64>,
        start: Option<(i64, i64)>,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let one;
        let active: &[TaskId] = match task {
            Some(t) => {
                one = [Tasks::check(&self.set, t)?];
                &one
            }
            None => &self.active,
        };
        let start = start.map(slot::cell).transpose().map_err(value_error)?;
        let obs = new_obs(py, |o| {
            self.slot
                .reset(Glimpses::scenes(&self.set), active, start, o)
                .map_err(value_error)
        })?;
        self.path.clear();
        self.actions.clear();
        self.path.push(self.cell()?);
        Ok(obs)
    }

    /// One saccade: `(observation, reward, terminated, truncated)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: i64,
    ) -> PyResult<(Bound<'py, PyArray3<u8>>, f64, bool, bool)> {
        let action = slot::action(action).map_err(value_error)?;
        let mut step = None;
        let obs = new_obs(py, |o| {
            step = Some(
                self.slot
                    .step(Glimpses::scenes(&self.set), action, o)
                    .map_err(value_error)?,
            );
            Ok(())
        })?;
        let step = step.ok_or_else(|| value_error("no step was taken"))?;
        self.path.push((step.cell.col(), step.cell.row()));
        self.actions.push(action);
        Ok((obs, f64::from(step.reward), step.terminated, step.truncated))
    }

    /// Task of the current episode.
    #[getter]
    fn task(&self) -> TaskId {
        self.slot.task()
    }

    /// The gaze cell `(col, row)`.
    #[getter]
    fn cell(&self) -> PyResult<(u8, u8)> {
        let e = self
            .slot
            .episode()
            .ok_or_else(|| value_error("reset() first"))?;
        Ok((e.cell().col(), e.cell().row()))
    }

    /// Steps taken in the current episode.
    #[getter]
    fn steps(&self) -> u8 {
        self.slot.episode().map_or(0, |e| e.steps())
    }

    /// The scene of the current episode with the grid, the target, the gaze and the scanpath so
    /// far: `cawm-scanpath render`'s picture, as a new `(800, 1200, 3)` uint8 array.
    fn render<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let (col, row) = *self
            .path
            .first()
            .ok_or_else(|| value_error("reset() first"))?;
        let task = self.slot.task() as usize;
        let spec = &self.set.specs()[task];
        let start = Cell::new(i32::from(col), i32::from(row)).map_err(value_error)?;
        let pixels = self.set.pixels(task).to_vec();
        let mut img = RgbImage::from_raw(SCENE_WIDTH as u32, SCENE_HEIGHT as u32, pixels)
            .ok_or_else(|| value_error("scene of the wrong size"))?;
        let path = Scanpath {
            line: 0,
            task,
            start,
            actions: self.actions.clone(),
        };
        let replay = play(start, spec.target, &self.actions);
        draw_task(&mut img, task, spec, Some((&path, &replay)));
        let flat = PyArray1::from_vec(py, img.into_raw());
        Ok(flat.reshape([SCENE_HEIGHT, SCENE_WIDTH, 3])?.into_any())
    }

    /// The gaze cells of the current episode so far, start first.
    #[getter]
    fn scanpath(&self) -> Vec<(u8, u8)> {
        self.path.clone()
    }
}
