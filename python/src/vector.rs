//! The native vector environment behind `multifoe.VectorEnv`: one call steps every slot in
//! Rust and writes the observations into one preallocated `(num_envs, 84, 84, 3)` numpy array.
//!
//! Two modes, both Gymnasium's `AutoresetMode.NEXT_STEP` (the step after an episode ends
//! ignores that slot's action and returns its next episode's first observation, reward 0, no
//! flags):
//!
//! - independent (`envs_per_task=None`): every slot is a [`Slot`] seeded `seed + i`, so slot
//!   `i` is exactly a single environment reset with `seed + i` and stepped with the same actions;
//! - rounds (`envs_per_task=k`): the core's [`VecEnv`], the trainer's rollout rounds: groups of
//!   `k` slots share a task, an ended slot waits (`active` false, reward 0, no flags, its
//!   observation left as it was) until every slot of the round has ended, and the step after
//!   that starts the next round for all slots.

use std::sync::Arc;

use cawm_core::assets::TaskSet;
use cawm_core::env::{
    EnvError, EnvStep, OBS_CHANNELS, OBS_LEN, OBS_SIZE, Observation, Strips, Task, TaskId, VecEnv,
};
use cawm_core::rng::Rng;
use numpy::{
    PyArray1, PyArray2, PyArray4, PyArrayMethods, PyReadonlyArray1, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

use crate::error::{type_error, value_error};
use crate::glimpses::{AUTO_MAX_BYTES, Cut, Glimpses};
use crate::slot::{self, Slot};
use crate::tasks::Tasks;

/// The core's vector environment with the task set (and the strips) it borrows.
#[ouroboros::self_referencing]
struct Rounds {
    set: Arc<TaskSet>,
    cut: Option<Arc<Cut>>,
    #[borrows(set)]
    #[covariant]
    tasks: Vec<Task<'this>>,
    /// Each task's strips (`None` without a cut, or for a task the env never draws).
    #[borrows(cut)]
    #[covariant]
    strips: Vec<Option<Strips<'this>>>,
    #[borrows(tasks, strips)]
    #[covariant]
    env: VecEnv<'this>,
}

enum Mode {
    Independent(Vec<Slot>),
    Rounds {
        envs_per_task: usize,
        env: Option<Box<Rounds>>,
        out: Vec<EnvStep>,
    },
}

/// What one slot reports after a step.
#[derive(Clone, Copy, Default)]
struct Report {
    reward: f64,
    terminated: bool,
    truncated: bool,
    task: TaskId,
    cell: (u8, u8),
    step: u8,
    active: bool,
}

/// `num_envs` Multi-FoE environments stepped in one call.
#[pyclass(module = "multifoe._native")]
pub struct VectorEnv {
    set: Arc<TaskSet>,
    /// The active tasks' scenes cut into strips (see `new`).
    cut: Option<Arc<Cut>>,
    active: Vec<TaskId>,
    mode: Mode,
    /// Slot `i` ended on the last step: the next step starts its next episode (rounds: every
    /// slot's, once all have ended).
    ended: Vec<bool>,
    reset_done: bool,
    obs: Py<PyArray4<u8>>,
    reports: Vec<Report>,
    /// Independent slots per thread task.
    block: usize,
    /// The threads that step independent slots; `None`: the calling thread.
    pool: Option<rayon::ThreadPool>,
    /// Each block's outcome on the last step (kept, so that a step allocates nothing here).
    done: Vec<Result<(), String>>,
}

fn as_obs(chunk: &mut [u8]) -> &mut Observation {
    // chunks_exact_mut(OBS_LEN) yields exactly OBS_LEN bytes.
    chunk.try_into().expect("chunk of OBS_LEN bytes")
}

/// The fewest independent slots per thread when `threads` is left to the env: below it a
/// thread's dispatch costs more than the slots' steps.
pub const MIN_BLOCK: usize = 16;

/// One block of independent slots and their parts of the buffers.
type Block<'a> = (
    (
        ((&'a mut [Slot], &'a mut [u8]), &'a mut [Report]),
        &'a mut [bool],
    ),
    &'a [i64],
);

/// Step one independent slot (or start its next episode if its last one ended), writing its
/// observation and report. The actions were checked before any slot moved.
fn step_slot(
    g: Glimpses<'_>,
    active: &[TaskId],
    s: &mut Slot,
    o: &mut [u8],
    r: &mut Report,
    ended: &mut bool,
    action: i64,
) -> Result<(), String> {
    if *ended {
        s.reset(g, active, None, as_obs(o))
            .map_err(|e| e.to_string())?;
        *ended = false;
        *r = Report::default();
    } else {
        let st = s.step(g, slot::action(action)?, as_obs(o))?;
        *ended = st.terminated || st.truncated;
        r.reward = f64::from(st.reward);
        r.terminated = st.terminated;
        r.truncated = st.truncated;
    }
    r.active = true;
    r.task = s.task();
    if let Some(e) = s.episode() {
        r.cell = (e.cell().col(), e.cell().row());
        r.step = e.steps();
    }
    Ok(())
}

impl VectorEnv {
    fn num_envs(&self) -> usize {
        self.ended.len()
    }

    /// Step every slot (the GIL released), filling `self.reports` and `obs`.
    fn step_all(&mut self, actions: &[i64], obs: &mut [u8]) -> Result<(), String> {
        let g = Glimpses {
            set: &self.set,
            cut: self.cut.as_deref(),
        };
        let active_tasks = &self.active;
        match &mut self.mode {
            Mode::Independent(slots) => {
                // Check every action that will be applied before anything moves.
                for (i, (&a, &ended)) in actions.iter().zip(&self.ended).enumerate() {
                    if !ended {
                        slot::action(a).map_err(|e| format!("env {i}: {e}"))?;
                    }
                }
                // Slots are independent, so splitting them across threads changes no number:
                // each thread steps contiguous blocks of `block` slots, as one thread would.
                let (block, ended, reports) = (self.block, &mut self.ended, &mut self.reports);
                let done = &mut self.done;
                let step_block = |b: usize, blk: Block<'_>| -> Result<(), String> {
                    let ((((slots, obs), reports), ended), actions) = blk;
                    for (j, ((((s, o), r), e), &a)) in slots
                        .iter_mut()
                        .zip(obs.chunks_exact_mut(OBS_LEN))
                        .zip(reports.iter_mut())
                        .zip(ended.iter_mut())
                        .zip(actions)
                        .enumerate()
                    {
                        step_slot(g, active_tasks, s, o, r, e, a)
                            .map_err(|m| format!("env {}: {m}", b * block + j))?;
                    }
                    Ok(())
                };
                // Without a pool `block` is every slot: one block on the calling thread. With
                // one, `block` < the slot count (2 <= threads <= slots).
                match &self.pool {
                    Some(pool) => {
                        // The calling thread steps the first block itself while the pool's
                        // threads step the others: one thread fewer to wake and put back to
                        // sleep per call than handing every block to the pool. Each block
                        // reports into its own slot, so the error raised is the first block's
                        // whichever thread finishes first.
                        let mut blocks = slots
                            .chunks_mut(block)
                            .zip(obs.chunks_mut(block * OBS_LEN))
                            .zip(reports.chunks_mut(block))
                            .zip(ended.chunks_mut(block))
                            .zip(actions.chunks(block))
                            .zip(done.iter_mut())
                            .enumerate();
                        pool.in_place_scope(|scope| {
                            let first = blocks.next();
                            for (b, (blk, d)) in blocks {
                                scope.spawn(move |_| *d = step_block(b, blk));
                            }
                            if let Some((b, (blk, d))) = first {
                                *d = step_block(b, blk);
                            }
                        });
                        done.iter_mut()
                            .try_for_each(|d| std::mem::replace(d, Ok(())))?
                    }
                    None => step_block(0, ((((slots, obs), reports), ended), actions))?,
                }
            }
            Mode::Rounds { env, out, .. } => {
                let env = env.as_mut().ok_or("step() before the first reset()")?;
                if self.ended.iter().all(|&e| e) {
                    env.with_env_mut(|v| v.reset_round(obs))
                        .map_err(|e| e.to_string())?;
                    self.ended.fill(false);
                    for (i, r) in self.reports.iter_mut().enumerate() {
                        *r = Report {
                            active: true,
                            ..Report::default()
                        };
                        env.with_env(|v| {
                            r.task = v.tasks()[i];
                            let c = v.episodes()[i].cell();
                            r.cell = (c.col(), c.row());
                        });
                    }
                    return Ok(());
                }
                let mut idx = vec![0u32; actions.len()];
                for (i, (&a, &ended)) in actions.iter().zip(&self.ended).enumerate() {
                    if !ended {
                        idx[i] = slot::action(a)
                            .map_err(|e| format!("env {i}: {e}"))?
                            .index() as u32;
                    }
                }
                env.with_env_mut(|v| v.step(&idx, obs, out))
                    .map_err(|e: EnvError| e.to_string())?;
                for (i, (s, r)) in out.iter().zip(&mut self.reports).enumerate() {
                    *r = Report {
                        reward: f64::from(s.reward),
                        terminated: s.terminated,
                        truncated: s.truncated,
                        task: s.task,
                        cell: (s.cell.col(), s.cell.row()),
                        step: env.with_env(|v| v.episodes()[i].steps()),
                        active: s.active,
                    };
                    self.ended[i] |= s.terminated || s.truncated;
                }
            }
        }
        Ok(())
    }
}

type StepResult<'py> = (
    Py<PyArray4<u8>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray2<i64>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<bool>>,
);

#[pymethods]
impl VectorEnv {
    /// `num_envs` slots over `tasks`; `task` fixes every episode's task; `envs_per_task`
    /// selects the rounds mode (groups of that many slots share a task); `threads` steps
    /// independent slots on that many threads (`None`: one per core, at least
    /// [`MIN_BLOCK`] slots each; 1: the calling thread); `strips=True` cuts the drawn tasks'
    /// scenes into the core's column strips once (7 MB each), so that every slot copies each
    /// glimpse in one piece, `False` crops the scenes, `None` cuts them while they take at
    /// most [`AUTO_MAX_BYTES`].
    #[new]
    #[pyo3(signature = (tasks, num_envs, task=None, envs_per_task=None, threads=None, strips=None))]
    fn new(
        py: Python<'_>,
        tasks: &Tasks,
        num_envs: usize,
        task: Option<i64>,
        envs_per_task: Option<usize>,
        threads: Option<usize>,
        strips: Option<bool>,
    ) -> PyResult<VectorEnv> {
        let set = tasks.set.clone();
        let active = match task {
            Some(t) => vec![Tasks::check(&set, t)?],
            None => (0..set.len() as TaskId).collect(),
        };
        if num_envs == 0 {
            return Err(value_error("num_envs must be at least 1"));
        }
        let mode = match envs_per_task {
            None => Mode::Independent((0..num_envs).map(|_| Slot::new(0)).collect()),
            Some(k) => {
                if k == 0 || !num_envs.is_multiple_of(k) {
                    return Err(value_error(EnvError::GroupSize {
                        num_envs: num_envs as u32,
                        envs_per_task: k as u32,
                    }));
                }
                Mode::Rounds {
                    envs_per_task: k,
                    env: None,
                    out: vec![EnvStep::default(); num_envs],
                }
            }
        };
        let threads = match threads {
            Some(0) => return Err(value_error("threads must be at least 1")),
            Some(t) => t.min(num_envs),
            None => {
                let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
                cores.min(num_envs / MIN_BLOCK).max(1)
            }
        };
        let pool = if threads > 1 && envs_per_task.is_none() {
            // The calling thread is the other one (see step_all).
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads - 1)
                .thread_name(|i| format!("multifoe-vector-{i}"))
                .build()
                .map_err(|e| value_error(format!("cannot start {threads} threads: {e}")))?;
            Some(pool)
        } else {
            None
        };
        let cut_them = strips.unwrap_or(Cut::len_for(&set, &active) <= AUTO_MAX_BYTES);
        let cut = if cut_them {
            Some(Arc::new(
                py.detach(|| Cut::new(&set, &active)).map_err(value_error)?,
            ))
        } else {
            None
        };
        let obs = PyArray4::<u8>::zeros(py, [num_envs, OBS_SIZE, OBS_SIZE, OBS_CHANNELS], false);
        Ok(VectorEnv {
            cut,
            block: num_envs.div_ceil(threads),
            done: vec![Ok(()); threads],
            pool,
            set,
            active,
            mode,
            ended: vec![false; num_envs],
            reset_done: false,
            obs: obs.unbind(),
            reports: vec![Report::default(); num_envs],
        })
    }

    /// Start every slot: independent slots from `seeds[i]` (one per slot), a rounds
    /// environment from `seeds[0]`; no seeds (after a first reset) continues every generator.
    /// Returns the observation buffer and the infos (as `step`).
    fn reset<'py>(&mut self, py: Python<'py>, seeds: Vec<u64>) -> PyResult<StepResult<'py>> {
        let n = self.num_envs();
        if seeds.is_empty() && self.reset_done {
            // Every slot starts its next episode (rounds: the next round), as after an end.
            self.ended.fill(true);
            return self.step_with(py, &vec![0; n]);
        }
        let obs = self.obs.bind(py).clone();
        let mut rw = obs.readwrite();
        let buf = rw.as_slice_mut().map_err(value_error)?;
        match &mut self.mode {
            Mode::Independent(slots) => {
                if seeds.len() != n {
                    return Err(value_error(format!("{} seeds for {n} envs", seeds.len())));
                }
                for ((s, o), &seed) in slots
                    .iter_mut()
                    .zip(buf.chunks_exact_mut(OBS_LEN))
                    .zip(&seeds)
                {
                    s.seed(seed);
                    let g = Glimpses {
                        set: &self.set,
                        cut: self.cut.as_deref(),
                    };
                    s.reset(g, &self.active, None, as_obs(o))
                        .map_err(value_error)?;
                }
                self.ended.fill(false);
                for (r, s) in self.reports.iter_mut().zip(slots.iter()) {
                    let e = s.episode().ok_or_else(|| value_error("slot not started"))?;
                    *r = Report {
                        task: s.task(),
                        cell: (e.cell().col(), e.cell().row()),
                        active: true,
                        ..Report::default()
                    };
                }
            }
            Mode::Rounds {
                envs_per_task, env, ..
            } => {
                let seed = *seeds.first().ok_or_else(|| value_error("no seed given"))?;
                let active = self.active.clone();
                let k = *envs_per_task;
                let rounds = Rounds::try_new(
                    self.set.clone(),
                    self.cut.clone(),
                    |set| Ok::<_, EnvError>(set.tasks()),
                    |cut| {
                        let cut = cut.as_deref();
                        let every = 0..self.set.len() as TaskId;
                        Ok(every.map(|t| cut.and_then(|c| c.strips(t))).collect())
                    },
                    |tasks, strips| {
                        VecEnv::new(tasks, &active, n, k, Rng::seed(seed))?.with_strips(strips)
                    },
                )
                .map_err(value_error)?;
                *env = Some(Box::new(rounds));
                // A finished round: the step below starts the first one.
                self.ended.fill(true);
                drop(rw);
                self.reset_done = true;
                return self.step_with(py, &vec![0; n]);
            }
        }
        drop(rw);
        self.reset_done = true;
        self.results(py)
    }

    /// Step every slot with `actions` (`int64`, one per slot): `(observations, rewards,
    /// terminations, truncations, task, cell, step, active)`; `observations` is the one
    /// preallocated buffer, overwritten by every call.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray1<'py, i64>,
    ) -> PyResult<StepResult<'py>> {
        let n = self.num_envs();
        if actions.len() != n {
            return Err(type_error(format!(
                "actions must have shape ({n},), got {:?}",
                actions.shape()
            )));
        }
        self.step_with(py, actions.as_slice().map_err(type_error)?)
    }

    /// Whether the glimpses are copied from strips.
    #[getter(strips)]
    fn get_strips(&self) -> bool {
        self.cut.is_some()
    }

    /// Threads that step the slots (1: the calling thread).
    #[getter(threads)]
    fn get_threads(&self) -> usize {
        self.pool
            .as_ref()
            .map_or(1, |p| p.current_num_threads() + 1)
    }

    /// Number of slots.
    #[getter(num_envs)]
    fn get_num_envs(&self) -> usize {
        self.num_envs()
    }
}

impl VectorEnv {
    fn step_with<'py>(&mut self, py: Python<'py>, acts: &[i64]) -> PyResult<StepResult<'py>> {
        if !self.reset_done {
            return Err(value_error("step() before the first reset()"));
        }
        let obs = self.obs.bind(py).clone();
        let mut rw = obs.readwrite();
        let buf = rw.as_slice_mut().map_err(value_error)?;
        py.detach(|| self.step_all(acts, buf))
            .map_err(value_error)?;
        drop(rw);
        self.results(py)
    }

    fn results<'py>(&self, py: Python<'py>) -> PyResult<StepResult<'py>> {
        let r = &self.reports;
        let cells: Vec<i64> = r
            .iter()
            .flat_map(|r| [i64::from(r.cell.0), i64::from(r.cell.1)])
            .collect();
        let cells = PyArray1::from_vec(py, cells).reshape([r.len(), 2])?;
        Ok((
            self.obs.clone_ref(py),
            PyArray1::from_iter(py, r.iter().map(|r| r.reward)),
            PyArray1::from_iter(py, r.iter().map(|r| r.terminated)),
            PyArray1::from_iter(py, r.iter().map(|r| r.truncated)),
            PyArray1::from_iter(py, r.iter().map(|r| i64::from(r.task))),
            cells,
            PyArray1::from_iter(py, r.iter().map(|r| i64::from(r.step))),
            PyArray1::from_iter(py, r.iter().map(|r| r.active)),
        ))
    }
}
