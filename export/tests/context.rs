//! The variants with a context end to end: tiny `cawm`, `oracle` and `noise` runs trained here,
//! exported with their `context.*` tensors, and run by the core as burn runs them.

mod common;

use cawm_core::model::Variant;
use cawm_core::weights::{Weights, WeightsError};
use cawm_export::file::{StoredTensor, encode};
use common::{arg, cawm_export, text, tiny_run_of, tiny_run_with};

/// `verify --json` of `run` at `precision` (2 starts per task), as JSON.
fn verify(run: &std::path::Path, precision: &str) -> serde_json::Value {
    let out = cawm_export(&[
        "verify",
        "--run",
        arg(run),
        "--precision",
        precision,
        "--json",
        "--starts-per-task",
        "2",
    ]);
    let (stdout, stderr) = text(&out);
    serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}{stderr}"))
}

#[test]
fn context_variants_meet_the_parity_bars() {
    let dir = tempfile::tempdir().unwrap();
    for variant in [Variant::Cawm, Variant::Oracle, Variant::Noise] {
        let run = tiny_run_of(dir.path(), variant.name(), variant);
        let r = verify(&run, "f32");
        assert_eq!(r["variant"], variant.name());
        assert_eq!(r["pass"], true, "{variant} f32: {r}");
        assert!(r["max_rel_logit_err"].as_f64().unwrap() <= 1e-4, "{r}");
        // Each episode's c_task: inferred (cawm), the task's row (oracle), burn's draw (noise).
        assert!(r["max_rel_context_err"].as_f64().unwrap() <= 1e-4, "{r}");
        // Closed loop on its own actions and context: burn's argmax evaluation exactly.
        assert_eq!(r["core_success_rate"], r["burn_success_rate"], "{r}");
        let r = verify(&run, "f16");
        assert_eq!(r["pass"], true, "{variant} f16: {r}");
        // q8 is measured (its bar is not asserted on a 16-episode network).
        let r = verify(&run, "q8");
        assert!(
            r["action_agreement"].as_f64().unwrap() > 0.8,
            "{variant} q8: {r}"
        );
        assert!(
            r["max_rel_context_err"].is_null(),
            "q8 holds no f32 c_task: {r}"
        );
    }
}

#[test]
fn a_file_without_or_with_a_wrong_context_tensor_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run_of(dir.path(), "cawm", Variant::Cawm);
    for precision in ["f32", "q8"] {
        let file = dir.path().join(format!("cawm-{precision}.safetensors"));
        let out = cawm_export(&[
            "export",
            "--run",
            arg(&run),
            "--precision",
            precision,
            "--out",
            arg(&file),
        ]);
        assert!(out.status.success(), "{:?}", text(&out));
        let bytes = std::fs::read(&file).unwrap();
        // The file holds the context encoder (the reference reader sees it too).
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let name = "context.encoder.conv1.w";
        assert_eq!(st.tensor(name).unwrap().shape()[0], 32);
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let meta: Vec<(String, String)> = meta.metadata().clone().unwrap().into_iter().collect();
        let tensors: Vec<StoredTensor> = st
            .tensors()
            .into_iter()
            .map(|(n, t)| StoredTensor {
                name: n,
                dtype: match t.dtype() {
                    safetensors::Dtype::F32 => cawm_core::weights::DType::F32,
                    safetensors::Dtype::I8 => cawm_core::weights::DType::I8,
                    safetensors::Dtype::I32 => cawm_core::weights::DType::I32,
                    safetensors::Dtype::I64 => cawm_core::weights::DType::I64,
                    d => panic!("{d:?}"),
                },
                shape: t.shape().to_vec(),
                data: t.data().to_vec(),
            })
            .collect();
        let without: Vec<StoredTensor> =
            tensors.iter().filter(|t| t.name != name).cloned().collect();
        let missing = encode(&without, &meta);
        match Weights::from_bytes(&missing) {
            Err(WeightsError::MissingTensor { name: n }) => assert_eq!(n.as_str(), name),
            other => panic!("{precision}: {other:?}"),
        }
        let mut wrong = tensors.clone();
        let t = wrong.iter_mut().find(|t| t.name == name).unwrap();
        t.shape[0] -= 1;
        let keep = t.data.len() / 32 * 31;
        t.data.truncate(keep);
        let err = Weights::from_bytes(&encode(&wrong, &meta)).unwrap_err();
        assert!(
            matches!(err, WeightsError::Shape { .. }) && err.to_string().contains(name),
            "{precision}: {err}"
        );
        // inspect says so, naming the tensor.
        let bad = dir.path().join("missing.safetensors");
        std::fs::write(&bad, &missing).unwrap();
        let out = cawm_export(&["inspect", arg(&bad)]);
        let (stdout, stderr) = text(&out);
        assert!(!out.status.success());
        assert!(
            format!("{stdout}{stderr}").contains(name),
            "{stdout}{stderr}"
        );
    }
}

/// `cawm` with the ImageNet-pretrained context encoder end to end: trained (frozen backbone,
/// DINO on the adapter), exported with `context_encoder` in the metadata and the folded
/// backbone, and run by the core as burn runs it (f32 within 1e-4, f16 measured); q8 is
/// refused with the reason.
#[test]
fn cawm_with_efficientnet_lite0_exports_and_meets_the_parity_bars() {
    let Some(weights) = cawm_trainer::nn::efficientnet::pretrained_for_test(
        "cawm_with_efficientnet_lite0_exports_and_meets_the_parity_bars",
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run_with(dir.path(), "cawm-effnet", Variant::Cawm, |c| {
        c.context_encoder = "efficientnet-lite0".into();
        c.context_weights = weights.to_string_lossy().into_owned();
    });
    let r = verify(&run, "f32");
    assert_eq!(r["pass"], true, "f32: {r}");
    assert!(r["max_rel_logit_err"].as_f64().unwrap() <= 1e-4, "{r}");
    // The core's c_task, inferred from o_0 by the exported EfficientNet + adapter, is burn's.
    assert!(r["max_rel_context_err"].as_f64().unwrap() <= 1e-4, "{r}");
    assert_eq!(r["core_success_rate"], r["burn_success_rate"], "{r}");
    // f16 is measured, its 99% bar not asserted: f16 storage of the 16 folded MBConv blocks
    // moves c_task by a few percent, and this 16-episode agent's near-uniform policy turns that
    // into about 3% disagreements (docs/efficientnet.md).
    let r = verify(&run, "f16");
    assert!(r["action_agreement"].as_f64().unwrap() > 0.9, "f16: {r}");

    let file = dir.path().join("cawm-effnet.safetensors");
    let out = cawm_export(&["export", "--run", arg(&run), "--out", arg(&file)]);
    assert!(out.status.success(), "{:?}", text(&out));
    let bytes = std::fs::read(&file).unwrap();
    let w = Weights::from_bytes(&bytes).unwrap();
    assert_eq!(w.arch().context_encoder.name(), "efficientnet-lite0");
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(
        st.tensor("context.encoder.adapter.w").unwrap().shape(),
        &[32, 1280]
    );
    assert!(st.tensor("context.encoder.blocks.15.depthwise.w").is_ok());

    let q8 = dir.path().join("cawm-effnet-q8.safetensors");
    let out = cawm_export(&[
        "export",
        "--run",
        arg(&run),
        "--precision",
        "q8",
        "--out",
        arg(&q8),
    ]);
    let (_, stderr) = text(&out);
    assert!(
        !out.status.success() && !q8.exists(),
        "q8 refused: {stderr}"
    );
    assert!(stderr.contains("depthwise"), "says why: {stderr}");
}
