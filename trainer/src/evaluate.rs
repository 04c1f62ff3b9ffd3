//! The paper's evaluation protocol (DESIGN.md): every task from fixed, seeded start cells,
//! success rate and mean steps-to-target (failures count 25), per task and overall, always
//! reported beside the two references (uniformly random policy, known-target optimum).
//!
//! All `tasks x starts` episodes run as one batch: one policy call per time step for all of
//! them, never one per episode.

use cawm_core::env::reference::{Score, optimal_mean_steps, random_policy};
use cawm_core::env::{
    Action, Cell, Episode, NUM_ACTIONS, NUM_CELLS, OBS_LEN, Task, TaskId, foveate,
};
use cawm_core::rng::Rng;
use serde::{Deserialize, Serialize};

/// Anything that picks saccades for a batch of parallel episodes.
pub trait Policy {
    /// A new batch of episodes begins: `obs` holds the first observation of each slot (HWC,
    /// `OBS_LEN` bytes each), `tasks` the true task of each (for the oracle variant only).
    fn begin(&mut self, obs: &[u8], tasks: &[TaskId]);
    /// Choose an action in `0..81` for every slot. Slots with `active[i] == false` have ended:
    /// their action is ignored (and their observation is stale).
    fn act(&mut self, obs: &[u8], active: &[bool], actions: &mut [u32]);
}

/// Uniformly random saccades, seeded: the reference policy, and a test double.
#[derive(Clone, Debug)]
pub struct RandomPolicy(pub Rng);

impl Policy for RandomPolicy {
    fn begin(&mut self, _obs: &[u8], _tasks: &[TaskId]) {}
    fn act(&mut self, _obs: &[u8], _active: &[bool], actions: &mut [u32]) {
        for a in actions {
            *a = self.0.below(NUM_ACTIONS as u32);
        }
    }
}

/// The fixed start cells of task `task`: `n` uniform cells from the stream `(seed, task)`, the
/// same at every evaluation of a run.
pub fn eval_starts(seed: u64, task: TaskId, n: usize) -> Vec<Cell> {
    let mut rng = Rng::stream(seed, task as u64);
    (0..n)
        .map(|_| Cell::from_index(rng.below(NUM_CELLS as u32) as usize).unwrap_or_default())
        .collect()
}

/// One task's figures.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskResult {
    /// Task index in the manifest.
    pub task: TaskId,
    /// Episodes evaluated.
    pub episodes: u32,
    /// Fraction that met the target.
    pub success_rate: f64,
    /// Mean steps-to-target (failures count 25).
    pub mean_steps: f64,
}

/// The reference figures of one task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskReference {
    /// Task index in the manifest.
    pub task: TaskId,
    /// Success rate of a uniformly random policy (simulated).
    pub random_success_rate: f64,
    /// Mean steps of the random policy.
    pub random_mean_steps: f64,
    /// Mean fewest saccades with the target known (breadth-first search, all start cells).
    pub optimal_mean_steps: f64,
}

/// References for a set of tasks, computed once per run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct References {
    /// Per task.
    pub per_task: Vec<TaskReference>,
    /// Mean over the tasks of the random policy's success rate.
    pub random_success_rate: f64,
    /// Mean over the tasks of the random policy's mean steps.
    pub random_mean_steps: f64,
    /// Mean over the tasks of the optimum's mean steps.
    pub optimal_mean_steps: f64,
}

impl References {
    /// Simulate the random policy (`episodes` per task, seeded by `seed`) and solve the optimum.
    pub fn compute(tasks: &[Task<'_>], ids: &[TaskId], episodes: u32, seed: u64) -> References {
        let per_task: Vec<TaskReference> = ids
            .iter()
            .map(|&id| {
                let target = tasks[id as usize].target;
                let s = random_policy(target, episodes, &mut Rng::stream(seed, id as u64));
                TaskReference {
                    task: id,
                    random_success_rate: s.success_rate(),
                    random_mean_steps: s.mean_steps(),
                    optimal_mean_steps: optimal_mean_steps(target),
                }
            })
            .collect();
        let n = per_task.len().max(1) as f64;
        References {
            random_success_rate: per_task.iter().map(|r| r.random_success_rate).sum::<f64>() / n,
            random_mean_steps: per_task.iter().map(|r| r.random_mean_steps).sum::<f64>() / n,
            optimal_mean_steps: per_task.iter().map(|r| r.optimal_mean_steps).sum::<f64>() / n,
            per_task,
        }
    }
}

/// What one evaluation measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Episodes evaluated in all.
    pub episodes: u32,
    /// Overall success rate (every episode weighs the same; tasks have equal start counts).
    pub success_rate: f64,
    /// Overall mean steps-to-target.
    pub mean_steps: f64,
    /// Per task.
    pub per_task: Vec<TaskResult>,
}

/// Run the protocol: `starts_per_task` episodes of every task in `ids` from the fixed start
/// cells of `seed`, all in one batch driven by `policy`.
pub fn evaluate(
    tasks: &[Task<'_>],
    ids: &[TaskId],
    starts_per_task: usize,
    seed: u64,
    policy: &mut dyn Policy,
) -> EvalReport {
    let mut slot_task = Vec::with_capacity(ids.len() * starts_per_task);
    let mut episodes = Vec::with_capacity(ids.len() * starts_per_task);
    for &id in ids {
        for start in eval_starts(seed, id, starts_per_task) {
            slot_task.push(id);
            episodes.push(Episode::new(tasks[id as usize].target, start));
        }
    }
    let n = episodes.len();
    let mut obs = vec![0u8; n * OBS_LEN];
    let observe = |obs: &mut [u8], i: usize, e: &Episode| {
        let o: &mut [u8; OBS_LEN] = (&mut obs[i * OBS_LEN..(i + 1) * OBS_LEN])
            .try_into()
            .expect("OBS_LEN slice");
        foveate(&tasks[slot_task[i] as usize].scene, e.cell(), o);
    };
    for (i, e) in episodes.iter().enumerate() {
        observe(&mut obs, i, e);
    }
    policy.begin(&obs, &slot_task);
    let mut active = vec![true; n];
    let mut actions = vec![Action::STAY.index() as u32; n];
    while active.iter().any(|&a| a) {
        policy.act(&obs, &active, &mut actions);
        for i in 0..n {
            if !active[i] {
                continue;
            }
            // An out-of-range action from a policy is a bug in the policy: stay instead, and
            // count it as a step, rather than abort a long run's evaluation.
            let a = Action::new(actions[i]).unwrap_or(Action::STAY);
            if episodes[i].step(a).is_ok() {
                observe(&mut obs, i, &episodes[i]);
            }
            active[i] = !episodes[i].is_done();
        }
    }
    let mut per_task = Vec::with_capacity(ids.len());
    let mut all = Score::default();
    for (k, &id) in ids.iter().enumerate() {
        let mut s = Score::default();
        for e in &episodes[k * starts_per_task..(k + 1) * starts_per_task] {
            s.record(e);
            all.record(e);
        }
        per_task.push(TaskResult {
            task: id,
            episodes: s.episodes,
            success_rate: s.success_rate(),
            mean_steps: s.mean_steps(),
        });
    }
    EvalReport {
        episodes: all.episodes,
        success_rate: all.success_rate(),
        mean_steps: all.mean_steps(),
        per_task,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cawm_core::env::{SCENE_LEN, Scene};

    /// A policy that knows the targets and moves straight at them: the optimum's stand-in.
    struct Greedy {
        cells: Vec<Cell>,
        targets: Vec<Cell>,
    }
    impl Policy for Greedy {
        fn begin(&mut self, _obs: &[u8], _tasks: &[TaskId]) {}
        fn act(&mut self, _obs: &[u8], _active: &[bool], actions: &mut [u32]) {
            for (i, a) in actions.iter_mut().enumerate() {
                let (c, t) = (self.cells[i], self.targets[i]);
                let dx = (t.col() as i32 - c.col() as i32).clamp(-4, 4);
                let dy = (t.row() as i32 - c.row() as i32).clamp(-4, 4);
                let act = Action::from_offset(dx, dy).unwrap();
                self.cells[i] = act.apply(c);
                *a = act.index() as u32;
            }
        }
    }

    #[test]
    fn random_policy_scores_like_the_reference_and_a_greedy_one_always_succeeds() {
        let px = vec![0u8; SCENE_LEN];
        let tasks: Vec<Task<'_>> = [(5, 5), (25, 15)]
            .iter()
            .map(|&(c, r)| Task {
                scene: Scene::new(&px).unwrap(),
                target: Cell::new(c, r).unwrap(),
            })
            .collect();
        let ids = [0u16, 1];
        let report = evaluate(&tasks, &ids, 400, 7, &mut RandomPolicy(Rng::seed(1)));
        assert_eq!(report.episodes, 800);
        let refs = References::compute(&tasks, &ids, 4000, 3);
        assert!(
            (report.success_rate - refs.random_success_rate).abs() < 0.05,
            "{report:?} {refs:?}"
        );
        assert!(report.mean_steps >= refs.optimal_mean_steps);

        let starts: Vec<Cell> = ids.iter().flat_map(|&t| eval_starts(7, t, 50)).collect();
        let targets: Vec<Cell> = ids
            .iter()
            .flat_map(|&t| vec![tasks[t as usize].target; 50])
            .collect();
        // The optimum over these very start cells bounds any policy from below.
        let optimum: f64 = starts
            .iter()
            .zip(&targets)
            .map(|(s, t)| cawm_core::env::reference::optimal_steps(*t)[s.index()] as f64)
            .sum::<f64>()
            / 100.0;
        let report = evaluate(
            &tasks,
            &ids,
            50,
            7,
            &mut Greedy {
                cells: starts,
                targets,
            },
        );
        assert_eq!(report.success_rate, 1.0);
        assert!(
            report.mean_steps >= optimum - 1e-9,
            "{} < {optimum}",
            report.mean_steps
        );
        assert!(report.mean_steps < 8.0);
    }

    #[test]
    fn start_cells_are_fixed_by_the_seed() {
        assert_eq!(eval_starts(1, 3, 50), eval_starts(1, 3, 50));
        assert_ne!(eval_starts(1, 3, 50), eval_starts(1, 4, 50));
        assert_eq!(eval_starts(1, 3, 10)[..], eval_starts(1, 3, 50)[..10]);
    }
}
