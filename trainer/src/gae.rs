//! Generalized advantage estimation on a time-major rollout, terminated and truncated apart.
//!
//! Layout: every per-step slice is `[num_steps, num_envs]` flattened time-major (index
//! `t * num_envs + n`); step `t` is the transition from `obs[t]` with `action[t]` and reward
//! `rewards[t]`. At step `t`:
//!
//! ```text
//! next_value_t = 0                        if terminated[t]
//!              = truncation_values[t]     if truncated[t]   (V of the final observation)
//!              = values[t + 1]            otherwise (last_values for the last step)
//! delta_t      = rewards[t] + gamma * next_value_t - values[t]
//! A_t          = delta_t + gamma * lambda * (1 - done_t) * A_{t+1},   done = terminated | truncated
//! returns_t    = A_t + values[t]
//! ```
//!
//! so a truncated episode bootstraps from its final observation, a terminated one does not, and
//! no advantage flows across an episode boundary (the next step belongs to a new episode).

/// One rollout's per-step data for [`gae`]; every slice is `[num_steps, num_envs]` time-major,
/// `last_values` is `[num_envs]`.
#[derive(Clone, Copy, Debug)]
pub struct GaeInput<'a> {
    /// Number of parallel environments (the inner dimension).
    pub num_envs: usize,
    /// Rewards of each step.
    pub rewards: &'a [f32],
    /// `V(obs[t])`.
    pub values: &'a [f32],
    /// The step ended its episode by reaching the target.
    pub terminated: &'a [bool],
    /// The step ended its episode by the step limit.
    pub truncated: &'a [bool],
    /// `V(final observation)` where `truncated[t]` (read only there).
    pub truncation_values: &'a [f32],
    /// `V(obs[num_steps])`, the observation after the rollout, per environment.
    pub last_values: &'a [f32],
}

/// Advantages and returns (`advantages + values`) of a rollout, written into the caller's
/// slices (`[num_steps, num_envs]` each).
///
/// # Example (the unit test's hand computation)
///
/// One env, gamma 0.5, lambda 0.5, values `[1, 2, 3]`, rewards `[0, 1, 0]`, step 1 terminated,
/// step 2 truncated with final value 4:
///
/// ```text
/// t=2: delta = 0 + 0.5*4 - 3 = -1;            A = -1
/// t=1: delta = 1 + 0       - 2 = -1;          A = -1          (terminated: no bootstrap, cut)
/// t=0: delta = 0 + 0.5*2   - 1 =  0;          A = 0 + 0.25 * -1 = -0.25
/// ```
///
/// # Panics
///
/// When the slices do not have the documented lengths.
pub fn gae(
    input: &GaeInput<'_>,
    gamma: f32,
    lambda: f32,
    advantages: &mut [f32],
    returns: &mut [f32],
) {
    let n = input.num_envs;
    let len = input.rewards.len();
    assert!(
        n > 0 && len.is_multiple_of(n),
        "rewards length {len} is not a multiple of {n} envs"
    );
    for (name, l) in [
        ("values", input.values.len()),
        ("terminated", input.terminated.len()),
        ("truncated", input.truncated.len()),
        ("truncation_values", input.truncation_values.len()),
        ("advantages", advantages.len()),
        ("returns", returns.len()),
    ] {
        assert_eq!(l, len, "{name} length");
    }
    assert_eq!(input.last_values.len(), n, "last_values length");
    let steps = len / n;
    for env in 0..n {
        let mut next_adv = 0.0f32;
        for t in (0..steps).rev() {
            let i = t * n + env;
            let next_value = if input.terminated[i] {
                0.0
            } else if input.truncated[i] {
                input.truncation_values[i]
            } else if t + 1 == steps {
                input.last_values[env]
            } else {
                input.values[i + n]
            };
            let done = input.terminated[i] || input.truncated[i];
            let delta = input.rewards[i] + gamma * next_value - input.values[i];
            let carry = if done { 0.0 } else { gamma * lambda * next_adv };
            next_adv = delta + carry;
            advantages[i] = next_adv;
            returns[i] = next_adv + input.values[i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f32], b: &[f32]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-6, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn terminated_cuts_and_truncated_bootstraps() {
        let input = GaeInput {
            num_envs: 1,
            rewards: &[0.0, 1.0, 0.0],
            values: &[1.0, 2.0, 3.0],
            terminated: &[false, true, false],
            truncated: &[false, false, true],
            truncation_values: &[0.0, 0.0, 4.0],
            last_values: &[100.0],
        };
        let (mut adv, mut ret) = ([0.0; 3], [0.0; 3]);
        gae(&input, 0.5, 0.5, &mut adv, &mut ret);
        close(&adv, &[-0.25, -1.0, -1.0]);
        close(&ret, &[0.75, 1.0, 2.0]);
    }

    #[test]
    fn an_unfinished_rollout_bootstraps_from_last_values() {
        // Two envs, interleaved time-major; env 1 is the same as env 0 but ends the rollout
        // mid-episode: t=1: delta = 0 + 0.5*10 - 2 = 3; t=0: delta = 1 + 0.5*2 - 1 = 1,
        // A = 1 + 0.25*3 = 1.75.
        let input = GaeInput {
            num_envs: 2,
            rewards: &[1.0, 1.0, 0.0, 0.0],
            values: &[1.0, 1.0, 2.0, 2.0],
            terminated: &[false, false, true, false],
            truncated: &[false; 4],
            truncation_values: &[0.0; 4],
            last_values: &[0.0, 10.0],
        };
        let (mut adv, mut ret) = ([0.0; 4], [0.0; 4]);
        gae(&input, 0.5, 0.5, &mut adv, &mut ret);
        // env 0: t=1 terminated: delta = 0 - 2 = -2; t=0: 1 + 1 - 1 = 1, A = 1 + 0.25*-2 = 0.5.
        close(&adv, &[0.5, 1.75, -2.0, 3.0]);
    }
}
