//! The update must see exactly what the rollout saw: re-running the recorded sequences through
//! the training forward (sequences of `seq_len`, stored start states, episode-start resets,
//! previous actions) gives back the rollout's log-probabilities and values, before any update.

use burn::prelude::*;
use burn::tensor::{Int, TensorData};
use cawm_core::assets::TaskSet;
use cawm_core::env::{NUM_ACTIONS, VecEnv};
use cawm_core::model::arch::{ModelArch, Preset, Variant};
use cawm_core::rng::Rng;
use cawm_trainer::nn::agent::init_agent;
use cawm_trainer::nn::lstm::LstmState;
use cawm_trainer::ppo::logprob_entropy;
use cawm_trainer::rollout::{
    EpisodeTargets, RolloutModel, build_batch, collect_round, sequences, to_vec,
};

#[test]
fn training_forward_reproduces_rollout_logprobs_and_values() {
    let manifest = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/tasks.toml");
    let set = TaskSet::load(&manifest).unwrap();
    let tasks = set.tasks();
    let arch = ModelArch::new(Preset::Tiny, Variant::Byol);
    let device = Device::flex();
    let agent = cawm_trainer::nn::init::seeded(&device, 7, || {
        cawm_trainer::nn::init::materialize(init_agent(&arch, &device))
    })
    .valid();
    let mut env = VecEnv::new(&tasks, &[0, 1, 2], 6, 3, Rng::seed(1)).unwrap();
    let model = RolloutModel {
        agent: &agent,
        device: &device,
        context: None,
    };
    let records = collect_round(&mut env, &model, &mut Rng::seed(2)).unwrap();
    let seq_len = 8; // shorter than an episode: sequences start mid-episode from stored states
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
    let obs = Tensor::<5>::from_data(TensorData::new(b.obs.clone(), [nb, t, 3, 84, 84]), &device);
    let i2 = |v: &[i64]| Tensor::<2, Int>::from_data(TensorData::new(v.to_vec(), [nb, t]), &device);
    let f2 = |v: &[f32], d| Tensor::<2>::from_data(TensorData::new(v.to_vec(), [nb, d]), &device);
    let state = LstmState {
        h: f2(&b.h0, h),
        c: f2(&b.c0, h),
    };
    let (out, _) = agent.forward(
        obs,
        i2(&b.prev_actions),
        f2(&b.episode_start, t),
        None,
        Some(state),
    );
    let values = to_vec(out.values.reshape([nb * t]));
    let (logp, _) = logprob_entropy(
        out.logits.reshape([nb * t, NUM_ACTIONS]),
        i2(&b.actions).reshape([nb * t]),
    );
    let logp = to_vec(logp);
    let mut checked = 0;
    for i in 0..nb * t {
        if b.ppo_mask[i] == 1.0 {
            assert!(
                (logp[i] - b.old_logprobs[i]).abs() < 1e-4,
                "step {i}: {} vs {}",
                logp[i],
                b.old_logprobs[i]
            );
            assert!(
                (values[i] - b.old_values[i]).abs() < 1e-4,
                "step {i}: {} vs {}",
                values[i],
                b.old_values[i]
            );
            checked += 1;
        }
    }
    assert!(checked > 6 * 5, "{checked} steps checked");
}
