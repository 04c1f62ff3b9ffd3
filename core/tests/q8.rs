//! q8 files: agreement with the float agent, bit-exact determinism, a golden vector that pins
//! the integer arithmetic, and errors (never panics) for malformed q8 tensors.
//!
//! The q8 fixtures are built by the export tool's quantizer (`export/src/quantize.rs`, which
//! depends on the core only), so these tests also check that the exporter and the core agree
//! on the format. The golden vector does not use it: its integer tensors are written by hand.

mod common;

use cawm_core::agent::{Agent, workspace_len, workspace_len_for};
use cawm_core::env::{Cell, OBS_LEN, Scene, foveate};
use cawm_core::model::{ModelArch, Preset, TensorName, Variant};
use cawm_core::rng::Rng;
use cawm_core::weights::q8::for_each_q8_tensor;
use cawm_core::weights::{DType, Precision, Weights, WeightsError};
use common::q8::{quantize, write_raw};
use common::*;
use quantize::QTensor;

const TINY: ModelArch = ModelArch::new(Preset::Tiny, Variant::Byol);
const SMALL: ModelArch = ModelArch::new(Preset::Small, Variant::Byol);

/// Glimpses of seeded random walks over a test scene: `episodes` of 25 cells.
fn walk_cells(seed: u64, episodes: usize) -> Vec<Vec<Cell>> {
    let mut rng = Rng::seed(seed);
    (0..episodes)
        .map(|_| {
            let mut cell = Cell::clipped(rng.below(33) as i32, rng.below(22) as i32);
            (0..25)
                .map(|_| {
                    let here = cell;
                    cell = Cell::clipped(
                        cell.col() as i32 + rng.below(9) as i32 - 4,
                        cell.row() as i32 + rng.below(9) as i32 - 4,
                    );
                    here
                })
                .collect()
        })
        .collect()
}

/// Calibration glimpses: walks over scenes other than the ones the tests decide on.
fn calibration(n_scenes: u64) -> Vec<u8> {
    let mut out = Vec::new();
    let mut obs = [0u8; OBS_LEN];
    for s in 0..n_scenes {
        let px = test_scene(100 + s);
        let scene = Scene::new(&px).unwrap();
        for cell in walk_cells(200 + s, 2).concat().into_iter().step_by(3) {
            foveate(&scene, cell, &mut obs);
            out.extend_from_slice(&obs);
        }
    }
    out
}

/// The q8 file of the fixture's random f32 weights, calibrated on [`calibration`].
fn q8_file(arch: &ModelArch, entries: &[Entry]) -> Vec<u8> {
    let q = quantize::quantize(
        arch,
        entries
            .iter()
            .map(|e| (e.name.as_str(), e.shape.as_slice(), e.values.as_slice())),
        &calibration(3),
    )
    .unwrap();
    write_raw(&q, arch)
}

/// Agreement of the q8 agent with the f32 one on the walks over `scenes`: `(teacher-forced,
/// free-running, decisions, max logit error under teacher forcing)`. Teacher-forced, the q8
/// agent embeds the f32 agent's previous action (the same history, so each decision is compared
/// alone); free-running, each follows its own actions, and one flipped near-tie changes the
/// next inputs too.
fn agreement(
    f32_file: &[u8],
    q8_file: &[u8],
    arch: &ModelArch,
    scenes: &[u64],
) -> (f64, f64, usize, f32) {
    let mut ws = [
        vec![0.0; workspace_len(arch)],
        vec![0.0; workspace_len(arch)],
        vec![0.0; workspace_len(arch)],
    ];
    let [w0, w1, w2] = &mut ws;
    let mut reference = Agent::new(Weights::from_bytes(f32_file).unwrap(), w0).unwrap();
    let mut forced = Agent::new(Weights::from_bytes(q8_file).unwrap(), w1).unwrap();
    let mut free = Agent::new(Weights::from_bytes(q8_file).unwrap(), w2).unwrap();
    let (mut same_forced, mut same_free, mut n, mut err) = (0, 0, 0, 0.0f32);
    let mut l8 = vec![0.0; 81];
    for &s in scenes {
        let px = test_scene(s);
        let scene = Scene::new(&px).unwrap();
        for episode in walk_cells(s, 3) {
            for a in [&mut reference, &mut forced, &mut free] {
                a.begin_episode_without_context().unwrap();
            }
            for cell in episode {
                let want = reference.step(&scene, cell).unwrap();
                let got = forced.step(&scene, cell).unwrap();
                forced.set_previous_action(want);
                same_forced += usize::from(got == want);
                same_free += usize::from(free.step(&scene, cell).unwrap() == want);
                assert_eq!(forced.logits_f32_into(&mut l8), 81);
                err = err.max(max_rel_err(&l8, reference.logits()));
                n += 1;
            }
        }
    }
    (
        same_forced as f64 / n as f64,
        same_free as f64 / n as f64,
        n,
        err,
    )
}

#[test]
fn q8_agrees_with_the_float_agent_on_97_percent_of_decisions() {
    for (arch, scenes) in [(TINY, &[1u64, 2, 3, 4, 5, 6][..]), (SMALL, &[1, 2, 3][..])] {
        let entries = random_weights(&arch, 31);
        let f32_file = write(&entries, &metadata(&arch, Precision::F32));
        let q8 = q8_file(&arch, &entries);
        assert_eq!(Weights::from_bytes(&q8).unwrap().precision(), Precision::Q8);
        let (forced, free, n, err) = agreement(&f32_file, &q8, &arch, scenes);
        eprintln!(
            "{}: q8 agreement {:.1}% teacher-forced, {:.1}% free-running, over {n} decisions; \
             max logit error {err:.4} of the logit scale; file {} vs {} bytes",
            arch.preset,
            forced * 100.0,
            free * 100.0,
            q8.len(),
            f32_file.len()
        );
        assert!(forced >= 0.97, "{}: {forced}", arch.preset);
        assert!(free >= 0.90, "{}: {free}", arch.preset);
    }
}

#[test]
fn q8_decisions_are_bit_exact_whatever_the_workspace_held() {
    let entries = random_weights(&TINY, 32);
    let file = q8_file(&TINY, &entries);
    let px = test_scene(7);
    let scene = Scene::new(&px).unwrap();
    // The exact q8 workspace, and a longer one full of garbage.
    let need = workspace_len_for(&TINY, Precision::Q8);
    assert!(need <= workspace_len(&TINY));
    let mut ws_a = vec![0.0; need];
    let mut ws_b = vec![f32::from_bits(0xdead_beef); workspace_len(&TINY) + 3];
    let mut a = Agent::new(Weights::from_bytes(&file).unwrap(), &mut ws_a).unwrap();
    let mut b = Agent::new(Weights::from_bytes(&file).unwrap(), &mut ws_b).unwrap();
    let mut obs = [0u8; OBS_LEN];
    let mut rng_a = Rng::seed(5);
    let mut rng_b = Rng::seed(5);
    for cell in walk_cells(9, 2)
        .concat()
        .into_iter()
        .chain([Cell::new(0, 0).unwrap(), Cell::new(32, 21).unwrap()])
    {
        foveate(&scene, cell, &mut obs);
        assert_eq!(a.decide(&obs).unwrap(), b.step(&scene, cell).unwrap());
        assert_eq!(a.logits_q8(), b.logits_q8());
        assert_eq!(a.state_q8(), b.state_q8());
        assert!(a.logits().is_empty() && a.state().0.is_empty());
        assert_eq!(
            a.decide_sampled(&obs, &mut rng_a).unwrap(),
            b.step_sampled(&scene, cell, &mut rng_b).unwrap()
        );
    }
    let too_short = &mut vec![0.0; need - 1][..];
    assert!(Agent::new(Weights::from_bytes(&file).unwrap(), too_short).is_err());
}

/// Hand-written integer tensors: every weight, bias and multiplier drawn from a seeded PRNG in
/// plausible ranges (no quantizer involved), so the golden logits pin the kernels alone.
fn golden_tensors(arch: &ModelArch) -> Vec<QTensor> {
    let mut rng = Rng::seed(2026);
    let mut out = Vec::new();
    // Fan-in of the last weight matrix seen (each requant row follows its layer's weights).
    let mut fan_in = 1usize;
    for_each_q8_tensor(arch, |s| {
        let n = s.num_elements();
        let name = s.name.as_str();
        if s.dtype == DType::I8 && s.rank > 1 {
            fan_in = n / s.dims[0];
        }
        // Shift giving outputs of about `target` from inputs of RMS `rms` (weights RMS 73).
        let shift_for = |rms: f64, target: f64| {
            30 + ((fan_in as f64).sqrt() * 73.0 * rms / target)
                .log2()
                .round() as i64
        };
        let sym = |rng: &mut Rng, m: u32| rng.below(2 * m + 1) as i64 - m as i64;
        let mut data = Vec::new();
        for i in 0..n {
            let v = match (s.dtype, name) {
                (DType::I8, _) => sym(&mut rng, 127),
                (DType::F32, _) | (DType::I64, _) => 0,
                (_, "encoder.norm.w") => 40 << 16,
                (_, "encoder.norm.b") => sym(&mut rng, 8 << 16),
                (_, "wm.lstm.b") => sym(&mut rng, 2048),
                (_, "wm.lstm.requant") => match i % 3 {
                    // x terms (inputs RMS ~ 60) and h terms (RMS ~ 8000) of order one (4096).
                    0 => (1 << 30) + sym(&mut rng, 1 << 20),
                    1 => (((1u64 << 30) as f64) * 60.0 / 8000.0) as i64 + sym(&mut rng, 1 << 16),
                    _ => shift_for(60.0, 4096.0),
                },
                (_, "encoder.conv0.requant") if i % 2 == 1 => shift_for(148.0, 100.0),
                (_, "encoder.fc.requant") if i % 2 == 1 => shift_for(60.0, 3000.0),
                (_, "policy.actor.requant") if i % 2 == 1 => shift_for(8000.0, 65536.0),
                (_, n) if n.ends_with(".requant") && i % 2 == 1 => shift_for(60.0, 100.0),
                (_, n) if n.ends_with(".requant") => (1 << 30) + sym(&mut rng, 1 << 28),
                _ => sym(&mut rng, 3000),
            };
            match s.dtype {
                DType::I8 => data.push(v as i8 as u8),
                DType::I32 => data.extend_from_slice(&(v as i32).to_le_bytes()),
                DType::I64 => data.extend_from_slice(&3000i64.to_le_bytes()),
                _ => data.extend_from_slice(&(1.0f32 / 40.0).to_le_bytes()),
            }
        }
        out.push(QTensor {
            name: name.to_string(),
            dtype: s.dtype,
            shape: s.shape().to_vec(),
            data,
        });
    });
    out
}

#[test]
fn golden_logits_pin_the_integer_arithmetic() {
    let file = write_raw(&golden_tensors(&TINY), &TINY);
    let mut ws = vec![0.0; workspace_len_for(&TINY, Precision::Q8)];
    let mut agent = Agent::new(Weights::from_bytes(&file).unwrap(), &mut ws).unwrap();
    let px = test_scene(3);
    let scene = Scene::new(&px).unwrap();
    let mut hash = 0xcbf2_9ce4_8422_2325u64;
    let mut actions = Vec::new();
    let mut first = Vec::new();
    for (t, cell) in walk_cells(4, 1).concat().into_iter().take(8).enumerate() {
        actions.push(agent.step(&scene, cell).unwrap().index());
        let l = agent.logits_q8().unwrap();
        if t == 0 {
            first = l.to_vec();
        }
        for &v in l.iter().chain(
            agent
                .state_q8()
                .unwrap()
                .0
                .iter()
                .map(|&h| h as i32)
                .collect::<Vec<_>>()
                .iter(),
        ) {
            hash = (hash ^ v as u32 as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }
    // A live network: the logits spread and the actions move.
    let spread = first.iter().max().unwrap() - first.iter().min().unwrap();
    eprintln!("golden: actions {actions:?} hash {hash:#018x} spread {spread}\nfirst {first:?}");
    assert!(spread > 1 << 14, "{spread}");
    // ... and an unsaturated LSTM: most of h is away from its bounds.
    let h = agent.state_q8().unwrap().0;
    assert!(
        h.iter().filter(|v| v.abs() < 30000).count() > h.len() / 2,
        "{h:?}"
    );
    assert_eq!(&first[..8], GOLDEN_FIRST_LOGITS);
    assert_eq!(actions, GOLDEN_ACTIONS);
    assert_eq!(hash, GOLDEN_HASH);
}

/// Logits 0..8 of the first golden decision (Q16).
const GOLDEN_FIRST_LOGITS: &[i32] = &[-4391, -8419, 63208, 29889, 62132, -8662, 4305, 42239];
/// The golden walk's actions.
const GOLDEN_ACTIONS: [usize; 8] = [73, 4, 44, 3, 3, 3, 3, 3];
/// FNV-1a over every logit and `h` of the 8 golden decisions.
const GOLDEN_HASH: u64 = 0x9557_4e84_a736_41fa;

#[allow(clippy::result_large_err)] // WeightsError is a ~200-byte Copy value by design.
fn edited(edit: impl FnOnce(&mut Vec<QTensor>)) -> Result<(), WeightsError> {
    let mut t = golden_tensors(&TINY);
    edit(&mut t);
    Weights::from_bytes(&write_raw(&t, &TINY)).map(|_| ())
}

fn find<'a>(t: &'a mut [QTensor], name: &str) -> &'a mut QTensor {
    t.iter_mut().find(|x| x.name == name).unwrap()
}

#[test]
fn malformed_q8_tensors_are_refused_by_name() {
    assert_eq!(edited(|_| ()), Ok(()));
    let n = TensorName::new;
    // A float weight where i8 belongs.
    let err = edited(|t| {
        let w = find(t, "encoder.conv0.w");
        w.dtype = DType::F32;
        w.data = w
            .data
            .iter()
            .flat_map(|&b| (b as i8 as f32).to_le_bytes())
            .collect();
    });
    assert_eq!(
        err,
        Err(WeightsError::Dtype {
            name: n("encoder.conv0.w"),
            found: DType::F32,
            expected: DType::I8
        })
    );
    // A missing multiplier table.
    assert_eq!(
        edited(|t| t.retain(|x| x.name != "encoder.fc.requant")),
        Err(WeightsError::MissingTensor {
            name: n("encoder.fc.requant")
        })
    );
    // A requant table of the wrong width.
    let err = edited(|t| {
        let r = find(t, "policy.actor.requant");
        r.shape = vec![81, 3];
        r.data.extend(std::iter::repeat_n(0, 81 * 4));
    })
    .unwrap_err();
    assert!(matches!(err, WeightsError::Shape { name, .. } if name == n("policy.actor.requant")));
    // Values outside their role's range.
    let cases: [(&str, usize, &[u8], usize); 5] = [
        ("encoder.conv1.requant", 4 * 3, &0i32.to_le_bytes(), 3),
        ("wm.lstm.requant", 4, &(-5i32).to_le_bytes(), 1),
        ("wm.lstm.w_hh", 17, &[0x80], 17),
        ("encoder.norm.eps", 0, &(-1i64).to_le_bytes(), 0),
        ("wm.lstm.x_scale", 0, &0.0f32.to_le_bytes(), 0),
    ];
    for (name, at, bytes, index) in cases {
        let err = edited(|t| find(t, name).data[at..at + bytes.len()].copy_from_slice(bytes));
        match err {
            Err(WeightsError::Q8Value {
                name: got,
                index: i,
                what,
            }) => {
                assert_eq!((got, i), (n(name), index), "{what}");
                eprintln!("{}", err.unwrap_err());
            }
            other => panic!("{name}: {other:?}"),
        }
    }
    // A training-only tensor is not part of a q8 file.
    let err = edited(|t| {
        t.push(QTensor {
            name: "policy.critic.b".into(),
            dtype: DType::F32,
            shape: vec![1],
            data: vec![0; 4],
        })
    });
    assert_eq!(
        err,
        Err(WeightsError::UnexpectedTensor {
            name: n("policy.critic.b")
        })
    );
    // A paper q8 file without its tensors: the first of its ResNet-18 list is named.
    let paper = ModelArch::new(Preset::Paper, Variant::Byol);
    assert_eq!(
        Weights::from_bytes(&write_raw(&[], &paper)).map(|_| ()),
        Err(WeightsError::MissingTensor {
            name: n("encoder.stem.w")
        })
    );
    // Truncated and cut files fail cleanly at every length.
    let file = write_raw(&golden_tensors(&TINY), &TINY);
    for cut in (0..file.len()).step_by(997) {
        assert!(Weights::from_bytes(&file[..cut]).is_err());
    }
}

#[test]
fn q8_context_variant_quantizes_the_given_context() {
    let arch = ModelArch::new(Preset::Tiny, Variant::Oracle);
    let entries = random_weights(&arch, 40);
    let file = q8_file(&arch, &entries);
    let mut ws = vec![0.0; workspace_len_for(&arch, Precision::Q8)];
    let mut agent = Agent::new(Weights::from_bytes(&file).unwrap(), &mut ws).unwrap();
    let obs = [100u8; OBS_LEN];
    assert!(agent.decide(&obs).is_err());
    // A context in the range q8 was calibrated for (the oracle's table is: row 5's values).
    let table = &entries
        .iter()
        .find(|e| e.name == "context.oracle.w")
        .unwrap();
    let context = table.values[5 * 32..6 * 32].to_vec();
    agent.begin_episode_with_context(&context).unwrap();
    let a = agent.decide(&obs).unwrap();
    let f32_file = write(&entries, &metadata(&arch, Precision::F32));
    let mut ws32 = vec![0.0; workspace_len(&arch)];
    let mut reference = Agent::new(Weights::from_bytes(&f32_file).unwrap(), &mut ws32).unwrap();
    reference.begin_episode_with_context(&context).unwrap();
    assert_eq!(reference.decide(&obs).unwrap(), a);
    let mut q = [0.0f32; 81];
    agent.logits_f32_into(&mut q);
    let err = max_rel_err(&q, reference.logits());
    assert!(err < 0.01, "q8 logits off by {err}");
    // The same through the task's own start.
    agent.begin_episode_for_task(5).unwrap();
    assert_eq!(agent.decide(&obs).unwrap(), a);
}
