//! Recorded scanpaths through the exact Multi-FoE rules: parsing (CSV and JSON lines), stepping
//! with the core's [`Episode`], and the `replay` and `scanpath` subcommands of `cawm-train`.
//!
//! # Input
//!
//! One scanpath per record, in one of two formats. `--format auto` (the default) reads JSON lines
//! when the first non-blank character of the input is `{`, CSV otherwise.
//!
//! - **CSV** with a header naming the columns `task,start_col,start_row,actions`:
//!
//!   ```text
//!   task,start_col,start_row,actions
//!   0,7,13,44 44
//!   ```
//!
//!   `actions` holds action indices `0..81` separated by spaces (index `a` moves the gaze by
//!   `(dx, dy) = (a % 9 - 4, a / 9 - 4)`; 40 stays). Instead of `actions` the header may name a
//!   `fixations` column: the cells fixated after the start, as `col:row` separated by spaces
//!   (`0,7,13,11:13 15:13`). Consecutive fixations, the start included, differ by at most 4 on
//!   each axis, as one saccade can. Columns may come in any order and any letter case; other
//!   columns (a subject id, ...) are ignored. Fields may be quoted and are trimmed; lines with
//!   nothing but empty fields are skipped. An empty `actions` field is a scanpath with no
//!   saccade (only its step 0 is replayed).
//! - **JSON lines**: one object per line, `{"task":0,"start":[7,13],"actions":[44,44]}`, or with
//!   `"fixations":[[11,13],[15,13]]` instead of `"actions"`. Other keys are ignored; blank lines
//!   are skipped.
//!
//! Lists may also be separated by commas (`"44,44"`, `"11:13,15:13"`). `task` indexes the
//! manifest's `[[task]]` entries from 0. Every problem is an [`InputError`] naming the file, the
//! line (1-based, as an editor counts) and the field, e.g.
//! `scanpaths.csv:4: field 'actions': action 93 out of range (0..81)`.
//!
//! # Replay output
//!
//! One JSON object per line and step, with exactly these fields in this order:
//!
//! ```text
//! {"line":2,"task":0,"step":0,"col":7,"row":13,"reward":0.0,"terminated":false,"truncated":false}
//! {"line":2,"task":0,"step":1,"col":11,"row":13,"reward":0.0,"terminated":false,"truncated":false}
//! {"line":2,"task":0,"step":2,"col":15,"row":13,"reward":1.0,"terminated":true,"truncated":false}
//! ```
//!
//! `line` is the input line where the scanpath stands. Step 0 is the start cell (reward 0, both
//! flags false); step `k` is the gaze cell after the `k`-th saccade, with that saccade's reward
//! and the episode's flags, exactly as [`Episode::step`] gives them. A scanpath that goes on after
//! its episode ended (target met, or 25 steps taken) is cut there, with a warning on stderr.

use std::fmt;
use std::io::{self, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use cawm_core::assets::{AssetError, TaskSpec, read_manifest};
use cawm_core::env::{
    Action, Cell, Episode, GRID_COLS, GRID_ROWS, MAX_STEPS, NUM_ACTIONS, NUM_CELLS, Status,
};
use cawm_core::rng::Rng;
use serde::Serialize;
use serde_json::Value;

/// The CSV header that the `scanpath` subcommand writes and that `replay` documents.
pub const CSV_HEADER: &str = "task,start_col,start_row,actions";

/// The task manifest read when `--manifest` is not given, relative to the current directory.
pub const DEFAULT_MANIFEST: &str = "assets/tasks.toml";

/// One recorded scanpath: a task, a start cell and the saccades made from it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Scanpath {
    /// Input line where the scanpath stands (1-based); 0 when it was not read from a file.
    pub line: usize,
    /// Index of the task in the manifest (not yet checked against it).
    pub task: usize,
    /// The gaze cell before the first saccade.
    pub start: Cell,
    /// The saccades, in order (fixations are converted to actions when parsed).
    pub actions: Vec<Action>,
}

/// How a scanpath input is written.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// JSON lines when the first non-blank character is `{`, CSV otherwise.
    #[default]
    Auto,
    /// CSV with a `task,start_col,start_row,actions` (or `...,fixations`) header.
    Csv,
    /// One JSON object per line.
    Jsonl,
}

/// A scanpath input that cannot be used, located in the input.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct InputError {
    /// The input as the user named it (`<stdin>` for `-`).
    pub file: String,
    /// The line, 1-based; 0 when the problem is with the input as a whole (e.g. unreadable).
    pub line: usize,
    /// The column or key at fault, where there is one.
    pub field: Option<String>,
    /// What is wrong.
    pub message: String,
}

impl InputError {
    /// An error at `line` of `file`, in `field` where given.
    pub fn new(file: &str, line: usize, field: Option<&str>, message: impl Into<String>) -> Self {
        InputError {
            file: file.to_owned(),
            line,
            field: field.map(str::to_owned),
            message: message.into(),
        }
    }
}

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file)?;
        if self.line > 0 {
            write!(f, ":{}", self.line)?;
        }
        if let Some(field) = &self.field {
            write!(f, ": field '{field}'")?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for InputError {}

/// Why a `replay` or `scanpath` command failed.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Bad scanpath input (the message names file, line and field).
    #[error(transparent)]
    Input(#[from] InputError),
    /// The task manifest could not be read.
    #[error(transparent)]
    Manifest(#[from] AssetError),
    /// A command-line value that does not fit (e.g. `--task` past the manifest's end).
    #[error("{option}: {message}")]
    Option {
        /// The option, as typed (`--task`).
        option: &'static str,
        /// What is wrong with its value.
        message: String,
    },
    /// Standard output could not be written.
    #[error("cannot write the output: {0}")]
    Output(#[source] io::Error),
}

// ---------------------------------------------------------------------------------------------
// Values: the checks shared by both formats and the command line. Each returns the message only;
// callers add the file, line and field.

/// An integer field: `'x' is not an integer` otherwise.
fn parse_int(text: &str) -> Result<i64, String> {
    match text.trim() {
        "" => Err("empty, expected an integer".into()),
        t => t
            .parse::<i64>()
            .map_err(|_| format!("'{t}' is not an integer")),
    }
}

/// A task index, `>= 0` (the manifest's range is checked by [`task_target`]).
fn task_index(value: i64) -> Result<usize, String> {
    usize::try_from(value).map_err(|_| format!("task {value} is not a task index (0, 1, ...)"))
}

/// One grid coordinate on `axis` ("column" or "row") with `size` values.
fn grid_coord(value: i64, axis: &str, size: u8) -> Result<i32, String> {
    if (0..size as i64).contains(&value) {
        Ok(value as i32)
    } else {
        Err(format!("{axis} {value} is off the grid (0..{size})"))
    }
}

/// A cell from two integers: `cell (c, r) is off the 33x22 grid ...` otherwise.
fn cell_at(col: i64, row: i64) -> Result<Cell, String> {
    let off = || {
        format!(
            "cell ({col}, {row}) is off the {GRID_COLS}x{GRID_ROWS} grid (col 0..{GRID_COLS}, row 0..{GRID_ROWS})"
        )
    };
    let col = i32::try_from(col).map_err(|_| off())?;
    let row = i32::try_from(row).map_err(|_| off())?;
    Cell::new(col, row).map_err(|_| off())
}

/// An action index: `action 93 out of range (0..81)` otherwise.
fn action_at(value: i64) -> Result<Action, String> {
    u32::try_from(value)
        .ok()
        .and_then(|i| Action::new(i).ok())
        .ok_or_else(|| format!("action {value} out of range (0..{NUM_ACTIONS})"))
}

/// The items of a list field: separated by whitespace and/or commas.
fn items(text: &str) -> impl Iterator<Item = &str> {
    text.split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
}

/// Parse a list of action indices, e.g. `"44 44 40"` (whitespace- or comma-separated).
///
/// ```
/// use cawm_trainer::scanpath::parse_actions;
/// let a = parse_actions("44 40").unwrap();
/// assert_eq!(a[0].offset(), (4, 0));
/// assert_eq!(parse_actions("1 93").unwrap_err(), "action 93 out of range (0..81)");
/// ```
pub fn parse_actions(text: &str) -> Result<Vec<Action>, String> {
    items(text)
        .map(|t| {
            let v = t
                .parse::<i64>()
                .map_err(|_| format!("'{t}' is not an action index (an integer in 0..81)"))?;
            action_at(v)
        })
        .collect()
}

/// Parse a list of fixated cells, `col:row` each, e.g. `"11:13 15:13"`.
pub fn parse_fixations(text: &str) -> Result<Vec<Cell>, String> {
    items(text)
        .enumerate()
        .map(|(i, t)| {
            let bad = || format!("fixation {} '{t}' is not of the form col:row", i + 1);
            let (c, r) = t.split_once(':').ok_or_else(bad)?;
            let (c, r) = (c.parse::<i64>(), r.parse::<i64>());
            let (c, r) = c.ok().zip(r.ok()).ok_or_else(bad)?;
            cell_at(c, r).map_err(|m| format!("fixation {}: {m}", i + 1))
        })
        .collect()
}

/// Parse a cell written `col,row` (or `col:row`), as `--start` takes it.
///
/// ```
/// use cawm_trainer::scanpath::parse_cell;
/// assert_eq!(parse_cell("7,13").unwrap(), cawm_core::env::Cell::new(7, 13).unwrap());
/// assert!(parse_cell("33,0").is_err());
/// ```
pub fn parse_cell(text: &str) -> Result<Cell, String> {
    let bad = || format!("'{text}' is not a cell; expected col,row (e.g. 7,13)");
    let (c, r) = text.split_once([',', ':']).ok_or_else(bad)?;
    let c = c.trim().parse::<i64>().map_err(|_| bad())?;
    let r = r.trim().parse::<i64>().map_err(|_| bad())?;
    cell_at(c, r)
}

/// The actions that move the gaze from `start` through `fixations` in turn. Each fixation must
/// be at most 4 cells from the one before on each axis (the start comes before the first);
/// fixating the same cell again is the stay action (40). On the grid no such move is clipped, so
/// replaying the actions visits exactly these cells.
///
/// ```
/// use cawm_core::env::Cell;
/// use cawm_trainer::scanpath::fixations_to_actions;
/// let c = |col, row| Cell::new(col, row).unwrap();
/// let a = fixations_to_actions(c(7, 13), &[c(11, 13), c(11, 13), c(10, 9)]).unwrap();
/// assert_eq!(a.iter().map(|a| a.index()).collect::<Vec<_>>(), [44, 40, 3]);
/// assert!(fixations_to_actions(c(0, 0), &[c(5, 0)]).is_err());
/// ```
pub fn fixations_to_actions(start: Cell, fixations: &[Cell]) -> Result<Vec<Action>, String> {
    let mut from = start;
    let mut actions = Vec::with_capacity(fixations.len());
    for (i, &to) in fixations.iter().enumerate() {
        let dx = to.col() as i32 - from.col() as i32;
        let dy = to.row() as i32 - from.row() as i32;
        let action = Action::from_offset(dx, dy).map_err(|_| {
            let previous = if i == 0 { "the start" } else { "the previous fixation" };
            format!(
                "fixation {} {to} is {} columns and {} rows from {previous} {from}; one saccade moves at most 4 on each axis",
                i + 1,
                dx.abs(),
                dy.abs()
            )
        })?;
        actions.push(action);
        from = to;
    }
    Ok(actions)
}

// ---------------------------------------------------------------------------------------------
// Input files.

/// Read a scanpath input: a file, or standard input for `-`. Returns the name to use in messages
/// (`<stdin>` for `-`) and the text.
pub fn read_input(path: &Path) -> Result<(String, String), InputError> {
    let (name, bytes) = if path == Path::new("-") {
        let mut bytes = Vec::new();
        io::stdin()
            .read_to_end(&mut bytes)
            .map_err(|e| InputError::new("<stdin>", 0, None, format!("cannot read: {e}")))?;
        ("<stdin>".to_owned(), bytes)
    } else {
        let name = path.display().to_string();
        let bytes = std::fs::read(path)
            .map_err(|e| InputError::new(&name, 0, None, format!("cannot read: {e}")))?;
        (name, bytes)
    };
    match String::from_utf8(bytes) {
        Ok(text) => Ok((name, text)),
        Err(e) => {
            let good = &e.as_bytes()[..e.utf8_error().valid_up_to()];
            let line = 1 + good.iter().filter(|&&b| b == b'\n').count();
            Err(InputError::new(&name, line, None, "not valid UTF-8 text"))
        }
    }
}

/// Parse scanpaths written in `format`; `file` names the input in error messages. An input
/// without any scanpath is an error.
pub fn parse(text: &str, format: Format, file: &str) -> Result<Vec<Scanpath>, InputError> {
    let body = text.strip_prefix('\u{feff}').unwrap_or(text);
    let format = match format {
        Format::Auto if body.trim_start().starts_with('{') => Format::Jsonl,
        Format::Auto => Format::Csv,
        f => f,
    };
    match format {
        Format::Jsonl => parse_jsonl(text, file),
        _ => parse_csv(text, file),
    }
}

fn empty_input(file: &str) -> InputError {
    InputError::new(
        file,
        1,
        None,
        format!("empty input: expected a CSV header '{CSV_HEADER}' or JSON lines"),
    )
}

/// The header's column indices.
struct Columns {
    task: usize,
    start_col: usize,
    start_row: usize,
    /// The `actions` column, or the `fixations` one.
    moves: (usize, Moves),
}

#[derive(Clone, Copy)]
enum Moves {
    Actions,
    Fixations,
}

impl Moves {
    fn name(self) -> &'static str {
        match self {
            Moves::Actions => "actions",
            Moves::Fixations => "fixations",
        }
    }
}

fn csv_columns(header: &csv::StringRecord, file: &str, line: usize) -> Result<Columns, InputError> {
    let err = |m: String| InputError::new(file, line, None, m);
    let find = |name: &str| -> Result<Option<usize>, InputError> {
        let mut hits = header
            .iter()
            .enumerate()
            .filter(|(_, h)| h.eq_ignore_ascii_case(name));
        match (hits.next(), hits.next()) {
            (Some((i, _)), None) => Ok(Some(i)),
            (None, _) => Ok(None),
            (Some(_), Some(_)) => Err(err(format!(
                "header: column '{name}' appears more than once"
            ))),
        }
    };
    let need = |name: &str| {
        find(name)?.ok_or_else(|| {
            err(format!(
                "header: missing column '{name}' (expected '{CSV_HEADER}', or 'fixations' for 'actions')"
            ))
        })
    };
    let (task, start_col, start_row) = (need("task")?, need("start_col")?, need("start_row")?);
    let moves = match (find("actions")?, find("fixations")?) {
        (Some(i), None) => (i, Moves::Actions),
        (None, Some(i)) => (i, Moves::Fixations),
        (Some(_), Some(_)) => {
            return Err(err(
                "header: columns 'actions' and 'fixations' both present; give one".into(),
            ));
        }
        (None, None) => {
            return Err(err(format!(
                "header: missing column 'actions' (or 'fixations'); expected '{CSV_HEADER}'"
            )));
        }
    };
    Ok(Columns {
        task,
        start_col,
        start_row,
        moves,
    })
}

/// Locate a field's message: `file:line: field 'field': message`.
fn located<'a>(
    file: &'a str,
    line: usize,
    field: &'a str,
) -> impl FnOnce(String) -> InputError + 'a {
    move |m| InputError::new(file, line, Some(field), m)
}

/// The editor's line (1-based) of a CSV position. The `csv` crate's own line count skips blank
/// lines and counts CRLF oddly, and its byte offset points just past the previous record (before
/// the blank lines and line ends that follow it): skip those, then count.
fn csv_line(text: &str, pos: Option<&csv::Position>) -> usize {
    let Some(pos) = pos else { return 0 };
    let bytes = text.as_bytes();
    let mut start = (pos.byte() as usize).min(bytes.len());
    while start < bytes.len() && matches!(bytes[start], b'\r' | b'\n') {
        start += 1;
    }
    1 + bytes[..start].iter().filter(|&&b| b == b'\n').count()
}

fn csv_error(text: &str, file: &str, e: &csv::Error) -> InputError {
    let line = csv_line(text, e.position());
    InputError::new(file, line, None, format!("malformed CSV: {e}"))
}

/// Parse CSV scanpaths (see the [module docs](self) for the format).
pub fn parse_csv(text: &str, file: &str) -> Result<Vec<Scanpath>, InputError> {
    if text.trim_start_matches('\u{feff}').trim().is_empty() {
        return Err(empty_input(file));
    }
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let header = reader
        .headers()
        .map_err(|e| csv_error(text, file, &e))?
        .clone();
    let header_line = csv_line(text, header.position()).max(1);
    let cols = csv_columns(&header, file, header_line)?;

    let mut scanpaths = Vec::new();
    for record in reader.records() {
        let record = record.map_err(|e| csv_error(text, file, &e))?;
        if record.iter().all(str::is_empty) {
            continue;
        }
        let line = csv_line(text, record.position());
        if record.len() != header.len() {
            let (n, m) = (record.len(), header.len());
            return Err(match header.get(n) {
                Some(name) if n < m => InputError::new(
                    file,
                    line,
                    Some(name),
                    format!("missing (the line has {n} fields, the header {m})"),
                ),
                _ => InputError::new(
                    file,
                    line,
                    None,
                    format!("the line has {n} fields, the header only {m}"),
                ),
            });
        }
        let at = |field| located(file, line, field);
        let task = parse_int(&record[cols.task])
            .and_then(task_index)
            .map_err(at("task"))?;
        let col = parse_int(&record[cols.start_col])
            .and_then(|v| grid_coord(v, "column", GRID_COLS))
            .map_err(at("start_col"))?;
        let row = parse_int(&record[cols.start_row])
            .and_then(|v| grid_coord(v, "row", GRID_ROWS))
            .map_err(at("start_row"))?;
        let start = Cell::clipped(col, row); // both checked on the grid above
        let (i, moves) = cols.moves;
        let actions = match moves {
            Moves::Actions => parse_actions(&record[i]),
            Moves::Fixations => {
                parse_fixations(&record[i]).and_then(|cells| fixations_to_actions(start, &cells))
            }
        }
        .map_err(at(moves.name()))?;
        scanpaths.push(Scanpath {
            line,
            task,
            start,
            actions,
        });
    }
    if scanpaths.is_empty() {
        return Err(InputError::new(
            file,
            header_line,
            None,
            "no scanpath after the header",
        ));
    }
    Ok(scanpaths)
}

/// A JSON value in messages: short, as written.
fn shown(v: &Value) -> String {
    let s = v.to_string();
    if s.len() > 40 {
        format!("{}...", &s[..s.floor_char_boundary(37)])
    } else {
        s
    }
}

fn json_int(v: &Value) -> Result<i64, String> {
    v.as_i64()
        .ok_or_else(|| format!("expected an integer, found {}", shown(v)))
}

fn json_cell(v: &Value) -> Result<Cell, String> {
    match v.as_array().map(Vec::as_slice) {
        Some([c, r]) => cell_at(json_int(c)?, json_int(r)?),
        _ => Err(format!("expected [col, row], found {}", shown(v))),
    }
}

fn json_list(v: &Value) -> Result<&[Value], String> {
    v.as_array()
        .map(Vec::as_slice)
        .ok_or_else(|| format!("expected a list, found {}", shown(v)))
}

/// Parse JSON-lines scanpaths (see the [module docs](self) for the format).
pub fn parse_jsonl(text: &str, file: &str) -> Result<Vec<Scanpath>, InputError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut scanpaths = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        if raw.trim().is_empty() {
            continue;
        }
        let whole = |m: String| InputError::new(file, line, None, m);
        let value: Value = serde_json::from_str(raw).map_err(|e| {
            let message = e.to_string();
            let message = message
                .rsplit_once(" at line ")
                .map_or(&*message, |(m, _)| m);
            whole(format!("invalid JSON at column {}: {message}", e.column()))
        })?;
        let Value::Object(obj) = &value else {
            return Err(whole(format!(
                "expected a JSON object {{\"task\":..,\"start\":[col,row],\"actions\":[..]}}, found {}",
                shown(&value)
            )));
        };
        let at = |field| located(file, line, field);
        let get = |key: &str| {
            obj.get(key)
                .ok_or_else(|| InputError::new(file, line, Some(key), "missing"))
        };
        let task = json_int(get("task")?)
            .and_then(task_index)
            .map_err(at("task"))?;
        let start = json_cell(get("start")?).map_err(at("start"))?;
        let actions = match (obj.get("actions"), obj.get("fixations")) {
            (Some(v), None) => json_list(v)
                .and_then(|list| {
                    list.iter()
                        .enumerate()
                        .map(|(k, v)| {
                            json_int(v)
                                .map_err(|m| format!("step {}: {m}", k + 1))
                                .and_then(action_at)
                        })
                        .collect()
                })
                .map_err(at("actions"))?,
            (None, Some(v)) => json_list(v)
                .and_then(|list| {
                    let cells = list
                        .iter()
                        .enumerate()
                        .map(|(k, v)| json_cell(v).map_err(|m| format!("fixation {}: {m}", k + 1)))
                        .collect::<Result<Vec<_>, _>>()?;
                    fixations_to_actions(start, &cells)
                })
                .map_err(at("fixations"))?,
            (Some(_), Some(_)) => {
                return Err(whole(
                    "both 'actions' and 'fixations' given; give one".into(),
                ));
            }
            (None, None) => {
                return Err(InputError::new(
                    file,
                    line,
                    Some("actions"),
                    "missing (give 'actions' or 'fixations')",
                ));
            }
        };
        scanpaths.push(Scanpath {
            line,
            task,
            start,
            actions,
        });
    }
    if scanpaths.is_empty() {
        return Err(empty_input(file));
    }
    Ok(scanpaths)
}

/// The target of task `task`, or `task 20 out of range (0..20 in assets/tasks.toml)`.
pub fn task_target(tasks: &[TaskSpec], task: usize, manifest: &Path) -> Result<Cell, String> {
    tasks.get(task).map(|t| t.target).ok_or_else(|| {
        format!(
            "task {task} out of range (0..{} in {})",
            tasks.len(),
            manifest.display()
        )
    })
}

// ---------------------------------------------------------------------------------------------
// Stepping.

/// One step of a replayed scanpath, as the core's [`Episode`] gave it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepRecord {
    /// 0 for the start cell, `k` after the `k`-th saccade.
    pub step: u8,
    /// The gaze cell.
    pub cell: Cell,
    /// The step's reward (0 at step 0).
    pub reward: f32,
    /// The saccade met the target: the episode ended.
    pub terminated: bool,
    /// The step budget ran out without the target: the episode ended.
    pub truncated: bool,
}

/// A scanpath run through the rules.
#[derive(Clone, Debug, PartialEq)]
pub struct Replay {
    /// Step 0 (the start) and one record per saccade played.
    pub steps: Vec<StepRecord>,
    /// How the episode stands after the last saccade played.
    pub status: Status,
    /// Saccades given after the episode ended, not played.
    pub unplayed: usize,
}

impl Replay {
    /// The step whose saccade met the target, if one did.
    pub fn hit_step(&self) -> Option<u8> {
        self.steps.iter().find(|s| s.terminated).map(|s| s.step)
    }
}

/// Run `actions` from `start` with the core's [`Episode`] for the given target, stopping where
/// the episode ends.
///
/// ```
/// use cawm_core::env::{Action, Cell, Status};
/// use cawm_trainer::scanpath::replay;
/// let c = |col, row| Cell::new(col, row).unwrap();
/// let right4 = Action::from_offset(4, 0).unwrap();
/// let r = replay(c(7, 13), c(15, 13), &[right4, right4, right4]);
/// assert_eq!(r.steps.len(), 3); // step 0, then (11,13), then (15,13): hit
/// assert_eq!((r.status, r.unplayed, r.hit_step()), (Status::Terminated, 1, Some(2)));
/// ```
pub fn replay(start: Cell, target: Cell, actions: &[Action]) -> Replay {
    let mut episode = Episode::new(target, start);
    let mut steps = Vec::with_capacity(actions.len().min(MAX_STEPS as usize) + 1);
    steps.push(StepRecord {
        step: 0,
        cell: start,
        reward: 0.0,
        terminated: false,
        truncated: false,
    });
    for &action in actions {
        // The only error is stepping past the end: that is where the replay stops.
        let Ok(s) = episode.step(action) else { break };
        steps.push(StepRecord {
            step: episode.steps(),
            cell: s.cell,
            reward: s.reward,
            terminated: s.terminated,
            truncated: s.truncated,
        });
    }
    Replay {
        unplayed: actions.len() + 1 - steps.len(),
        steps,
        status: episode.status(),
    }
}

/// The warning for a scanpath that goes on after its episode ended, if it does.
pub fn overrun_warning(file: &str, scanpath: &Scanpath, replay: &Replay) -> Option<String> {
    if replay.unplayed == 0 {
        return None;
    }
    let last = replay.steps.len() - 1;
    let why = match replay.status {
        Status::Terminated => "the target was met",
        _ => "the 25-step budget ran out",
    };
    let n = replay.unplayed;
    let at = match scanpath.line {
        0 => file.to_owned(),
        line => format!("{file}:{line}"),
    };
    Some(format!(
        "{at}: the episode ended at step {last} ({why}); {n} more saccade{} ignored",
        if n == 1 { "" } else { "s" },
    ))
}

/// One line of `replay`'s output; the field order is the documented one.
#[derive(Serialize)]
struct StepLine {
    line: usize,
    task: usize,
    step: u8,
    col: u8,
    row: u8,
    reward: f32,
    terminated: bool,
    truncated: bool,
}

/// Write a replay as JSON lines, one per step (see the [module docs](self)).
pub fn write_replay(out: &mut dyn Write, scanpath: &Scanpath, replay: &Replay) -> io::Result<()> {
    for s in &replay.steps {
        let line = StepLine {
            line: scanpath.line,
            task: scanpath.task,
            step: s.step,
            col: s.cell.col(),
            row: s.cell.row(),
            reward: s.reward,
            terminated: s.terminated,
            truncated: s.truncated,
        };
        serde_json::to_writer(&mut *out, &line).map_err(io::Error::from)?;
        out.write_all(b"\n")?;
    }
    Ok(())
}

/// Write scanpaths as CSV, header first, actions as indices.
pub fn write_csv(out: &mut dyn Write, scanpaths: &[Scanpath]) -> io::Result<()> {
    writeln!(out, "{CSV_HEADER}")?;
    for s in scanpaths {
        let actions: Vec<String> = s.actions.iter().map(|a| a.index().to_string()).collect();
        writeln!(
            out,
            "{},{},{},{}",
            s.task,
            s.start.col(),
            s.start.row(),
            actions.join(" ")
        )?;
    }
    Ok(())
}

/// A uniformly random scanpath of task `task`, played until its episode ends.
///
/// Determined by `seed` alone: `Rng::seed(seed)` first draws the start cell as the row-major
/// index `below(726)` (only when `start` is `None`), then one action `below(81)` per step.
pub fn random_scanpath(task: usize, target: Cell, start: Option<Cell>, seed: u64) -> Scanpath {
    let mut rng = Rng::seed(seed);
    let start = start.unwrap_or_else(|| {
        let i = rng.below(NUM_CELLS as u32) as i32;
        Cell::clipped(i % GRID_COLS as i32, i / GRID_COLS as i32)
    });
    let mut episode = Episode::new(target, start);
    let mut actions = Vec::new();
    while !episode.is_done() {
        let action = Action::new(rng.below(NUM_ACTIONS as u32)).expect("below(81) is an action");
        actions.push(action);
        episode.step(action).expect("the episode is running");
    }
    Scanpath {
        line: 0,
        task,
        start,
        actions,
    }
}

// ---------------------------------------------------------------------------------------------
// Subcommands.

/// `cawm-train replay`: run recorded scanpaths through the exact rules.
#[derive(Clone, Debug, clap::Args)]
#[command(
    after_help = "Input: CSV with header task,start_col,start_row,actions (actions: \
space-separated indices 0..81; or a 'fixations' column of space-separated col:row cells after \
the start), or JSON lines {\"task\":3,\"start\":[col,row],\"actions\":[..]} (or \"fixations\":\
[[c,r],..]).\nOutput: one JSON object per step: line, task, step, col, row, reward, terminated, \
truncated; step 0 is the start cell (reward 0, both flags false)."
)]
pub struct ReplayArgs {
    /// Scanpath file (CSV or JSON lines); `-` reads standard input.
    #[arg(value_name = "FILE|-")]
    pub input: PathBuf,
    /// Task manifest (scene files and target cells).
    #[arg(long, default_value = DEFAULT_MANIFEST)]
    pub manifest: PathBuf,
    /// Input format; `auto` reads JSON lines when the input starts with `{`, CSV otherwise.
    #[arg(long, value_enum, default_value_t = Format::Auto)]
    pub format: Format,
}

/// Map a failed write: a closed pipe (`| head`) ends the output quietly.
fn output(result: io::Result<()>) -> Result<(), Error> {
    match result {
        Err(e) if e.kind() == io::ErrorKind::BrokenPipe => Ok(()),
        r => r.map_err(Error::Output),
    }
}

/// Run `replay`: every scanpath is parsed and checked before any output, so that a bad input
/// prints nothing on `out`. Warnings go to `warn`.
pub fn replay_command(
    args: &ReplayArgs,
    out: &mut dyn Write,
    warn: &mut dyn Write,
) -> Result<(), Error> {
    let tasks = read_manifest(&args.manifest)?;
    let (file, text) = read_input(&args.input)?;
    let scanpaths = parse(&text, args.format, &file)?;
    let targets = scanpaths
        .iter()
        .map(|s| {
            task_target(&tasks, s.task, &args.manifest)
                .map_err(|m| InputError::new(&file, s.line, Some("task"), m))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut out = BufWriter::new(out);
    output((|| {
        for (s, &target) in scanpaths.iter().zip(&targets) {
            let r = replay(s.start, target, &s.actions);
            write_replay(&mut out, s, &r)?;
            if let Some(w) = overrun_warning(&file, s, &r) {
                out.flush()?;
                writeln!(warn, "warning: {w}")?;
            }
        }
        out.flush()
    })())
}

/// The policy that `cawm-train scanpath` follows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Policy {
    /// Uniformly random actions.
    #[default]
    Random,
}

/// `cawm-train scanpath`: write one generated scanpath, as CSV, to standard output.
#[derive(Clone, Debug, clap::Args)]
pub struct ScanpathArgs {
    /// Task index in the manifest (from 0).
    #[arg(long)]
    pub task: usize,
    /// Seed of the core's PRNG (start cell, if not given, then the actions).
    #[arg(long)]
    pub seed: u64,
    /// How actions are chosen.
    #[arg(long, value_enum, default_value_t = Policy::Random)]
    pub policy: Policy,
    /// Start cell `col,row`; drawn uniformly from the seed when not given.
    #[arg(long, value_name = "COL,ROW", value_parser = parse_cell)]
    pub start: Option<Cell>,
    /// Task manifest (scene files and target cells).
    #[arg(long, default_value = DEFAULT_MANIFEST)]
    pub manifest: PathBuf,
}

/// Run `scanpath`: one random scanpath until its episode ends, as CSV with the header.
pub fn scanpath_command(args: &ScanpathArgs, out: &mut dyn Write) -> Result<(), Error> {
    let tasks = read_manifest(&args.manifest)?;
    let target =
        task_target(&tasks, args.task, &args.manifest).map_err(|message| Error::Option {
            option: "--task",
            message,
        })?;
    let Policy::Random = args.policy;
    let s = random_scanpath(args.task, target, args.start, args.seed);
    output(write_csv(out, &[s]).and_then(|()| out.flush()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(col: i32, row: i32) -> Cell {
        Cell::new(col, row).unwrap()
    }

    fn idx(actions: &[Action]) -> Vec<usize> {
        actions.iter().map(|a| a.index()).collect()
    }

    const CSV: &str = "task,start_col,start_row,actions\n0,7,13,44 44\n3,0,0,\n";

    /// The error of parsing `text` as `format`, as (line, field, message).
    fn err(text: &str, format: Format) -> (usize, Option<String>, String) {
        let e = parse(text, format, "t.csv").unwrap_err();
        assert!(e.to_string().starts_with("t.csv"), "{e}");
        (e.line, e.field, e.message)
    }

    fn field(s: &str) -> Option<String> {
        Some(s.to_owned())
    }

    #[test]
    fn csv_with_actions_parses_with_line_numbers() {
        let s = parse(CSV, Format::Auto, "t.csv").unwrap();
        assert_eq!(
            s,
            [
                Scanpath {
                    line: 2,
                    task: 0,
                    start: c(7, 13),
                    actions: vec![Action::new(44).unwrap(); 2],
                },
                Scanpath {
                    line: 3,
                    task: 3,
                    start: c(0, 0),
                    actions: vec![],
                },
            ]
        );
    }

    #[test]
    fn csv_tolerates_quotes_crlf_bom_extra_columns_and_blank_lines() {
        let text = "\u{feff}\"\",\"Task\",\"start_row\",\"start_col\",\"subject\",\"actions\"\r\n\
                    \r\n\"1\",2,13,7,\"monkey A\",\"44, 44\"\r\n,,,,,\r\n";
        let s = parse_csv(text, "t.csv").unwrap();
        assert_eq!(s.len(), 1);
        assert_eq!((s[0].line, s[0].task, s[0].start), (3, 2, c(7, 13)));
        assert_eq!(idx(&s[0].actions), [44, 44]);
    }

    #[test]
    fn csv_lines_are_the_editors_with_blank_lines_crlf_and_quoted_newlines() {
        let lines = |text: &str| -> Vec<usize> {
            parse_csv(text, "t")
                .unwrap()
                .iter()
                .map(|s| s.line)
                .collect()
        };
        let h = "task,start_col,start_row,actions";
        assert_eq!(lines(&format!("{h}\n0,1,1,3\n\n\n0,1,1,3\n")), [2, 5]);
        assert_eq!(lines(&format!("\n{h}\r\n0,1,1,3\r\n\r\n0,1,1,3")), [3, 5]);
        assert_eq!(lines(&format!("{h}\n0,1,1,\"3\n4\"\n0,1,1,3\n")), [2, 4]);
        let e = parse_csv(
            &format!("\u{feff}{h}\r\n\r\n0,1,1,3\r\n\r\n\r\n0,1,1,93\r\n"),
            "t",
        );
        assert_eq!(e.unwrap_err().line, 6);
    }

    #[test]
    fn csv_with_fixations_becomes_actions() {
        let text = "task,start_col,start_row,fixations\n0,7,13,11:13 11:13 10:9\n";
        let s = parse(text, Format::Csv, "t.csv").unwrap();
        assert_eq!(idx(&s[0].actions), [44, 40, 3]);
    }

    #[test]
    fn jsonl_with_actions_and_fixations_parses() {
        let text = "{\"task\":3,\"start\":[7,13],\"actions\":[44,40]}\n\n\
                    {\"start\":[0,0],\"fixations\":[[1,1],[5,5]],\"task\":0,\"who\":\"B\"}\r\n";
        let s = parse(text, Format::Auto, "t.jsonl").unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!((s[0].line, s[0].task, s[0].start), (1, 3, c(7, 13)));
        assert_eq!(idx(&s[0].actions), [44, 40]);
        assert_eq!((s[1].line, s[1].task, s[1].start), (3, 0, c(0, 0)));
        assert_eq!(idx(&s[1].actions), [50, 80]);
    }

    #[test]
    fn fixations_further_than_one_saccade_are_rejected() {
        let e = fixations_to_actions(c(7, 13), &[c(11, 13), c(16, 12)]).unwrap_err();
        assert!(
            e.contains("fixation 2 (16, 12)") && e.contains("5 columns") && e.contains("(11, 13)"),
            "{e}"
        );
        let e = fixations_to_actions(c(7, 13), &[c(7, 8)]).unwrap_err();
        assert!(e.contains("fixation 1") && e.contains("the start"), "{e}");
    }

    #[test]
    fn every_bad_csv_names_its_line_and_field() {
        let h = "task,start_col,start_row,actions\n";
        let cases: &[(String, usize, Option<&str>, &str)] = &[
            (
                format!("{h}0,1,1,3\n0,1,1,3 93\n"),
                3,
                Some("actions"),
                "action 93 out of range (0..81)",
            ),
            (
                format!("{h}0,1,1,3 x\n"),
                2,
                Some("actions"),
                "'x' is not an action index",
            ),
            (
                format!("{h}0,1,1,-1\n"),
                2,
                Some("actions"),
                "action -1 out of range",
            ),
            (
                format!("{h}1.5,1,1,3\n"),
                2,
                Some("task"),
                "'1.5' is not an integer",
            ),
            (
                format!("{h}-1,1,1,3\n"),
                2,
                Some("task"),
                "task -1 is not a task index",
            ),
            (format!("{h},1,1,3\n"), 2, Some("task"), "empty"),
            (
                format!("{h}0,33,1,3\n"),
                2,
                Some("start_col"),
                "column 33 is off the grid (0..33)",
            ),
            (
                format!("{h}0,1,22,3\n"),
                2,
                Some("start_row"),
                "row 22 is off the grid (0..22)",
            ),
            (
                format!("{h}0,1,x,3\n"),
                2,
                Some("start_row"),
                "'x' is not an integer",
            ),
            (
                format!("{h}0,1,1\n"),
                2,
                Some("actions"),
                "missing (the line has 3 fields, the header 4)",
            ),
            (format!("{h}0,1,1,3,4\n"), 2, None, "5 fields"),
            (
                "task,start_col,start_row,fixations\n0,1,1,2:2 9:2\n".into(),
                2,
                Some("fixations"),
                "fixation 2 (9, 2) is 7 columns",
            ),
            (
                "task,start_col,start_row,fixations\n0,1,1,2:2 40:2\n".into(),
                2,
                Some("fixations"),
                "fixation 2: cell (40, 2) is off",
            ),
            (
                "task,start_col,start_row,fixations\n0,1,1,2-2\n".into(),
                2,
                Some("fixations"),
                "fixation 1 '2-2' is not of the form col:row",
            ),
            (
                "task,start_col,actions\n0,1,3\n".into(),
                1,
                None,
                "missing column 'start_row'",
            ),
            (
                "task,start_col,start_row\n0,1,1\n".into(),
                1,
                None,
                "missing column 'actions'",
            ),
            (
                "task,start_col,start_row,actions,fixations\n".into(),
                1,
                None,
                "both present",
            ),
            (
                "task,task,start_col,start_row,actions\n".into(),
                1,
                None,
                "'task' appears more than once",
            ),
            ("0,1,1,3\n".into(), 1, None, "missing column 'task'"),
            (h.into(), 1, None, "no scanpath"),
            ("".into(), 1, None, "empty input"),
            (" \n\n".into(), 1, None, "empty input"),
        ];
        for (text, line, f, message) in cases {
            let (l, got_field, got) = err(text, Format::Auto);
            assert_eq!((l, got_field.as_deref()), (*line, *f), "{text:?}: {got}");
            assert!(got.contains(message), "{text:?}: {got:?} lacks {message:?}");
        }
    }

    #[test]
    fn every_bad_jsonl_names_its_line_and_field() {
        let ok = "{\"task\":0,\"start\":[1,1],\"actions\":[3]}\n";
        let cases: &[(String, usize, Option<&str>, &str)] = &[
            (
                format!("{ok}{{\"task\":0,\"start\":[1,1],\"actions\":[3,93]}}"),
                2,
                Some("actions"),
                "action 93 out of range (0..81)",
            ),
            (
                format!("{ok}{{\"task\":0,\"start\":[1,1],\"actions\":[3,\"4\"]}}"),
                2,
                Some("actions"),
                "step 2: expected an integer, found \"4\"",
            ),
            (
                format!("{ok}{{\"task\":0,\"start\":[1,1],\"actions\":3}}"),
                2,
                Some("actions"),
                "expected a list",
            ),
            (
                format!("{ok}{{\"task\":0.5,\"start\":[1,1],\"actions\":[]}}"),
                2,
                Some("task"),
                "expected an integer, found 0.5",
            ),
            (
                format!("{ok}{{\"start\":[1,1],\"actions\":[]}}"),
                2,
                Some("task"),
                "missing",
            ),
            (
                format!("{ok}{{\"task\":0,\"actions\":[]}}"),
                2,
                Some("start"),
                "missing",
            ),
            (
                format!("{ok}{{\"task\":0,\"start\":[1],\"actions\":[]}}"),
                2,
                Some("start"),
                "expected [col, row]",
            ),
            (
                format!("{ok}{{\"task\":0,\"start\":[1,22],\"actions\":[]}}"),
                2,
                Some("start"),
                "cell (1, 22) is off the 33x22 grid",
            ),
            (
                format!("{ok}{{\"task\":0,\"start\":[1,1]}}"),
                2,
                Some("actions"),
                "missing",
            ),
            (
                format!("{ok}{{\"task\":0,\"start\":[1,1],\"fixations\":[[2,2],[2]]}}"),
                2,
                Some("fixations"),
                "fixation 2: expected [col, row]",
            ),
            (
                format!("{ok}{{\"task\":0,\"start\":[1,1],\"fixations\":[[6,1]]}}"),
                2,
                Some("fixations"),
                "fixation 1 (6, 1) is 5 columns",
            ),
            (
                format!("{ok}{{\"task\":0,\"start\":[1,1],\"actions\":[],\"fixations\":[]}}"),
                2,
                None,
                "both",
            ),
            (format!("{ok}{{\"task\":0,"), 2, None, "invalid JSON"),
            (format!("{ok}[1,2]"), 2, None, "expected a JSON object"),
        ];
        for (text, line, f, message) in cases {
            let (l, got_field, got) = err(text, Format::Jsonl);
            assert_eq!((l, got_field.as_deref()), (*line, *f), "{text:?}: {got}");
            assert!(got.contains(message), "{text:?}: {got:?} lacks {message:?}");
        }
        assert_eq!(err("\n \n", Format::Jsonl).0, 1);
        // Forced CSV on JSON text: the header check speaks.
        assert!(err(ok, Format::Csv).2.contains("missing column 'task'"));
    }

    #[test]
    fn messages_read_file_line_field_message() {
        let e = parse(
            "task,start_col,start_row,actions\n0,1,1,93\n",
            Format::Csv,
            "s.csv",
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "s.csv:2: field 'actions': action 93 out of range (0..81)"
        );
        assert_eq!(
            InputError::new("x", 0, None, "cannot read").to_string(),
            "x: cannot read"
        );
        assert_eq!(e.field, field("actions"));
    }

    #[test]
    fn replay_records_step_zero_then_each_step_and_stops_at_the_end() {
        let right4 = Action::from_offset(4, 0).unwrap();
        let r = replay(c(13, 13), c(15, 13), &[right4, right4]);
        // (13,13) -> (17,13) passes through (15,13): hit on step 1, one saccade left over.
        assert_eq!(r.steps.len(), 2);
        assert_eq!(
            r.steps[0],
            StepRecord {
                step: 0,
                cell: c(13, 13),
                reward: 0.0,
                terminated: false,
                truncated: false
            }
        );
        assert_eq!(
            r.steps[1],
            StepRecord {
                step: 1,
                cell: c(17, 13),
                reward: 1.0,
                terminated: true,
                truncated: false
            }
        );
        assert_eq!((r.unplayed, r.hit_step()), (1, Some(1)));
        let s = Scanpath {
            line: 7,
            task: 0,
            start: c(13, 13),
            actions: vec![right4; 2],
        };
        let w = overrun_warning("f", &s, &r).unwrap();
        assert!(
            w.starts_with("f:7: the episode ended at step 1 (the target was met)"),
            "{w}"
        );

        let r = replay(c(0, 0), c(20, 20), &[Action::STAY; 30]);
        assert_eq!(
            (r.steps.len(), r.unplayed, r.status),
            (26, 5, Status::Truncated)
        );
        assert!(r.steps[25].truncated && !r.steps[24].truncated);
        assert!(overrun_warning("f", &s, &r).unwrap().contains("budget"));
        let r = replay(c(0, 0), c(20, 20), &[]);
        assert_eq!(
            (r.steps.len(), r.status, r.unplayed),
            (1, Status::Running, 0)
        );
    }

    #[test]
    fn replay_writes_the_documented_json_lines() {
        let s = &parse(CSV, Format::Csv, "t.csv").unwrap()[0];
        let r = replay(s.start, c(15, 13), &s.actions);
        let mut out = Vec::new();
        write_replay(&mut out, s, &r).unwrap();
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "{\"line\":2,\"task\":0,\"step\":0,\"col\":7,\"row\":13,\"reward\":0.0,\"terminated\":false,\"truncated\":false}\n\
             {\"line\":2,\"task\":0,\"step\":1,\"col\":11,\"row\":13,\"reward\":0.0,\"terminated\":false,\"truncated\":false}\n\
             {\"line\":2,\"task\":0,\"step\":2,\"col\":15,\"row\":13,\"reward\":1.0,\"terminated\":true,\"truncated\":false}\n"
        );
    }

    #[test]
    fn random_scanpath_is_seeded_plays_to_the_end_and_round_trips_through_csv() {
        let target = c(15, 13);
        let a = random_scanpath(0, target, None, 5);
        assert_eq!(a, random_scanpath(0, target, None, 5));
        assert_ne!(a, random_scanpath(0, target, None, 6));
        let r = replay(a.start, target, &a.actions);
        assert_eq!(r.unplayed, 0);
        assert_ne!(r.status, Status::Running);
        let b = random_scanpath(0, target, Some(c(15, 13)), 5);
        assert_eq!(
            (b.start, b.actions.len()),
            (c(15, 13), 1),
            "from the target: one step"
        );

        let mut csv = Vec::new();
        write_csv(&mut csv, std::slice::from_ref(&a)).unwrap();
        let back = parse(std::str::from_utf8(&csv).unwrap(), Format::Auto, "x").unwrap();
        assert_eq!(back, [Scanpath { line: 2, ..a }]);
    }

    #[test]
    fn cells_and_lists_parse_from_the_command_line() {
        assert_eq!(parse_cell(" 7 , 13").unwrap(), c(7, 13));
        assert_eq!(parse_cell("7:13").unwrap(), c(7, 13));
        assert!(parse_cell("7").unwrap_err().contains("expected col,row"));
        assert!(
            parse_cell("-1,0")
                .unwrap_err()
                .contains("off the 33x22 grid")
        );
        assert_eq!(idx(&parse_actions(" 1,2  3 ").unwrap()), [1, 2, 3]);
        assert_eq!(parse_fixations("1:1, 2:2").unwrap(), [c(1, 1), c(2, 2)]);
    }
}
