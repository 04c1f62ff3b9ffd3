//! The GPU code path (`--device wgpu`) against burn-flex, from one set of weights: a rollout
//! round, three PPO + BYOL minibatch updates, and a whole tiny run. Built only with
//! `--features wgpu`; without a GPU it runs on Mesa's software Vulkan driver (lavapipe,
//! `apt-get install mesa-vulkan-drivers`), which is what CI does:
//! `cargo test -p cawm-trainer --features wgpu --test wgpu`.
//!
//! Tolerances (f32 on both sides; the sums run in another order), each well above what lavapipe
//! gave (docs/gpu.md) and well below what the updates move:
//! - one forward (rollout logprobs, values, LSTM state): 1e-4 absolute;
//! - each update's losses and gradient norm: 1e-4 relative (plus 1e-6 absolute: the first
//!   epoch's policy loss is a mean of advantages at ratio 1, about 1e-8);
//! - the logits after three AdamW updates: 1e-4 absolute (measured 1.7e-6; the updates moved
//!   them 0.86).
#![cfg(feature = "wgpu")]

use burn::module::Module;
use burn::tensor::{Device, Int, Tensor, TensorData};
use cawm_core::assets::TaskSet;
use cawm_core::env::VecEnv;
use cawm_core::model::arch::{ModelArch, Preset, Variant};
use cawm_core::rng::Rng;
use cawm_trainer::config::TrainConfig;
use cawm_trainer::device::ComputeDevice;
use cawm_trainer::nn::init::{DeviceRng, materialize};
use cawm_trainer::rollout::{
    EpisodeRecord, EpisodeTargets, RolloutModel, SeqBatch, build_batch, collect_round, sequences,
    to_vec,
};
use cawm_trainer::train::{Learner, TrainOptions, fresh_learner, train, train_step};

fn manifest() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/tasks.toml")
}

fn tiny_config(variant: Variant) -> TrainConfig {
    let mut c = TrainConfig::new(Preset::Tiny, variant);
    c.manifest = manifest();
    c.tasks = vec![3, 5];
    c.num_envs = 8;
    c.envs_per_task = 4;
    c.seq_len = 16;
    c.minibatch_steps = 64;
    c
}

/// A learner whose every parameter has been drawn on burn-flex (under the held RNG).
fn drawn_learner(arch: &ModelArch, cfg: &TrainConfig, rng: &DeviceRng) -> Learner {
    let flex = Device::flex().autodiff();
    let mut l = fresh_learner(arch, cfg, &flex, rng);
    l.agent = materialize(l.agent);
    l.target = materialize(l.target);
    l
}

fn round(cfg: &TrainConfig, l: &Learner, plain: &Device) -> Vec<EpisodeRecord> {
    let set = TaskSet::load(&cfg.manifest).unwrap();
    let tasks = set.tasks();
    let mut env = VecEnv::new(
        &tasks,
        &cfg.tasks,
        cfg.num_envs,
        cfg.envs_per_task,
        Rng::seed(7),
    )
    .unwrap();
    let agent = l.agent.valid();
    let model = RolloutModel {
        agent: &agent,
        device: plain,
        context: None,
    };
    collect_round(&mut env, &model, &mut Rng::seed(8)).unwrap()
}

/// A minibatch of the round's first sequences, with varied advantages and BYOL targets.
fn minibatch(records: &[EpisodeRecord], arch: &ModelArch, cfg: &TrainConfig) -> SeqBatch {
    let f = arch.feature_dim();
    let adv: Vec<Vec<f32>> = records
        .iter()
        .map(|r| (0..r.len()).map(|i| (i as f32 * 0.7).sin()).collect())
        .collect();
    let ret: Vec<Vec<f32>> = records
        .iter()
        .map(|r| (0..r.len()).map(|i| 0.5 - 0.05 * i as f32).collect())
        .collect();
    let tz: Vec<Vec<f32>> = records
        .iter()
        .map(|r| {
            (0..r.num_obs() * f)
                .map(|i| ((i % 97) as f32 * 0.013).cos())
                .collect()
        })
        .collect();
    let extra = EpisodeTargets {
        advantages: &adv,
        returns: &ret,
        target_z: &tz,
        feature_dim: f,
        horizon: arch.horizon,
    };
    let num_obs: Vec<usize> = records.iter().map(|r| r.num_obs()).collect();
    let seqs = sequences(&num_obs, cfg.seq_len);
    let per_mb = cfg.minibatch_steps / cfg.seq_len;
    build_batch(
        records,
        &extra,
        &seqs[..per_mb.min(seqs.len())],
        cfg.seq_len,
    )
}

fn logits(l: &Learner, b: &SeqBatch, device: &Device) -> Vec<f32> {
    let (nb, t) = (b.batch, b.seq_len);
    let agent = l.agent.valid();
    let plain = device.clone().inner();
    let obs = Tensor::<5>::from_data(TensorData::new(b.obs.clone(), [nb, t, 3, 84, 84]), &plain);
    let prev =
        Tensor::<2, Int>::from_data(TensorData::new(b.prev_actions.clone(), [nb, t]), &plain);
    let starts = Tensor::<2>::from_data(TensorData::new(b.episode_start.clone(), [nb, t]), &plain);
    to_vec(agent.forward(obs, prev, starts, None, None).0.logits)
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Within `rel` of the larger, or 1e-6 absolute (for losses near zero).
fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * a.abs().max(b.abs()) + 1e-6
}

#[test]
fn rollouts_and_updates_on_wgpu_agree_with_flex_from_the_same_weights() {
    let variant = Variant::Byol;
    let arch = ModelArch::new(Preset::Tiny, variant);
    let cfg = tiny_config(variant);
    let flex = Device::flex().autodiff();
    let gpu = ComputeDevice::Wgpu.device().autodiff();
    let rng = DeviceRng::lock();
    let mut on_flex = drawn_learner(&arch, &cfg, &rng);
    // The same seed draws the same weights again on flex; then they move to wgpu.
    let mut on_gpu = drawn_learner(&arch, &cfg, &rng).fork(&gpu);

    // A rollout round: the same sampled actions, the same logprobs and values.
    let r_flex = round(&cfg, &on_flex, &Device::flex());
    let r_gpu = round(&cfg, &on_gpu, &gpu.clone().inner());
    assert_eq!(r_flex.len(), r_gpu.len());
    for (a, b) in r_flex.iter().zip(&r_gpu) {
        assert_eq!(a.actions, b.actions, "sampled actions differ");
        assert!(max_abs_diff(&a.logprobs, &b.logprobs) < 1e-4);
        assert!(max_abs_diff(&a.values, &b.values) < 1e-4);
        assert!(max_abs_diff(&a.h, &b.h) < 1e-4);
    }

    // Three updates on one minibatch: the same losses and gradient norms, then the same policy.
    let batch = minibatch(&r_flex, &arch, &cfg);
    let coefs = cfg.ppo_coefs();
    let mut worst = 0.0f64;
    for step in 0..3 {
        let (l, m_flex) = train_step(on_flex, &batch, None, &arch, &cfg, &coefs, &flex);
        on_flex = l;
        let (l, m_gpu) = train_step(on_gpu, &batch, None, &arch, &cfg, &coefs, &gpu);
        on_gpu = l;
        for (name, a, b) in [
            ("policy", m_flex.policy, m_gpu.policy),
            ("value", m_flex.value, m_gpu.value),
            ("entropy", m_flex.entropy, m_gpu.entropy),
            ("byol", m_flex.byol, m_gpu.byol),
            ("grad_norm", m_flex.grad_norm, m_gpu.grad_norm),
        ] {
            assert!(a.is_finite() && b.is_finite(), "{name}: {a} vs {b}");
            if a.abs().max(b.abs()) > 1e-3 {
                worst = worst.max((a - b).abs() / a.abs().max(b.abs()));
            }
            assert!(
                close(a, b, 1e-4),
                "update {step}, {name}: flex {a} vs wgpu {b}"
            );
        }
    }
    let (before, after_flex, after_gpu) = (
        logits(&drawn_learner(&arch, &cfg, &rng), &batch, &flex),
        logits(&on_flex, &batch, &flex),
        logits(&on_gpu, &batch, &gpu),
    );
    let moved = max_abs_diff(&before, &after_flex);
    let apart = max_abs_diff(&after_flex, &after_gpu);
    eprintln!("losses and gradient norms above 1e-3: largest relative difference {worst:.1e}");
    eprintln!("logits after 3 updates: moved {moved:.2e} from the start, flex vs wgpu {apart:.2e}");
    // The updates moved the policy, and both devices moved it the same way.
    assert!(moved > 0.1, "the updates did not move the logits ({moved})");
    assert!(apart < 1e-4, "flex vs wgpu {apart}, moved {moved}");
}

#[test]
fn a_tiny_run_trains_on_wgpu_and_records_its_device() {
    let d = tempfile::tempdir().unwrap();
    let mut c = tiny_config(Variant::Byol);
    c.device = "wgpu".into();
    c.total_episodes = 32;
    c.rounds_per_update = 2;
    c.update_epochs = 2;
    c.eval_every_episodes = 32;
    c.checkpoint_every_episodes = 32;
    c.reference_episodes = 100;
    let opts = TrainOptions {
        config: c,
        out: d.path().join("run"),
        resume: false,
        stop_after_episodes: None,
        stop_after_dino_steps: None,
        progress: false,
        manifest: None,
    };
    let mut log = Vec::new();
    let fin = train(&opts, &mut log).unwrap().expect("a whole run");
    let log = String::from_utf8(log).unwrap();
    assert!(
        (0.0..=1.0).contains(&fin.success_rate),
        "{}",
        fin.success_rate
    );
    let config = std::fs::read_to_string(opts.out.join("config.toml")).unwrap();
    assert!(config.contains("device = \"wgpu\""), "{config}");
    // The evaluated row at episode 32, every loss finite; the closing line reports the device
    // memory.
    let csv = std::fs::read_to_string(opts.out.join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 2, "{csv}");
    assert!(csv.lines().nth(1).unwrap().starts_with("32,"), "{csv}");
    for row in csv.lines().skip(1) {
        assert!(
            row.split(',')
                .all(|v| v.is_empty() || v.parse::<f64>().is_ok_and(f64::is_finite)),
            "{row}"
        );
    }
    assert!(
        log.contains("device wgpu: 2 updates") && log.contains("MiB reserved"),
        "{log}"
    );
}
