//! Print the per-task reference table of README.md: a uniformly random policy (simulated,
//! seeded) and the breadth-first optimum with the target known.
//!
//! `cargo run --release --example reference_table [-- MANIFEST [EPISODES]]`

use cawm_core::assets::read_manifest;
use cawm_core::env::reference::{optimal_mean_steps, random_policy};
use cawm_core::rng::Rng;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let manifest = args
        .get(1)
        .map(Into::into)
        .unwrap_or_else(|| cawm::assets_dir().join("tasks.toml"));
    let episodes: u32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(100_000);
    let specs = match read_manifest(&manifest) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("reference_table: {e}");
            std::process::exit(1);
        }
    };
    println!(
        "| task | scene | target (col, row) | random success | random mean steps | optimum mean steps |"
    );
    println!("|---:|---|---|---:|---:|---:|");
    let (mut s_sum, mut st_sum, mut o_sum) = (0.0, 0.0, 0.0);
    for (i, spec) in specs.iter().enumerate() {
        let score = random_policy(spec.target, episodes, &mut Rng::stream(2026, i as u64));
        let opt = optimal_mean_steps(spec.target);
        s_sum += score.success_rate();
        st_sum += score.mean_steps();
        o_sum += opt;
        println!(
            "| {i} | {} | {} | {:.1}% | {:.2} | {:.2} |",
            spec.name,
            spec.target,
            100.0 * score.success_rate(),
            score.mean_steps(),
            opt
        );
    }
    let n = specs.len() as f64;
    println!(
        "| all | | | {:.1}% | {:.2} | {:.2} |",
        100.0 * s_sum / n,
        st_sum / n,
        o_sum / n
    );
    println!(
        "\n({episodes} random episodes per task from uniform start cells, seed 2026; optimum = breadth-first search over cells, averaged over all 726 start cells)"
    );
}
