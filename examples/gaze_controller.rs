//! A fixed-rate gaze controller: the shape of a real-time loop that links `cawm-core`.
//!
//! Every tick (default 200 Hz) the controller reads the glimpse at the current gaze cell and
//! decides the next saccade (`Agent::step`), then sleeps until the next tick's deadline. It runs
//! episodes on every task of the manifest (the 20 shipped scenes by default) from seeded random
//! start cells and reports the decision latency (p50 / p99 / max), the jitter of the loop (how
//! late each tick started, deadline misses, lateness) and the success rate.
//!
//! ```sh
//! cargo run --release --example gaze_controller -- --weights runs/agent-f32.safetensors
//! cargo run --release --example gaze_controller            # random tiny weights, says so
//! ```
//!
//! Options: `--weights FILE`, `--rate HZ` (200), `--episodes N` per task (5), `--seed S` (0),
//! `--manifest PATH` (assets/tasks.toml), `--sample` (draw actions from the softmax instead of
//! argmax), `--spin-us U` (busy-wait the last U microseconds before a deadline, 200). Build with
//! `RUSTFLAGS="-C target-cpu=native"` for the SIMD kernels. Bad input exits with status 1
//! (unreadable or invalid weights, manifest) or 2 (bad command line).

#[path = "../core/tests/common/mod.rs"]
mod common;

use cawm::latency::Percentiles;
use cawm_core::agent::{Agent, AgentError, workspace_len_for};
use cawm_core::assets::TaskSet;
use cawm_core::env::{Cell, Episode, MAX_STEPS, NUM_CELLS, OBS_LEN, Scene, Status, foveate};
use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::rng::Rng;
use cawm_core::weights::{Precision, Weights};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

const USAGE: &str = "usage: gaze_controller [--weights FILE] [--rate HZ] [--episodes N] \
                     [--seed S] [--manifest PATH] [--sample] [--spin-us U]";

struct Options {
    weights: Option<PathBuf>,
    rate_hz: f64,
    episodes: usize,
    seed: u64,
    manifest: PathBuf,
    sample: bool,
    spin: Duration,
}

fn parse_args(args: &[String]) -> Result<Options, String> {
    let mut o = Options {
        weights: None,
        rate_hz: 200.0,
        episodes: 5,
        seed: 0,
        manifest: cawm::assets_dir().join("tasks.toml"),
        sample: false,
        spin: Duration::from_micros(200),
    };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = |name: &str| {
            it.next()
                .cloned()
                .ok_or_else(|| format!("{name} needs a value"))
        };
        match a.as_str() {
            "--weights" => o.weights = Some(value("--weights")?.into()),
            "--manifest" => o.manifest = value("--manifest")?.into(),
            "--rate" => {
                let v = value("--rate")?;
                o.rate_hz = v
                    .parse()
                    .ok()
                    .filter(|r: &f64| r.is_finite() && *r > 0.0 && *r <= 100_000.0)
                    .ok_or_else(|| format!("--rate: '{v}' is not a rate in (0, 100000] Hz"))?;
            }
            "--episodes" => {
                let v = value("--episodes")?;
                o.episodes = v
                    .parse()
                    .ok()
                    .filter(|n| *n > 0)
                    .ok_or_else(|| format!("--episodes: '{v}' is not a positive integer"))?;
            }
            "--seed" => {
                let v = value("--seed")?;
                o.seed = v
                    .parse()
                    .map_err(|_| format!("--seed: '{v}' is not an unsigned integer"))?;
            }
            "--spin-us" => {
                let v = value("--spin-us")?;
                let us: u64 = v
                    .parse()
                    .map_err(|_| format!("--spin-us: '{v}' is not an unsigned integer"))?;
                o.spin = Duration::from_micros(us);
            }
            "--sample" => o.sample = true,
            "-h" | "--help" => return Err(String::new()),
            other => return Err(format!("unknown argument '{other}'")),
        }
    }
    Ok(o)
}

/// Sleep until `deadline`: the OS sleep for all but the last `spin`, then a busy wait.
fn sleep_until(deadline: Instant, spin: Duration) {
    let now = Instant::now();
    if deadline > now + spin {
        std::thread::sleep(deadline - now - spin);
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let opts = match parse_args(&args) {
        Ok(o) => o,
        Err(e) if e.is_empty() => {
            println!("{USAGE}");
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            eprintln!("error: {e}\n{USAGE}");
            return ExitCode::from(2);
        }
    };
    match run(&opts) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}

fn run(opts: &Options) -> Result<(), String> {
    let tasks = TaskSet::load(&opts.manifest).map_err(|e| e.to_string())?;
    let file = match &opts.weights {
        Some(path) => std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?,
        None => {
            let arch = ModelArch::new(Preset::Tiny, Variant::Byol);
            println!(
                "no --weights given: running RANDOM tiny-preset f32 weights (seed {}); expect \
                 the random policy's success rate (about 11%)",
                opts.seed
            );
            common::valid_file(&arch, Precision::F32, opts.seed)
        }
    };
    let name = opts
        .weights
        .as_ref()
        .map_or("random weights".to_string(), |p| p.display().to_string());
    let weights = Weights::from_bytes(&file).map_err(|e| format!("{name}: {e}"))?;
    let arch = *weights.arch();
    let precision = weights.precision();
    let mut ws = vec![0.0f32; workspace_len_for(&arch, precision)];
    let mut agent = Agent::new(weights, &mut ws).map_err(|e| format!("{name}: {e}"))?;
    println!(
        "{name}: preset {}, variant {}, precision {}, kernel path `{}`; {} tasks x {} episodes \
         at {} Hz",
        arch.preset,
        arch.variant,
        precision.name(),
        cawm_core::kernel_path(),
        tasks.len(),
        opts.episodes,
        opts.rate_hz
    );

    let period = Duration::from_secs_f64(1.0 / opts.rate_hz);
    let mut rng = Rng::seed(opts.seed);
    let mut decide_rng = Rng::stream(opts.seed, 1);
    let mut noise_rng = Rng::stream(opts.seed, 2);
    let mut first = [0u8; OBS_LEN];
    let (mut latency, mut start_lag, mut lateness) = (Vec::new(), Vec::new(), Vec::new());
    let (mut misses, mut ticks, mut successes, mut episodes, mut steps_sum) = (0, 0, 0, 0, 0u64);
    let mut per_task = Vec::new();
    let mut next = Instant::now() + period;
    for (t, task) in tasks.tasks().iter().enumerate() {
        let scene: &Scene<'_> = &task.scene;
        let mut task_successes = 0;
        for _ in 0..opts.episodes {
            let start = Cell::from_index(rng.below(NUM_CELLS as u32) as usize)
                .map_err(|e| e.to_string())?;
            let mut episode = Episode::new(task.target, start);
            let mut cell = start;
            // Each variant takes its context from elsewhere (cawm: the first glimpse).
            foveate(scene, start, &mut first);
            match arch.variant {
                Variant::Oracle => agent.begin_episode_for_task(t as u16),
                Variant::Noise => agent.begin_episode_with_noise(&mut noise_rng),
                Variant::Byol | Variant::Cawm => agent.begin_episode(&first),
            }
            .map_err(|e: AgentError| format!("{name}: {e}"))?;
            while !episode.is_done() {
                // One tick: it should start at `next - period` and end by `next`.
                let began = Instant::now();
                start_lag.push(began.saturating_duration_since(next - period).as_secs_f64());
                let action = if opts.sample {
                    agent.step_sampled(scene, cell, &mut decide_rng)
                } else {
                    agent.step(scene, cell)
                }
                .map_err(|e| format!("{name}: {e}"))?;
                latency.push(began.elapsed().as_secs_f64());
                let step = episode.step(action).map_err(|e| e.to_string())?;
                cell = step.cell;
                ticks += 1;
                let done = Instant::now();
                if done > next {
                    misses += 1;
                    lateness.push((done - next).as_secs_f64());
                    // Resynchronize: the next tick starts now, not in a burst of catch-ups.
                    next = done + period;
                } else {
                    sleep_until(next, opts.spin);
                    next += period;
                }
            }
            let steps = episode.steps_to_target().unwrap_or(MAX_STEPS);
            let found = episode.status() == Status::Terminated;
            successes += usize::from(found);
            task_successes += usize::from(found);
            episodes += 1;
            steps_sum += u64::from(steps);
        }
        per_task.push((t, task_successes));
    }

    let us = |v: f64| v * 1e6;
    let lat = Percentiles::of(&mut latency).ok_or("no decision was made")?;
    let lag = Percentiles::of(&mut start_lag).ok_or("no tick ran")?;
    println!(
        "decision latency: p50 {:.1} us, p99 {:.1} us, max {:.1} us ({} decisions; budget {:.0} \
         us per tick)",
        us(lat.p50),
        us(lat.p99),
        us(lat.max),
        lat.n,
        us(period.as_secs_f64())
    );
    println!(
        "tick start jitter: p50 {:.1} us, p99 {:.1} us, max {:.1} us late",
        us(lag.p50),
        us(lag.p99),
        us(lag.max)
    );
    match Percentiles::of(&mut lateness) {
        Some(l) => println!(
            "deadline misses: {misses} of {ticks} ticks ({:.2}%), lateness p50 {:.1} us, max {:.1} us",
            100.0 * misses as f64 / ticks as f64,
            us(l.p50),
            us(l.max)
        ),
        None => println!("deadline misses: 0 of {ticks} ticks"),
    }
    let line: Vec<String> = per_task
        .iter()
        .map(|(t, s)| format!("{t}:{s}/{}", opts.episodes))
        .collect();
    println!("successes per task: {}", line.join(" "));
    println!(
        "success rate: {:.1}% ({successes} of {episodes} episodes), mean steps-to-target {:.2} \
         (failures count {MAX_STEPS}; random policy about 11% and 23.5 steps)",
        100.0 * successes as f64 / episodes as f64,
        steps_sum as f64 / episodes as f64
    );
    Ok(())
}
