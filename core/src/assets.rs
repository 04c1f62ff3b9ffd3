//! Host-side loading of scenes and the task manifest (feature `assets`; never on the decision
//! path, which takes already-decoded pixels).
//!
//! The manifest is TOML:
//!
//! ```toml
//! version = 1
//! [[task]]
//! name = "forest stream"            # optional, for reports
//! scene = "scenes/scene_00.jpg"     # relative to the manifest's folder
//! target = { col = 15, row = 13 }
//! ```
//!
//! Every problem is an [`AssetError`] naming the file and what was wrong with it.

use std::path::{Path, PathBuf};
use std::string::{String, ToString};
use std::vec::Vec;

use serde::Deserialize;

use crate::env::{Cell, SCENE_HEIGHT, SCENE_WIDTH, Scene, Task};

/// The manifest format version this build reads.
pub const MANIFEST_VERSION: u32 = 1;

/// Why the scenes or the manifest could not be loaded. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum AssetError {
    /// A file could not be read.
    #[error("{path}: cannot read: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The manifest is not valid TOML or not of the expected form.
    #[error("{path}: malformed task manifest: {message}")]
    Manifest {
        /// The manifest.
        path: PathBuf,
        /// What was wrong, with the line where the parser knows it.
        message: String,
    },
    /// An entry's target is off the grid, or two entries share a problem.
    #[error("{path}: task {task}: {message}")]
    Task {
        /// The manifest.
        path: PathBuf,
        /// Index of the entry.
        task: usize,
        /// What was wrong.
        message: String,
    },
    /// A scene file is not a decodable image.
    #[error("{path}: cannot decode image: {message}")]
    Decode {
        /// The scene file.
        path: PathBuf,
        /// The decoder's message.
        message: String,
    },
    /// A scene is not 1200x800.
    #[error("{path}: scene is {width}x{height} pixels, expected {SCENE_WIDTH}x{SCENE_HEIGHT}")]
    SceneSize {
        /// The scene file.
        path: PathBuf,
        /// Width found.
        width: u32,
        /// Height found.
        height: u32,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ManifestFile {
    version: u32,
    #[serde(rename = "task")]
    tasks: Vec<TaskEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TaskEntry {
    #[serde(default)]
    name: Option<String>,
    scene: PathBuf,
    target: TargetEntry,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TargetEntry {
    col: i64,
    row: i64,
}

/// One task of a manifest, resolved: the scene file's path and the target cell.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TaskSpec {
    /// Display name (the manifest's `name`, or the scene file's stem).
    pub name: String,
    /// The scene file, resolved against the manifest's folder.
    pub scene: PathBuf,
    /// The hidden target cell.
    pub target: Cell,
}

/// Read and check a task manifest (without decoding the scenes).
pub fn read_manifest(path: &Path) -> Result<Vec<TaskSpec>, AssetError> {
    let text = std::fs::read_to_string(path).map_err(|source| AssetError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_manifest(path, &text)
}

/// Check a task manifest's `text`, as read from `path` (named in errors; scene paths resolve
/// against its folder). For manifests that are not files, e.g. compiled into a binary.
pub fn parse_manifest(path: &Path, text: &str) -> Result<Vec<TaskSpec>, AssetError> {
    let malformed = |message: String| AssetError::Manifest {
        path: path.to_path_buf(),
        message,
    };
    let file: ManifestFile =
        toml::from_str(text).map_err(|e| malformed(crate::excerpt::one_line(&e.to_string())))?;
    if file.version != MANIFEST_VERSION {
        return Err(malformed(std::format!(
            "version {} is not supported (this build reads version {MANIFEST_VERSION})",
            file.version
        )));
    }
    if file.tasks.is_empty() {
        return Err(malformed("no [[task]] entries".into()));
    }
    if file.tasks.len() > u16::MAX as usize {
        return Err(malformed(std::format!(
            "{} tasks, at most {} supported",
            file.tasks.len(),
            u16::MAX
        )));
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut specs: Vec<TaskSpec> = Vec::with_capacity(file.tasks.len());
    for (i, t) in file.tasks.into_iter().enumerate() {
        let task_err = |message: String| AssetError::Task {
            path: path.to_path_buf(),
            task: i,
            message,
        };
        let (col, row) = (t.target.col, t.target.row);
        let target = i32::try_from(col)
            .ok()
            .zip(i32::try_from(row).ok())
            .and_then(|(c, r)| Cell::new(c, r).ok())
            .ok_or_else(|| {
                task_err(std::format!(
                    "target ({col}, {row}) is off the 33x22 grid (col 0..33, row 0..22)"
                ))
            })?;
        let scene = dir.join(&t.scene);
        let name = t.name.unwrap_or_else(|| {
            t.scene
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        });
        specs.push(TaskSpec {
            name,
            scene,
            target,
        });
    }
    Ok(specs)
}

/// Decode one scene file into 1200x800 RGB bytes (row-major, HWC). A truncated file is refused
/// (the JPEG decoder alone would fill the missing rows with grey and report success).
pub fn load_scene(path: &Path) -> Result<Vec<u8>, AssetError> {
    let bytes = std::fs::read(path).map_err(|source| AssetError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    decode_scene(path, &bytes)
}

/// Decode one scene file's `bytes` (read from `path`, named in errors) into 1200x800 RGB bytes;
/// a JPEG must be whole (up to its end-of-image marker).
pub fn decode_scene(path: &Path, bytes: &[u8]) -> Result<Vec<u8>, AssetError> {
    let undecodable = |message: String| AssetError::Decode {
        path: path.to_path_buf(),
        message,
    };
    if bytes.starts_with(&[0xFF, 0xD8]) {
        jpeg_is_whole(bytes).map_err(undecodable)?;
    }
    let img = image::load_from_memory(bytes)
        .map_err(|e| undecodable(crate::excerpt::one_line(&e.to_string())))?;
    if img.width() != SCENE_WIDTH as u32 || img.height() != SCENE_HEIGHT as u32 {
        return Err(AssetError::SceneSize {
            path: path.to_path_buf(),
            width: img.width(),
            height: img.height(),
        });
    }
    Ok(img.into_rgb8().into_raw())
}

/// Walk a JPEG's marker segments and entropy-coded scans up to its end-of-image marker: every
/// segment fits in the file, at least one scan precedes the end, and the end is there. Data
/// after the end-of-image marker (some cameras append some) is allowed.
fn jpeg_is_whole(bytes: &[u8]) -> Result<(), String> {
    let truncated = || {
        std::format!(
            "JPEG ends after {} bytes, before its end-of-image marker (truncated)",
            bytes.len()
        )
    };
    let mut i = 2; // after the start-of-image marker
    let mut scans = 0usize;
    loop {
        if bytes.get(i) != Some(&0xFF) {
            return Err(std::format!("JPEG byte {i}: expected a marker (corrupt)"));
        }
        while bytes.get(i) == Some(&0xFF) {
            i += 1; // fill bytes
        }
        let code = *bytes.get(i).ok_or_else(truncated)?;
        i += 1;
        match code {
            0xD9 if scans > 0 => return Ok(()),
            0xD9 => return Err("JPEG has no image data before its end marker".into()),
            // Standalone markers (no length): restart markers and TEM.
            0x01 | 0xD0..=0xD7 => {}
            _ => {
                let len = bytes.get(i..i + 2).ok_or_else(truncated)?;
                let len = usize::from(u16::from_be_bytes([len[0], len[1]]));
                if len < 2 {
                    return Err(std::format!(
                        "JPEG byte {i}: segment length {len} (corrupt)"
                    ));
                }
                i += len;
                if i > bytes.len() {
                    return Err(truncated());
                }
                if code == 0xDA {
                    scans += 1;
                    // Entropy-coded data runs to the next marker other than a stuffed 0xFF00
                    // or a restart marker.
                    loop {
                        let at = i + bytes[i..]
                            .iter()
                            .position(|&b| b == 0xFF)
                            .ok_or_else(truncated)?;
                        match *bytes.get(at + 1).ok_or_else(truncated)? {
                            0x00 | 0xD0..=0xD7 => i = at + 2,
                            0xFF => i = at + 1,
                            _ => {
                                i = at;
                                break;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// A manifest with its scenes decoded: owns the pixels, lends [`Task`]s to the environment.
#[derive(Clone, Debug)]
pub struct TaskSet {
    specs: Vec<TaskSpec>,
    pixels: Vec<Vec<u8>>,
}

impl TaskSet {
    /// Read the manifest at `path` and decode every scene it names.
    ///
    /// ```no_run
    /// let set = cawm_core::assets::TaskSet::load("assets/tasks.toml".as_ref())?;
    /// assert_eq!(set.len(), 20);
    /// # Ok::<(), cawm_core::assets::AssetError>(())
    /// ```
    pub fn load(path: &Path) -> Result<TaskSet, AssetError> {
        TaskSet::load_with(path, |p| std::fs::read(p))
    }

    /// As [`TaskSet::load`], reading the manifest and every scene file through `read` (e.g.
    /// from files compiled into a binary, so that it works from any directory).
    pub fn load_with(
        path: &Path,
        mut read: impl FnMut(&Path) -> std::io::Result<Vec<u8>>,
    ) -> Result<TaskSet, AssetError> {
        let mut read_file = |p: &Path| {
            read(p).map_err(|source| AssetError::Io {
                path: p.to_path_buf(),
                source,
            })
        };
        let text = read_file(path)?;
        let text = String::from_utf8(text).map_err(|e| AssetError::Manifest {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let specs = parse_manifest(path, &text)?;
        let pixels = specs
            .iter()
            .map(|s| decode_scene(&s.scene, &read_file(&s.scene)?))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(TaskSet { specs, pixels })
    }

    /// Number of tasks.
    pub fn len(&self) -> usize {
        self.specs.len()
    }

    /// Whether the set is empty (never, for a loaded set).
    pub fn is_empty(&self) -> bool {
        self.specs.is_empty()
    }

    /// The resolved manifest entries.
    pub fn specs(&self) -> &[TaskSpec] {
        &self.specs
    }

    /// Decoded pixels of task `i`'s scene.
    pub fn pixels(&self, i: usize) -> &[u8] {
        &self.pixels[i]
    }

    /// The tasks, borrowing the pixels, for [`crate::env::VecEnv`] and friends.
    pub fn tasks(&self) -> Vec<Task<'_>> {
        self.specs
            .iter()
            .zip(&self.pixels)
            // Lengths were checked by `load_scene`.
            .map(|(s, p)| Task {
                scene: Scene::new(p).expect("decoded scene has SCENE_LEN bytes"),
                target: s.target,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        fs::write(&p, text).unwrap();
        p
    }

    fn png(dir: &Path, name: &str, w: u32, h: u32) {
        image::RgbImage::from_pixel(w, h, image::Rgb([1, 2, 3]))
            .save(dir.join(name))
            .unwrap();
    }

    const ONE: &str = "version = 1\n[[task]]\nscene = \"a.png\"\ntarget = { col = 3, row = 4 }\n";

    #[test]
    fn a_good_manifest_loads_and_resolves_paths() {
        let d = tempfile::tempdir().unwrap();
        png(d.path(), "a.png", 1200, 800);
        let set = TaskSet::load(&write(d.path(), "t.toml", ONE)).unwrap();
        assert_eq!(set.len(), 1);
        assert_eq!(set.specs()[0].name, "a");
        assert_eq!(set.specs()[0].target, Cell::new(3, 4).unwrap());
        assert_eq!(&set.pixels(0)[..3], &[1, 2, 3]);
        assert_eq!(set.tasks().len(), 1);
    }

    #[test]
    fn load_with_reads_through_the_callers_reader() {
        let d = tempfile::tempdir().unwrap();
        png(d.path(), "a.png", 1200, 800);
        let png_bytes = fs::read(d.path().join("a.png")).unwrap();
        let set = TaskSet::load_with(Path::new("mem/t.toml"), |p| match p.to_str() {
            Some("mem/t.toml") => Ok(ONE.as_bytes().to_vec()),
            Some("mem/a.png") => Ok(png_bytes.clone()),
            _ => Err(std::io::ErrorKind::NotFound.into()),
        })
        .unwrap();
        assert_eq!(set.specs()[0].scene, Path::new("mem/a.png"));
        assert_eq!(&set.pixels(0)[..3], &[1, 2, 3]);
        let e = TaskSet::load_with(Path::new("mem/t.toml"), |_| {
            Err(std::io::ErrorKind::NotFound.into())
        })
        .unwrap_err()
        .to_string();
        assert!(e.contains("mem/t.toml") && e.contains("cannot read"), "{e}");
    }

    fn err_of(manifest: &str, make_png: Option<(u32, u32)>) -> String {
        let d = tempfile::tempdir().unwrap();
        if let Some((w, h)) = make_png {
            png(d.path(), "a.png", w, h);
        }
        TaskSet::load(&write(d.path(), "t.toml", manifest))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn bad_input_names_the_file_and_the_problem() {
        let e = err_of(ONE, None);
        assert!(e.contains("a.png") && e.contains("cannot read"), "{e}");
        let e = err_of(ONE, Some((1199, 800)));
        assert!(
            e.contains("a.png") && e.contains("1199x800") && e.contains("expected 1200x800"),
            "{e}"
        );
        let e = err_of(&ONE.replace("col = 3", "col = 33"), Some((1200, 800)));
        assert!(
            e.contains("t.toml") && e.contains("task 0") && e.contains("(33, 4)"),
            "{e}"
        );
        let e = err_of(&ONE.replace("row = 4", "row = -1"), Some((1200, 800)));
        assert!(e.contains("off the 33x22 grid"), "{e}");
        let e = err_of("version = 1\n[[task]]\nscene = 3\n", None);
        assert!(e.contains("t.toml") && e.contains("malformed"), "{e}");
        let e = err_of(&ONE.replace("version = 1", "version = 2"), None);
        assert!(e.contains("version 2"), "{e}");
        let e = err_of("version = 1\ntask = []\n", None);
        assert!(e.contains("no [[task]]"), "{e}");
        let e = err_of(&ONE.replace("target", "targte"), None);
        assert!(e.contains("malformed"), "{e}");
        let missing = TaskSet::load(Path::new("/nonexistent/tasks.toml"))
            .unwrap_err()
            .to_string();
        assert!(missing.contains("/nonexistent/tasks.toml"), "{missing}");
    }

    fn jpeg() -> Vec<u8> {
        let img = image::RgbImage::from_fn(1200, 800, |x, y| {
            image::Rgb([(x % 251) as u8, (y % 241) as u8, ((x ^ y) % 239) as u8])
        });
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
        out.into_inner()
    }

    fn load_jpeg(bytes: &[u8]) -> Result<Vec<u8>, AssetError> {
        let d = tempfile::tempdir().unwrap();
        fs::write(d.path().join("a.jpg"), bytes).unwrap();
        TaskSet::load(&write(d.path(), "t.toml", &ONE.replace("a.png", "a.jpg")))
            .map(|s| s.pixels(0).to_vec())
    }

    #[test]
    fn a_whole_jpeg_loads_and_a_truncated_one_is_refused_by_name() {
        let whole = jpeg();
        assert_eq!(load_jpeg(&whole).unwrap().len(), 1200 * 800 * 3);
        // Bytes after the end-of-image marker are allowed.
        let mut trailing = whole.clone();
        trailing.extend_from_slice(b"camera trailer");
        assert!(load_jpeg(&trailing).is_ok());
        let e = load_jpeg(&whole[..whole.len() / 2])
            .unwrap_err()
            .to_string();
        assert!(e.contains("a.jpg") && e.contains("truncated"), "{e}");
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(48))]
        /// A JPEG cut anywhere before its last two bytes is refused, never decoded with grey rows.
        #[test]
        fn a_jpeg_cut_anywhere_is_refused(cut in 0.0f64..1.0) {
            let whole = jpeg();
            let at = 2 + ((whole.len() - 4) as f64 * cut) as usize;
            let e = load_jpeg(&whole[..at]).unwrap_err().to_string();
            proptest::prop_assert!(e.contains("a.jpg") && e.contains("cannot decode"), "{}", e);
        }
    }

    #[test]
    fn a_truncated_png_is_refused_by_name() {
        let d = tempfile::tempdir().unwrap();
        png(d.path(), "full.png", 1200, 800);
        let bytes = fs::read(d.path().join("full.png")).unwrap();
        fs::write(d.path().join("a.png"), &bytes[..bytes.len() - 20]).unwrap();
        let e = TaskSet::load(&write(d.path(), "t.toml", ONE))
            .unwrap_err()
            .to_string();
        assert!(e.contains("a.png") && e.contains("cannot decode"), "{e}");
    }

    #[test]
    fn an_undecodable_scene_is_an_error() {
        let d = tempfile::tempdir().unwrap();
        fs::write(d.path().join("a.png"), b"not an image at all").unwrap();
        let e = TaskSet::load(&write(d.path(), "t.toml", ONE))
            .unwrap_err()
            .to_string();
        assert!(e.contains("a.png") && e.contains("cannot decode"), "{e}");
    }
}
