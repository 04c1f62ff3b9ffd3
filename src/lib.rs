//! `cawm`: the workspace's root package. It owns the end-to-end tests (`tests/`) and the
//! benchmarks (`benches/`) that span cawm-core, cawm-trainer and cawm-export, and the helpers
//! they share.

use std::path::PathBuf;

pub mod latency;

/// The shipped `assets/` folder (scenes and `tasks.toml`), found from this crate's manifest.
pub fn assets_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets")
}
