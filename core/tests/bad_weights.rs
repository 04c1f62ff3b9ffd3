//! Every kind of bad weight file gets its own error, naming what was expected; none panics.

mod common;

use cawm_core::model::{ModelArch, Preset, TensorName, Variant};
use cawm_core::rng::Rng;
use cawm_core::weights::{DType, JsonErrorKind, Precision, Shape, Weights, WeightsError};
use common::*;

const TINY: ModelArch = ModelArch::new(Preset::Tiny, Variant::Byol);

fn good() -> Vec<u8> {
    valid_file(&TINY, Precision::F32, 1)
}

#[allow(clippy::result_large_err)] // WeightsError is a ~200-byte Copy value by design.
fn load(file: &[u8]) -> Result<(), WeightsError> {
    Weights::from_bytes(file).map(|_| ())
}

fn name(s: &str) -> TensorName {
    TensorName::new(s)
}

fn edit_entries(edit: impl FnOnce(&mut Vec<Entry>)) -> Vec<u8> {
    let mut entries = random_weights(&TINY, 1);
    edit(&mut entries);
    write(&entries, &metadata(&TINY, Precision::F32))
}

#[test]
fn the_fixture_file_is_valid() {
    let file = good();
    let w = Weights::from_bytes(&file).unwrap();
    assert_eq!(w.precision(), Precision::F32);
    assert_eq!(w.metadata("preset"), Some("tiny"));
    assert!(Weights::from_bytes_for(&file, &TINY).is_ok());
}

#[test]
fn truncated_files_are_refused() {
    let file = good();
    assert_eq!(
        load(&file[..5]),
        Err(WeightsError::Truncated { file_len: 5 })
    );
    let n = header_text(&file).len();
    assert!(matches!(
        load(&file[..8 + n - 1]),
        Err(WeightsError::HeaderLength { .. })
    ));
    // Cut inside the data: the last tensor runs past the end.
    let err = load(&file[..file.len() - 1]).unwrap_err();
    assert!(
        matches!(err, WeightsError::OutOfBounds { name: n, .. } if n.as_str() == "wm.predictor.fc1.b"),
        "{err}"
    );
}

#[test]
fn a_header_length_past_the_end_is_refused() {
    let mut file = good();
    for len in [u64::MAX, 1 << 40, file.len() as u64] {
        file[..8].copy_from_slice(&len.to_le_bytes());
        assert!(
            matches!(load(&file), Err(WeightsError::HeaderLength { header_len, .. }) if header_len == len)
        );
    }
}

#[test]
fn garbled_headers_are_refused_with_the_offset() {
    let file = good();
    let garbled = with_header(&file, |h| h.replacen("\"dtype\"", "\"dtype\"#", 1));
    match load(&garbled) {
        Err(WeightsError::Json(e)) => assert_eq!(e.kind, JsonErrorKind::Expected(b':')),
        other => panic!("{other:?}"),
    }
    let mut not_utf8 = file.clone();
    not_utf8[20] = 0xff;
    assert_eq!(
        load(&not_utf8),
        Err(WeightsError::HeaderUtf8 { offset: 12 })
    );
    let float = with_header(&file, |h| h.replacen("[8,", "[8.0,", 1));
    assert!(
        matches!(load(&float), Err(WeightsError::Json(e)) if e.kind == JsonErrorKind::InvalidNumber)
    );
    // Every prefix of the header and random byte damage: errors, never a panic.
    let n = header_text(&file).len();
    for cut in 0..header_text(&file).trim_end().len() {
        let f = with_header(&file, |h| h[..cut].to_string());
        assert!(load(&f).is_err());
    }
    let mut rng = Rng::seed(2);
    for _ in 0..3000 {
        let mut f = file.clone();
        for _ in 0..1 + rng.below(4) {
            let at = rng.below((8 + n) as u32) as usize;
            f[at] = rng.below(256) as u8;
        }
        let _ = load(&f);
    }
}

#[test]
fn oversized_and_overflowing_offsets_are_refused() {
    let file = good();
    let first = "\"data_offsets\":[0,6144]";
    assert!(header_text(&file).contains(first), "{}", header_text(&file));
    let big = with_header(&file, |h| {
        h.replacen(first, "\"data_offsets\":[18446744073709551615,6144]", 1)
    });
    assert!(matches!(load(&big), Err(WeightsError::DataLength { .. })));
    let past = with_header(&file, |h| {
        h.replacen(
            first,
            "\"data_offsets\":[18446744073709545472,18446744073709551616]",
            1,
        )
    });
    assert!(
        matches!(load(&past), Err(WeightsError::Json(e)) if e.kind == JsonErrorKind::NumberOverflow)
    );
    let far = with_header(&file, |h| {
        h.replacen(first, "\"data_offsets\":[4294967296,4294973440]", 1)
    });
    assert!(matches!(
        load(&far),
        Err(WeightsError::OutOfBounds {
            start: 4294967296,
            ..
        })
    ));
    // Two tensors on the same bytes.
    let overlap = with_header(&file, |h| h.replacen("[6144,6176]", "[0,32]", 1));
    assert_eq!(
        load(&overlap),
        Err(WeightsError::Overlap {
            name: name("encoder.conv0.b"),
            other: name("encoder.conv0.w")
        })
    );
    let huge_shape = with_header(&file, |h| {
        h.replacen("[8,3,8,8]", "[4294967296,4294967296,4294967296,8]", 1)
    });
    assert!(matches!(load(&huge_shape), Err(WeightsError::Shape { .. })));
}

#[test]
fn wrong_dtype_shape_and_missing_or_extra_tensors_are_refused() {
    let f = edit_entries(|e| e[2].dtype = "F64".into());
    assert_eq!(
        load(&f),
        Err(WeightsError::Dtype {
            name: name("encoder.conv1.w"),
            found: DType::F64,
            expected: DType::F32
        })
    );
    let f = edit_entries(|e| e[0].dtype = "I4".into());
    assert!(matches!(
        load(&f),
        Err(WeightsError::Dtype {
            found: DType::Other,
            ..
        })
    ));
    // An f16 tensor in an f32 file.
    let f = edit_entries(|e| e[4].dtype = "F16".into());
    assert!(matches!(
        load(&f),
        Err(WeightsError::Dtype {
            found: DType::F16,
            ..
        })
    ));

    let f = edit_entries(|e| {
        let lstm = e.iter_mut().find(|e| e.name == "wm.lstm.w_ih").unwrap();
        lstm.shape = vec![128, 49];
        lstm.values.extend(std::iter::repeat_n(0.0, 128));
    });
    let err = load(&f).unwrap_err();
    assert_eq!(
        err,
        WeightsError::Shape {
            name: name("wm.lstm.w_ih"),
            found: Shape::new(&[128, 49]),
            expected: Shape::new(&[128, 48])
        }
    );
    assert_eq!(
        err.to_string(),
        "tensor wm.lstm.w_ih: shape [128, 49], expected [128, 48]"
    );

    let f = edit_entries(|e| e.retain(|e| e.name != "policy.actor.b"));
    assert_eq!(
        load(&f),
        Err(WeightsError::MissingTensor {
            name: name("policy.actor.b")
        })
    );
    let f = edit_entries(|e| {
        let mut extra = e[1].clone();
        extra.name = "encoder.conv9.b".into();
        e.push(extra);
    });
    assert_eq!(
        load(&f),
        Err(WeightsError::UnexpectedTensor {
            name: name("encoder.conv9.b")
        })
    );
    let f = edit_entries(|e| {
        let dup = e[1].clone();
        e.push(dup);
    });
    assert_eq!(
        load(&f),
        Err(WeightsError::DuplicateTensor {
            name: name("encoder.conv0.b")
        })
    );
    // A long unknown name is cut into the error's buffer, not a panic.
    let f = edit_entries(|e| e[0].name = "x".repeat(300));
    assert!(
        matches!(load(&f), Err(WeightsError::UnexpectedTensor { name }) if name.as_str().len() == 48)
    );
}

#[test]
fn metadata_mismatches_are_refused() {
    let entries = random_weights(&TINY, 1);
    let with_meta = |edit: &dyn Fn(&mut std::collections::BTreeMap<String, String>)| {
        let mut m = metadata(&TINY, Precision::F32);
        edit(&mut m);
        write(&entries, &m)
    };
    let err = load(&with_meta(&|m| {
        m.insert("format_version".into(), "2".into());
    }))
    .unwrap_err();
    assert_eq!(
        err.to_string(),
        "metadata format_version: \"2\", expected \"1\""
    );
    let err = load(&with_meta(&|m| {
        m.insert("preset".into(), "huge".into());
    }))
    .unwrap_err();
    assert!(
        matches!(err, WeightsError::Metadata { key: "preset", .. }),
        "{err}"
    );
    let err = load(&with_meta(&|m| {
        m.insert("precision".into(), "f16".into());
    }))
    .unwrap_err();
    assert!(
        matches!(
            err,
            WeightsError::Dtype {
                expected: DType::F16,
                ..
            }
        ),
        "{err}"
    );
    let err = load(&with_meta(&|m| {
        m.insert("precision".into(), "q8".into());
    }))
    .unwrap_err();
    // An f32 file labelled q8: its first tensor is not the q8 format's i8 weights.
    assert_eq!(
        err,
        WeightsError::Dtype {
            name: name("encoder.conv0.w"),
            found: DType::F32,
            expected: DType::I8
        }
    );
    let err = load(&with_meta(&|m| {
        m.insert("precision".into(), "bf16".into());
    }))
    .unwrap_err();
    assert!(matches!(
        err,
        WeightsError::Metadata {
            key: "precision",
            ..
        }
    ));
    let err = load(&with_meta(&|m| {
        m.insert("hidden".into(), "64".into());
    }))
    .unwrap_err();
    assert_eq!(err.to_string(), "metadata hidden: \"64\", expected \"32\"");
    let err = load(&with_meta(&|m| {
        m.remove("variant");
    }))
    .unwrap_err();
    assert_eq!(err, WeightsError::MissingMetadata { key: "variant" });
    assert!(matches!(
        load(&with_meta(&|m| m.clear())),
        Err(WeightsError::MissingMetadata { .. })
    ));
    // Extra keys are fine.
    assert!(
        load(&with_meta(&|m| {
            m.insert("run".into(), "seed 3".into());
        }))
        .is_ok()
    );
    // A file of another variant, loaded as byol.
    let oracle = ModelArch::new(Preset::Tiny, Variant::Oracle);
    let f = valid_file(&oracle, Precision::F32, 1);
    assert!(matches!(
        Weights::from_bytes_for(&f, &TINY),
        Err(WeightsError::Metadata { key: "variant", .. })
    ));
}

#[test]
fn nan_and_infinite_weights_are_refused() {
    for (bad, precision) in [
        (f32::NAN, Precision::F32),
        (f32::INFINITY, Precision::F32),
        (f32::NAN, Precision::F16),
        (1e6, Precision::F16),
    ] {
        let mut entries = random_weights(&TINY, 1);
        let embed = entries
            .iter_mut()
            .find(|e| e.name == "wm.action_embed.w")
            .expect("the embedding table");
        embed.values[17] = bad;
        if precision == Precision::F16 {
            entries = as_f16(&entries);
        }
        let f = write(&entries, &metadata(&TINY, precision));
        assert_eq!(
            load(&f),
            Err(WeightsError::NonFinite {
                name: name("wm.action_embed.w"),
                index: 17
            }),
            "{bad} {precision}"
        );
    }
}
