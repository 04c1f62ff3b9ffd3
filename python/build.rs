//! Compiles the shipped task set (`assets/tasks.toml` and the scenes it names) into the module,
//! so that an installed wheel finds its scenes from any directory, with no data files to locate.

use std::path::{Path, PathBuf};
use std::{env, fs};

fn main() {
    let root = PathBuf::from(env::var("CARGO_MANIFEST_DIR").expect("cargo sets it"));
    let assets = root.join("../assets");
    let manifest = assets.join("tasks.toml");
    println!("cargo:rerun-if-changed={}", manifest.display());
    let text = fs::read_to_string(&manifest)
        .unwrap_or_else(|e| panic!("{}: cannot read: {e}", manifest.display()));
    let doc: toml::Table = text
        .parse()
        .unwrap_or_else(|e| panic!("{}: {e}", manifest.display()));
    let mut files = vec!["tasks.toml".to_string()];
    for task in doc
        .get("task")
        .and_then(|t| t.as_array())
        .into_iter()
        .flatten()
    {
        if let Some(scene) = task.get("scene").and_then(|s| s.as_str()) {
            files.push(scene.to_string());
        }
    }
    let mut out = String::from(
        "/// The shipped assets: paths relative to `assets/`, and their bytes.\n\
         pub(crate) const FILES: &[(&str, &[u8])] = &[\n",
    );
    for f in &files {
        let path = assets.join(f);
        let abs = fs::canonicalize(&path)
            .unwrap_or_else(|e| panic!("{}: cannot read: {e}", path.display()));
        println!("cargo:rerun-if-changed={}", abs.display());
        out += &format!(
            "    ({f:?}, include_bytes!({:?})),\n",
            abs.display().to_string()
        );
    }
    out += "];\n";
    let dest = Path::new(&env::var("OUT_DIR").expect("cargo sets it")).join("shipped_assets.rs");
    fs::write(&dest, out).unwrap_or_else(|e| panic!("{}: {e}", dest.display()));
}
