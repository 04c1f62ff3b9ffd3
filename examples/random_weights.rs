//! Write a weight file of deterministic pseudo-random weights (the core tests' fixture), for
//! benches, the gaze controller and the embedded example:
//!
//! ```sh
//! cargo run --example random_weights -- --preset tiny --precision f16 --seed 1 \
//!     --out embedded/weights/tiny-f16.safetensors
//! ```
//!
//! The same arguments always write the same bytes (q8: the f32 weights of the same seed
//! quantized by the export tool's quantizer, calibrated on glimpses of a test scene). Written
//! to a temporary name, then renamed.

#[path = "../core/tests/common/mod.rs"]
mod common;

use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::weights::{Precision, Weights};
use std::path::PathBuf;
use std::process::ExitCode;

const USAGE: &str = "usage: random_weights --out FILE [--preset tiny|small|paper] \
                     [--precision f32|f16|q8 (paper: f32|f16)] [--seed S]";

fn main() -> ExitCode {
    match run(std::env::args().skip(1).collect()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}\n{USAGE}");
            ExitCode::from(2)
        }
    }
}

fn run(args: Vec<String>) -> Result<(), String> {
    let (mut preset, mut precision, mut seed, mut out) = (Preset::Tiny, Precision::F32, 1, None);
    let mut it = args.into_iter();
    while let Some(a) = it.next() {
        let v = it.next().ok_or_else(|| format!("{a} needs a value"))?;
        match a.as_str() {
            "--preset" => {
                preset = Preset::from_name(&v)
                    .ok_or_else(|| format!("--preset: '{v}' (tiny, small or paper)"))?
            }
            "--precision" => {
                precision = match v.as_str() {
                    "f32" => Precision::F32,
                    "f16" => Precision::F16,
                    "q8" => Precision::Q8,
                    _ => return Err(format!("--precision: '{v}' (f32, f16 or q8)")),
                }
            }
            "--seed" => seed = v.parse().map_err(|_| format!("--seed: '{v}'"))?,
            "--out" => out = Some(PathBuf::from(v)),
            _ => return Err(format!("unknown argument '{a}'")),
        }
    }
    let out = out.ok_or("--out is required")?;
    let arch = ModelArch::new(preset, Variant::Byol);
    let file = match precision {
        Precision::Q8 => common::q8::q8_file(&arch, seed),
        _ => common::valid_file(&arch, precision, seed),
    };
    Weights::from_bytes(&file).map_err(|e| format!("the fixture does not load: {e}"))?;
    let tmp = out.with_extension("tmp");
    std::fs::write(&tmp, &file).map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, &out).map_err(|e| format!("{}: {e}", out.display()))?;
    println!(
        "{}: {} bytes, {preset} {} byol, seed {seed}",
        out.display(),
        file.len(),
        precision.name()
    );
    Ok(())
}
