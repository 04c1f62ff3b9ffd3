//! `cawm-train replay`, `scanpath` and `render` are aliases of `cawm-scanpath`'s subcommands
//! (tested in depth in `scanpath/tests/cli.rs`): the same arguments give the same output and the
//! same one-line errors.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// The workspace root: `assets/tasks.toml` is the default manifest from there.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the trainer crate sits in the workspace")
        .to_path_buf()
}

/// Run `cawm-train` in the workspace root with `args`, feeding `stdin`.
fn cawm_train(args: &[&str], stdin: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cawm-train"))
        .args(args)
        .current_dir(root())
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cawm-train runs");
    let mut input = child.stdin.take().unwrap();
    input.write_all(stdin.as_bytes()).unwrap();
    drop(input);
    child.wait_with_output().unwrap()
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8(bytes.to_vec()).unwrap()
}

#[test]
fn replay_scanpath_and_render_run_through_cawm_train() {
    // (7,13) -> (11,13) -> (15,13): task 0's target, met by the second saccade.
    let out = cawm_train(
        &["replay", "-"],
        "task,start_col,start_row,actions\n0,7,13,44 44\n",
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let last = text(&out.stdout).lines().last().unwrap().to_owned();
    assert_eq!(
        last,
        "{\"line\":2,\"task\":0,\"step\":2,\"col\":15,\"row\":13,\"reward\":1.0,\"terminated\":true,\"truncated\":false}"
    );

    let args = ["scanpath", "--task", "3", "--seed", "11"];
    let a = cawm_train(&args, "");
    assert!(a.status.success(), "{}", text(&a.stderr));
    assert!(text(&a.stdout).starts_with("task,start_col,start_row,actions\n3,"));

    let d = tempfile::tempdir().unwrap();
    let png = d.path().join("o.png");
    let png = png.to_str().unwrap();
    let out = cawm_train(&["render", "--task", "0", "--out", png], "");
    assert!(out.status.success(), "{}", text(&out.stderr));
    let img = image::open(png).unwrap().into_rgb8();
    assert_eq!(img.dimensions(), (1200, 800));

    let out = cawm_train(
        &["replay", "-"],
        "task,start_col,start_row,actions\n0,1,1,93\n",
    );
    assert!(!out.status.success());
    assert_eq!(
        text(&out.stderr),
        "error: <stdin>:2: field 'actions': action 93 out of range (0..81)\n"
    );
}

#[test]
fn train_quiet_prints_only_the_final_line() {
    let d = tempfile::tempdir().unwrap();
    let run = d.path().join("run");
    let run = run.to_str().unwrap();
    let mut args = vec![
        "train",
        "--preset",
        "tiny",
        "--variant",
        "byol",
        "--tasks",
        "3,5",
        "--episodes",
        "16",
        "--seed",
        "1",
        "--out",
        run,
        "--quiet",
    ];
    for kv in [
        "num_envs=8",
        "envs_per_task=4",
        "rounds_per_update=2",
        "update_epochs=1",
        "minibatch_steps=64",
        "eval_every_episodes=16",
        "checkpoint_every_episodes=16",
        "reference_episodes=100",
    ] {
        args.extend(["--set", kv]);
    }
    let out = cawm_train(&args, "");
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(text(&out.stderr), "", "nothing on stderr");
    let stdout = text(&out.stdout);
    assert_eq!(stdout.lines().count(), 1, "{stdout}");
    assert!(
        stdout.starts_with(&format!("{run}: final evaluation (100 episodes): success ")),
        "{stdout}"
    );
    // The configuration is in the run folder instead.
    let config = std::fs::read_to_string(d.path().join("run/config.toml")).unwrap();
    assert!(config.contains("total_episodes = 16"), "{config}");
}
