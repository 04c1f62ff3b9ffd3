//! `cawm-export verify` and `golden` on a tiny run trained here.

mod common;

use std::fs;

use common::{arg, cawm_export, text, tiny_run};

#[test]
fn verify_meets_the_f32_and_f16_bars_on_all_tasks_and_prints_json() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "run");
    let out = cawm_export(&[
        "verify",
        "--run",
        arg(&run),
        "--precision",
        "f32",
        "--json",
        "--starts-per-task",
        "2",
    ]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}{stderr}");
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 1, "{stdout}");
    let r = &lines[0];
    assert_eq!(r["precision"], "f32");
    assert_eq!(r["tasks"], 20);
    assert_eq!(r["episodes"], 40);
    assert_eq!(r["pass"], true);
    assert!(r["max_rel_logit_err"].as_f64().unwrap() <= 1e-4, "{r}");
    assert_eq!(r["action_agreement"], 1.0);
    assert_eq!(r["per_task"].as_array().unwrap().len(), 20);
    // The core's closed loop on its own actions reproduces burn's argmax evaluation.
    assert_eq!(r["core_success_rate"], r["burn_success_rate"]);
    assert_eq!(r["core_mean_steps"], r["burn_mean_steps"]);
    // The table form, f16 beside f32.
    let out = cawm_export(&[
        "verify",
        "--run",
        arg(&run),
        "--precision",
        "f16",
        "--starts-per-task",
        "1",
    ]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stdout}{stderr}");
    assert!(
        stdout.contains("f16") && stdout.contains("PASS"),
        "{stdout}"
    );
    assert!(stdout.contains("task 19"), "{stdout}");
    // q8 is measured the same way (its bar is not asserted on a 16-episode network).
    let out = cawm_export(&[
        "verify",
        "--run",
        arg(&run),
        "--precision",
        "q8",
        "--json",
        "--starts-per-task",
        "1",
    ]);
    let (stdout, stderr) = text(&out);
    let r: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| {
        panic!("{e}: {stdout}{stderr}");
    });
    assert_eq!(r["precision"], "q8");
    assert!(r["action_agreement"].as_f64().unwrap() > 0.8, "{r}");
    assert!(r["max_rel_logit_err"].as_f64().unwrap() > 0.0, "{r}");
}

#[test]
fn verify_refuses_bad_options_naming_them() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("gone");
    let out = cawm_export(&["verify", "--run", arg(&missing)]);
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(stderr.contains("gone"), "{stderr}");
    let run = tiny_run(dir.path(), "run");
    for (flag, value, needle) in [
        ("--precision", "f64", "--precision f64"),
        ("--starts-per-task", "0", "--starts-per-task"),
        ("--manifest", "/no/tasks.toml", "/no/tasks.toml"),
    ] {
        let out = cawm_export(&["verify", "--run", arg(&run), flag, value]);
        let (_, stderr) = text(&out);
        assert!(!out.status.success(), "{flag} {value}");
        assert!(stderr.contains(needle), "{flag} {value}: {stderr}");
    }
}

#[test]
fn golden_vectors_are_written_deterministically_and_hold_the_core_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "run");
    let weights = dir.path().join("tiny-f32.safetensors");
    let out = cawm_export(&["export", "--run", arg(&run), "--out", arg(&weights)]);
    assert!(out.status.success(), "{:?}", text(&out));
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    for d in [&a, &b] {
        let out = cawm_export(&["golden", "--weights", arg(&weights), "--out", arg(d)]);
        assert!(out.status.success(), "{:?}", text(&out));
    }
    let golden = fs::read(a.join("tiny-f32.golden.safetensors")).unwrap();
    assert_eq!(
        golden,
        fs::read(b.join("tiny-f32.golden.safetensors")).unwrap()
    );
    assert_eq!(
        fs::read(a.join("tiny-f32.safetensors")).unwrap(),
        fs::read(&weights).unwrap()
    );
    let st = safetensors::SafeTensors::deserialize(&golden).unwrap();
    let n: usize = cawm_export::golden::GOLDEN_EPISODES
        .iter()
        .map(|e| e.2)
        .sum();
    assert_eq!(st.tensor("obs").unwrap().shape(), [n, 84, 84, 3]);
    assert_eq!(st.tensor("logits").unwrap().shape(), [n, 81]);
    let (_, meta) = safetensors::SafeTensors::read_metadata(&golden).unwrap();
    let meta = meta.metadata().clone().unwrap();
    assert_eq!(meta["weights"], "tiny-f32.safetensors");
    assert_eq!(meta["precision"], "f32");
    // A weight file the core refuses gives no golden vectors.
    let bad = dir.path().join("bad.safetensors");
    fs::write(&bad, b"12345678").unwrap();
    let out = cawm_export(&["golden", "--weights", arg(&bad), "--out", arg(&a)]);
    let (_, stderr) = text(&out);
    assert!(!out.status.success());
    assert!(stderr.contains("bad.safetensors"), "{stderr}");
}
