//! The replay buffer of hindsight shortcut labels ([`crate::shortcut`]): labelled glimpses of
//! recent successful episodes, drawn again as one-step batches.

use cawm_core::env::{Cell, OBS_LEN, Task, TaskId, foveate, hwc_to_chw_f32};
use cawm_core::rng::Rng;
use serde::{Deserialize, Serialize};

use crate::rollout::{EpisodeRecord, SeqBatch};
use crate::shortcut::shortcut_actions;

/// The labelled glimpses of recent successful episodes (a ring buffer), so that the few
/// labels a round yields are learned from more than once (`shortcut_replay` of them per
/// minibatch). A replayed glimpse is fed as an episode start (zero state, start token): it
/// trains the encoder's "where is the target from here", the part PPO learns slowly.
///
/// A glimpse is kept as its (task, gaze cell) and cut again from the scene when drawn: the same
/// bytes the agent saw (foveation is a pure function of the two), at 4 bytes instead of 21 KB,
/// so the buffer fits in every checkpoint and a resumed run replays what it would have.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ShortcutReplay {
    capacity: usize,
    /// Task of each glimpse.
    tasks: Vec<TaskId>,
    /// Gaze cell (index) of each glimpse.
    cells: Vec<u16>,
    /// Shortcut action of each glimpse.
    labels: Vec<u8>,
    /// `c_task` of each glimpse's episode, `context_dim` each (empty for `byol`).
    context: Vec<f32>,
    /// Slot the next glimpse overwrites once full.
    next: usize,
}

impl ShortcutReplay {
    /// An empty buffer of at most `capacity` glimpses.
    pub fn new(capacity: usize) -> ShortcutReplay {
        ShortcutReplay {
            capacity,
            ..ShortcutReplay::default()
        }
    }

    /// Glimpses held.
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// Whether no glimpse is held.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    /// Add every step of `r` if it found the target (the oldest glimpses make room).
    pub fn push_episode(&mut self, r: &EpisodeRecord) {
        let Some(labels) = shortcut_actions(&r.actions, r.terminated) else {
            return;
        };
        let cd = r.context.len();
        for (t, &label) in labels.iter().enumerate() {
            let cell = r.cells[t].index() as u16;
            if self.labels.len() < self.capacity {
                self.tasks.push(r.task);
                self.cells.push(cell);
                self.labels.push(label as u8);
                self.context.extend_from_slice(&r.context);
            } else if self.capacity > 0 {
                let i = self.next;
                self.tasks[i] = r.task;
                self.cells[i] = cell;
                self.labels[i] = label as u8;
                self.context[i * cd..(i + 1) * cd].copy_from_slice(&r.context);
                self.next = (i + 1) % self.capacity;
            }
        }
    }

    /// `n` glimpses drawn uniformly (with replacement) as a batch of one-step sequences that
    /// start an episode, labels in `shortcut_actions`; `None` when empty.
    pub fn sample(&self, n: usize, tasks: &[Task<'_>], rng: &mut Rng) -> Option<SeqBatch> {
        if self.is_empty() || n == 0 {
            return None;
        }
        let cd = self.context.len() / self.len();
        // One-step sequences whose every step carries a shortcut label.
        let mut b = SeqBatch::padding(n, 1, cd);
        b.shortcut_mask = vec![1.0; n];
        let mut glimpse = [0u8; OBS_LEN];
        for j in 0..n {
            let i = rng.below(self.len() as u32) as usize;
            let cell = Cell::from_index(self.cells[i] as usize).ok()?;
            foveate(
                &tasks.get(self.tasks[i] as usize)?.scene,
                cell,
                &mut glimpse,
            );
            hwc_to_chw_f32(&glimpse, &mut b.obs[j * OBS_LEN..(j + 1) * OBS_LEN])
                .expect("whole observations");
            b.shortcut_actions[j] = self.labels[i] as i64;
            b.context[j * cd..(j + 1) * cd].copy_from_slice(&self.context[i * cd..(i + 1) * cd]);
            b.tasks[j] = self.tasks[i] as i64;
        }
        Some(b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cawm_core::env::Action;

    fn a(dx: i32, dy: i32) -> u32 {
        Action::from_offset(dx, dy).unwrap().index() as u32
    }

    #[test]
    fn the_replay_keeps_successes_only_recuts_their_glimpses_and_wraps() {
        use cawm_core::env::{SCENE_LEN, Scene};
        // A scene whose every byte tells its column, so a glimpse says where it was cut.
        let px: Vec<u8> = (0..SCENE_LEN).map(|i| ((i / 3) % 1200 / 5) as u8).collect();
        let tasks = [Task {
            scene: Scene::new(&px).unwrap(),
            target: Cell::default(),
        }];
        let cells = [
            Cell::new(3, 4).unwrap(),
            Cell::new(20, 4).unwrap(),
            Cell::new(21, 5).unwrap(),
        ];
        let record = |terminated| EpisodeRecord {
            task: 0,
            obs: Vec::new(),
            actions: vec![a(4, 0), a(1, 1)],
            logprobs: vec![0.0; 2],
            values: vec![0.0; 3],
            rewards: vec![0.0, 1.0],
            terminated,
            truncated: !terminated,
            h: Vec::new(),
            c: Vec::new(),
            cells: cells.to_vec(),
            context: vec![0.5],
        };
        let mut replay = ShortcutReplay::new(3);
        replay.push_episode(&record(false));
        assert!(replay.is_empty());
        assert!(replay.sample(4, &tasks, &mut Rng::seed(0)).is_none());
        replay.push_episode(&record(true));
        assert_eq!(replay.len(), 2);
        replay.push_episode(&record(true)); // 4 glimpses into 3 slots: the oldest goes
        assert_eq!(replay.len(), 3);
        assert_eq!(replay.labels, [a(1, 1) as u8, a(1, 1) as u8, a(4, 1) as u8]);
        let b = replay.sample(16, &tasks, &mut Rng::seed(1)).unwrap();
        assert_eq!((b.batch, b.seq_len), (16, 1));
        assert_eq!(b.episode_start, vec![1.0; 16]);
        assert_eq!(b.context, vec![0.5; 16]);
        let mut glimpse = [0u8; OBS_LEN];
        for j in 0..16 {
            let cell = if b.shortcut_actions[j] == a(4, 1) as i64 {
                cells[0]
            } else {
                cells[1]
            };
            foveate(&tasks[0].scene, cell, &mut glimpse);
            let mut chw = vec![0.0; OBS_LEN];
            hwc_to_chw_f32(&glimpse, &mut chw).unwrap();
            assert_eq!(&b.obs[j * OBS_LEN..(j + 1) * OBS_LEN], &chw[..]);
        }
        // It survives a checkpoint (serde) unchanged.
        let back: ShortcutReplay =
            serde_json::from_str(&serde_json::to_string(&replay).unwrap()).unwrap();
        assert_eq!(back, replay);
    }
}
