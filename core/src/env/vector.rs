//! The vectorized environment: the `num_envs` episodes of a rollout round stepped in one call,
//! observations written into one contiguous batch buffer owned by the caller.
//!
//! A round: every episode starts together ([`VecEnv::reset_round`]); an episode that ends stays
//! ended (its slot reports `active: false` and its observation is left as it was) until every
//! episode of the round has ended. Then the caller starts the next round. This is DESIGN.md's
//! reading of the paper: the M episodes of a round share the task of their group.

use alloc::vec;
use alloc::vec::Vec;

use super::{
    Action, Cell, EnvError, Episode, OBS_LEN, Observation, Strips, Task, TaskId, draw_round,
    foveate,
};
use crate::rng::Rng;

/// What one slot of the batch did on one step.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct EnvStep {
    /// The episode was running before this step (its action was applied). Inactive slots report
    /// zero reward and neither flag.
    pub active: bool,
    /// Extrinsic reward: 1.0 when the saccade met the target.
    pub reward: f32,
    /// Ended on this step with the target met.
    pub terminated: bool,
    /// Ended on this step at the 25-step budget.
    pub truncated: bool,
    /// Gaze cell after the step.
    pub cell: Cell,
    /// True task of the slot: for the oracle variant and evaluation only, never a training
    /// signal for the other variants.
    pub task: TaskId,
}

/// `num_envs` parallel episodes over a borrowed task set.
#[derive(Debug)]
pub struct VecEnv<'a> {
    tasks: &'a [Task<'a>],
    /// Each task's scene cut into strips, where the caller gave them (else empty): the same
    /// glimpses in one copy each ([`VecEnv::with_strips`]).
    strips: &'a [Option<Strips<'a>>],
    active_tasks: Vec<TaskId>,
    envs_per_task: usize,
    episodes: Vec<Episode>,
    task_of: Vec<TaskId>,
    starts: Vec<Cell>,
    rng: Rng,
}

impl<'a> VecEnv<'a> {
    /// A vectorized environment over `tasks`, drawing each round's tasks from `active` (indices
    /// into `tasks`), in groups of `envs_per_task`. Validates every size once, here.
    pub fn new(
        tasks: &'a [Task<'a>],
        active: &[TaskId],
        num_envs: usize,
        envs_per_task: usize,
        rng: Rng,
    ) -> Result<VecEnv<'a>, EnvError> {
        if tasks.is_empty() || active.is_empty() {
            return Err(EnvError::NoTasks);
        }
        if let Some(&bad) = active.iter().find(|&&t| t as usize >= tasks.len()) {
            return Err(EnvError::TaskOutOfRange {
                task: bad as u32,
                num_tasks: tasks.len() as u32,
            });
        }
        if num_envs == 0 || envs_per_task == 0 || !num_envs.is_multiple_of(envs_per_task) {
            return Err(EnvError::GroupSize {
                num_envs: num_envs as u32,
                envs_per_task: envs_per_task as u32,
            });
        }
        let first = Episode::new(tasks[active[0] as usize].target, Cell::default());
        Ok(VecEnv {
            tasks,
            strips: &[],
            active_tasks: active.to_vec(),
            envs_per_task,
            episodes: vec![first; num_envs],
            task_of: vec![active[0]; num_envs],
            starts: vec![Cell::default(); num_envs],
            rng,
        })
    }

    /// Take each task's glimpses from `strips[t]` (cut from `tasks[t].scene` by
    /// [`Strips::cut`]) where it is `Some`: the same bytes as cropping the scene, in one copy
    /// each, which pays when the scenes do not fit in the cache. `strips` holds one entry per
    /// task, else [`EnvError::BufferSize`].
    pub fn with_strips(mut self, strips: &'a [Option<Strips<'a>>]) -> Result<Self, EnvError> {
        if strips.len() != self.tasks.len() {
            return Err(EnvError::BufferSize {
                expected: self.tasks.len(),
                got: strips.len(),
            });
        }
        self.strips = strips;
        Ok(self)
    }

    /// Parallel episodes per round.
    pub fn num_envs(&self) -> usize {
        self.episodes.len()
    }

    /// Start a new round: draw the tasks and start cells, write every first observation into
    /// `obs` (`num_envs * OBS_LEN` bytes, HWC per episode).
    pub fn reset_round(&mut self, obs: &mut [u8]) -> Result<(), EnvError> {
        self.check_obs(obs)?;
        draw_round(
            &mut self.rng,
            &self.active_tasks,
            self.envs_per_task,
            &mut self.task_of,
            &mut self.starts,
        )?;
        for (i, o) in obs.chunks_exact_mut(OBS_LEN).enumerate() {
            let t = self.task_of[i];
            self.episodes[i] = Episode::new(self.tasks[t as usize].target, self.starts[i]);
            self.foveate(t, self.starts[i], as_obs(o));
        }
        Ok(())
    }

    /// Step every running episode with its action (`actions[i]` in `0..81`; ignored for ended
    /// slots), write the new observations of running slots into `obs` and one [`EnvStep`] per
    /// slot into `out`. Returns whether the round is over (every episode ended). Every action is
    /// checked before any episode moves, so a bad action leaves the round untouched.
    pub fn step(
        &mut self,
        actions: &[u32],
        obs: &mut [u8],
        out: &mut [EnvStep],
    ) -> Result<bool, EnvError> {
        self.check_obs(obs)?;
        let n = self.num_envs();
        for len in [actions.len(), out.len()] {
            if len != n {
                return Err(EnvError::BufferSize {
                    expected: n,
                    got: len,
                });
            }
        }
        for (e, &a) in self.episodes.iter().zip(actions) {
            if !e.is_done() {
                Action::new(a)?;
            }
        }
        for (i, o) in obs.chunks_exact_mut(OBS_LEN).enumerate() {
            let e = &mut self.episodes[i];
            let task = self.task_of[i];
            if e.is_done() {
                out[i] = EnvStep {
                    cell: e.cell(),
                    task,
                    ..EnvStep::default()
                };
                continue;
            }
            let s = e.step(Action::new(actions[i])?)?;
            self.foveate(task, s.cell, as_obs(o));
            out[i] = EnvStep {
                active: true,
                reward: s.reward,
                terminated: s.terminated,
                truncated: s.truncated,
                cell: s.cell,
                task,
            };
        }
        Ok(self.round_done())
    }

    /// Whether every episode of the round has ended.
    pub fn round_done(&self) -> bool {
        self.episodes.iter().all(Episode::is_done)
    }

    /// The episodes of the current round.
    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }

    /// The task of each slot in the current round.
    pub fn tasks(&self) -> &[TaskId] {
        &self.task_of
    }

    /// The generator's state, for checkpoints.
    pub fn rng(&self) -> &Rng {
        &self.rng
    }

    /// Task `t`'s glimpse at `cell`: from its strips if it has them, else cropped.
    fn foveate(&self, t: TaskId, cell: Cell, obs: &mut Observation) {
        match self.strips.get(t as usize) {
            Some(Some(strips)) => strips.foveate(cell, obs),
            _ => foveate(&self.tasks[t as usize].scene, cell, obs),
        }
    }

    fn check_obs(&self, obs: &[u8]) -> Result<(), EnvError> {
        let expected = self.num_envs() * OBS_LEN;
        if obs.len() == expected {
            Ok(())
        } else {
            Err(EnvError::BufferSize {
                expected,
                got: obs.len(),
            })
        }
    }
}

fn as_obs(chunk: &mut [u8]) -> &mut Observation {
    // chunks_exact_mut(OBS_LEN) yields exactly OBS_LEN bytes.
    chunk.try_into().expect("chunk of OBS_LEN bytes")
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::env::{SCENE_LEN, Scene};

    fn scenes() -> [Vec<u8>; 3] {
        [
            vec![10u8; SCENE_LEN],
            vec![20u8; SCENE_LEN],
            vec![30u8; SCENE_LEN],
        ]
    }

    fn tasks(pixels: &[Vec<u8>; 3]) -> [Task<'_>; 3] {
        let t = |i: usize, col, row| Task {
            scene: Scene::new(&pixels[i]).unwrap(),
            target: Cell::new(col, row).unwrap(),
        };
        [t(0, 5, 5), t(1, 20, 10), t(2, 30, 18)]
    }

    #[test]
    fn a_round_runs_until_every_episode_ends_and_ended_slots_stay_inactive() {
        let px = scenes();
        let ts = tasks(&px);
        let mut env = VecEnv::new(&ts, &[0, 1, 2], 8, 4, Rng::seed(3)).unwrap();
        let mut obs = vec![0u8; 8 * OBS_LEN];
        env.reset_round(&mut obs).unwrap();
        // Each observation comes from its slot's scene (uniform colour = 10 * (task + 1)).
        for (i, o) in obs.chunks_exact(OBS_LEN).enumerate() {
            let v = 10 * (env.tasks()[i] as u8 + 1);
            assert!(o.iter().all(|&b| b == v || b == 0));
        }
        let mut out = vec![EnvStep::default(); 8];
        let mut ended = [false; 8];
        let mut steps = 0;
        loop {
            let done = env.step(&[40; 8], &mut obs, &mut out).unwrap();
            steps += 1;
            for (i, s) in out.iter().enumerate() {
                assert_eq!(s.active, !ended[i], "slot {i} step {steps}");
                if s.terminated || s.truncated {
                    ended[i] = true;
                }
                assert_eq!(s.task, env.tasks()[i]);
            }
            if done {
                break;
            }
        }
        assert!(ended.iter().all(|&e| e));
        assert_eq!(
            steps, 25,
            "staying put never meets a target unless started on it"
        );
    }

    #[test]
    fn strips_give_the_observations_of_cropping() {
        // Scenes whose every byte says where it came from; task 1 has strips, task 0 not.
        let px: [Vec<u8>; 2] =
            core::array::from_fn(|s| (0..SCENE_LEN).map(|i| (i % 251 + 7 * s) as u8).collect());
        let ts: [Task<'_>; 2] = core::array::from_fn(|s| Task {
            scene: Scene::new(&px[s]).unwrap(),
            target: Cell::new(3 + s as i32, 4).unwrap(),
        });
        let mut buf = vec![0u8; crate::env::STRIPS_LEN];
        let strips = [None, Some(Strips::cut(&ts[1].scene, &mut buf).unwrap())];
        let mut plain = VecEnv::new(&ts, &[0, 1], 8, 2, Rng::seed(5)).unwrap();
        let mut fast = VecEnv::new(&ts, &[0, 1], 8, 2, Rng::seed(5))
            .unwrap()
            .with_strips(&strips)
            .unwrap();
        let (mut a, mut b) = (vec![0u8; 8 * OBS_LEN], vec![1u8; 8 * OBS_LEN]);
        let (mut oa, mut ob) = (vec![EnvStep::default(); 8], vec![EnvStep::default(); 8]);
        let mut rng = Rng::seed(9);
        for round in 0..3 {
            plain.reset_round(&mut a).unwrap();
            fast.reset_round(&mut b).unwrap();
            assert!(a == b, "round {round} start");
            loop {
                let acts: [u32; 8] = core::array::from_fn(|_| rng.below(81));
                let done = plain.step(&acts, &mut a, &mut oa).unwrap();
                assert_eq!(fast.step(&acts, &mut b, &mut ob).unwrap(), done);
                assert!(a == b && oa == ob, "round {round}");
                if done {
                    break;
                }
            }
        }
        let err = VecEnv::new(&ts, &[0], 2, 1, Rng::seed(0))
            .unwrap()
            .with_strips(&strips[..1])
            .unwrap_err();
        assert_eq!(
            err,
            EnvError::BufferSize {
                expected: 2,
                got: 1
            }
        );
    }

    #[test]
    fn bad_actions_and_buffers_are_errors_and_move_nothing() {
        let px = scenes();
        let ts = tasks(&px);
        let mut env = VecEnv::new(&ts, &[1], 4, 2, Rng::seed(0)).unwrap();
        let mut obs = vec![0u8; 4 * OBS_LEN];
        env.reset_round(&mut obs).unwrap();
        let before = env.episodes().to_vec();
        let mut out = vec![EnvStep::default(); 4];
        assert_eq!(
            env.step(&[40, 40, 81, 40], &mut obs, &mut out),
            Err(EnvError::ActionOutOfRange { index: 81 })
        );
        assert_eq!(env.episodes(), &before[..]);
        assert!(env.step(&[40; 3], &mut obs, &mut out).is_err());
        assert!(env.step(&[40; 4], &mut obs[1..], &mut out).is_err());
        assert!(env.reset_round(&mut obs[..OBS_LEN]).is_err());
    }

    #[test]
    fn bad_construction_is_an_error() {
        let px = scenes();
        let ts = tasks(&px);
        assert_eq!(
            VecEnv::new(&ts, &[], 4, 2, Rng::seed(0)).unwrap_err(),
            EnvError::NoTasks
        );
        assert_eq!(
            VecEnv::new(&ts, &[3], 4, 2, Rng::seed(0)).unwrap_err(),
            EnvError::TaskOutOfRange {
                task: 3,
                num_tasks: 3
            }
        );
        assert!(VecEnv::new(&ts, &[0], 6, 4, Rng::seed(0)).is_err());
        assert!(VecEnv::new(&ts, &[0], 0, 1, Rng::seed(0)).is_err());
    }

    #[test]
    fn same_seed_same_rounds() {
        let px = scenes();
        let ts = tasks(&px);
        let run = || {
            let mut env = VecEnv::new(&ts, &[0, 1, 2], 4, 1, Rng::seed(11)).unwrap();
            let mut obs = vec![0u8; 4 * OBS_LEN];
            env.reset_round(&mut obs).unwrap();
            (
                env.tasks().to_vec(),
                env.episodes().iter().map(|e| e.cell()).collect::<Vec<_>>(),
            )
        };
        assert_eq!(run(), run());
    }
}
