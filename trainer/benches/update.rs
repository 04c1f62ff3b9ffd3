//! Where a training run's time goes, for the `small` preset on the CPU backend: one rollout
//! round (16 parallel episodes to their end, one batched forward per step) and one PPO + BYOL
//! minibatch step (128 steps: forward, backward, global-norm clip, AdamW, EMA).
//! `cargo bench -p cawm-trainer --bench update`. The allocator is set as `cawm-train` sets it
//! (`heap::keep_freed_memory`; `MALLOC_ARENA_MAX=8` or any `MALLOC_*` variable keeps glibc's
//! defaults, for a side-by-side run).

use std::hint::black_box;

use burn::module::Module;
use burn::tensor::Device;
use cawm_core::assets::TaskSet;
use cawm_core::env::VecEnv;
use cawm_core::model::arch::{ModelArch, Preset, Variant};
use cawm_core::rng::Rng;
use cawm_trainer::config::TrainConfig;
use cawm_trainer::rollout::{EpisodeTargets, RolloutModel, build_batch, collect_round, sequences};
use cawm_trainer::train::{fresh_learner, train_step};
use criterion::{Criterion, criterion_group, criterion_main};

fn bench(c: &mut Criterion) {
    let tuned = cawm_trainer::heap::keep_freed_memory();
    eprintln!("heap thresholds raised: {tuned}");
    let manifest = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/tasks.toml");
    let set = TaskSet::load(&manifest).expect("shipped assets");
    let tasks = set.tasks();
    let active: Vec<u16> = (0..tasks.len() as u16).collect();
    let cfg = TrainConfig::new(Preset::Small, Variant::Byol);
    let arch = ModelArch::new(Preset::Small, Variant::Byol);
    let device = Device::flex().autodiff();
    let plain = Device::flex();
    let rng = cawm_trainer::nn::init::DeviceRng::lock();
    let learner = fresh_learner(&arch, &cfg, &device, &rng);
    let rollout_agent = learner.agent.valid();
    let mut env = VecEnv::new(
        &tasks,
        &active,
        cfg.num_envs,
        cfg.envs_per_task,
        Rng::seed(0),
    )
    .unwrap();
    let mut rng = Rng::seed(1);
    let model = RolloutModel {
        agent: &rollout_agent,
        device: &plain,
        context: None,
    };

    let mut g = c.benchmark_group("small");
    g.sample_size(10);
    g.bench_function("rollout_round_16_envs", |b| {
        b.iter(|| black_box(collect_round(&mut env, &model, &mut rng).unwrap()))
    });

    // One minibatch of whole sequences from a real round.
    let records = collect_round(&mut env, &model, &mut rng).unwrap();
    let num_obs: Vec<usize> = records.iter().map(|r| r.num_obs()).collect();
    let seqs = sequences(&num_obs, cfg.seq_len);
    let per_mb = cfg.minibatch_steps / cfg.seq_len;
    let adv: Vec<Vec<f32>> = records.iter().map(|r| vec![0.1; r.len()]).collect();
    let tz: Vec<Vec<f32>> = records
        .iter()
        .map(|r| vec![0.01; r.num_obs() * arch.feature_dim()])
        .collect();
    let extra = EpisodeTargets {
        advantages: &adv,
        returns: &adv,
        target_z: &tz,
        feature_dim: arch.feature_dim(),
        horizon: arch.horizon,
    };
    let batch = build_batch(
        &records,
        &extra,
        &seqs[..per_mb.min(seqs.len())],
        cfg.seq_len,
    );
    let coefs = cfg.ppo_coefs();
    let mut learner = Some(learner);
    g.bench_function("ppo_byol_minibatch_128_steps", |b| {
        b.iter(|| {
            let (l, m) = train_step(
                learner.take().unwrap(),
                &batch,
                None,
                &arch,
                &cfg,
                &coefs,
                &device,
            );
            learner = Some(l);
            black_box(m)
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
