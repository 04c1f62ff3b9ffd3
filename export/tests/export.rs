//! Train a tiny run -> `cawm-export export` -> the core's loader, the reference safetensors
//! reader and Python's `safetensors` read it; `inspect` describes it; bad input is refused with
//! the file named.

mod common;

use std::fs;

use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::weights::{Precision, Weights};
use common::{arg, cawm_export, text, tiny_run};

#[test]
fn an_exported_run_loads_in_the_core_and_the_reference_reader_and_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "run");
    let arch = ModelArch::new(Preset::Tiny, Variant::Byol);
    for (precision, dtype) in [
        (Precision::F32, safetensors::Dtype::F32),
        (Precision::F16, safetensors::Dtype::F16),
    ] {
        let file = dir.path().join(format!("agent-{precision}.safetensors"));
        let out = cawm_export(&[
            "export",
            "--run",
            arg(&run),
            "--precision",
            precision.name(),
            "--out",
            arg(&file),
        ]);
        assert!(out.status.success(), "{:?}", text(&out));
        let bytes = fs::read(&file).unwrap();
        let w = Weights::from_bytes_for(&bytes, &arch).unwrap();
        assert_eq!(w.precision(), precision);
        // The reference reader: every tensor of the architecture, in file order, its dtype.
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let mut n = 0;
        arch.for_each_tensor(|t| {
            let v = st.tensor(t.name.as_str()).unwrap();
            assert_eq!(v.shape(), t.shape(), "{}", t.name);
            assert_eq!(v.dtype(), dtype, "{}", t.name);
            n += 1;
        });
        assert_eq!(st.len(), n);
        // Exporting the same checkpoint again gives the same bytes.
        let again = dir.path().join("again.safetensors");
        let out = cawm_export(&[
            "export",
            "--run",
            arg(&run),
            "--precision",
            precision.name(),
            "--out",
            arg(&again),
        ]);
        assert!(out.status.success(), "{:?}", text(&out));
        assert_eq!(
            fs::read(&again).unwrap(),
            bytes,
            "{precision} export is deterministic"
        );
        // inspect lists every tensor and says the core accepts it.
        let out = cawm_export(&["inspect", arg(&file)]);
        let (stdout, stderr) = text(&out);
        assert!(out.status.success(), "{stdout}{stderr}");
        assert!(stdout.contains("core: accepted"), "{stdout}");
        assert!(
            stdout.contains(&format!("precision = {precision}")),
            "{stdout}"
        );
        assert!(stdout.contains("wm.lstm.w_ih"), "{stdout}");
        assert!(
            stdout.contains(&format!("{} in all", arch.num_params(false))),
            "{stdout}"
        );
    }
    // q8: integer tensors, accepted by the core, deterministic as well.
    let q8 = dir.path().join("agent-q8.safetensors");
    for _ in 0..2 {
        let out = cawm_export(&[
            "export",
            "--run",
            arg(&run),
            "--precision",
            "q8",
            "--out",
            arg(&q8),
        ]);
        assert!(out.status.success(), "{:?}", text(&out));
    }
    let bytes = fs::read(&q8).unwrap();
    assert_eq!(
        Weights::from_bytes(&bytes).unwrap().precision(),
        Precision::Q8
    );
    let out = cawm_export(&["inspect", arg(&q8)]);
    let (stdout, _) = text(&out);
    assert!(out.status.success() && stdout.contains(" I8 "), "{stdout}");
    let again = dir.path().join("again-q8.safetensors");
    let out = cawm_export(&[
        "export",
        "--run",
        arg(&run),
        "--precision",
        "q8",
        "--out",
        arg(&again),
    ]);
    assert!(out.status.success(), "{:?}", text(&out));
    assert_eq!(
        fs::read(&again).unwrap(),
        bytes,
        "q8 export is deterministic"
    );
    // One checkpoint file, named directly, exports as well.
    let ckpt = fs::read_dir(run.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .max()
        .unwrap();
    let file = dir.path().join("from-ckpt.safetensors");
    let out = cawm_export(&["export", "--checkpoint", arg(&ckpt), "--out", arg(&file)]);
    assert!(out.status.success(), "{:?}", text(&out));
}

#[test]
fn python_safetensors_reads_the_exported_file() {
    let dir = tempfile::tempdir().unwrap();
    let probe = std::process::Command::new("python3")
        .args(["-c", "import safetensors.numpy, numpy"])
        .output();
    if !probe.as_ref().is_ok_and(|o| o.status.success()) {
        eprintln!(
            "SKIPPED python_safetensors_reads_the_exported_file: python3 with the safetensors and numpy packages is not installed here (CI installs them: python3 -m pip install safetensors numpy)"
        );
        return;
    }
    let run = tiny_run(dir.path(), "run");
    let file = dir.path().join("agent.safetensors");
    let out = cawm_export(&["export", "--run", arg(&run), "--out", arg(&file)]);
    assert!(out.status.success(), "{:?}", text(&out));
    let script = r#"
import json, sys
from safetensors import safe_open
from safetensors.numpy import load_file
tensors = load_file(sys.argv[1])
with safe_open(sys.argv[1], framework="numpy") as f:
    meta = f.metadata()
print(json.dumps({
    "shapes": {k: list(v.shape) for k, v in tensors.items()},
    "dtypes": sorted({str(v.dtype) for v in tensors.values()}),
    "metadata": meta,
    "norm_w": [float(x) for x in tensors["encoder.norm.w"]],
}))
"#;
    let out = std::process::Command::new("python3")
        .args(["-c", script, arg(&file)])
        .output()
        .unwrap();
    assert!(out.status.success(), "{:?}", text(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let arch = ModelArch::new(Preset::Tiny, Variant::Byol);
    let shapes = v["shapes"].as_object().unwrap();
    let mut n = 0;
    arch.for_each_tensor(|t| {
        let s: Vec<usize> = serde_json::from_value(shapes[t.name.as_str()].clone()).unwrap();
        assert_eq!(s, t.shape(), "{}", t.name);
        n += 1;
    });
    assert_eq!(shapes.len(), n);
    assert_eq!(v["dtypes"], serde_json::json!(["float32"]));
    cawm_core::weights::for_each_metadata(&arch, Precision::F32, |k, want| {
        assert_eq!(v["metadata"][k], want, "metadata {k}");
    });
    // The values too: Python's floats are the f32s the core reads.
    let bytes = fs::read(&file).unwrap();
    let w = Weights::from_bytes(&bytes).unwrap();
    let norm = w.tensor("encoder.norm.w").unwrap();
    for (i, x) in v["norm_w"].as_array().unwrap().iter().enumerate() {
        assert_eq!(
            x.as_f64().unwrap() as f32,
            norm.get(i).unwrap(),
            "encoder.norm.w[{i}]"
        );
    }
}

/// Asserts that `args` fail with a message containing every one of `needles`.
fn refused(args: &[&str], needles: &[&str]) {
    let out = cawm_export(args);
    let (stdout, stderr) = text(&out);
    assert!(
        !out.status.success(),
        "{args:?} succeeded: {stdout}{stderr}"
    );
    for n in needles {
        assert!(
            stderr.contains(n) || stdout.contains(n),
            "{args:?}: {n:?} not in: {stdout}{stderr}"
        );
    }
}

#[test]
fn bad_runs_and_checkpoints_are_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("agent.safetensors");
    let missing = dir.path().join("no-such-run");
    refused(
        &["export", "--run", arg(&missing), "--out", arg(&out)],
        &["no-such-run", "no such run folder"],
    );
    let run = tiny_run(dir.path(), "run");
    // A folder without config.toml.
    let empty = dir.path().join("empty");
    fs::create_dir(&empty).unwrap();
    refused(
        &["export", "--run", arg(&empty), "--out", arg(&out)],
        &["empty/config.toml", "not a cawm-train run"],
    );
    // A truncated newest checkpoint.
    let ckpts = run.join("checkpoints");
    let newest = fs::read_dir(&ckpts)
        .unwrap()
        .map(|e| e.unwrap().path())
        .max()
        .unwrap();
    let good = fs::read(&newest).unwrap();
    fs::write(&newest, &good[..good.len() / 2]).unwrap();
    refused(
        &["export", "--run", arg(&run), "--out", arg(&out)],
        &[
            newest.file_name().unwrap().to_str().unwrap(),
            "corrupt checkpoint",
        ],
    );
    // A garbled payload (same length): the CRC catches it.
    let mut garbled = good.clone();
    let mid = garbled.len() / 2;
    garbled[mid] ^= 0x55;
    fs::write(&newest, &garbled).unwrap();
    refused(
        &["export", "--checkpoint", arg(&newest), "--out", arg(&out)],
        &["CRC"],
    );
    fs::write(&newest, &good).unwrap();
    // A config whose preset does not match the checkpoint.
    let config = run.join("config.toml");
    let text_cfg = fs::read_to_string(&config).unwrap();
    fs::write(
        &config,
        text_cfg.replace("preset = \"tiny\"", "preset = \"small\""),
    )
    .unwrap();
    refused(
        &["export", "--run", arg(&run), "--out", arg(&out)],
        &["ckpt-", "does not fit this run"],
    );
    fs::write(&config, &text_cfg).unwrap();
    // Unknown precision, q8 before the quantizer, an output folder that does not exist.
    refused(
        &[
            "export",
            "--run",
            arg(&run),
            "--precision",
            "f8",
            "--out",
            arg(&out),
        ],
        &["--precision f8"],
    );
    let nowhere = dir.path().join("nowhere").join("agent.safetensors");
    refused(
        &["export", "--run", arg(&run), "--out", arg(&nowhere)],
        &["nowhere", "does not exist"],
    );
    assert!(!out.exists(), "nothing was written");

    // The run's own files as --out: refused, and the run is unchanged.
    let before = snapshot(&run);
    for own in [
        newest.clone(),
        config.clone(),
        run.join("metrics.csv"),
        run.join("checkpoints/new.safetensors"),
        run.join("checkpoints/../config.toml"),
    ] {
        refused(
            &["export", "--run", arg(&run), "--out", arg(&own)],
            &["is a file of the run"],
        );
    }
    let weights = dir.path().join("w.safetensors");
    let ok = cawm_export(&["export", "--run", arg(&run), "--out", arg(&weights)]);
    assert!(ok.status.success(), "{:?}", text(&ok));
    for own in [ckpts.clone(), run.join("checkpoints/sub")] {
        refused(
            &["golden", "--weights", arg(&weights), "--out", arg(&own)],
            &["is a file of the run"],
        );
    }
    assert_eq!(snapshot(&run), before, "a refused command changed the run");
}

/// Every file under `dir` with its bytes.
fn snapshot(dir: &std::path::Path) -> std::collections::BTreeMap<std::path::PathBuf, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                out.insert(p.clone(), Vec::new());
                stack.push(p);
            } else {
                out.insert(p.clone(), fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn inspect_refuses_garbage_and_reports_what_the_core_refuses() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.safetensors");
    refused(
        &["inspect", arg(&missing)],
        &["missing.safetensors", "cannot read"],
    );
    let garbage = dir.path().join("garbage.safetensors");
    fs::write(&garbage, b"\xff\xff\xff\xff\xff\xff\xff\x7fnot a header").unwrap();
    refused(
        &["inspect", arg(&garbage)],
        &["garbage.safetensors", "not a safetensors file"],
    );
    // A valid safetensors file the core refuses: one tensor, no metadata.
    let t = cawm_export::NamedTensor {
        name: "x".into(),
        shape: vec![2],
        values: vec![1.0, 2.0],
    };
    let bytes = cawm_export::file::encode(&[cawm_export::file::StoredTensor::f32(&t)], &[]);
    let foreign = dir.path().join("foreign.safetensors");
    fs::write(&foreign, bytes).unwrap();
    let out = cawm_export(&["inspect", arg(&foreign)]);
    let (stdout, _) = text(&out);
    assert!(!out.status.success());
    assert!(
        stdout.contains("core: REFUSED: metadata format_version: missing"),
        "{stdout}"
    );
    assert!(stdout.contains("x "), "{stdout}");
    // A metadata key given twice is refused (Python's safetensors would read the last value,
    // a first-match reader the first).
    for key in ["precision", "format_version"] {
        let meta = [
            (key.to_string(), "f32".to_string()),
            (key.to_string(), "q8".to_string()),
        ];
        let bytes = cawm_export::file::encode(&[cawm_export::file::StoredTensor::f32(&t)], &meta);
        let dup = dir.path().join("dup.safetensors");
        fs::write(&dup, bytes).unwrap();
        refused(&["inspect", arg(&dup)], &["dup.safetensors", "given twice"]);
    }
}
