//! Hindsight shortcut imitation: an optional auxiliary loss (`shortcut_coef`, 0 = off, the
//! paper's pure PPO) that turns each successful episode into supervised labels for the policy.
//!
//! Why: on a natural scene the policy must learn where the gaze is from one glimpse, and PPO's
//! sparse reward teaches that slowly (README, "what was found"). A successful episode tells more
//! than its return: the target lies on its last saccade, so from the glimpse at step `t` the
//! direct jump toward it is the sum of the offsets of the saccades `t ..` that followed, which the
//! agent knows from its own actions (an efference copy). The label is that sum, clamped to the
//! largest saccade per axis. It uses the reward and the agent's own actions only: no target
//! position, no gaze cell (a saccade clipped at the border makes the sum overshoot; the clamp
//! mostly absorbs it). It is related to self-imitation learning (Oh et al. 2018), which imitates
//! successful actions as taken; here the wandering before the find is replaced by its shortcut.
//!
//! The labels are pure arithmetic on an episode's actions (here, used by [`crate::rollout`] for
//! its batches); the buffer that replays labelled glimpses is [`crate::shortcut_replay`].

use cawm_core::env::{ACTION_SIDE, Action};

/// The largest saccade per axis (4 cells).
const MAX_SACCADE: i32 = (ACTION_SIDE / 2) as i32;

/// The shortcut action of every step of an episode that `terminated` on the target (`None`
/// otherwise): for step `t`, the per-axis sum of the offsets of `actions[t..]`, clamped to
/// `-4 ..= 4` (the largest saccade). The last label is the rewarded action itself.
pub fn shortcut_actions(actions: &[u32], terminated: bool) -> Option<Vec<u32>> {
    if !terminated || actions.is_empty() {
        return None;
    }
    let mut labels = vec![0u32; actions.len()];
    let (mut sx, mut sy) = (0i32, 0i32);
    for (t, &a) in actions.iter().enumerate().rev() {
        let (dx, dy) = Action::new(a).ok()?.offset();
        sx += dx;
        sy += dy;
        let m = MAX_SACCADE;
        labels[t] = Action::from_offset(sx.clamp(-m, m), sy.clamp(-m, m))
            .ok()?
            .index() as u32;
    }
    Some(labels)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn a(dx: i32, dy: i32) -> u32 {
        Action::from_offset(dx, dy).unwrap().index() as u32
    }

    #[test]
    fn labels_are_clamped_suffix_sums_of_the_offsets() {
        // right 3, right 3, up 1, then the find by (1, -2).
        let acts = [a(3, 0), a(3, 0), a(0, -1), a(1, -2)];
        let got = shortcut_actions(&acts, true).unwrap();
        assert_eq!(got, vec![a(4, -3), a(4, -3), a(1, -3), a(1, -2)]);
    }

    #[test]
    fn wandering_that_cancels_out_is_cut_short() {
        let acts = [a(-2, 1), a(2, -1), a(0, 4)];
        assert_eq!(
            shortcut_actions(&acts, true).unwrap(),
            vec![a(0, 4), a(2, 3), a(0, 4)]
        );
    }

    #[test]
    fn failed_or_empty_episodes_give_no_labels() {
        assert_eq!(shortcut_actions(&[a(1, 1)], false), None);
        assert_eq!(shortcut_actions(&[], true), None);
        assert_eq!(shortcut_actions(&[81], true), None);
    }
}
