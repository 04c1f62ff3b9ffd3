//! The `paper` preset (ResNet-18) from burn to the core: a freshly initialized burn agent
//! whose BatchNorms have non-trivial running statistics, scale and shift (so that folding is
//! really exercised), exported to f32 and f16 as `cawm-export` exports a trained checkpoint
//! (`weights::encode`), and run by the core on a few glimpses of a shipped scene next to
//! burn's inference step. `byol` checks the observation encoder, `cawm` also the ResNet-18
//! context encoder (`c_task`). A few decisions only: the core's ResNet-18 runs unoptimized in
//! a debug build.

mod common;

use std::path::PathBuf;

use burn::module::{Module, Param, RunningState};
use burn::tensor::{Device, Tensor, TensorData};
use cawm_core::agent::{Agent, workspace_len};
use cawm_core::assets::TaskSet;
use cawm_core::env::{Action, Cell, NUM_ACTIONS, OBS_LEN, foveate};
use cawm_core::model::{ContextArch, ModelArch, Preset, START_TOKEN, Variant};
use cawm_core::rng::Rng;
use cawm_core::weights::{Precision, Weights};
use cawm_export::Trained;
use cawm_export::verify::rel_err;
use cawm_trainer::config::TrainConfig;
use cawm_trainer::context::InferenceContext;
use cawm_trainer::nn::context::{ContextEncoder, DinoNetConfig};
use cawm_trainer::nn::{ConvBn, Encoder, ResNet18, init_agent};
use cawm_trainer::rollout::{RolloutModel, argmax, step_batch};

/// The task whose scene the glimpses come from, and the gaze cells of the episode (a corner,
/// where padding meets the scene's edge, then interior cells).
const TASK: usize = 3;
const CELLS: [(i32, i32); 3] = [(0, 0), (16, 11), (25, 6)];

/// `n` values uniform in `lo..hi` from `rng`, as a burn vector.
fn uniform(rng: &mut Rng, n: usize, (lo, hi): (f32, f32), device: &Device) -> Tensor<1> {
    let v: Vec<f32> = (0..n).map(|_| lo + (hi - lo) * rng.next_f32()).collect();
    Tensor::from_data(TensorData::new(v, [n]), device)
}

/// Non-trivial inference-mode BatchNorm parameters: scale 0.5..1.5, shift and running mean
/// -0.2..0.2, running variance 0.5..2 (burn's init is scale 1, shift 0, mean 0, variance 1,
/// under which folding would change nothing but the epsilon).
fn perturb(c: &mut ConvBn, rng: &mut Rng, device: &Device) {
    let n = c.bn.gamma.val().dims()[0];
    c.bn.gamma = Param::from_tensor(uniform(rng, n, (0.5, 1.5), device));
    c.bn.beta = Param::from_tensor(uniform(rng, n, (-0.2, 0.2), device));
    c.bn.running_mean = RunningState::new(uniform(rng, n, (-0.2, 0.2), device));
    c.bn.running_var = RunningState::new(uniform(rng, n, (0.5, 2.0), device));
}

fn perturb_resnet(r: &mut ResNet18, rng: &mut Rng, device: &Device) {
    perturb(&mut r.stem, rng, device);
    for block in r.layers.iter_mut().flatten() {
        perturb(&mut block.conv1, rng, device);
        perturb(&mut block.conv2, rng, device);
        if let Some(down) = &mut block.down {
            perturb(down, rng, device);
        }
    }
}

/// A fresh paper agent of `variant` (BatchNorms perturbed), with its context source.
fn paper_agent(variant: Variant, seed: u64) -> Trained {
    let device = Device::flex();
    let arch = ModelArch::new(Preset::Paper, variant);
    let mut rng = Rng::seed(seed);
    let mut agent = cawm_trainer::nn::init::seeded(&device, seed, || {
        cawm_trainer::nn::init::materialize(init_agent(&arch, &device))
    });
    let Encoder::ResNet18(r) = &mut agent.encoder else {
        panic!("paper has a ResNet-18 encoder")
    };
    perturb_resnet(r, &mut rng, &device);
    let context = match variant {
        Variant::Cawm => {
            let mut teacher = cawm_trainer::nn::init::seeded(&device, seed + 1, || {
                cawm_trainer::nn::init::materialize(
                    DinoNetConfig::new().init(&ContextArch::new(Preset::Paper), &device),
                )
            });
            let ContextEncoder::ResNet18(r) = &mut teacher.encoder else {
                panic!("paper has a ResNet-18 context encoder")
            };
            perturb_resnet(r, &mut rng, &device);
            InferenceContext::Dino {
                student: None,
                teacher: teacher.valid(),
            }
        }
        _ => InferenceContext::None,
    };
    Trained {
        config: TrainConfig::new(Preset::Paper, variant),
        arch,
        agent: agent.valid(),
        context,
        source: PathBuf::from(format!("paper-{variant}-init")),
    }
}

/// What one precision's run gave: the largest relative logit error, the largest relative
/// `c_task` error (`cawm`), and in how many decisions the argmax differed from burn's.
struct Parity {
    logits: f64,
    context: f64,
    disagreements: usize,
}

/// burn's and the core's decisions on the episode of `CELLS` (burn's action feeds both as
/// `a_{t-1}`, so that every step compares the two on the same history).
fn parity(trained: &Trained, precision: Precision, tasks: &TaskSet) -> Parity {
    let device = Device::flex();
    let tasks = tasks.tasks();
    let scene = &tasks[TASK].scene;
    let file = cawm_export::weights::encode(trained, precision, None).unwrap();
    let weights = Weights::from_bytes_for(&file, &trained.arch).unwrap();
    // burn's convolutions have no bias: a non-zero one in the file is the folded BatchNorm.
    let stem_b = weights.tensor("encoder.stem.b").unwrap();
    assert!((0..stem_b.len()).any(|i| stem_b.get(i) != Some(0.0)));
    let mut ws = vec![0.0f32; workspace_len(&trained.arch)];
    let mut agent = Agent::new(weights, &mut ws).unwrap();
    let mut obs = [0u8; OBS_LEN];
    let mut p = Parity {
        logits: 0.0,
        context: 0.0,
        disagreements: 0,
    };
    let (mut state, mut prev) = (None, START_TOKEN as i64);
    let mut burn_context = None;
    for (t, &(col, row)) in CELLS.iter().enumerate() {
        foveate(scene, Cell::new(col, row).unwrap(), &mut obs);
        if t == 0 {
            burn_context =
                trained
                    .context
                    .contexts(&obs, &[TASK as u16], &mut Rng::seed(0), &device);
            agent.begin_episode(&obs).unwrap();
            if let Some(c) = &burn_context {
                p.context = rel_err(agent.context(), c);
            }
        }
        let model = RolloutModel {
            agent: &trained.agent,
            device: &device,
            context: burn_context.as_deref(),
        };
        let start = [if t == 0 { 1.0 } else { 0.0 }];
        let (burn, _, next) = step_batch(&model, &obs, &[prev], &start, state.take()).unwrap();
        state = Some(next);
        let core = agent.decide(&obs).unwrap();
        p.logits = p.logits.max(rel_err(agent.logits(), &burn));
        let burn_action = argmax(&burn[..NUM_ACTIONS]);
        if core.index() != burn_action as usize {
            p.disagreements += 1;
        }
        agent.set_previous_action(Action::new(burn_action).unwrap());
        prev = burn_action as i64;
    }
    p
}

#[test]
fn paper_resnet18_runs_in_the_core_as_in_burn_with_batch_norm_folded() {
    let tasks = TaskSet::load(&common::manifest()).unwrap();
    for (variant, seed) in [(Variant::Byol, 7), (Variant::Cawm, 8)] {
        let trained = paper_agent(variant, seed);
        let f32 = parity(&trained, Precision::F32, &tasks);
        let f16 = parity(&trained, Precision::F16, &tasks);
        eprintln!(
            "paper {variant}: f32 logits {:.2e}, c_task {:.2e}; f16 logits {:.2e}, c_task {:.2e}; \
             argmax disagreements f32 {}, f16 {} of {}",
            f32.logits,
            f32.context,
            f16.logits,
            f16.context,
            f32.disagreements,
            f16.disagreements,
            CELLS.len()
        );
        assert!(
            f32.logits <= 1e-4,
            "{variant} f32: logits off by {}",
            f32.logits
        );
        assert!(
            f32.context <= 1e-4,
            "{variant} f32: c_task off by {}",
            f32.context
        );
        assert_eq!(f32.disagreements, 0, "{variant} f32");
        assert_eq!(f16.disagreements, 0, "{variant} f16");
        assert!(
            f16.logits <= 2e-2,
            "{variant} f16: logits off by {}",
            f16.logits
        );
    }
}
