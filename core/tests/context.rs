//! The variants with a context: `cawm` infers `c_task` from the first glimpse (checked against
//! the textbook forward pass of the docs), `oracle` reads its task's row, `noise` draws from
//! the caller's seeded generator; q8 does all three without float on the decision path; a
//! file whose `context.*` tensors are missing or of the wrong shape is refused by name.

mod common;

use cawm_core::agent::{Agent, AgentError, workspace_len, workspace_len_for};
use cawm_core::env::{Cell, OBS_LEN, Observation, Scene, foveate};
use cawm_core::model::{ModelArch, ORACLE_TABLE_ROWS, Preset, TensorName, Variant};
use cawm_core::rng::Rng;
use cawm_core::weights::{Precision, Weights, WeightsError};
use common::*;

fn arch(variant: Variant) -> ModelArch {
    ModelArch::new(Preset::Tiny, variant)
}

/// Glimpses at a few cells of test scene `seed`.
fn glimpses(seed: u64, n: usize) -> Vec<[u8; OBS_LEN]> {
    let px = test_scene(seed);
    let scene = Scene::new(&px).unwrap();
    let mut rng = Rng::seed(seed);
    (0..n)
        .map(|_| {
            let mut o = [0u8; OBS_LEN];
            let cell = Cell::clipped(rng.below(33) as i32, rng.below(22) as i32);
            foveate(&scene, cell, &mut o);
            o
        })
        .collect()
}

#[test]
fn cawm_infers_c_task_from_the_first_glimpse_as_the_docs_say() {
    for (preset, precision) in [
        (Preset::Tiny, Precision::F32),
        (Preset::Tiny, Precision::F16),
        (Preset::Small, Precision::F32),
    ] {
        let arch = ModelArch::new(preset, Variant::Cawm);
        let entries = random_weights(&arch, 21);
        let (file, reference_entries) = match precision {
            Precision::F16 => (
                write(&as_f16(&entries), &metadata(&arch, precision)),
                rounded_to_f16(&entries),
            ),
            _ => (
                write(&entries, &metadata(&arch, precision)),
                entries.clone(),
            ),
        };
        let mut ws = vec![0.0; workspace_len_for(&arch, precision)];
        let mut agent = Agent::new(Weights::from_bytes(&file).unwrap(), &mut ws).unwrap();
        let obs = [0u8; OBS_LEN];
        assert_eq!(agent.decide(&obs), Err(AgentError::ContextMissing));
        for o in glimpses(5, 3) {
            let o: &Observation = &o;
            let mut reference = Reference::new(arch, &reference_entries);
            let want = reference.context(o);
            agent.begin_episode(o).unwrap();
            let got = agent.context();
            assert_eq!(got.len(), arch.context_dim);
            let err = max_rel_err(got, &want);
            assert!(err < 1e-4, "{preset} {precision}: c_task off by {err}");
            agent.decide(o).unwrap();
            let logits = reference.step(o, &want);
            let err = max_rel_err(agent.logits(), &logits);
            assert!(err < 1e-4, "{preset} {precision}: logits off by {err}");
        }
    }
}

#[test]
fn each_variant_refuses_the_episode_starts_of_the_others() {
    let obs = [7u8; OBS_LEN];
    let mut rng = Rng::seed(1);
    for variant in Variant::ALL {
        let arch = arch(variant);
        let file = valid_file(&arch, Precision::F32, 3);
        let mut ws = vec![0.0; workspace_len(&arch)];
        let mut a = Agent::new(Weights::from_bytes(&file).unwrap(), &mut ws).unwrap();
        let refused = Err(AgentError::EpisodeStart { variant });
        let starts = [
            (
                a.begin_episode(&obs),
                matches!(variant, Variant::Byol | Variant::Cawm),
            ),
            (a.begin_episode_without_context(), variant == Variant::Byol),
            (a.begin_episode_for_task(2), variant == Variant::Oracle),
            (
                a.begin_episode_with_noise(&mut rng),
                variant == Variant::Noise,
            ),
        ];
        for (i, (got, ok)) in starts.into_iter().enumerate() {
            assert_eq!(
                got,
                if ok { Ok(()) } else { refused },
                "{variant} start {i}"
            );
        }
        // The message names the start the variant needs.
        let msg = AgentError::EpisodeStart { variant }.to_string();
        assert!(msg.contains("begin_episode"), "{msg}");
    }
}

#[test]
fn oracle_reads_its_task_row_and_refuses_a_task_past_the_table() {
    let arch = arch(Variant::Oracle);
    let entries = random_weights(&arch, 4);
    let file = write(&entries, &metadata(&arch, Precision::F32));
    let table = &entries
        .iter()
        .find(|e| e.name == "context.oracle.w")
        .unwrap()
        .values;
    let d = arch.context_dim;
    assert_eq!(table.len(), ORACLE_TABLE_ROWS * d);
    let mut ws = vec![0.0; workspace_len(&arch)];
    let mut a = Agent::new(Weights::from_bytes(&file).unwrap(), &mut ws).unwrap();
    let obs = [50u8; OBS_LEN];
    a.begin_episode_for_task(7).unwrap();
    assert_eq!(a.context(), &table[7 * d..8 * d]);
    a.decide(&obs).unwrap();
    let by_task = a.logits().to_vec();
    a.begin_episode_with_context(&table[7 * d..8 * d]).unwrap();
    a.decide(&obs).unwrap();
    assert_eq!(a.logits(), &by_task[..]);
    assert_eq!(
        a.begin_episode_for_task(ORACLE_TABLE_ROWS as u16),
        Err(AgentError::TaskOutOfRange {
            task: ORACLE_TABLE_ROWS as u16,
            rows: ORACLE_TABLE_ROWS
        })
    );
}

#[test]
fn noise_is_drawn_from_the_callers_generator() {
    let arch = arch(Variant::Noise);
    let file = valid_file(&arch, Precision::F32, 5);
    let mut ws = vec![0.0; workspace_len(&arch)];
    let mut a = Agent::new(Weights::from_bytes(&file).unwrap(), &mut ws).unwrap();
    let mut rng = Rng::seed(9);
    a.begin_episode_with_noise(&mut rng).unwrap();
    let first = a.context().to_vec();
    let mut expected = Rng::seed(9);
    let draws: Vec<f32> = (0..arch.context_dim).map(|_| expected.gaussian()).collect();
    assert_eq!(first, draws, "context_dim draws of Rng::gaussian, in order");
    a.begin_episode_with_noise(&mut rng).unwrap();
    assert_ne!(a.context(), &first[..], "fresh noise each episode");
    assert_eq!(rng, {
        let mut r = Rng::seed(9);
        (0..2 * arch.context_dim).for_each(|_| {
            r.gaussian();
        });
        r
    });
}

/// Teacher-forced agreement of the q8 agent with the f32 one over a few short episodes, and
/// the q8 logits of all steps.
fn q8_against_f32(arch: &ModelArch, seed: u64) -> (f64, Vec<i32>) {
    let entries = random_weights(arch, seed);
    let f32_file = write(&entries, &metadata(arch, Precision::F32));
    let q8 = q8::q8_file(arch, seed);
    let mut ws32 = vec![0.0; workspace_len(arch)];
    let mut ws8 = vec![1e30; workspace_len_for(arch, Precision::Q8)];
    let mut f = Agent::new(Weights::from_bytes(&f32_file).unwrap(), &mut ws32).unwrap();
    let mut q = Agent::new(Weights::from_bytes(&q8).unwrap(), &mut ws8).unwrap();
    let (mut same, mut total, mut logits) = (0, 0, Vec::new());
    for (e, chunk) in glimpses(100 + seed, 200).chunks(5).enumerate() {
        let (mut rf, mut rq) = (Rng::seed(e as u64), Rng::seed(e as u64));
        let task = e as u16;
        match arch.variant {
            Variant::Oracle => f
                .begin_episode_for_task(task)
                .and(q.begin_episode_for_task(task)),
            Variant::Noise => f
                .begin_episode_with_noise(&mut rf)
                .and(q.begin_episode_with_noise(&mut rq)),
            _ => f.begin_episode(&chunk[0]).and(q.begin_episode(&chunk[0])),
        }
        .unwrap();
        // The integer c_task is the float one to within a few steps of s_x (or saturated).
        let s_x = q
            .weights()
            .tensor("wm.lstm.x_scale")
            .unwrap()
            .get(0)
            .unwrap();
        for (&cq, &cf) in q.context_q8().unwrap().iter().zip(f.context()) {
            let steps = (cq as f32 - (cf / s_x).clamp(-127.0, 127.0)).abs();
            assert!(
                steps <= 4.0,
                "{}: c_task {cq} vs {}",
                arch.variant,
                cf / s_x
            );
        }
        for o in chunk {
            let af = f.decide(o).unwrap();
            let aq = q.decide(o).unwrap();
            same += (af == aq) as usize;
            total += 1;
            q.set_previous_action(af);
            logits.extend_from_slice(q.logits_q8().unwrap());
        }
    }
    (same as f64 / total as f64, logits)
}

#[test]
fn q8_runs_every_context_variant_close_to_f32_and_bit_exactly() {
    for variant in Variant::ALL {
        let arch = arch(variant);
        let (agreement, logits) = q8_against_f32(&arch, 30);
        assert!(agreement >= 0.9, "{variant}: q8 agrees on {agreement}");
        let (_, again) = q8_against_f32(&arch, 30);
        assert_eq!(logits, again, "{variant}: q8 bits run to run");
    }
}

#[test]
fn missing_or_misshapen_context_tensors_are_refused_by_name() {
    for (variant, name) in [
        (Variant::Cawm, "context.encoder.conv1.b"),
        (Variant::Oracle, "context.oracle.w"),
    ] {
        let arch = arch(variant);
        let meta = metadata(&arch, Precision::F32);
        let mut entries = random_weights(&arch, 6);
        let i = entries.iter().position(|e| e.name == name).unwrap();
        let mut wrong = entries.clone();
        wrong[i].shape[0] -= 1;
        let n = wrong[i].shape.iter().product();
        wrong[i].values.truncate(n);
        match Weights::from_bytes(&write(&wrong, &meta)) {
            Err(WeightsError::Shape { name: got, .. }) => assert_eq!(got.as_str(), name),
            other => panic!("{variant}: {other:?}"),
        }
        let err = Weights::from_bytes(&write(&wrong, &meta)).unwrap_err();
        assert!(err.to_string().contains(name), "{err}");
        entries.remove(i);
        assert_eq!(
            Weights::from_bytes(&write(&entries, &meta)).map(|_| ()),
            Err(WeightsError::MissingTensor {
                name: TensorName::new(name)
            })
        );
    }
    // A byol file with a context tensor, and a q8 cawm file without its norm.
    let byol = arch(Variant::Byol);
    let mut entries = random_weights(&byol, 7);
    entries.push(Entry {
        name: "context.encoder.conv0.w".into(),
        dtype: "F32".into(),
        shape: vec![8, 3, 8, 8],
        values: vec![0.0; 8 * 3 * 64],
    });
    assert!(matches!(
        Weights::from_bytes(&write(&entries, &metadata(&byol, Precision::F32))),
        Err(WeightsError::UnexpectedTensor { name }) if name.as_str() == "context.encoder.conv0.w"
    ));
    let cawm = arch(Variant::Cawm);
    let entries = random_weights(&cawm, 8);
    let mut q = q8::quantize::quantize(
        &cawm,
        entries
            .iter()
            .map(|e| (e.name.as_str(), e.shape.as_slice(), e.values.as_slice())),
        &q8::calibration_glimpses(3, 8),
    )
    .unwrap();
    q.retain(|t| t.name != "context.norm.eps");
    assert_eq!(
        Weights::from_bytes(&q8::write_raw(&q, &cawm)).map(|_| ()),
        Err(WeightsError::MissingTensor {
            name: TensorName::new("context.norm.eps")
        })
    );
}
