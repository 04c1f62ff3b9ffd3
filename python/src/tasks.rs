//! The task set an environment runs on: the shipped one (compiled into the module by
//! `build.rs`, so an installed wheel needs no files and works from any directory) or a user's
//! manifest read from disk, as the CLIs' `--manifest`.

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use cawm_core::assets::TaskSet;
use cawm_core::env::{Cell, EnvError, SCENE_HEIGHT, SCENE_WIDTH, Scene, TaskId};
use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::error::value_error;

mod shipped {
    include!(concat!(env!("OUT_DIR"), "/shipped_assets.rs"));
}

/// Where the shipped files appear to live, in error messages and `Tasks.source`.
const SHIPPED_ROOT: &str = "<multifoe>/assets";

/// The shipped task set, decoded once per process and shared by every environment.
fn shipped_set() -> Result<Arc<TaskSet>, String> {
    static SET: OnceLock<Result<Arc<TaskSet>, String>> = OnceLock::new();
    SET.get_or_init(|| {
        let root = Path::new(SHIPPED_ROOT);
        TaskSet::load_with(&root.join("tasks.toml"), |p| {
            let rel = p.strip_prefix(root).unwrap_or(p);
            shipped::FILES
                .iter()
                .find(|(name, _)| Path::new(name) == rel)
                .map(|(_, bytes)| bytes.to_vec())
                .ok_or_else(|| std::io::ErrorKind::NotFound.into())
        })
        .map(Arc::new)
        .map_err(|e| e.to_string())
    })
    .clone()
}

/// A loaded task set: scenes decoded, targets checked.
#[pyclass(frozen, module = "multifoe._native")]
pub struct Tasks {
    pub(crate) set: Arc<TaskSet>,
    source: String,
}

impl Tasks {
    /// Task `task` of the set, or `ValueError("task 20 is out of range (0..20)")`.
    pub(crate) fn check(set: &TaskSet, task: i64) -> PyResult<TaskId> {
        match TaskId::try_from(task) {
            Ok(t) if (t as usize) < set.len() => Ok(t),
            _ => Err(match u32::try_from(task) {
                Ok(task) => value_error(EnvError::TaskOutOfRange {
                    task,
                    num_tasks: set.len() as u32,
                }),
                // Negative: the core's message, which has no room for the sign.
                Err(_) => value_error(format!("task {task} is out of range (0..{})", set.len())),
            }),
        }
    }
}

/// The scene and target of task `t` (checked against the set by the caller).
pub(crate) fn task_parts(set: &TaskSet, t: TaskId) -> (Scene<'_>, Cell) {
    let i = t as usize;
    // Every scene of a loaded set was checked to hold 1200x800 RGB.
    let scene = Scene::new(set.pixels(i)).expect("decoded scene has SCENE_LEN bytes");
    (scene, set.specs()[i].target)
}

#[pymethods]
impl Tasks {
    /// The 20 shipped scenes and `tasks.toml`, compiled into the module.
    #[staticmethod]
    fn shipped() -> PyResult<Tasks> {
        Ok(Tasks {
            set: shipped_set().map_err(value_error)?,
            source: format!("{SHIPPED_ROOT}/tasks.toml"),
        })
    }

    /// A user's manifest (the CLIs' `--manifest`); scene paths resolve against its folder.
    #[staticmethod]
    fn load(manifest: PathBuf) -> PyResult<Tasks> {
        let set = TaskSet::load(&manifest).map_err(value_error)?;
        Ok(Tasks {
            set: Arc::new(set),
            source: manifest.display().to_string(),
        })
    }

    fn __len__(&self) -> usize {
        self.set.len()
    }

    /// The manifest this set was read from.
    #[getter]
    fn source(&self) -> &str {
        &self.source
    }

    /// Display names of the tasks, in manifest order.
    #[getter]
    fn names(&self) -> Vec<String> {
        self.set.specs().iter().map(|s| s.name.clone()).collect()
    }

    /// The hidden target `(col, row)` of every task (for evaluation, never an observation).
    #[getter]
    fn targets(&self) -> Vec<(u8, u8)> {
        self.set
            .specs()
            .iter()
            .map(|s| (s.target.col(), s.target.row()))
            .collect()
    }

    /// `cawm-scanpath replay`'s records of the scanpath `start` (`(col, row)`) + `actions` on
    /// task `task`: one dict per step (step 0 is the start) with `task`, `step`, `col`, `row`,
    /// `reward`, `terminated`, `truncated`. Saccades past the episode's end are not played.
    fn replay<'py>(
        &self,
        py: Python<'py>,
        task: i64,
        start: (i64, i64),
        actions: Vec<i64>,
    ) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let t = Tasks::check(&self.set, task)?;
        let start = crate::slot::cell(start).map_err(value_error)?;
        let actions = actions
            .iter()
            .enumerate()
            .map(|(i, &a)| {
                crate::slot::action(a).map_err(|e| value_error(format!("saccade {i}: {e}")))
            })
            .collect::<PyResult<Vec<_>>>()?;
        let records = cawm_scanpath::replay(self.set.specs(), t as usize, start, &actions)
            .map_err(value_error)?;
        records
            .iter()
            .map(|r| {
                let d = PyDict::new(py);
                d.set_item("task", r.task)?;
                d.set_item("step", r.step)?;
                d.set_item("col", r.col)?;
                d.set_item("row", r.row)?;
                d.set_item("reward", f64::from(r.reward))?;
                d.set_item("terminated", r.terminated)?;
                d.set_item("truncated", r.truncated)?;
                Ok(d)
            })
            .collect()
    }

    /// Task `task`'s scene as a new `(800, 1200, 3)` uint8 array.
    fn scene<'py>(&self, py: Python<'py>, task: i64) -> PyResult<Bound<'py, PyAny>> {
        let t = Tasks::check(&self.set, task)?;
        let flat = PyArray1::from_slice(py, self.set.pixels(t as usize));
        Ok(flat.reshape([SCENE_HEIGHT, SCENE_WIDTH, 3])?.into_any())
    }
}
