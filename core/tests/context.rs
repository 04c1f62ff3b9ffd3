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

/// `cawm` with `context_encoder = "efficientnet-lite0"` (at 84 and at 224): `c_task` is the
/// layer norm of the adapter on the frozen backbone's pooled feature, the same backbone forward
/// as the standalone classifier (`agent::efficientnet`, checked against ImageNet classes in
/// `tests/efficientnet.rs`); f16 runs it too; q8 is refused by name; the metadata names it.
#[test]
fn cawm_with_efficientnet_lite0_infers_c_task_through_the_frozen_backbone_and_the_adapter() {
    use cawm_core::agent::efficientnet::{efficientnet_features, efficientnet_workspace_len};
    use cawm_core::model::{ContextEncoderKind, EfficientNetArch};
    use cawm_core::weights::{EfficientNetWeights, Unsupported};
    for side in [84, 224] {
        let kind = ContextEncoderKind::EfficientNetLite0 { side };
        let arch = ModelArch::new(Preset::Small, Variant::Cawm).with_context_encoder(kind);
        let entries = random_weights(&arch, 8);
        let meta = metadata(&arch, Precision::F32);
        assert_eq!(
            meta.get("context_encoder").map(String::as_str),
            Some(kind.name())
        );
        let file = write(&entries, &meta);
        let weights = Weights::from_bytes(&file).unwrap();
        assert_eq!(weights.arch(), &arch, "the metadata gives the encoder back");

        // The reference: the same backbone tensors as a classifier file (with any fc).
        let mut classifier: Vec<Entry> = entries
            .iter()
            .filter(|e| e.name.starts_with("context.encoder.") && !e.name.contains("adapter"))
            .map(|e| Entry {
                name: e.name.replace("context.encoder.", "efficientnet."),
                ..e.clone()
            })
            .collect();
        let net = EfficientNetArch::LITE0;
        for (name, shape) in [
            (
                "efficientnet.fc.w",
                vec![net.num_classes, net.head_channels],
            ),
            ("efficientnet.fc.b", vec![net.num_classes]),
        ] {
            let n = shape.iter().product();
            classifier.push(Entry {
                name: name.into(),
                dtype: "F32".into(),
                shape,
                values: vec![0.01; n],
            });
        }
        let mut cmeta = std::collections::BTreeMap::new();
        cmeta.insert("architecture".to_string(), "efficientnet-lite0".to_string());
        cmeta.insert("precision".to_string(), "f32".to_string());
        let cfile = write(&classifier, &cmeta);
        let cweights = EfficientNetWeights::from_bytes(&cfile).unwrap();
        let adapter = |suffix: &str| {
            entries
                .iter()
                .find(|e| e.name == format!("context.encoder.adapter.{suffix}"))
                .unwrap()
                .values
                .clone()
        };
        let (aw, ab) = (adapter("w"), adapter("b"));

        let mut ws = vec![0.0; workspace_len(&arch)];
        let mut agent = Agent::new(weights, &mut ws).unwrap();
        let mut ews = vec![0.0; efficientnet_workspace_len(side)];
        for o in glimpses(9, 2) {
            let mut feature = vec![0.0; net.feature_dim()];
            efficientnet_features(&cweights, &o, 84, side, &mut ews, &mut feature).unwrap();
            assert!(feature.iter().any(|&v| v != 0.0), "a live backbone");
            let p: Vec<f64> = (0..arch.context_dim)
                .map(|r| {
                    let row = &aw[r * feature.len()..(r + 1) * feature.len()];
                    ab[r] as f64
                        + row
                            .iter()
                            .zip(&feature)
                            .map(|(&w, &x)| w as f64 * x as f64)
                            .sum::<f64>()
                })
                .collect();
            let d = p.len() as f64;
            let mean = p.iter().sum::<f64>() / d;
            let var = p.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / d;
            let inv = 1.0 / (var + cawm_core::model::LAYER_NORM_EPS as f64).sqrt();
            let want: Vec<f32> = p.iter().map(|v| ((v - mean) * inv) as f32).collect();
            agent.begin_episode(&o).unwrap();
            let err = max_rel_err(agent.context(), &want);
            assert!(err < 1e-4, "side {side}: c_task off by {err}");
            agent.decide(&o).unwrap();
        }

        // f16 storage runs the same path (f32 accumulation): close to the f32 context.
        let f16_file = write(&as_f16(&entries), &metadata(&arch, Precision::F16));
        let mut ws16 = vec![0.0; workspace_len_for(&arch, Precision::F16)];
        let mut a16 = Agent::new(Weights::from_bytes(&f16_file).unwrap(), &mut ws16).unwrap();
        let o = glimpses(9, 1).remove(0);
        a16.begin_episode(&o).unwrap();
        let mut a32 = Agent::new(Weights::from_bytes(&file).unwrap(), &mut ws).unwrap();
        a32.begin_episode(&o).unwrap();
        let err = max_rel_err(a16.context(), a32.context());
        assert!(err < 0.1, "side {side}: f16 c_task off by {err}");

        // q8: refused, saying why.
        let q8 = write(&entries[..1], &metadata(&arch, Precision::Q8));
        assert_eq!(
            Weights::from_bytes(&q8).err(),
            Some(WeightsError::Unsupported(Unsupported::Q8Depthwise))
        );
    }
    // A file that names an unknown encoder, or names one for a variant without it, is refused.
    let arch = ModelArch::new(Preset::Small, Variant::Byol);
    let mut meta = metadata(&arch, Precision::F32);
    meta.insert("context_encoder".into(), "efficientnet-lite0".into());
    let file = write(&random_weights(&arch, 1), &meta);
    assert!(matches!(
        Weights::from_bytes(&file),
        Err(WeightsError::Metadata {
            key: "context_encoder",
            ..
        })
    ));
}
