//! `cawm-train replicate` end to end on a tiny grid: the runs are real `cawm-train train`
//! children, and a second call finds them finished and skips them.

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the trainer crate sits in the workspace")
        .to_path_buf()
}

fn replicate(out: &Path) -> (bool, String) {
    let manifest = root().join("assets/tasks.toml");
    let o = Command::new(env!("CARGO_BIN_EXE_cawm-train"))
        .args(["replicate", "--preset", "tiny", "--variants", "byol,cawm"])
        .args([
            "--seeds",
            "1",
            "--episodes",
            "16",
            "--tasks",
            "3",
            "--jobs",
            "2",
        ])
        .arg("--out")
        .arg(out)
        .args([
            "--set",
            &format!("manifest={:?}", manifest.display().to_string()),
        ])
        .args([
            "--set",
            "update_epochs=1",
            "--set",
            "reference_episodes=500",
        ])
        .args([
            "--set",
            "eval_min_episodes=8",
            "--set",
            "dino_steps_per_update=2",
        ])
        .output()
        .expect("cawm-train runs");
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn replicate_runs_the_grid_writes_the_summary_and_skips_finished_runs() {
    let d = tempfile::tempdir().unwrap();
    let (ok, log) = replicate(d.path());
    assert!(ok, "{log}");
    assert!(log.contains("0 finished before, 2 to run"), "{log}");
    for f in [
        "summary.md",
        "summary.csv",
        "summary.json",
        "curves.png",
        "final.png",
        "context.png",
    ] {
        assert!(d.path().join(f).is_file(), "{f}: {log}");
    }
    let md = std::fs::read_to_string(d.path().join("summary.md")).unwrap();
    assert!(
        md.contains("| cawm | 1 | 0 |") && md.contains("| byol | 1 | 0 |"),
        "{md}"
    );
    assert!(
        md.contains("random policy") && md.contains("known target"),
        "{md}"
    );
    let final_eval = d.path().join("runs/cawm-s0/final_eval.json");
    let before = std::fs::metadata(&final_eval).unwrap().modified().unwrap();

    let (ok, log) = replicate(d.path());
    assert!(ok, "{log}");
    assert!(log.contains("2 finished before, 0 to run"), "{log}");
    assert_eq!(
        std::fs::metadata(&final_eval).unwrap().modified().unwrap(),
        before
    );
}
