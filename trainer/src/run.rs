//! A run on disk: the folder, its files, and checkpoints written atomically.
//!
//! ```text
//! runs/NAME/
//!   config.toml        the resolved TrainConfig
//!   metrics.csv        one row per evaluation (rewritten atomically after each)
//!   curve.png          learning curve with the two references
//!   final_eval.json    the final evaluation (>= 50 starts per task) and the references
//!   checkpoints/ckpt-00000400.bin   the last few, named by training episodes
//! ```
//!
//! Every file is written to a temporary name in the same folder, synced, then renamed over the
//! target, so a crash or a kill leaves either the old file or the new one, never half of one.
//! A checkpoint carries a magic, a format version, its length and a CRC-32 of its payload: a
//! truncated or corrupted checkpoint is refused with an error naming the file.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Checkpoint file magic.
pub const CHECKPOINT_MAGIC: &[u8; 8] = b"CAWMCKPT";
/// Checkpoint format version this build reads and writes.
pub const CHECKPOINT_VERSION: u32 = 1;
const HEADER_LEN: usize = 8 + 4 + 8 + 4;

/// Why a run folder or a checkpoint could not be used. Each names the path.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// An I/O operation failed.
    #[error("{path}: {what}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// What was being done.
        what: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// A fresh run was asked for in a folder that already holds files.
    #[error(
        "{0}: run folder exists and is not empty; pass --resume to continue it, or choose another --out"
    )]
    NotEmpty(PathBuf),
    /// `--resume` on a folder without a run in it.
    #[error("{0}: nothing to resume (no config.toml); start the run without --resume")]
    NothingToResume(PathBuf),
    /// The path exists and is not a folder.
    #[error("{0}: exists and is not a folder")]
    NotADir(PathBuf),
    /// A checkpoint that is truncated, corrupted, or of another format.
    #[error("{path}: corrupt checkpoint: {reason}")]
    Corrupt {
        /// The checkpoint file.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
}

fn io<'a>(path: &'a Path, what: &'static str) -> impl FnOnce(std::io::Error) -> RunError + 'a {
    move |source| RunError::Io {
        path: path.to_path_buf(),
        what,
        source,
    }
}

/// How [`write_atomic`]'s temporary files end: `.NAME.PID.tmp`, beside their target.
pub const TMP_SUFFIX: &str = ".tmp";

/// Remove the temporary files of [`write_atomic`] left in `dir` by a process that was killed
/// mid-write (they are never read; only names of the `.NAME.PID.tmp` form are touched).
pub fn remove_stale_temporaries(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let stale = name
            .strip_prefix('.')
            .and_then(|n| n.strip_suffix(TMP_SUFFIX))
            .and_then(|n| n.rsplit_once('.'))
            .is_some_and(|(target, pid)| {
                !target.is_empty() && !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit())
            });
        if stale && entry.file_type().is_ok_and(|t| t.is_file()) {
            let _ = fs::remove_file(entry.path());
        }
    }
}

/// Write `bytes` to `path` atomically: a temporary file beside it, synced, then renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RunError> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.{}{TMP_SUFFIX}", std::process::id()));
    let written = (|| {
        let mut f = fs::File::create(&tmp).map_err(io(&tmp, "cannot create"))?;
        f.write_all(bytes).map_err(io(&tmp, "cannot write"))?;
        f.sync_all().map_err(io(&tmp, "cannot sync"))?;
        drop(f);
        fs::rename(&tmp, path).map_err(io(path, "cannot rename into place"))
    })();
    if written.is_err() {
        // A stopped write (a full disk) leaves the old file and no temporary behind.
        let _ = fs::remove_file(&tmp);
    }
    written?;
    // Make the rename itself durable; not every filesystem lets a folder be synced.
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Frame a checkpoint payload: magic, version, length, CRC-32, payload.
pub fn frame_checkpoint(payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_LEN + payload.len());
    out.extend_from_slice(CHECKPOINT_MAGIC);
    out.extend_from_slice(&CHECKPOINT_VERSION.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// Check a framed checkpoint and return its payload; `path` is for the error message.
pub fn unframe_checkpoint<'a>(path: &Path, bytes: &'a [u8]) -> Result<&'a [u8], RunError> {
    let corrupt = |reason: String| RunError::Corrupt {
        path: path.to_path_buf(),
        reason,
    };
    if bytes.len() < HEADER_LEN {
        return Err(corrupt(format!(
            "{} bytes, shorter than the {HEADER_LEN}-byte header",
            bytes.len()
        )));
    }
    if &bytes[..8] != CHECKPOINT_MAGIC {
        return Err(corrupt("not a cawm-train checkpoint (bad magic)".into()));
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if version != CHECKPOINT_VERSION {
        return Err(corrupt(format!(
            "format version {version}, this build reads {CHECKPOINT_VERSION}"
        )));
    }
    let len = u64::from_le_bytes(bytes[12..20].try_into().expect("8 bytes"));
    let crc = u32::from_le_bytes(bytes[20..24].try_into().expect("4 bytes"));
    let payload = &bytes[HEADER_LEN..];
    if payload.len() as u64 != len {
        return Err(corrupt(format!(
            "payload is {} bytes, header says {len} (truncated?)",
            payload.len()
        )));
    }
    if crc32fast::hash(payload) != crc {
        return Err(corrupt("CRC-32 mismatch (the file was damaged)".into()));
    }
    Ok(payload)
}

/// Pack named byte sections into one payload (u32 count, then per section: u32 name length,
/// name, u64 data length, data; little-endian).
pub fn encode_sections(sections: &[(&str, &[u8])]) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend_from_slice(&(sections.len() as u32).to_le_bytes());
    for (name, data) in sections {
        out.extend_from_slice(&(name.len() as u32).to_le_bytes());
        out.extend_from_slice(name.as_bytes());
        out.extend_from_slice(&(data.len() as u64).to_le_bytes());
        out.extend_from_slice(data);
    }
    out
}

/// Unpack [`encode_sections`]; every length is checked against what is left.
pub fn decode_sections(path: &Path, payload: &[u8]) -> Result<Vec<(String, Vec<u8>)>, RunError> {
    let corrupt = |reason: &str| RunError::Corrupt {
        path: path.to_path_buf(),
        reason: reason.into(),
    };
    let mut rest = payload;
    let mut take = |n: usize| -> Result<&[u8], RunError> {
        if rest.len() < n {
            return Err(corrupt("section runs past the end"));
        }
        let (head, tail) = rest.split_at(n);
        rest = tail;
        Ok(head)
    };
    let count = u32::from_le_bytes(take(4)?.try_into().expect("4 bytes"));
    let mut out = Vec::new();
    for _ in 0..count {
        let nlen = u32::from_le_bytes(take(4)?.try_into().expect("4 bytes")) as usize;
        let name = String::from_utf8(take(nlen)?.to_vec())
            .map_err(|_| corrupt("section name is not UTF-8"))?;
        let dlen = u64::from_le_bytes(take(8)?.try_into().expect("8 bytes"));
        let dlen = usize::try_from(dlen).map_err(|_| corrupt("section length overflows"))?;
        out.push((name, take(dlen)?.to_vec()));
    }
    if !rest.is_empty() {
        return Err(corrupt("trailing bytes after the last section"));
    }
    Ok(out)
}

/// A checkpoint section of serialized state: `NAME.mpk` in MessagePack, which keeps every float
/// bit for bit (NaN and infinities included; JSON would write them as `null`, and the checkpoint
/// could not be read back though its CRC holds).
pub fn state_section<T: serde::Serialize>(name: &str, value: &T) -> (String, Vec<u8>) {
    let bytes = rmp_serde::to_vec_named(value).expect("checkpoint state serializes");
    (format!("{name}.mpk"), bytes)
}

/// Read the state section `name` of [`state_section`]; checkpoints written before it hold JSON
/// under `name` itself, read strictly (no key given twice).
pub fn read_state_section<T: serde::de::DeserializeOwned>(
    sections: &[(String, Vec<u8>)],
    name: &str,
) -> Result<T, String> {
    let find = |n: &str| sections.iter().find(|(s, _)| s == n).map(|(_, d)| d);
    if let Some(bytes) = find(&format!("{name}.mpk")) {
        return rmp_serde::from_slice(bytes).map_err(|e| format!("`{name}` section: {e}"));
    }
    let bytes = find(name).ok_or_else(|| format!("no `{name}` section"))?;
    crate::strict_json::from_slice(bytes).map_err(|e| {
        let hint = if e.to_string().contains("null") {
            " (an older build wrote a NaN or infinity as null: the state is not recoverable)"
        } else {
            ""
        };
        format!("`{name}` section: {e}{hint}")
    })
}

/// A run folder.
#[derive(Clone, Debug)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// Open `root` for a fresh run (it must be absent or empty) or, with `resume`, for
    /// continuing one (it must hold `config.toml`). Checks that the folder is writable.
    pub fn open(root: &Path, resume: bool) -> Result<RunDir, RunError> {
        if root.exists() && !root.is_dir() {
            return Err(RunError::NotADir(root.to_path_buf()));
        }
        let run = RunDir {
            root: root.to_path_buf(),
        };
        if resume {
            if !run.config_path().is_file() {
                return Err(RunError::NothingToResume(root.to_path_buf()));
            }
        } else if root.exists() {
            let mut entries = fs::read_dir(root).map_err(io(root, "cannot list"))?;
            if entries.next().is_some() {
                return Err(RunError::NotEmpty(root.to_path_buf()));
            }
        }
        fs::create_dir_all(run.checkpoints_dir()).map_err(io(root, "cannot create run folder"))?;
        // A kill mid-write (the rename never happened) leaves a temporary: gone at the next start.
        remove_stale_temporaries(root);
        remove_stale_temporaries(&run.checkpoints_dir());
        let probe = root.join(".write-probe");
        fs::write(&probe, b"").map_err(io(&probe, "run folder is not writable"))?;
        let _ = fs::remove_file(&probe);
        Ok(run)
    }

    /// An existing run folder, read only (nothing is created or written): for tools that read
    /// a finished run, such as the export tool.
    pub fn existing(root: &Path) -> Result<RunDir, RunError> {
        if !root.is_dir() {
            return Err(RunError::NotADir(root.to_path_buf()));
        }
        Ok(RunDir {
            root: root.to_path_buf(),
        })
    }

    /// Remove everything in a fresh run's folder (which [`RunDir::open`] found empty), and the
    /// folder itself when `created` (it did not exist before): a failed start leaves nothing.
    pub fn discard(&self, created: bool) {
        if let Ok(entries) = fs::read_dir(&self.root) {
            for entry in entries.flatten() {
                let path = entry.path();
                let _ = if entry.file_type().is_ok_and(|t| t.is_dir()) {
                    fs::remove_dir_all(&path)
                } else {
                    fs::remove_file(&path)
                };
            }
        }
        if created {
            let _ = fs::remove_dir(&self.root);
        }
    }

    /// Whether `path` is one of this run's own files: its config, metrics, curves, final
    /// evaluation, or anything inside `checkpoints/` (compared canonically, so a symlink or
    /// `..` spelling of one counts). Writing tools refuse such a path as their output.
    pub fn owns(&self, path: &Path) -> bool {
        let Some(root) = canonical(&self.root) else {
            return false;
        };
        let Some(path) = canonical(path) else {
            return false;
        };
        let Ok(rel) = path.strip_prefix(&root) else {
            return false;
        };
        let mut parts = rel.components();
        match (parts.next(), parts.next()) {
            (Some(first), None) => RUN_FILES
                .iter()
                .any(|f| first.as_os_str() == std::ffi::OsStr::new(f)),
            (Some(first), Some(_)) => first.as_os_str() == std::ffi::OsStr::new("checkpoints"),
            (None, _) => true,
        }
    }

    /// The folder.
    pub fn root(&self) -> &Path {
        &self.root
    }
    /// `config.toml`.
    pub fn config_path(&self) -> PathBuf {
        self.root.join("config.toml")
    }
    /// `metrics.csv`.
    pub fn metrics_path(&self) -> PathBuf {
        self.root.join("metrics.csv")
    }
    /// `curve.png`.
    pub fn curve_path(&self) -> PathBuf {
        self.root.join("curve.png")
    }
    /// `final_eval.json`.
    pub fn final_eval_path(&self) -> PathBuf {
        self.root.join("final_eval.json")
    }
    /// `checkpoints/`.
    pub fn checkpoints_dir(&self) -> PathBuf {
        self.root.join("checkpoints")
    }

    /// Write checkpoint `episodes` atomically and keep only the newest `keep`.
    pub fn save_checkpoint(
        &self,
        episodes: u64,
        payload: &[u8],
        keep: usize,
    ) -> Result<PathBuf, RunError> {
        let path = self
            .checkpoints_dir()
            .join(format!("ckpt-{episodes:08}.bin"));
        write_atomic(&path, &frame_checkpoint(payload))?;
        let all = self.checkpoints()?;
        for (_, old) in all.iter().take(all.len().saturating_sub(keep.max(1))) {
            fs::remove_file(old).map_err(io(old, "cannot remove old checkpoint"))?;
        }
        Ok(path)
    }

    /// Checkpoints on disk, oldest first, with their episode counts (temporary files ignored).
    pub fn checkpoints(&self) -> Result<Vec<(u64, PathBuf)>, RunError> {
        let dir = self.checkpoints_dir();
        let mut out = Vec::new();
        for entry in fs::read_dir(&dir).map_err(io(&dir, "cannot list"))? {
            let path = entry.map_err(io(&dir, "cannot list"))?.path();
            let name = path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            if let Some(n) = name
                .strip_prefix("ckpt-")
                .and_then(|s| s.strip_suffix(".bin"))
                && let Ok(episodes) = n.parse::<u64>()
            {
                out.push((episodes, path));
            }
        }
        out.sort();
        Ok(out)
    }

    /// The newest checkpoint's payload, checked; `None` when there is none. A damaged newest
    /// checkpoint is an error (naming it), not silently skipped.
    pub fn latest_checkpoint(&self) -> Result<Option<(u64, PathBuf, Vec<u8>)>, RunError> {
        let Some((episodes, path)) = self.checkpoints()?.pop() else {
            return Ok(None);
        };
        let bytes = fs::read(&path).map_err(io(&path, "cannot read"))?;
        let payload = unframe_checkpoint(&path, &bytes)?.to_vec();
        Ok(Some((episodes, path, payload)))
    }
}

/// The files a run folder holds besides `checkpoints/` (what [`RunDir::owns`] protects).
const RUN_FILES: &[&str] = &[
    "config.toml",
    "metrics.csv",
    "curve.png",
    "context.png",
    "final_eval.json",
    "checkpoints",
];

/// `path` resolved through every symlink; a path that does not exist yet is its existing
/// parent's canonical form joined with its name (so a new file beside a run's files is judged
/// by where it would land).
fn canonical(path: &Path) -> Option<PathBuf> {
    if let Ok(p) = fs::canonicalize(path) {
        return Some(p);
    }
    let name = path.file_name()?;
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty());
    let parent = canonical(parent.unwrap_or(Path::new(".")))?;
    Some(parent.join(name))
}

/// The run folder a path would belong to: the path itself or one of the three folders above
/// it, if one holds a `config.toml` (a run folder's mark).
pub fn enclosing_run(path: &Path) -> Option<RunDir> {
    let path = canonical(path)?;
    path.ancestors()
        .take(4)
        .find(|d| d.join("config.toml").is_file())
        .map(|d| RunDir {
            root: d.to_path_buf(),
        })
}

/// Refuse `out` as a writing tool's output when it is one of a run's own files: writing there
/// would destroy the run (`cawm-export export --out RUN/checkpoints/ckpt-….bin`).
pub fn refuse_run_file(out: &Path) -> Result<(), String> {
    match enclosing_run(out) {
        Some(r) if r.owns(out) => Err(format!(
            "{}: is a file of the run {} (its config, metrics or checkpoints); choose an --out outside them",
            out.display(),
            r.root().display()
        )),
        _ => Ok(()),
    }
}

/// One metrics row: fixed, ordered column names (`charts/*`, `losses/*`, `eval/*`, ...).
pub type MetricsRow = Vec<(String, f64)>;

/// Write `rows` as CSV (header from the first row; every row must have the same columns).
pub fn write_metrics_csv(path: &Path, rows: &[MetricsRow]) -> Result<(), RunError> {
    let mut text = String::new();
    if let Some(first) = rows.first() {
        let header: Vec<&str> = first.iter().map(|(k, _)| k.as_str()).collect();
        text.push_str(&header.join(","));
        text.push('\n');
        for row in rows {
            debug_assert!(
                row.iter()
                    .map(|(k, _)| k.as_str())
                    .eq(header.iter().copied())
            );
            let cells: Vec<String> = row.iter().map(|(_, v)| format!("{v}")).collect();
            text.push_str(&cells.join(","));
            text.push('\n');
        }
    }
    write_atomic(path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Any f64 and f32, NaN payloads and infinities included, comes back bit for bit.
        #[test]
        fn state_sections_keep_every_float_bit_for_bit(
            a in any::<u64>(), b in any::<u32>(), v in proptest::collection::vec(any::<u32>(), 0..8)
        ) {
            let value = (f64::from_bits(a), f32::from_bits(b), v.iter().map(|&x| f32::from_bits(x)).collect::<Vec<_>>());
            let section = state_section("state", &value);
            prop_assert_eq!(section.0.as_str(), "state.mpk");
            let back: (f64, f32, Vec<f32>) = read_state_section(&[section], "state").unwrap();
            prop_assert_eq!(back.0.to_bits(), a);
            prop_assert_eq!(back.1.to_bits(), b);
            prop_assert_eq!(back.2.iter().map(|x| x.to_bits()).collect::<Vec<_>>(), v);
        }
    }

    #[test]
    fn old_json_state_still_loads_and_its_lost_nan_is_named() {
        let old = vec![("state".to_string(), br#"{"x":1.5}"#.to_vec())];
        #[derive(serde::Deserialize)]
        struct S {
            x: f64,
        }
        assert_eq!(read_state_section::<S>(&old, "state").unwrap().x, 1.5);
        let nan = vec![("state".to_string(), br#"{"x":null}"#.to_vec())];
        let e = read_state_section::<S>(&nan, "state").err().unwrap();
        assert!(e.contains("NaN or infinity"), "{e}");
        let dup = vec![("state".to_string(), br#"{"x":1,"x":2}"#.to_vec())];
        let e = read_state_section::<S>(&dup, "state").err().unwrap();
        assert!(e.contains("given twice"), "{e}");
        let e = read_state_section::<S>(&[], "state").err().unwrap();
        assert!(e.contains("no `state` section"), "{e}");
    }

    #[test]
    fn a_failed_write_leaves_no_temporary_and_stale_ones_go_at_the_next_start() {
        let d = tempfile::tempdir().unwrap();
        // The rename cannot replace a folder: the write fails after the temporary was written.
        let target = d.path().join("busy");
        fs::create_dir(&target).unwrap();
        fs::write(target.join("keep"), b"x").unwrap();
        assert!(write_atomic(&target, b"new").is_err());
        let names: Vec<_> = fs::read_dir(d.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("busy")]);
        // A kill mid-write leaves `.NAME.PID.tmp`: removed when the run is opened again;
        // other dot-files are not touched.
        let run = RunDir::open(&d.path().join("r"), false).unwrap();
        write_atomic(&run.config_path(), b"seed = 0\n").unwrap();
        fs::write(
            run.checkpoints_dir().join(".ckpt-00000008.bin.4242.tmp"),
            b"half",
        )
        .unwrap();
        fs::write(run.root().join(".metrics.csv.17.tmp"), b"half").unwrap();
        fs::write(run.root().join(".keep.tmp"), b"mine").unwrap();
        RunDir::open(run.root(), true).unwrap();
        assert!(
            !run.checkpoints_dir()
                .join(".ckpt-00000008.bin.4242.tmp")
                .exists()
        );
        assert!(!run.root().join(".metrics.csv.17.tmp").exists());
        assert!(run.root().join(".keep.tmp").exists());
    }

    #[test]
    fn a_runs_own_files_are_recognized_by_any_spelling() {
        let d = tempfile::tempdir().unwrap();
        let run = RunDir::open(&d.path().join("r"), false).unwrap();
        write_atomic(&run.config_path(), b"seed = 0\n").unwrap();
        run.save_checkpoint(8, &encode_sections(&[]), 3).unwrap();
        let ckpt = run.checkpoints_dir().join("ckpt-00000008.bin");
        for own in [
            run.config_path(),
            run.metrics_path(),
            ckpt.clone(),
            run.checkpoints_dir().join("new.safetensors"),
            run.checkpoints_dir(),
            run.root().to_path_buf(),
            run.root().join("checkpoints/../config.toml"),
        ] {
            let e = refuse_run_file(&own).unwrap_err();
            assert!(e.contains("is a file of the run"), "{}: {e}", own.display());
        }
        // A symlink to the run's checkpoint, from outside it.
        #[cfg(unix)]
        {
            let link = d.path().join("link.bin");
            std::os::unix::fs::symlink(&ckpt, &link).unwrap();
            assert!(refuse_run_file(&link).is_err());
            let linked_run = d.path().join("alias");
            std::os::unix::fs::symlink(run.root(), &linked_run).unwrap();
            assert!(refuse_run_file(&linked_run.join("config.toml")).is_err());
        }
        for fine in [
            run.root().join("agent.safetensors"),
            d.path().join("agent.safetensors"),
            d.path().join("config.toml"),
        ] {
            assert!(refuse_run_file(&fine).is_ok(), "{}", fine.display());
        }
    }

    #[test]
    fn a_discarded_fresh_run_leaves_nothing() {
        let d = tempfile::tempdir().unwrap();
        let root = d.path().join("r");
        let run = RunDir::open(&root, false).unwrap();
        write_atomic(&run.config_path(), b"seed = 0\n").unwrap();
        run.discard(true);
        assert!(!root.exists());
        fs::create_dir(&root).unwrap();
        let run = RunDir::open(&root, false).unwrap();
        run.discard(false);
        assert_eq!(
            fs::read_dir(&root).unwrap().count(),
            0,
            "an existing folder stays, empty"
        );
    }

    #[test]
    fn checkpoints_round_trip_rotate_and_refuse_damage() {
        let d = tempfile::tempdir().unwrap();
        let run = RunDir::open(&d.path().join("r"), false).unwrap();
        for e in [10u64, 20, 30, 40] {
            run.save_checkpoint(
                e,
                &encode_sections(&[("state", format!("{e}").as_bytes())]),
                2,
            )
            .unwrap();
        }
        assert_eq!(
            run.checkpoints()
                .unwrap()
                .iter()
                .map(|c| c.0)
                .collect::<Vec<_>>(),
            vec![30, 40]
        );
        let (e, path, payload) = run.latest_checkpoint().unwrap().unwrap();
        assert_eq!(e, 40);
        assert_eq!(
            decode_sections(&path, &payload).unwrap(),
            vec![("state".to_string(), b"40".to_vec())]
        );

        // Truncate the newest: refused, naming the file.
        let bytes = fs::read(&path).unwrap();
        fs::write(&path, &bytes[..bytes.len() - 1]).unwrap();
        let err = run.latest_checkpoint().unwrap_err().to_string();
        assert!(
            err.contains("ckpt-00000040.bin") && err.contains("truncated"),
            "{err}"
        );
        // Flip one payload bit: CRC mismatch.
        let mut flipped = bytes.clone();
        *flipped.last_mut().unwrap() ^= 1;
        fs::write(&path, &flipped).unwrap();
        assert!(
            run.latest_checkpoint()
                .unwrap_err()
                .to_string()
                .contains("CRC")
        );
        fs::write(&path, b"garbage").unwrap();
        assert!(
            run.latest_checkpoint()
                .unwrap_err()
                .to_string()
                .contains("shorter")
        );
        fs::write(&path, b"NOTACKPT________________________").unwrap();
        assert!(
            run.latest_checkpoint()
                .unwrap_err()
                .to_string()
                .contains("magic")
        );
    }

    #[test]
    fn sections_reject_bad_lengths() {
        let p = Path::new("x");
        let good = encode_sections(&[("a", b"123"), ("bb", b"")]);
        assert_eq!(decode_sections(p, &good).unwrap().len(), 2);
        assert!(decode_sections(p, &good[..good.len() - 1]).is_err());
        let mut long = good.clone();
        long.push(0);
        assert!(decode_sections(p, &long).is_err());
        assert!(decode_sections(p, &[255, 255, 255, 255]).is_err());
    }

    #[test]
    fn run_folders_are_checked_before_work() {
        let d = tempfile::tempdir().unwrap();
        let root = d.path().join("r");
        assert!(matches!(
            RunDir::open(&root, true),
            Err(RunError::NothingToResume(_))
        ));
        let run = RunDir::open(&root, false).unwrap();
        write_atomic(&run.config_path(), b"seed = 0\n").unwrap();
        assert!(matches!(
            RunDir::open(&root, false),
            Err(RunError::NotEmpty(_))
        ));
        assert!(RunDir::open(&root, true).is_ok());
        let file = d.path().join("f");
        fs::write(&file, b"").unwrap();
        assert!(matches!(
            RunDir::open(&file, false),
            Err(RunError::NotADir(_))
        ));
    }

    #[test]
    fn atomic_write_leaves_no_temporary_behind() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("m.csv");
        write_metrics_csv(
            &p,
            &[vec![
                ("episode".into(), 10.0),
                ("eval/success_rate".into(), 0.5),
            ]],
        )
        .unwrap();
        assert_eq!(
            fs::read_to_string(&p).unwrap(),
            "episode,eval/success_rate\n10,0.5\n"
        );
        assert_eq!(fs::read_dir(d.path()).unwrap().count(), 1);
    }
}
