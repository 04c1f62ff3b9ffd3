//! The `paper` preset's ResNet-18 (observation encoder, and `cawm`'s context encoder) against
//! the textbook forward pass of the architecture docs, in f32 and f16, read in place from a
//! scene as from a glimpse. A few decisions only: ResNet-18 is about 0.6 GFLOP a decision.

mod common;

use cawm_core::agent::{Agent, workspace_len, workspace_len_for};
use cawm_core::env::{Cell, OBS_LEN, Scene, foveate};
use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::weights::{Precision, Weights};
use cawm_core::{KernelPath, with_kernel_path};
use common::*;

const PAPER: ModelArch = ModelArch::new(Preset::Paper, Variant::Byol);
const PAPER_CAWM: ModelArch = ModelArch::new(Preset::Paper, Variant::Cawm);

/// The paper workspace is a const (firmware can size a `static` with it).
const _: usize = workspace_len(&PAPER_CAWM);

/// A border cell (the stem's padding meets the scene's edge) and an interior one.
const CELLS: [(i32, i32); 2] = [(0, 21), (17, 9)];

/// The decisions of `file` on `CELLS` (an episode started on the first glimpse) against the
/// reference on `entries`; returns the largest relative logit error, and checks each argmax.
fn against_reference(arch: ModelArch, file: &[u8], entries: &[Entry], scene: &[u8]) -> f32 {
    let scene = Scene::new(scene).unwrap();
    let mut ws = vec![f32::NAN; workspace_len(&arch)];
    let mut agent = Agent::new(Weights::from_bytes(file).unwrap(), &mut ws).unwrap();
    let mut reference = Reference::new(arch, entries);
    let mut obs = [0u8; OBS_LEN];
    let mut worst = 0.0f32;
    let mut context = Vec::new();
    for (t, &(col, row)) in CELLS.iter().enumerate() {
        let cell = Cell::new(col, row).unwrap();
        foveate(&scene, cell, &mut obs);
        if t == 0 {
            agent.begin_episode(&obs).unwrap();
            if arch.variant == Variant::Cawm {
                context = reference.context(&obs);
                let err = max_rel_err(agent.context(), &context);
                assert!(err < 1e-4, "c_task off by {err}");
            }
        }
        let expected = reference.step(&obs, &context);
        // Read in place from the scene: the same bits as from the glimpse.
        let action = agent.step(&scene, cell).unwrap();
        worst = worst.max(max_rel_err(agent.logits(), &expected));
        assert_eq!(action.index(), argmax(&expected), "cell {cell}");
        // The reference's previous action is its argmax; the agent's is the same action.
        assert!(max_rel_err(agent.state().0, &reference.h) < 1e-4);
    }
    worst
}

#[test]
fn paper_f32_and_f16_match_the_textbook_resnet18() {
    // On every kernel path this CPU has: AVX2 runs the stem and layers 1-3 packed
    // (`nn::packed_conv`, padded), the portable path im2col.
    for p in KernelPath::ALL {
        match with_kernel_path(p, paper_f32_and_f16_match) {
            Ok(()) => eprintln!("paper f32/f16: kernel path `{p}` checked"),
            Err(e) => eprintln!("paper f32/f16: kernel path `{p}` SKIPPED: {e}"),
        }
    }
}

fn paper_f32_and_f16_match() {
    let scene = test_scene(4);
    let entries = random_weights(&PAPER, 31);
    let f32_file = write(&entries, &metadata(&PAPER, Precision::F32));
    let err = against_reference(PAPER, &f32_file, &entries, &scene);
    eprintln!("paper f32: relative logit error {err:e}");
    assert!(err < 1e-5, "f32: relative logit error {err}");
    // f16 storage, f32 accumulation: the reference on the same rounded weights.
    let f16_file = write(&as_f16(&entries), &metadata(&PAPER, Precision::F16));
    let err = against_reference(PAPER, &f16_file, &rounded_to_f16(&entries), &scene);
    eprintln!("paper f16: relative logit error {err:e} (reference on the rounded weights)");
    assert!(err < 1e-5, "f16: relative logit error {err}");
}

#[test]
fn paper_cawm_infers_c_task_with_the_resnet18_context_encoder() {
    let scene = test_scene(6);
    let entries = random_weights(&PAPER_CAWM, 32);
    let file = write(&entries, &metadata(&PAPER_CAWM, Precision::F32));
    let err = against_reference(PAPER_CAWM, &file, &entries, &scene);
    eprintln!("paper cawm f32: relative logit error {err:e}");
    assert!(err < 1e-5, "relative logit error {err}");
}

/// The q8 agent of `arch` (random weights, calibrated on 8 glimpses of other scenes) against
/// the f32 one on a random walk over a test scene, teacher-forced (the q8 agent embeds the f32
/// agent's previous action): `(agreeing decisions, decisions, max relative logit error, max
/// c_task error in units of s_x)`.
fn q8_against_f32(arch: ModelArch, seed: u64) -> (usize, usize, f32, f32) {
    let entries = random_weights(&arch, seed);
    let f32_file = write(&entries, &metadata(&arch, Precision::F32));
    let q = common::q8::quantize::quantize(
        &arch,
        entries
            .iter()
            .map(|e| (e.name.as_str(), e.shape.as_slice(), e.values.as_slice())),
        &common::q8::calibration_glimpses(100 + seed, 8),
    )
    .unwrap();
    let q8_file = common::q8::write_raw(&q, &arch);
    let q8_weights = Weights::from_bytes(&q8_file).unwrap();
    assert_eq!(q8_weights.precision(), Precision::Q8);
    let s_x = q8_weights
        .tensor("wm.lstm.x_scale")
        .unwrap()
        .get(0)
        .unwrap();
    let mut ws = [
        vec![0.0; workspace_len(&arch)],
        vec![f32::NAN; workspace_len_for(&arch, Precision::Q8)],
    ];
    let [w0, w1] = &mut ws;
    let mut reference = Agent::new(Weights::from_bytes(&f32_file).unwrap(), w0).unwrap();
    let mut q8 = Agent::new(q8_weights, w1).unwrap();
    let px = test_scene(seed);
    let scene = Scene::new(&px).unwrap();
    let mut obs = [0u8; OBS_LEN];
    let mut logits = [0.0f32; 81];
    let (mut same, mut n, mut err, mut ctx_err) = (0, 0, 0.0f32, 0.0f32);
    let mut rng = cawm_core::rng::Rng::seed(seed);
    let mut cell = Cell::new(3, 4).unwrap();
    for t in 0..6 {
        foveate(&scene, cell, &mut obs);
        if t == 0 {
            reference.begin_episode(&obs).unwrap();
            q8.begin_episode(&obs).unwrap();
            if let Some(c) = q8.context_q8() {
                for (&a, &b) in c.iter().zip(reference.context()) {
                    ctx_err = ctx_err.max((a as f32 - b / s_x).abs());
                }
            }
        }
        let want = reference.step(&scene, cell).unwrap();
        let got = q8.step(&scene, cell).unwrap();
        q8.set_previous_action(want);
        q8.logits_f32_into(&mut logits);
        err = err.max(max_rel_err(&logits, reference.logits()));
        same += usize::from(got == want);
        n += 1;
        cell = Cell::clipped(
            cell.col() as i32 + rng.below(9) as i32 - 4,
            cell.row() as i32 + rng.below(9) as i32 - 4,
        );
    }
    (same, n, err, ctx_err)
}

#[test]
fn paper_q8_follows_the_f32_agent() {
    for (arch, seed) in [(PAPER, 41), (PAPER_CAWM, 42)] {
        let (same, n, err, ctx) = q8_against_f32(arch, seed);
        eprintln!(
            "paper {} q8: {same}/{n} decisions agree, max relative logit error {err:.4}, \
             max c_task error {ctx:.2} steps of s_x",
            arch.variant
        );
        // Twenty integer convolutions deep: logits within a few percent of their scale
        // (measured: 0.8% byol, 2.2% cawm).
        assert!(err < 0.05, "{}: relative logit error {err}", arch.variant);
        assert!(same * 10 >= n * 8, "{}: {same}/{n}", arch.variant);
        if arch.variant == Variant::Cawm {
            assert!(ctx < 4.0, "c_task off by {ctx} steps (measured: 2.1)");
        }
    }
}

/// q8 is bit-identical on every kernel path: the AVX2 path's packed stem and 3x3 layers
/// (`nn::q8::packed_conv`, padded, with the residual epilogue in lanes) give the integers of
/// the portable path's im2col ones, over a few decisions of one episode.
#[test]
fn paper_q8_logits_are_the_same_bits_on_every_kernel_path() {
    let arch = PAPER;
    let file = common::q8::q8_file(&arch, 43);
    let px = test_scene(43);
    let scene = Scene::new(&px).unwrap();
    let run = || {
        let mut ws = vec![f32::NAN; workspace_len_for(&arch, Precision::Q8)];
        let mut agent = Agent::new(Weights::from_bytes(&file).unwrap(), &mut ws).unwrap();
        let mut obs = [0u8; OBS_LEN];
        let mut logits = Vec::new();
        for (t, &(col, row)) in CELLS.iter().enumerate() {
            let cell = Cell::new(col, row).unwrap();
            foveate(&scene, cell, &mut obs);
            if t == 0 {
                agent.begin_episode(&obs).unwrap();
            }
            agent.step(&scene, cell).unwrap();
            logits.extend_from_slice(agent.logits_q8().unwrap());
        }
        logits
    };
    let portable = with_kernel_path(KernelPath::Portable, run).unwrap();
    assert!(
        portable.iter().any(|&b| b != portable[0]),
        "constant logits"
    );
    for p in KernelPath::ALL {
        match with_kernel_path(p, run) {
            Ok(logits) => assert_eq!(logits, portable, "paper q8 logits on `{p}`"),
            Err(e) => eprintln!("paper q8: kernel path `{p}` SKIPPED: {e}"),
        }
    }
}

#[test]
fn paper_runs_whatever_the_workspace_held() {
    let file = valid_file(&PAPER, Precision::F32, 33);
    let obs = [90u8; OBS_LEN];
    let mut logits = Vec::new();
    for fill in [0.0, f32::NAN] {
        let mut ws = vec![fill; workspace_len_for(&PAPER, Precision::F32)];
        let mut agent = Agent::new(Weights::from_bytes(&file).unwrap(), &mut ws).unwrap();
        agent.begin_episode(&obs).unwrap();
        agent.decide(&obs).unwrap();
        logits.push(agent.logits().to_vec());
    }
    assert!(logits[0].iter().all(|v| v.is_finite()));
    assert_eq!(logits[0], logits[1]);
}
