//! The reference figures on the shipped tasks, measured: a uniformly random policy by
//! simulation (fixed seed), and the breadth-first optimum with the target known. The optimum is
//! a lower bound for every policy, so every simulated episode is checked against it.

use cawm_core::assets::read_manifest;
use cawm_core::env::reference::{optimal_mean_steps, optimal_steps, random_policy};
use cawm_core::env::{Action, Cell, Episode, MAX_STEPS, NUM_ACTIONS, NUM_CELLS, Status};
use cawm_core::rng::Rng;

const EPISODES: u32 = 20_000;

#[test]
fn random_policy_and_optimum_on_every_shipped_task() {
    let specs = read_manifest(&cawm::assets_dir().join("tasks.toml")).unwrap();
    assert_eq!(specs.len(), 20);
    let (mut all_success, mut all_steps, mut all_opt) = (0.0, 0.0, 0.0);
    for (i, spec) in specs.iter().enumerate() {
        let t = spec.target;
        let opt = optimal_steps(t);
        let mut rng = Rng::stream(0, i as u64);
        for _ in 0..2000 {
            let start = Cell::from_index(rng.below(NUM_CELLS as u32) as usize).unwrap();
            let mut e = Episode::new(t, start);
            while !e.is_done() {
                e.step(Action::new(rng.below(NUM_ACTIONS as u32)).unwrap())
                    .unwrap();
            }
            if e.status() == Status::Terminated {
                assert!(
                    e.steps() >= opt[start.index()],
                    "task {i}: a random episode beat the optimum"
                );
            }
            assert!(e.steps_to_target().unwrap() >= opt[start.index()]);
        }
        let score = random_policy(t, EPISODES, &mut Rng::stream(1, i as u64));
        let opt_mean = optimal_mean_steps(t);
        assert!(score.mean_steps() >= opt_mean, "task {i}");
        // DESIGN.md: random succeeds in about 8-12% with about 23.5 steps; BFS needs 3 to 4.7.
        assert!(
            (0.05..0.16).contains(&score.success_rate()),
            "task {i}: {}",
            score.success_rate()
        );
        assert!(
            (22.5..24.5).contains(&score.mean_steps()),
            "task {i}: {}",
            score.mean_steps()
        );
        assert!((2.5..5.0).contains(&opt_mean), "task {i}: {opt_mean}");
        assert!(opt.iter().all(|s| (1..MAX_STEPS).contains(s)));
        all_success += score.success_rate() / 20.0;
        all_steps += score.mean_steps() / 20.0;
        all_opt += opt_mean / 20.0;
        eprintln!(
            "task {i:2} {:>24} target {:>8}: random {:5.1}% {:5.2} steps | optimum {:4.2} steps",
            spec.name,
            t.to_string(),
            100.0 * score.success_rate(),
            score.mean_steps(),
            opt_mean
        );
    }
    eprintln!(
        "overall: random {:.1}% {:.2} steps | optimum {:.2} steps",
        100.0 * all_success,
        all_steps,
        all_opt
    );
    assert!(
        (0.08..0.12).contains(&all_success),
        "overall random success {all_success}"
    );
}

#[test]
fn targets_are_spread_distinct_and_off_the_border() {
    let specs = read_manifest(&cawm::assets_dir().join("tasks.toml")).unwrap();
    let mut seen = std::collections::HashSet::new();
    for s in &specs {
        assert!(!s.target.on_border(), "{} on the border", s.name);
        assert!(seen.insert(s.target), "{} duplicates a target", s.name);
    }
    // Spread: every quarter of the grid holds at least 3 targets.
    let mut quarters = [0; 4];
    for s in &specs {
        quarters[(s.target.col() >= 16) as usize + 2 * (s.target.row() >= 11) as usize] += 1;
    }
    assert!(quarters.iter().all(|&q| q >= 3), "{quarters:?}");
}
