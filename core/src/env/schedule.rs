//! Which task each parallel episode gets.
//!
//! A rollout round runs `num_envs` episodes in parallel, in groups of `envs_per_task` that share
//! one task drawn uniformly from the active set; each episode draws its own uniform start cell.
//! Episodes of one group are DINO's positive pairs (same task, different first glimpses), found
//! without labels. The agent is never told the task, nor that it changed.

use super::{Cell, EnvError, NUM_CELLS, Scene};
use crate::rng::Rng;

/// Index of a task in the manifest (`assets/tasks.toml` order).
pub type TaskId = u16;

/// A task: a scene and its hidden target cell.
#[derive(Clone, Copy, Debug)]
pub struct Task<'a> {
    /// The scene the gaze moves over.
    pub scene: Scene<'a>,
    /// The hidden target cell.
    pub target: Cell,
}

/// Draw one round: for each group of `envs_per_task` consecutive slots, one task from `active`
/// (uniformly), and for every slot a uniform start cell. `tasks` and `starts` are the caller's
/// outputs, one entry per parallel episode.
///
/// ```
/// use cawm_core::{env::{draw_round, Cell}, rng::Rng};
/// let mut rng = Rng::seed(0);
/// let (mut tasks, mut starts) = ([0u16; 8], [Cell::default(); 8]);
/// draw_round(&mut rng, &[2, 5, 9], 4, &mut tasks, &mut starts)?;
/// assert!(tasks[..4].iter().all(|&t| t == tasks[0]));   // one task per group of 4
/// assert!(tasks[4..].iter().all(|&t| t == tasks[4]));
/// # Ok::<(), cawm_core::env::EnvError>(())
/// ```
pub fn draw_round(
    rng: &mut Rng,
    active: &[TaskId],
    envs_per_task: usize,
    tasks: &mut [TaskId],
    starts: &mut [Cell],
) -> Result<(), EnvError> {
    if active.is_empty() {
        return Err(EnvError::NoTasks);
    }
    if tasks.len() != starts.len() {
        return Err(EnvError::BufferSize {
            expected: tasks.len(),
            got: starts.len(),
        });
    }
    if envs_per_task == 0 || tasks.is_empty() || !tasks.len().is_multiple_of(envs_per_task) {
        return Err(EnvError::GroupSize {
            num_envs: tasks.len() as u32,
            envs_per_task: envs_per_task as u32,
        });
    }
    for group in tasks.chunks_exact_mut(envs_per_task) {
        group.fill(active[rng.below(active.len() as u32) as usize]);
    }
    for s in starts.iter_mut() {
        // A NUM_CELLS draw is always a valid index.
        *s = Cell::from_index(rng.below(NUM_CELLS as u32) as usize).unwrap_or_default();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_share_a_task_and_tasks_are_uniform() {
        let mut rng = Rng::seed(1);
        let mut counts = [0u32; 4];
        let mut start_counts = [0u32; NUM_CELLS];
        let (mut t, mut s) = ([0u16; 16], [Cell::default(); 16]);
        for _ in 0..4000 {
            draw_round(&mut rng, &[0, 1, 2, 3], 4, &mut t, &mut s).unwrap();
            for g in t.chunks_exact(4) {
                assert!(g.iter().all(|&x| x == g[0]));
                counts[g[0] as usize] += 1;
            }
            for c in s {
                start_counts[c.index()] += 1;
            }
        }
        // 16000 groups over 4 tasks: 4000 each, 5 sigma about 275.
        assert!(
            counts.iter().all(|&c| (3725..4275).contains(&c)),
            "{counts:?}"
        );
        // 64000 starts over 726 cells: about 88 each; every cell is drawn.
        assert!(
            start_counts.iter().all(|&c| c > 30),
            "some start cell is never drawn"
        );
    }

    #[test]
    fn bad_round_shapes_are_errors() {
        let mut rng = Rng::seed(0);
        let (mut t, mut s) = ([0u16; 6], [Cell::default(); 6]);
        assert_eq!(
            draw_round(&mut rng, &[], 2, &mut t, &mut s),
            Err(EnvError::NoTasks)
        );
        assert!(matches!(
            draw_round(&mut rng, &[0], 4, &mut t, &mut s),
            Err(EnvError::GroupSize { .. })
        ));
        assert!(draw_round(&mut rng, &[0], 0, &mut t, &mut s).is_err());
        assert!(draw_round(&mut rng, &[0], 2, &mut t, &mut s[..4]).is_err());
        assert!(draw_round(&mut rng, &[0], 3, &mut t, &mut s).is_ok());
    }

    #[test]
    fn same_seed_same_round() {
        let draw = |seed| {
            let mut rng = Rng::seed(seed);
            let (mut t, mut s) = ([0u16; 8], [Cell::default(); 8]);
            draw_round(&mut rng, &[0, 1, 2, 3, 4], 2, &mut t, &mut s).unwrap();
            (t, s)
        };
        assert_eq!(draw(5), draw(5));
        assert_ne!(draw(5), draw(6));
    }
}
