//! Diagnostic: does a trained agent read its context? Runs every task from the same seeded
//! start cells twice through the core, once with the episode's own context and once with the
//! context of another task (`cawm`: inferred from the other scene's glimpse at the same start
//! cell; `oracle`: the other task's id), with the same sampling stream, and prints both success
//! rates. An agent that ignores `c_task` scores the same on both.
//!
//! `cargo run --release --example context_swap -- --weights FILE [--starts N] [--seed S]
//! [--shift K]` (the other task is `(t + K) % tasks`, default K = 1).

use cawm_core::agent::{Agent, workspace_len_for};
use cawm_core::assets::TaskSet;
use cawm_core::env::{Cell, Episode, MAX_STEPS, NUM_CELLS, OBS_LEN, Status, foveate};
use cawm_core::model::Variant;
use cawm_core::rng::Rng;
use cawm_core::weights::Weights;
use std::process::ExitCode;

const USAGE: &str =
    "usage: context_swap --weights FILE [--starts N] [--seed S] [--shift K] [--manifest PATH]";

fn main() -> ExitCode {
    match run(std::env::args().skip(1).collect()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}\n{USAGE}");
            ExitCode::from(1)
        }
    }
}

fn run(args: Vec<String>) -> Result<(), String> {
    let (mut weights, mut starts, mut seed, mut shift) = (None, 50usize, 12345u64, 1usize);
    let mut manifest = cawm::assets_dir().join("tasks.toml");
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let v = it.next().ok_or_else(|| format!("{a} needs a value"))?;
        let num = |v: &str| {
            v.parse::<u64>()
                .map_err(|_| format!("{a}: '{v}' is not a number"))
        };
        match a.as_str() {
            "--weights" => weights = Some(v.clone()),
            "--manifest" => manifest = v.into(),
            "--starts" => starts = num(v)? as usize,
            "--seed" => seed = num(v)?,
            "--shift" => shift = num(v)? as usize,
            _ => return Err(format!("unknown argument '{a}'")),
        }
    }
    let path = weights.ok_or("--weights is required")?;
    let bytes = std::fs::read(&path).map_err(|e| format!("{path}: {e}"))?;
    let w = Weights::from_bytes(&bytes).map_err(|e| format!("{path}: {e}"))?;
    let (arch, precision) = (*w.arch(), w.precision());
    if !matches!(arch.variant, Variant::Cawm | Variant::Oracle) {
        return Err(format!(
            "{path}: a {} agent has no task context to swap",
            arch.variant
        ));
    }
    let set = TaskSet::load(&manifest).map_err(|e| format!("{}: {e}", manifest.display()))?;
    let tasks = set.tasks();
    if tasks.len() < 2 || shift % tasks.len() == 0 {
        return Err(
            "the swap needs two tasks and a shift that is not a multiple of their count".into(),
        );
    }
    let mut ws = vec![0.0f32; workspace_len_for(&arch, precision)];
    let mut agent = Agent::new(w, &mut ws).map_err(|e| format!("{path}: {e}"))?;

    let mut first = [0u8; OBS_LEN];
    let mut results = [(0usize, 0u64); 2]; // (successes, steps) for own, swapped
    for (swapped, result) in results.iter_mut().enumerate() {
        // The same start cells and the same sampling stream in both conditions.
        let mut starts_rng = Rng::seed(seed);
        let mut decide_rng = Rng::stream(seed, 1);
        for (t, task) in tasks.iter().enumerate() {
            let other = (t + shift) % tasks.len();
            let from = if swapped == 1 { other } else { t };
            for _ in 0..starts {
                let start = Cell::from_index(starts_rng.below(NUM_CELLS as u32) as usize)
                    .map_err(|e| e.to_string())?;
                match arch.variant {
                    Variant::Oracle => agent.begin_episode_for_task(from as u16),
                    _ => {
                        foveate(&tasks[from].scene, start, &mut first);
                        agent.begin_episode(&first)
                    }
                }
                .map_err(|e| format!("{path}: {e}"))?;
                let mut episode = Episode::new(task.target, start);
                let mut cell = start;
                while !episode.is_done() {
                    let action = agent
                        .step_sampled(&task.scene, cell, &mut decide_rng)
                        .map_err(|e| format!("{path}: {e}"))?;
                    cell = episode.step(action).map_err(|e| e.to_string())?.cell;
                }
                result.0 += usize::from(episode.status() == Status::Terminated);
                result.1 += u64::from(episode.steps_to_target().unwrap_or(MAX_STEPS));
            }
        }
    }
    let n = (tasks.len() * starts) as f64;
    println!(
        "{path}: {} {}, {} tasks x {starts} starts (seed {seed}), actions sampled",
        arch.variant,
        precision.name(),
        tasks.len()
    );
    let names = [
        "own context".to_string(),
        format!("context of task t+{shift}"),
    ];
    for (name, (s, steps)) in names.iter().zip(results) {
        println!(
            "{name:>24}: success {:.3}, mean steps {:.2}",
            s as f64 / n,
            steps as f64 / n
        );
    }
    Ok(())
}
