//! Recorded scanpaths in: parsing CSV and JSON lines into [`Scanpath`]s, and writing them back
//! as CSV.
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
//!   columns (a subject id, ...) are ignored. Fields may be quoted (RFC 4180, read strictly by
//!   [`crate::csv`]: a quote that never closes is an error, not a field that swallows the rows
//!   after it) and are trimmed; lines with nothing but empty fields are skipped. An empty
//!   `actions` field is a scanpath with no saccade (only its step 0 is replayed).
//! - **JSON lines**: one object per line, `{"task":0,"start":[7,13],"actions":[44,44]}`, or with
//!   `"fixations":[[11,13],[15,13]]` instead of `"actions"`. Other keys are ignored; blank lines
//!   are skipped; a key given twice in one object is an error ([`crate::json`]).
//!
//! Both formats: an optional byte-order mark; lines ended by LF, CRLF or a lone CR
//! ([`crate::lines`]). Lists may also be separated by commas (`"44,44"`, `"11:13,15:13"`).
//! `task` indexes the manifest's `[[task]]` entries from 0. Every problem is an [`InputError`]
//! naming the file, the line (1-based, as an editor counts) and the field, e.g.
//! `scanpaths.csv:4: field 'actions': action 93 out of range (0..81)`; it quotes at most a short
//! [`excerpt`] of the input. Reading is one pass over the text: linear in its size.

use std::fmt;
use std::io::{self, Read, Write};
use std::path::Path;

use cawm_core::env::{Action, Cell, GRID_COLS, GRID_ROWS, NUM_ACTIONS};
use serde_json::Value;

use crate::{csv, json, lines};

/// The CSV header that the `scanpath` subcommand writes and that `replay` documents.
pub const CSV_HEADER: &str = "task,start_col,start_row,actions";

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

// ---------------------------------------------------------------------------------------------
// Values: the checks shared by both formats and the command line. Each returns the message only;
// callers add the file, line and field.

/// The longest excerpt of an input's text that a message quotes, in characters.
const EXCERPT_CHARS: usize = 40;

/// `text` as a message quotes it: at most [`EXCERPT_CHARS`] characters (then `...` and the
/// length), control characters escaped, so that a message stays one short line whatever the
/// field holds.
///
/// ```
/// use cawm_scanpath::input::excerpt;
/// assert_eq!(excerpt("7x"), "7x");
/// assert_eq!(excerpt("a\nb"), "a\\nb");
/// assert_eq!(excerpt(&"9".repeat(10_000_000)), format!("{}... (10000000 bytes)", "9".repeat(37)));
/// ```
pub fn excerpt(text: &str) -> String {
    let escape = |c: char| -> String {
        if c.is_control() {
            c.escape_default().collect()
        } else {
            c.to_string()
        }
    };
    if text.chars().nth(EXCERPT_CHARS).is_none() {
        text.chars().map(escape).collect()
    } else {
        let head: String = text.chars().take(EXCERPT_CHARS - 3).map(escape).collect();
        format!("{head}... ({} bytes)", text.len())
    }
}

/// An integer field: `'x' is not an integer` otherwise.
fn parse_int(text: &str) -> Result<i64, String> {
    match text.trim() {
        "" => Err("empty, expected an integer".into()),
        t => t
            .parse::<i64>()
            .map_err(|_| format!("'{}' is not an integer", excerpt(t))),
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
/// use cawm_scanpath::input::parse_actions;
/// let a = parse_actions("44 40").unwrap();
/// assert_eq!(a[0].offset(), (4, 0));
/// assert_eq!(parse_actions("1 93").unwrap_err(), "action 93 out of range (0..81)");
/// ```
pub fn parse_actions(text: &str) -> Result<Vec<Action>, String> {
    items(text)
        .map(|t| {
            let v = t.parse::<i64>().map_err(|_| {
                format!(
                    "'{}' is not an action index (an integer in 0..81)",
                    excerpt(t)
                )
            })?;
            action_at(v)
        })
        .collect()
}

/// Parse a list of fixated cells, `col:row` each, e.g. `"11:13 15:13"`.
pub fn parse_fixations(text: &str) -> Result<Vec<Cell>, String> {
    items(text)
        .enumerate()
        .map(|(i, t)| {
            let bad = || {
                format!(
                    "fixation {} '{}' is not of the form col:row",
                    i + 1,
                    excerpt(t)
                )
            };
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
/// use cawm_scanpath::input::parse_cell;
/// assert_eq!(parse_cell("7,13").unwrap(), cawm_core::env::Cell::new(7, 13).unwrap());
/// assert!(parse_cell("33,0").is_err());
/// ```
pub fn parse_cell(text: &str) -> Result<Cell, String> {
    let bad = || {
        format!(
            "'{}' is not a cell; expected col,row (e.g. 7,13)",
            excerpt(text)
        )
    };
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
/// use cawm_scanpath::input::fixations_to_actions;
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
            let line = 1 + lines::count_line_ends(good);
            Err(InputError::new(&name, line, None, "not valid UTF-8 text"))
        }
    }
}

/// Read and parse a scanpath file (`-` for standard input): [`read_input`], then [`parse`].
pub fn read_scanpaths(path: &Path, format: Format) -> Result<Vec<Scanpath>, InputError> {
    let (file, text) = read_input(path)?;
    parse(&text, format, &file)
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

fn csv_columns(header: &[&str], file: &str, line: usize) -> Result<Columns, InputError> {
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

/// Parse CSV scanpaths (see the [module docs](self) for the format). The CSV itself is read
/// strictly ([`crate::csv`]): an unterminated quote is an error at the line where it opened.
pub fn parse_csv(text: &str, file: &str) -> Result<Vec<Scanpath>, InputError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let malformed = |e: csv::CsvError| {
        InputError::new(file, e.line, None, format!("malformed CSV: {}", e.message))
    };
    let mut records = csv::Reader::new(text).filter(|r| !matches!(r, Ok(r) if r.is_blank()));
    let Some(header) = records.next() else {
        return Err(empty_input(file));
    };
    let header = header.map_err(malformed)?;
    let header_line = header.line;
    let names: Vec<&str> = header.fields.iter().map(|f| f.trim()).collect();
    let cols = csv_columns(&names, file, header_line)?;

    let mut scanpaths = Vec::new();
    for record in records {
        let record = record.map_err(malformed)?;
        let line = record.line;
        let record: Vec<&str> = record.fields.iter().map(|f| f.trim()).collect();
        if record.len() != names.len() {
            let (n, m) = (record.len(), names.len());
            return Err(match names.get(n) {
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
        let task = parse_int(record[cols.task])
            .and_then(task_index)
            .map_err(at("task"))?;
        let col = parse_int(record[cols.start_col])
            .and_then(|v| grid_coord(v, "column", GRID_COLS))
            .map_err(at("start_col"))?;
        let row = parse_int(record[cols.start_row])
            .and_then(|v| grid_coord(v, "row", GRID_ROWS))
            .map_err(at("start_row"))?;
        let start = Cell::clipped(col, row); // both checked on the grid above
        let (i, moves) = cols.moves;
        let actions = match moves {
            Moves::Actions => parse_actions(record[i]),
            Moves::Fixations => {
                parse_fixations(record[i]).and_then(|cells| fixations_to_actions(start, &cells))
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
    excerpt(&v.to_string())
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
    for (line, raw) in lines::numbered(text) {
        if raw.trim().is_empty() {
            continue;
        }
        let whole = |m: String| InputError::new(file, line, None, m);
        let value = json::from_str(raw).map_err(|e| {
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
        // Forced CSV on JSON text: its quotes are not CSV's.
        let (l, _, m) = err(ok, Format::Csv);
        assert_eq!(
            (l, m.contains("quote inside an unquoted field")),
            (1, true),
            "{m}"
        );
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

    #[test]
    fn an_unterminated_quote_is_an_error_at_its_line_not_a_swallowed_file() {
        let h = "task,start_col,start_row,actions\n";
        let e = parse(
            &format!("{h}0,1,1,3\n0,1,1,\"3 4\n0,1,1,3\n0,1,1,3\n"),
            Format::Auto,
            "t.csv",
        )
        .unwrap_err();
        assert_eq!(e.line, 3);
        assert!(
            e.to_string()
                .starts_with("t.csv:3: malformed CSV: a quote opened"),
            "{e}"
        );
        let (l, _, m) = err(&format!("{h}0,1,1,3\"4\n"), Format::Csv);
        assert_eq!((l, m.contains("quote inside an unquoted field")), (2, true));
        let (l, _, m) = err(&format!("{h}0,1,1,\"3\"4\n"), Format::Csv);
        assert_eq!((l, m.contains("text after its closing quote")), (2, true));
    }

    #[test]
    fn cr_only_lf_and_crlf_files_give_the_same_lines() {
        let rows = [
            "task,start_col,start_row,actions",
            "0,1,1,3",
            "",
            "0,1,1,3 93",
        ];
        for end in ["\n", "\r\n", "\r"] {
            let text = rows.join(end);
            let (l, f, m) = err(&text, Format::Auto);
            assert_eq!((l, f.as_deref()), (4, Some("actions")), "{end:?}: {m}");
            let ok = parse(&text.replace(" 93", ""), Format::Auto, "t").unwrap();
            assert_eq!(
                ok.iter().map(|s| s.line).collect::<Vec<_>>(),
                [2, 4],
                "{end:?}"
            );
            let jsonl = [
                "{\"task\":0,\"start\":[1,1],\"actions\":[3]}",
                "",
                "{\"task\":0}",
            ]
            .join(end);
            assert_eq!(err(&jsonl, Format::Auto).0, 3, "{end:?}");
        }
        // Not UTF-8 on the third line of a CR-only file.
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("x.csv");
        std::fs::write(&p, b"a\rb\r\xff\r").unwrap();
        assert_eq!(read_input(&p).unwrap_err().line, 3);
    }

    #[test]
    fn a_json_key_given_twice_is_an_error() {
        let text = "{\"task\":0,\"start\":[1,1],\"actions\":[3]}\n{\"task\":3,\"task\":5,\"start\":[1,1],\"actions\":[]}\n";
        let e = parse(text, Format::Auto, "t.jsonl").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.message.contains("key 'task' given twice"), "{e}");
        let e = parse(
            "{\"task\":0,\"start\":[1,1],\"fixations\":[[2,2]],\"fixations\":[]}",
            Format::Jsonl,
            "t",
        )
        .unwrap_err();
        assert!(e.message.contains("key 'fixations' given twice"), "{e}");
    }

    #[test]
    fn a_huge_field_is_quoted_as_a_short_excerpt() {
        let huge = "7".repeat(10 << 20);
        let h = "task,start_col,start_row,actions\n";
        for text in [
            format!("{h}x{huge},1,1,3\n"),
            format!("{h}0,1,1,3 x{huge}\n"),
            format!("task,start_col,start_row,fixations\n0,1,1,{huge}\n"),
            format!("{{\"task\":\"{huge}\",\"start\":[1,1],\"actions\":[]}}"),
            format!("{{\"task\":0,\"start\":[1,1],\"actions\":[{huge}.5]}}"),
            format!("{{\"{huge}\":0,\"{huge}\":0}}"),
        ] {
            let e = parse(&text, Format::Auto, "t").unwrap_err().to_string();
            assert!(e.len() < 200, "{}", &e[..e.len().min(300)]);
        }
        assert!(parse_cell(&huge).unwrap_err().len() < 200);
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        /// (task, start, actions) of one scanpath.
        type Path = (usize, (u8, u8), Vec<u32>);

        fn scanpaths() -> impl Strategy<Value = Vec<Path>> {
            let one = (
                0usize..20,
                (0u8..33, 0u8..22),
                prop::collection::vec(0u32..81, 0..30),
            );
            prop::collection::vec(one, 1..12)
        }

        fn expected(paths: &[Path], lines: &[usize]) -> Vec<Scanpath> {
            paths
                .iter()
                .zip(lines)
                .map(|((task, (col, row), actions), &line)| Scanpath {
                    line,
                    task: *task,
                    start: Cell::new(*col as i32, *row as i32).unwrap(),
                    actions: actions.iter().map(|&a| Action::new(a).unwrap()).collect(),
                })
                .collect()
        }

        /// One line end per file: mixing them is ambiguous (a CR line end then an LF one reads
        /// as one CRLF), as it is to an editor.
        fn line_end() -> impl Strategy<Value = &'static str> {
            prop::sample::select(vec!["\n", "\r\n", "\r"])
        }

        /// How a scanpath's actions field is written: plain, quoted with commas, or quoted with
        /// a line end inside (one more line).
        #[derive(Clone, Copy, Debug)]
        enum Style {
            Plain,
            Quoted,
            Multiline,
        }

        fn style() -> impl Strategy<Value = Style> {
            prop::sample::select(vec![Style::Plain, Style::Quoted, Style::Multiline])
        }

        proptest! {
            #![proptest_config(ProptestConfig::with_cases(256))]

            #[test]
            fn csv_with_any_line_end_blank_lines_and_quotes_reads_the_same_records_and_lines(
                paths in scanpaths(),
                end in line_end(),
                blanks in prop::collection::vec(0usize..3, 12),
                styles in prop::collection::vec(style(), 12),
                bom in any::<bool>(),
                final_end in any::<bool>(),
            ) {
                let mut text = String::from(if bom { "\u{feff}" } else { "" });
                text += CSV_HEADER;
                let mut line = 1;
                let mut lines = Vec::new();
                for (i, (task, (col, row), actions)) in paths.iter().enumerate() {
                    for _ in 0..blanks[i] {
                        text += end;
                        line += 1;
                    }
                    text += end;
                    line += 1;
                    lines.push(line);
                    let list: Vec<String> = actions.iter().map(u32::to_string).collect();
                    let field = match styles[i] {
                        Style::Plain => list.join(" "),
                        Style::Quoted => format!("\"{}\"", list.join(", ")),
                        Style::Multiline => {
                            line += 1;
                            format!("\"{}{end}\"", list.join(" "))
                        }
                    };
                    text += &format!("{task},{col},{row},{field}");
                }
                if final_end {
                    text += end;
                }
                let got = parse(&text, Format::Auto, "t.csv");
                prop_assert_eq!(got, Ok(expected(&paths, &lines)));
            }

            #[test]
            fn jsonl_with_any_line_end_and_blank_lines_reads_the_same_records_and_lines(
                paths in scanpaths(),
                end in line_end(),
                blanks in prop::collection::vec(0usize..3, 12),
            ) {
                let mut text = String::new();
                let mut line = 0;
                let mut lines = Vec::new();
                for (i, (task, (col, row), actions)) in paths.iter().enumerate() {
                    for _ in 0..blanks[i] {
                        text += end;
                        line += 1;
                    }
                    line += 1;
                    lines.push(line);
                    text += &format!("{{\"task\":{task},\"start\":[{col},{row}],\"actions\":{actions:?}}}{end}");
                }
                prop_assert_eq!(parse(&text, Format::Auto, "t"), Ok(expected(&paths, &lines)));
            }

            #[test]
            fn garbage_never_panics_and_every_error_is_one_short_line_within_the_file(
                text in prop_oneof![
                    any::<String>(),
                    "[\"{},:\\[\\]\r\n 0-9a-z\u{feff}]{0,200}",
                    "(task,start_col,start_row,actions|\\{\"task\":)[\"{},:\\[\\]\r\n 0-9]{0,200}",
                ],
            ) {
                for format in [Format::Auto, Format::Csv, Format::Jsonl] {
                    if let Err(e) = parse(&text, format, "g") {
                        let shown = e.to_string();
                        prop_assert!(!shown.contains(['\n', '\r']), "{:?}", shown);
                        prop_assert!(shown.len() < 300, "{:?}", shown);
                        let lines = 1 + lines::count_line_ends(text.as_bytes());
                        prop_assert!((1..=lines).contains(&e.line), "{} of {}", e.line, lines);
                    }
                }
            }
        }
    }
}
