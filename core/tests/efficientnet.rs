//! The EfficientNet-Lite0 port classifies like the original: the converted ImageNet checkpoint
//! (`scripts/convert-efficientnet.py`), BatchNorm folded here, run through the core's f32 and
//! f16 forward passes on a centre square crop of our scenes resized to 224 x 224.
//!
//! The crop: the scene's centre `min(w, h)` square (800 x 800 of 1200 x 800), resized with the
//! `image` crate's `FilterType::Triangle` (bilinear, its support widened by the 800/224 scale,
//! i.e. antialiased, as Pillow's `BILINEAR` resize that the converter's numpy check uses).
//!
//! Where the converted file is absent the tests say SKIPPED loudly, and fail under CI (which
//! runs the converter first, `.ci/run`).

mod common;

use cawm_core::agent::efficientnet::{
    efficientnet_features, efficientnet_logits, efficientnet_workspace_len,
};
use cawm_core::model::efficientnet::{BN_EPS, IMAGENET_SIDE};
use cawm_core::model::{EfficientNetArch, TensorName};
use cawm_core::weights::efficientnet::{CLASSIFIER_PREFIX, KEY_ARCHITECTURE, LITE0_NAME};
use cawm_core::weights::header::Header;
use cawm_core::weights::{DType, EfficientNetWeights, WeightsError};
use common::{Entry, argmax, as_f16, write};
use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;

/// The converted checkpoint: `$CAWM_EFFICIENTNET`, else `assets/pretrained/`.
fn converted() -> Option<Vec<u8>> {
    let path = std::env::var_os("CAWM_EFFICIENTNET")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../assets/pretrained/efficientnet-lite0.safetensors")
        });
    match std::fs::read(&path) {
        Ok(bytes) => Some(bytes),
        Err(e) => {
            let msg = format!(
                "{}: {e}; run `python3 scripts/convert-efficientnet.py` to write it",
                path.display()
            );
            if std::env::var_os("CI").is_some() {
                panic!("{msg}");
            }
            eprintln!("\n*** SKIPPED EfficientNet port test: {msg} ***\n");
            None
        }
    }
}

/// The f32 tensors of a safetensors file by name (read with the core's own header parser).
fn tensors(file: &[u8]) -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let header = Header::parse(file).expect("the converted file parses");
    header
        .entries()
        .map(|t| {
            assert_eq!(t.dtype, DType::F32, "{}", t.name);
            let bytes = &header.data()[t.start as usize..t.end as usize];
            let values = bytes
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect();
            let shape = t.shape.dims().iter().map(|&d| d as usize).collect();
            (t.name.to_string(), (shape, values))
        })
        .collect()
}

/// The classifier file's entries (`efficientnet.*`, BatchNorm folded in f64 and rounded once:
/// `s = gamma / sqrt(var + eps)`, `w' = s w`, `b' = beta - s mean`, as `cawm-export`'s
/// `fold::fold_batch_norm` for a convolution without bias).
fn folded(source: &HashMap<String, (Vec<usize>, Vec<f32>)>) -> Vec<Entry> {
    let get = |name: TensorName| &source[name.as_str()];
    let arch = EfficientNetArch::LITE0;
    let mut out = Vec::new();
    arch.for_each_conv(TensorName::new(CLASSIFIER_PREFIX), |c| {
        let (shape, w) = get(c.source.join("weight"));
        assert_eq!(shape[..], c.dims[..], "{}", c.source);
        let bn = |part: &str| &get(c.source_bn.join(part)).1;
        let (gamma, beta, mean, var) = (
            bn("weight"),
            bn("bias"),
            bn("running_mean"),
            bn("running_var"),
        );
        let per = w.len() / gamma.len();
        let mut fw = Vec::with_capacity(w.len());
        let mut fb = Vec::with_capacity(gamma.len());
        for o in 0..gamma.len() {
            let s = gamma[o] as f64 / (var[o] as f64 + BN_EPS).sqrt();
            fw.extend(
                w[o * per..(o + 1) * per]
                    .iter()
                    .map(|&v| (v as f64 * s) as f32),
            );
            fb.push((beta[o] as f64 - s * mean[o] as f64) as f32);
        }
        let entry = |suffix: &str, shape: Vec<usize>, values| Entry {
            name: c.name.join(suffix).as_str().to_string(),
            dtype: "F32".into(),
            shape,
            values,
        };
        out.push(entry("w", c.dims.to_vec(), fw));
        out.push(entry("b", vec![c.dims[0]], fb));
    });
    for (part, src) in [("w", "_fc.weight"), ("b", "_fc.bias")] {
        let (shape, values) = source[src].clone();
        out.push(Entry {
            name: format!("{CLASSIFIER_PREFIX}.fc.{part}"),
            dtype: "F32".into(),
            shape,
            values,
        });
    }
    out
}

fn classifier_file(entries: &[Entry], precision: &str) -> Vec<u8> {
    let meta = BTreeMap::from([
        (KEY_ARCHITECTURE.to_string(), LITE0_NAME.to_string()),
        ("precision".to_string(), precision.to_string()),
    ]);
    write(entries, &meta)
}

/// The scene's centre square resized to 224 x 224, RGB bytes (see the module docs).
fn centre_crop(scene: &str) -> Vec<u8> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../assets/scenes")
        .join(format!("{scene}.jpg"));
    let img = image::open(&path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_rgb8();
    let (w, h) = img.dimensions();
    let s = w.min(h);
    let crop = image::imageops::crop_imm(&img, (w - s) / 2, (h - s) / 2, s, s).to_image();
    let side = IMAGENET_SIDE as u32;
    image::imageops::resize(&crop, side, side, image::imageops::FilterType::Triangle).into_raw()
}

fn softmax(logits: &[f32]) -> Vec<f64> {
    let m = logits.iter().cloned().fold(f32::MIN, f32::max) as f64;
    let e: Vec<f64> = logits.iter().map(|&v| (v as f64 - m).exp()).collect();
    let sum: f64 = e.iter().sum();
    e.iter().map(|v| v / sum).collect()
}

#[test]
fn the_converted_checkpoint_holds_exactly_the_source_tensors_of_the_architecture() {
    let Some(file) = converted() else { return };
    let source = tensors(&file);
    let mut n = 0;
    EfficientNetArch::LITE0.for_each_source_tensor(|t| {
        let (shape, _) = source
            .get(t.name.as_str())
            .unwrap_or_else(|| panic!("{} missing", t.name));
        assert_eq!(shape[..], *t.shape(), "{}", t.name);
        n += 1;
    });
    assert_eq!((n, source.len()), (247, 247));
    let header = Header::parse(&file).unwrap();
    assert_eq!(header.metadata("license"), Some("Apache-2.0"));
}

#[test]
fn the_port_classifies_the_scenes_as_the_original_in_f32_and_f16() {
    let Some(file) = converted() else { return };
    let entries = folded(&tensors(&file));
    let f32_file = classifier_file(&entries, "f32");
    let f16_file = classifier_file(&as_f16(&entries), "f16");
    let w32 = EfficientNetWeights::from_bytes(&f32_file).expect("the f32 classifier loads");
    let w16 = EfficientNetWeights::from_bytes(&f16_file).expect("the f16 classifier loads");
    let mut ws = vec![0.0f32; efficientnet_workspace_len(IMAGENET_SIDE)];
    let mut pooled = vec![0.0f32; 1280];
    let mut logits = vec![0.0f32; 1000];
    // scene -> ImageNet class: 309 bee, 696 paintbrush (the reference: p 0.98, 1.00),
    // 839 suspension bridge, 219 cocker spaniel.
    for (scene, class) in [
        ("scene_09", 309),
        ("scene_15", 696),
        ("scene_17", 839),
        ("scene_11", 219),
    ] {
        let img = centre_crop(scene);
        let mut top = [0usize; 2];
        for (k, w) in [&w32, &w16].into_iter().enumerate() {
            efficientnet_features(w, &img, IMAGENET_SIDE, IMAGENET_SIDE, &mut ws, &mut pooled)
                .unwrap();
            efficientnet_logits(w, &pooled, &mut logits).unwrap();
            let p = softmax(&logits);
            top[k] = argmax(&logits);
            println!(
                "{scene} {}: class {} p {:.4} (class {class} p {:.4})",
                ["f32", "f16"][k],
                top[k],
                p[top[k]],
                p[class]
            );
        }
        assert_eq!(top[0], class, "{scene}: f32 argmax");
        assert_eq!(top[1], top[0], "{scene}: f16 argmax differs from f32");
    }
}

#[test]
fn the_glimpse_runs_at_84_and_upsampled_to_224() {
    let Some(file) = converted() else { return };
    let entries = folded(&tensors(&file));
    let f32_file = classifier_file(&entries, "f32");
    let w = EfficientNetWeights::from_bytes(&f32_file).unwrap();
    // A glimpse: the 224 crop of scene_09 shrunk to 84 (the bee fills it).
    let crop = image::RgbImage::from_raw(224, 224, centre_crop("scene_09")).unwrap();
    let glimpse =
        image::imageops::resize(&crop, 84, 84, image::imageops::FilterType::Triangle).into_raw();
    let mut pooled = vec![0.0f32; 1280];
    let mut logits = vec![0.0f32; 1000];
    for side in [84, 224] {
        let mut ws = vec![f32::NAN; efficientnet_workspace_len(side)];
        efficientnet_features(&w, &glimpse, 84, side, &mut ws, &mut pooled).unwrap();
        assert!(
            pooled
                .iter()
                .all(|v| v.is_finite() && (0.0..=6.0).contains(v))
        );
        efficientnet_logits(&w, &pooled, &mut logits).unwrap();
        let p = softmax(&logits);
        let top = argmax(&logits);
        println!("scene_09 glimpse 84 -> {side}: class {top} p {:.4}", p[top]);
        if side == 224 {
            assert_eq!(top, 309, "the upsampled glimpse of the bee");
        }
        // Too small a workspace is an error, not a panic.
        let short = efficientnet_workspace_len(side) - 1;
        assert!(
            efficientnet_features(&w, &glimpse, 84, side, &mut ws[..short], &mut pooled).is_err()
        );
    }
}

#[test]
fn a_classifier_file_of_another_network_or_precision_is_refused() {
    // Without the checkpoint: the metadata is checked before any tensor.
    let meta = |arch: &str, p: &str| {
        BTreeMap::from([
            (KEY_ARCHITECTURE.to_string(), arch.to_string()),
            ("precision".to_string(), p.to_string()),
        ])
    };
    let stem = [Entry {
        name: format!("{CLASSIFIER_PREFIX}.stem.w"),
        dtype: "F32".into(),
        shape: vec![32, 3, 3, 3],
        values: vec![0.0; 864],
    }];
    let file = write(&stem, &meta("efficientnet-b0", "f32"));
    assert!(matches!(
        EfficientNetWeights::from_bytes(&file),
        Err(WeightsError::Metadata {
            key: "architecture",
            ..
        })
    ));
    let file = write(&stem, &meta(LITE0_NAME, "q8"));
    assert!(matches!(
        EfficientNetWeights::from_bytes(&file),
        Err(WeightsError::Metadata {
            key: "precision",
            ..
        })
    ));
    let file = write(&stem, &meta(LITE0_NAME, "f32"));
    match EfficientNetWeights::from_bytes(&file) {
        Err(WeightsError::MissingTensor { name }) => {
            assert_eq!(name.as_str(), "efficientnet.stem.b")
        }
        other => panic!("{other:?}"),
    }
}
