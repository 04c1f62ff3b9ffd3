//! The agent against the textbook forward pass, f16 against f32, and determinism.

mod common;

use cawm_core::agent::{Agent, AgentError, workspace_len, workspace_len_for};
use cawm_core::env::{Action, Cell, OBS_LEN, Scene, foveate};
use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::rng::Rng;
use cawm_core::weights::{Precision, Weights};
use common::*;

const TINY: ModelArch = ModelArch::new(Preset::Tiny, Variant::Byol);

/// Glimpses along a fixed walk over the test scene.
fn walk() -> impl Iterator<Item = Cell> {
    (0..12).map(|i| Cell::clipped(i * 3 - 2, (i * 7) % 25 - 1))
}

#[test]
fn tiny_f32_matches_the_textbook_forward_pass() {
    let entries = random_weights(&TINY, 1);
    let file = write(&entries, &metadata(&TINY, Precision::F32));
    let weights = Weights::from_bytes(&file).unwrap();
    assert_eq!(*weights.arch(), TINY);
    let mut ws = vec![0.0; workspace_len(&TINY)];
    let mut agent = Agent::new(weights, &mut ws).unwrap();
    let mut reference = Reference::new(TINY, &entries);
    let scene = test_scene(2);
    let scene = Scene::new(&scene).unwrap();
    let mut obs = [0u8; OBS_LEN];
    agent.begin_episode(&obs).unwrap();
    for cell in walk() {
        foveate(&scene, cell, &mut obs);
        let expected = reference.step(&obs, &[]);
        let action = agent.decide(&obs).unwrap();
        let err = max_rel_err(agent.logits(), &expected);
        assert!(err < 1e-5, "cell {cell}: relative logit error {err}");
        assert_eq!(action.index(), argmax(&expected));
        assert!(max_rel_err(agent.state().0, &reference.h) < 1e-5);
    }
}

#[test]
fn a_file_written_by_the_safetensors_crate_loads_and_agrees() {
    let entries = random_weights(&TINY, 3);
    let bytes: Vec<Vec<u8>> = entries.iter().map(|e| e.bytes()).collect();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = entries
        .iter()
        .zip(&bytes)
        .map(|(e, b)| {
            let v =
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, e.shape.clone(), b)
                    .unwrap();
            (e.name.clone(), v)
        })
        .collect();
    let meta = metadata(&TINY, Precision::F32).into_iter().collect();
    let theirs = safetensors::serialize(views, Some(meta)).unwrap();
    let ours = write(&entries, &metadata(&TINY, Precision::F32));
    // Our fixture writer is readable by the reference implementation, too.
    let parsed = safetensors::SafeTensors::deserialize(&ours).unwrap();
    assert_eq!(parsed.len(), entries.len());
    let mut logits = Vec::new();
    for file in [&theirs, &ours] {
        let weights = Weights::from_bytes(file).unwrap();
        assert_eq!(
            weights.tensor("policy.critic.w").unwrap().get(5),
            Some(
                entries
                    .iter()
                    .find(|e| e.name == "policy.critic.w")
                    .unwrap()
                    .values[5]
            )
        );
        let mut ws = vec![0.0; workspace_len(&TINY)];
        let mut agent = Agent::new(weights, &mut ws).unwrap();
        agent.decide(&[77u8; OBS_LEN]).unwrap();
        logits.push(agent.logits().to_vec());
    }
    assert_eq!(logits[0], logits[1]);
}

fn run_walk(file: &[u8], arch: &ModelArch) -> (Vec<Vec<f32>>, Vec<Action>) {
    let weights = Weights::from_bytes(file).unwrap();
    let mut ws = vec![0.0; workspace_len(arch)];
    let mut agent = Agent::new(weights, &mut ws).unwrap();
    let scene = test_scene(4);
    let scene = Scene::new(&scene).unwrap();
    let (mut logits, mut actions) = (Vec::new(), Vec::new());
    for cell in walk() {
        actions.push(agent.step(&scene, cell).unwrap());
        logits.push(agent.logits().to_vec());
    }
    (logits, actions)
}

#[test]
fn f16_file_agrees_with_the_f32_file_of_the_same_values() {
    for arch in [TINY, ModelArch::new(Preset::Small, Variant::Byol)] {
        let exact = rounded_to_f16(&random_weights(&arch, 5));
        let f32_file = write(&exact, &metadata(&arch, Precision::F32));
        let f16_file = write(&as_f16(&exact), &metadata(&arch, Precision::F16));
        assert_eq!(
            Weights::from_bytes(&f16_file).unwrap().precision(),
            Precision::F16
        );
        assert!(f16_file.len() < f32_file.len() / 2 + 4096);
        let (l32, a32) = run_walk(&f32_file, &arch);
        let (l16, a16) = run_walk(&f16_file, &arch);
        // Same values, same arithmetic: only the storage differs.
        assert_eq!(l32, l16, "{}", arch.preset);
        assert_eq!(a32, a16);
        // Against the unrounded weights, f16 storage moves logits by about 1e-3 of their scale.
        let full = write(&random_weights(&arch, 5), &metadata(&arch, Precision::F32));
        let (lf, _) = run_walk(&full, &arch);
        for (a, b) in l16.iter().zip(&lf) {
            assert!(max_rel_err(a, b) < 2e-2, "{}", max_rel_err(a, b));
        }
    }
}

#[test]
fn step_on_a_scene_equals_decide_on_its_glimpse_bit_for_bit() {
    let file = valid_file(&TINY, Precision::F32, 6);
    let scene_px = test_scene(7);
    let scene = Scene::new(&scene_px).unwrap();
    let mut ws_a = vec![0.0; workspace_len(&TINY)];
    let mut ws_b = vec![f32::NAN; workspace_len(&TINY) + 10];
    let mut a = Agent::new(Weights::from_bytes(&file).unwrap(), &mut ws_a).unwrap();
    let mut b = Agent::new(Weights::from_bytes(&file).unwrap(), &mut ws_b).unwrap();
    let mut obs = [0u8; OBS_LEN];
    // Corners and edges exercise the zero padding of the glimpse.
    for cell in walk().chain([Cell::new(0, 0).unwrap(), Cell::new(32, 21).unwrap()]) {
        foveate(&scene, cell, &mut obs);
        let x = a.decide(&obs).unwrap();
        let y = b.step(&scene, cell).unwrap();
        assert_eq!(x, y);
        let bits = |l: &[f32]| l.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(a.logits()), bits(b.logits()));
    }
}

#[test]
fn episodes_are_reproducible_and_sampling_is_seeded() {
    let file = valid_file(&TINY, Precision::F32, 8);
    let scene_px = test_scene(9);
    let scene = Scene::new(&scene_px).unwrap();
    let play = |seed: u64| {
        let mut ws = vec![0.0; workspace_len(&TINY)];
        let mut agent = Agent::new(Weights::from_bytes(&file).unwrap(), &mut ws).unwrap();
        let mut rng = Rng::seed(seed);
        let mut trace = Vec::new();
        for episode in 0..3 {
            let mut cell = Cell::new(5 + episode, 5).unwrap();
            agent.begin_episode_without_context().unwrap();
            for _ in 0..25 {
                let a = agent.step_sampled(&scene, cell, &mut rng).unwrap();
                trace.push((
                    a,
                    agent
                        .logits()
                        .iter()
                        .fold(0u32, |h, v| h.rotate_left(5) ^ v.to_bits()),
                ));
                cell = a.apply(cell);
            }
        }
        trace
    };
    assert_eq!(play(1), play(1));
    assert_ne!(play(1), play(2));
}

#[test]
fn context_variants_need_a_context_and_paper_runs() {
    let arch = ModelArch::new(Preset::Tiny, Variant::Oracle);
    let file = valid_file(&arch, Precision::F32, 10);
    let mut ws = vec![0.0; workspace_len(&arch)];
    let mut agent = Agent::new(Weights::from_bytes(&file).unwrap(), &mut ws).unwrap();
    let obs = [0u8; OBS_LEN];
    assert_eq!(agent.decide(&obs), Err(AgentError::ContextMissing));
    assert_eq!(
        agent.begin_episode(&obs),
        Err(AgentError::EpisodeStart {
            variant: Variant::Oracle
        })
    );
    assert_eq!(
        agent.begin_episode_with_context(&[0.0; 3]),
        Err(AgentError::ContextSize {
            expected: 32,
            got: 3
        })
    );
    // With an explicit context the decision matches the reference fed the same context.
    let entries = random_weights(&arch, 10);
    let context: Vec<f32> = (0..32).map(|i| (i as f32 * 0.37).sin()).collect();
    agent.begin_episode_with_context(&context).unwrap();
    let obs = [120u8; OBS_LEN];
    agent.decide(&obs).unwrap();
    let expected = Reference::new(arch, &entries).step(&obs, &context);
    assert!(max_rel_err(agent.logits(), &expected) < 1e-5);

    // The paper preset (ResNet-18) runs (its parity is in tests/resnet.rs).
    let paper = ModelArch::new(Preset::Paper, Variant::Byol);
    let file = valid_file(&paper, Precision::F16, 11);
    let weights = Weights::from_bytes(&file).unwrap();
    let mut ws = vec![0.0; workspace_len(&paper)];
    let mut agent = Agent::new(weights, &mut ws).unwrap();
    agent.begin_episode_without_context().unwrap();
    agent.decide(&[60u8; OBS_LEN]).unwrap();
    assert!(agent.logits().iter().all(|v| v.is_finite()));
    // An f32 file needs its own precision's length (`workspace_len` covers every precision).
    let needed = workspace_len_for(&TINY, Precision::F32);
    assert!(needed <= workspace_len(&TINY));
    let mut short = vec![0.0; needed - 1];
    let tiny = valid_file(&TINY, Precision::F32, 12);
    assert_eq!(
        Agent::new(Weights::from_bytes(&tiny).unwrap(), &mut short).err(),
        Some(AgentError::WorkspaceSize {
            needed,
            got: needed - 1
        })
    );
}
