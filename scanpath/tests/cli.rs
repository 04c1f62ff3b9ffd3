//! End-to-end tests of the `cawm-scanpath` tools (`replay`, `scanpath`, `render`), run as
//! the binary is run, against the shipped task manifest. Task 0's target is cell (15, 13); the
//! expected values below are worked out by hand from the rules (DESIGN.md, "Multi-FoE, exactly").

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use cawm_scanpath::render::TARGET_COLOUR;

/// The workspace root: `assets/tasks.toml` is the default manifest from there.
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the scanpath crate sits in the workspace")
        .to_path_buf()
}

fn manifest() -> String {
    root().join("assets/tasks.toml").display().to_string()
}

/// Run `cawm-scanpath` in `dir` with `args`, feeding `stdin`.
fn cawm(dir: &Path, args: &[&str], stdin: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cawm-scanpath"))
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cawm-scanpath runs");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    child.wait_with_output().unwrap()
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8(bytes.to_vec()).unwrap()
}

/// The JSON line of one step, as `replay` documents it.
fn step(line: usize, step: u8, (col, row): (u8, u8), hit: bool, truncated: bool) -> String {
    format!(
        "{{\"line\":{line},\"task\":0,\"step\":{step},\"col\":{col},\"row\":{row},\"reward\":{},\"terminated\":{hit},\"truncated\":{truncated}}}\n",
        if hit { "1.0" } else { "0.0" }
    )
}

/// Line 2: (13,13) four to the right lands on (17,13), passing through the target (15,13):
/// rewarded at step 1 (doubled: y = 27 runs from x = 27 to 35 across the square [30,32]x[26,28]);
/// its second saccade comes after the end. Line 4 (after a blank line): (7,13) -> (11,13) stops
/// short (x up to 23 < 30), then (11,13) -> (15,13) lands on it: rewarded at step 2.
const STRAIGHT: &str = "task,start_col,start_row,actions\n0,13,13,44 40\n\n0,7,13,44 44\n";

fn straight_expected() -> String {
    [
        step(2, 0, (13, 13), false, false),
        step(2, 1, (17, 13), true, false),
        step(4, 0, (7, 13), false, false),
        step(4, 1, (11, 13), false, false),
        step(4, 2, (15, 13), true, false),
    ]
    .concat()
}

#[test]
fn replay_of_straight_saccades_through_the_target_gives_the_hand_computed_lines() {
    let d = tempfile::tempdir().unwrap();
    std::fs::write(d.path().join("s.csv"), STRAIGHT).unwrap();
    let out = cawm(
        d.path(),
        &["replay", "--manifest", &manifest(), "s.csv"],
        "",
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(text(&out.stdout), straight_expected());
    assert_eq!(
        text(&out.stderr),
        "warning: s.csv:2: the episode ended at step 1 (the target was met); 1 more saccade ignored\n"
    );
}

#[test]
fn replay_reads_json_lines_with_fixations_from_stdin_and_the_default_manifest() {
    // The same two scanpaths as fixations (lines 1 and 3); run from the workspace root, so that
    // the default `assets/tasks.toml` is the one read.
    let jsonl = "{\"task\":0,\"start\":[13,13],\"fixations\":[[17,13],[17,13]]}\n\n\
                 {\"task\":0,\"start\":[7,13],\"fixations\":[[11,13],[15,13]]}\n";
    let out = cawm(&root(), &["replay", "-"], jsonl);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let expected = straight_expected()
        .replace("\"line\":2", "\"line\":1")
        .replace("\"line\":4", "\"line\":3");
    assert_eq!(text(&out.stdout), expected);
    assert!(text(&out.stderr).starts_with("warning: <stdin>:1: "));
}

#[test]
fn replay_truncates_after_25_steps_without_the_target() {
    // 26 stays at (0,0): nothing meets (15,13); step 25 is truncated, the 26th is ignored.
    let stays = vec!["40"; 26].join(" ");
    let input = format!("task,start_col,start_row,actions\n0,0,0,{stays}\n");
    let out = cawm(&root(), &["replay", "--format", "csv", "-"], &input);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let expected: String = (0..=25)
        .map(|k| step(2, k, (0, 0), false, k == 25))
        .collect();
    assert_eq!(text(&out.stdout), expected);
    assert!(
        text(&out.stderr)
            .contains("<stdin>:2: the episode ended at step 25 (the 25-step budget ran out)")
    );
}

#[test]
fn a_random_scanpath_is_seeded_and_replays_to_its_end() {
    let d = tempfile::tempdir().unwrap();
    let args = [
        "scanpath",
        "--task",
        "3",
        "--seed",
        "11",
        "--manifest",
        &manifest(),
    ];
    let a = cawm(d.path(), &args, "");
    assert!(a.status.success(), "{}", text(&a.stderr));
    assert_eq!(
        a.stdout,
        cawm(d.path(), &args, "").stdout,
        "same seed, same scanpath"
    );
    let csv = text(&a.stdout);
    assert!(
        csv.starts_with("task,start_col,start_row,actions\n3,"),
        "{csv}"
    );
    let started = cawm(
        d.path(),
        &[
            "scanpath",
            "--task",
            "3",
            "--seed",
            "11",
            "--start",
            "4,5",
            "--manifest",
            &manifest(),
        ],
        "",
    );
    assert!(text(&started.stdout).contains("\n3,4,5,"));

    let out = cawm(d.path(), &["replay", "--manifest", &manifest(), "-"], &csv);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        out.stderr.is_empty(),
        "played to its end exactly: no warning"
    );
    let last = text(&out.stdout).lines().last().unwrap().to_owned();
    assert!(
        last.contains("\"terminated\":true") || last.contains("\"truncated\":true"),
        "{last}"
    );
}

#[test]
fn render_writes_a_1200x800_png_with_the_target_outlined() {
    let d = tempfile::tempdir().unwrap();
    std::fs::write(d.path().join("s.csv"), STRAIGHT).unwrap();
    let scene = cawm_core::assets::load_scene(&root().join("assets/scenes/scene_00.jpg")).unwrap();
    // Target (15,13): its borders are x = round(15 * 1200 / 33) = 545 and round(16 * 1200 / 33)
    // = 582, y = round(13 * 800 / 22) = 473 and 509; the outline's corners are clear of the
    // fixation drawn on the target.
    let outline = [(545, 473), (581, 473), (545, 508), (581, 508)];
    let m = manifest();

    for extra in [
        &[][..],
        &["--scanpath", "s.csv", "--index", "1"][..],
        &["--start", "7,13", "--fixations", "11:13 15:13"][..],
    ] {
        let mut args = vec!["render", "--task", "0", "--manifest", &m, "--out", "o.png"];
        args.extend_from_slice(extra);
        let out = cawm(d.path(), &args, "");
        assert!(out.status.success(), "{args:?}: {}", text(&out.stderr));
        let img = image::open(d.path().join("o.png")).unwrap().into_rgb8();
        assert_eq!(img.dimensions(), (1200, 800));
        for (x, y) in outline {
            let i = (y * 1200 + x) * 3;
            assert_eq!(
                img.get_pixel(x as u32, y as u32).0,
                TARGET_COLOUR,
                "{args:?}"
            );
            assert_ne!(&scene[i..i + 3], &TARGET_COLOUR[..]);
        }
        // Far from the target, the caption and the scanpath, the scene shows through.
        let (x, y) = (1000, 390);
        let i = (y * 1200 + x) * 3;
        assert_eq!(img.get_pixel(x as u32, y as u32).0, scene[i..i + 3]);
    }
    let left: Vec<_> = std::fs::read_dir(d.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        left.len(),
        2,
        "only s.csv and o.png, no temporary file: {left:?}"
    );
}

/// Run a command that must fail; its stderr.
fn fails(dir: &Path, args: &[&str], stdin: &str) -> String {
    let out = cawm(dir, args, stdin);
    assert!(!out.status.success(), "{args:?} succeeded");
    assert!(
        out.stdout.is_empty(),
        "{args:?} printed {}",
        text(&out.stdout)
    );
    text(&out.stderr)
}

#[test]
fn bad_replay_inputs_fail_with_the_line_and_the_field() {
    let d = tempfile::tempdir().unwrap();
    let m = manifest();
    let h = "task,start_col,start_row,actions\n";
    std::fs::write(
        d.path().join("scanpaths.csv"),
        format!("{h}0,1,1,3\n0,1,1,3 4\n0,1,1,3 93\n"),
    )
    .unwrap();
    assert_eq!(
        fails(d.path(), &["replay", "--manifest", &m, "scanpaths.csv"], ""),
        "error: scanpaths.csv:4: field 'actions': action 93 out of range (0..81)\n"
    );
    let cases: &[(&str, &str)] = &[
        (
            "task,start_col,actions\n0,1,3\n",
            "<stdin>:1: header: missing column 'start_row'",
        ),
        (
            &format!("{h}20,1,1,3\n"),
            "<stdin>:2: field 'task': task 20 out of range (0..20 in ",
        ),
        (
            &format!("{h}0,1,x,3\n"),
            "<stdin>:2: field 'start_row': 'x' is not an integer",
        ),
        (
            &format!("{h}0,33,1,3\n"),
            "<stdin>:2: field 'start_col': column 33 is off the grid (0..33)",
        ),
        ("", "<stdin>:1: empty input"),
        (h, "<stdin>:1: no scanpath after the header"),
        (
            "task,start_col,start_row,fixations\n0,1,1,2:2 7:2\n",
            "<stdin>:2: field 'fixations': fixation 2 (7, 2) is 5 columns and 0 rows from the previous fixation (2, 2)",
        ),
        (
            "{\"task\":0,\"start\":[1,1],\"actions\":[3]}\n{\"task\":0,\"start\":[1,40],\"actions\":[]}\n",
            "<stdin>:2: field 'start': cell (1, 40) is off the 33x22 grid",
        ),
    ];
    for (input, message) in cases {
        let e = fails(d.path(), &["replay", "--manifest", &m, "-"], input);
        assert!(
            e.starts_with(&format!("error: {message}")),
            "{input:?}: {e}"
        );
    }
    // The default manifest is relative to the current directory, and named when missing.
    let e = fails(d.path(), &["replay", "scanpaths.csv"], "");
    assert!(e.contains("assets/tasks.toml: cannot read"), "{e}");
    let e = fails(d.path(), &["replay", "--manifest", &m, "nope.csv"], "");
    assert!(e.starts_with("error: nope.csv: cannot read"), "{e}");
    // Usage errors are clap's (exit status 2).
    assert_eq!(cawm(d.path(), &["replay"], "").status.code(), Some(2));
}

#[test]
fn bad_render_and_scanpath_inputs_fail_and_write_nothing() {
    let d = tempfile::tempdir().unwrap();
    let m = manifest();
    std::fs::write(d.path().join("s.csv"), STRAIGHT).unwrap();
    let render = |extra: &[&str]| {
        let mut args = vec!["render", "--manifest", &*m, "--out", "o.png"];
        args.extend_from_slice(extra);
        let e = fails(d.path(), &args, "");
        assert!(!d.path().join("o.png").exists(), "{args:?} wrote a picture");
        e
    };
    let cases: &[(&[&str], &str)] = &[
        (
            &["--task", "99"],
            "error: --task: task 99 out of range (0..20 in ",
        ),
        (
            &["--task", "0", "--start", "7,13", "--actions", "44 93"],
            "error: --actions: action 93 out of range (0..81)",
        ),
        (
            &["--task", "0", "--start", "7,13", "--fixations", "12:13"],
            "error: --fixations: fixation 1 (12, 13) is 5 columns",
        ),
        (
            &["--scanpath", "s.csv", "--index", "2"],
            "error: --index: 2: s.csv holds 2 scanpaths (0..2)",
        ),
        (
            &["--scanpath", "s.csv", "--task", "1"],
            "error: s.csv:2: field 'task': the scanpath is of task 0, not --task 1",
        ),
        (&["--scanpath", "-"], "error: <stdin>:1: empty input"),
    ];
    for (extra, message) in cases {
        let e = render(extra);
        assert!(e.starts_with(message), "{extra:?}: {e}");
    }
    std::fs::write(
        d.path().join("bad.csv"),
        "task,start_col,start_row,actions\n0,1,1,81\n",
    )
    .unwrap();
    let e = render(&["--scanpath", "bad.csv"]);
    assert_eq!(
        e,
        "error: bad.csv:2: field 'actions': action 81 out of range (0..81)\n"
    );
    let e = fails(
        d.path(),
        &["render", "--task", "0", "--manifest", &m, "--out", "o.jpg"],
        "",
    );
    assert!(
        e.starts_with("error: --out: 'o.jpg': only PNG is written"),
        "{e}"
    );
    assert!(!d.path().join("o.jpg").exists());
    // clap refuses --actions without --start (a usage error, exit status 2).
    assert_eq!(
        cawm(
            d.path(),
            &["render", "--task", "0", "--actions", "1", "--out", "o.png"],
            ""
        )
        .status
        .code(),
        Some(2)
    );

    let e = fails(
        d.path(),
        &["scanpath", "--task", "20", "--seed", "1", "--manifest", &m],
        "",
    );
    assert!(
        e.starts_with("error: --task: task 20 out of range (0..20 in "),
        "{e}"
    );
    let e = fails(
        d.path(),
        &[
            "scanpath",
            "--task",
            "0",
            "--seed",
            "1",
            "--start",
            "33,0",
            "--manifest",
            &m,
        ],
        "",
    );
    assert!(e.contains("cell (33, 0) is off the 33x22 grid"), "{e}");
}

#[test]
fn malformed_inputs_fail_with_one_line_naming_the_file_and_line() {
    let d = tempfile::tempdir().unwrap();
    let m = manifest();
    let h = "task,start_col,start_row,actions";
    let huge = "9".repeat(10 << 20);
    let cases: Vec<(String, &str)> = vec![
        // The quote on line 3 never closes: it would swallow lines 4 and 5.
        (
            format!("{h}\n0,1,1,3\n0,1,1,\"3 4\n0,1,1,3\n0,1,1,3\n"),
            "error: bad:3: malformed CSV: a quote opened on this line is never closed",
        ),
        // CR-only line ends: the bad action stands on line 4.
        (
            format!("{h}\r0,1,1,3\r\r0,1,1,93\r"),
            "error: bad:4: field 'actions': action 93 out of range (0..81)",
        ),
        (
            "{\"task\":0,\"start\":[1,1],\"actions\":[3]}\n{\"task\":3,\"task\":5,\"start\":[1,1],\"actions\":[]}\n".into(),
            "error: bad:2: invalid JSON at column 16: key 'task' given twice",
        ),
        (
            format!("{h}\n0,1,1,3 {huge}\n"),
            "error: bad:2: field 'actions': '9999999999999999999999999999999999999... (10485760 bytes)' is not an action index",
        ),
    ];
    for (input, message) in cases {
        std::fs::write(d.path().join("bad"), &input).unwrap();
        let e = fails(d.path(), &["replay", "--manifest", &m, "bad"], "");
        assert!(e.starts_with(message), "{}", &e[..e.len().min(300)]);
        assert_eq!(e.lines().count(), 1, "{}", &e[..e.len().min(300)]);
        assert!(e.len() < 300);
        let e = fails(
            d.path(),
            &[
                "render",
                "--manifest",
                &m,
                "--scanpath",
                "bad",
                "--out",
                "o.png",
            ],
            "",
        );
        assert!(e.starts_with(message), "render: {}", &e[..e.len().min(300)]);
        assert!(!d.path().join("o.png").exists());
    }
}
