//! The core's side of `scripts/onnx-bench.py`: decisions of one weight file on given glimpses,
//! their logits (for the parity check) and their latency (one thread, batch 1).
//!
//! ```sh
//! cargo run --release -p cawm-core --example decision_timing -- --weights small-f32.safetensors \
//!     --glimpses glimpses.u8 --logits-out logits.f32 --runs 2000
//! ```
//!
//! `--random FILE` first writes the core tests' pseudo-random `byol` weights (seed 1) of the
//! preset named before it (`--preset tiny|small|paper`, default `small`) to `FILE` and uses them
//! (`--weights` is then not needed), in f32 or, after `--precision f16` or `--precision q8`, in
//! that precision. The three precisions hold the same weights: q8 quantizes the f32 ones (with
//! the tests' calibration glimpses), f16 rounds them. `--random-small FILE` is `--preset small
//! --random FILE`.
//!
//! `--glimpses` holds `N` observations of `OBS_LEN` bytes (84x84 RGB, HWC), back to back. One
//! episode (no context: a `byol` file) runs through them in order, each decision's previous
//! action the one before it chose; the 81 logits of each are written as little-endian f32 to
//! `--logits-out`. Then `--runs` decisions cycle through the glimpses (a new episode every 25),
//! each timed on its own after a warm-up of a tenth as many; the last line printed is
//! `kernel_path=P p50_us=.. min_us=.. p99_us=..`.

#[path = "../tests/common/mod.rs"]
mod common;

use cawm_core::agent::{Agent, workspace_len_for};
use cawm_core::env::{NUM_ACTIONS, OBS_LEN, Observation};
use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::weights::Precision;
use cawm_core::weights::Weights;
use std::hint::black_box;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

const USAGE: &str = "usage: decision_timing (--weights FILE | [--preset tiny|small|paper] \
                     [--precision f32|f16|q8] --random FILE) --glimpses FILE [--logits-out FILE] \
                     [--runs N]";

fn main() -> ExitCode {
    match run(std::env::args().skip(1).collect()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}\n{USAGE}");
            ExitCode::from(2)
        }
    }
}

fn run(args: Vec<String>) -> Result<(), String> {
    let (mut weights, mut glimpses, mut logits_out, mut runs) = (None, None, None, 2000usize);
    let (mut precision, mut preset) = (Precision::F32, Preset::Small);
    let mut it = args.into_iter();
    while let Some(a) = it.next() {
        let v = it.next().ok_or_else(|| format!("{a} needs a value"))?;
        match a.as_str() {
            "--weights" => weights = Some(PathBuf::from(v)),
            "--preset" => {
                preset = Preset::from_name(&v).ok_or_else(|| {
                    format!("--preset: '{v}' (tiny, small or paper; before --random)")
                })?
            }
            "--random" | "--random-small" => {
                if a == "--random-small" {
                    preset = Preset::Small;
                }
                let arch = ModelArch::new(preset, Variant::Byol);
                let file = match precision {
                    Precision::Q8 => common::q8::q8_file(&arch, 1),
                    p => common::valid_file(&arch, p, 1),
                };
                let path = PathBuf::from(v);
                std::fs::write(&path, file).map_err(|e| format!("{}: {e}", path.display()))?;
                weights = Some(path);
            }
            "--precision" => {
                precision = match v.as_str() {
                    "f32" => Precision::F32,
                    "f16" => Precision::F16,
                    "q8" => Precision::Q8,
                    _ => {
                        return Err(format!(
                            "--precision: '{v}' (f32, f16 or q8; before --random)"
                        ));
                    }
                }
            }
            "--glimpses" => glimpses = Some(PathBuf::from(v)),
            "--logits-out" => logits_out = Some(PathBuf::from(v)),
            "--runs" => runs = v.parse().map_err(|_| format!("--runs: '{v}'"))?,
            _ => return Err(format!("unknown argument '{a}'")),
        }
    }
    let weights = weights.ok_or("--weights is required")?;
    let glimpses = glimpses.ok_or("--glimpses is required")?;
    let file = std::fs::read(&weights).map_err(|e| format!("{}: {e}", weights.display()))?;
    let obs = std::fs::read(&glimpses).map_err(|e| format!("{}: {e}", glimpses.display()))?;
    if obs.is_empty() || obs.len() % OBS_LEN != 0 {
        return Err(format!(
            "{}: {} bytes, not a positive multiple of {OBS_LEN} (84x84x3 glimpses)",
            glimpses.display(),
            obs.len()
        ));
    }
    let glimpse = |i: usize| -> &Observation {
        let i = i % (obs.len() / OBS_LEN);
        obs[i * OBS_LEN..(i + 1) * OBS_LEN]
            .try_into()
            .expect("a whole glimpse")
    };
    let w = Weights::from_bytes(&file).map_err(|e| format!("{}: {e}", weights.display()))?;
    let mut ws = vec![0.0f32; workspace_len_for(w.arch(), w.precision())];
    let mut agent = Agent::new(w, &mut ws).map_err(|e| format!("{}: {e}", weights.display()))?;
    agent
        .begin_episode_without_context()
        .map_err(|e| format!("{}: {e} (a `byol` file is needed)", weights.display()))?;
    let mut logits = Vec::new();
    let mut actions = Vec::new();
    for i in 0..obs.len() / OBS_LEN {
        let a = agent.decide(glimpse(i)).map_err(|e| e.to_string())?;
        actions.push(a.index());
        let mut l = [0.0f32; NUM_ACTIONS];
        agent.logits_f32_into(&mut l);
        logits.extend(l.iter().flat_map(|v| v.to_le_bytes()));
    }
    println!("actions={actions:?}");
    if let Some(out) = logits_out {
        std::fs::write(&out, &logits).map_err(|e| format!("{}: {e}", out.display()))?;
    }
    let mut times = Vec::with_capacity(runs);
    for i in 0..runs + runs / 10 {
        if i % 25 == 0 {
            agent
                .begin_episode_without_context()
                .map_err(|e| e.to_string())?;
        }
        let t = Instant::now();
        black_box(
            agent
                .decide(black_box(glimpse(i)))
                .map_err(|e| e.to_string())?,
        );
        let dt = t.elapsed();
        if i >= runs / 10 {
            times.push(dt.as_secs_f64() * 1e6);
        }
    }
    if times.is_empty() {
        return Ok(());
    }
    times.sort_by(f64::total_cmp);
    let q = |p: f64| times[((times.len() - 1) as f64 * p) as usize];
    println!(
        "kernel_path={} p50_us={:.1} min_us={:.1} p99_us={:.1}",
        cawm_core::kernel_path(),
        q(0.5),
        times[0],
        q(0.99)
    );
    Ok(())
}
