//! The update must see the context the rollout saw, for every context variant: `c_task`
//! computed from each episode's first observation during the rollout (stored for `cawm` and
//! `noise`, recomputed from the task for `oracle`) gives back the rollout's log-probabilities.

use burn::prelude::*;
use burn::tensor::{Int, TensorData};
use cawm_core::assets::TaskSet;
use cawm_core::env::{NUM_ACTIONS, VecEnv};
use cawm_core::model::arch::{ModelArch, Preset, Variant};
use cawm_core::rng::Rng;
use cawm_trainer::config::TrainConfig;
use cawm_trainer::nn::lstm::LstmState;
use cawm_trainer::ppo::logprob_entropy;
use cawm_trainer::rollout::{
    EpisodeTargets, RolloutModel, build_batch, collect_round_with, sequences, to_vec,
};
use cawm_trainer::train::fresh_learner;

#[test]
fn every_context_variant_replays_the_rollout_exactly() {
    let manifest = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/tasks.toml");
    let set = TaskSet::load(&manifest).unwrap();
    let tasks = set.tasks();
    for variant in [Variant::Cawm, Variant::Noise, Variant::Oracle] {
        let arch = ModelArch::new(Preset::Tiny, variant);
        let cfg = TrainConfig::new(Preset::Tiny, variant);
        let device = Device::flex();
        let rng = cawm_trainer::nn::init::DeviceRng::lock();
        let mut learner = fresh_learner(&arch, &cfg, &device, &rng);
        let agent = learner.agent.valid();
        let source = learner.context.inference(&cfg);
        let mut noise = learner.context.noise_rng().map_or(Rng::seed(0), |r| *r);
        let mut env = VecEnv::new(&tasks, &[0, 1, 2], 6, 3, Rng::seed(1)).unwrap();
        let model = RolloutModel {
            agent: &agent,
            device: &device,
            context: None,
        };
        let records = collect_round_with(&mut env, &model, &mut Rng::seed(2), &mut |o, t| {
            source.contexts(o, t, &mut noise, &device)
        })
        .unwrap();
        assert!(records.iter().all(|r| r.context.len() == arch.context_dim));
        if variant == Variant::Oracle {
            let same: Vec<_> = records
                .iter()
                .filter(|r| r.task == records[0].task)
                .collect();
            assert!(same.iter().all(|r| r.context == records[0].context));
        } else {
            assert_ne!(
                records[0].context, records[1].context,
                "{variant}: one per episode"
            );
        }
        let seq_len = 8;
        let num_obs: Vec<usize> = records.iter().map(|r| r.num_obs()).collect();
        let seqs = sequences(&num_obs, seq_len);
        let zeros: Vec<Vec<f32>> = records.iter().map(|r| vec![0.0; r.len()]).collect();
        let tz: Vec<Vec<f32>> = records
            .iter()
            .map(|r| vec![0.0; r.num_obs() * arch.feature_dim()])
            .collect();
        let extra = EpisodeTargets {
            advantages: &zeros,
            returns: &zeros,
            target_z: &tz,
            feature_dim: arch.feature_dim(),
            horizon: arch.horizon,
        };
        let b = build_batch(&records, &extra, &seqs, seq_len);
        let (nb, t, h) = (b.batch, b.seq_len, arch.lstm.hidden);
        let obs =
            Tensor::<5>::from_data(TensorData::new(b.obs.clone(), [nb, t, 3, 84, 84]), &device);
        let i2 =
            |v: &[i64]| Tensor::<2, Int>::from_data(TensorData::new(v.to_vec(), [nb, t]), &device);
        let f2 =
            |v: &[f32], d| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [nb, d]), &device);
        let state = LstmState {
            h: f2(&b.h0, h),
            c: f2(&b.c0, h),
        };
        let context = learner.context.batch_context(&b, &device);
        let (out, _) = learner.agent.forward(
            obs,
            i2(&b.prev_actions),
            f2(&b.episode_start, t),
            context,
            Some(state),
        );
        let (logp, _) = logprob_entropy(
            out.logits.reshape([nb * t, NUM_ACTIONS]),
            i2(&b.actions).reshape([nb * t]),
        );
        let logp = to_vec(logp);
        let mut checked = 0;
        for (i, (&a, &e)) in logp.iter().zip(&b.old_logprobs).enumerate() {
            if b.ppo_mask[i] == 1.0 {
                assert!((a - e).abs() < 1e-4, "{variant} step {i}: {a} vs {e}");
                checked += 1;
            }
        }
        assert!(checked > 6 * 5, "{variant}: {checked} steps checked");
    }
}
