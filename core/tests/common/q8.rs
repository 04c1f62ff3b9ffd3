//! q8 fixture files: the fixture's f32 weights quantized by the export tool's quantizer
//! (`export/src/quantize.rs`, which depends on the core only), calibrated on glimpses of a
//! test scene, written as a safetensors file. One place for the benches, examples and the
//! allocation test.

// Its unit tests' imports are unused where a harness-less bench includes it.
#[path = "../../../export/src/quantize.rs"]
#[allow(dead_code, unused_imports)]
pub mod quantize;

use super::{metadata, random_weights, test_scene};
use cawm_core::env::{Cell, OBS_LEN, Scene, foveate};
use cawm_core::model::ModelArch;
use cawm_core::rng::Rng;
use cawm_core::weights::Precision;
use quantize::QTensor;

/// A q8 safetensors file of raw tensors, in the given order.
pub fn write_raw(tensors: &[QTensor], arch: &ModelArch) -> Vec<u8> {
    let meta = metadata(arch, Precision::Q8);
    let mut json = String::from("{\"__metadata__\":{");
    let pairs: Vec<String> = meta
        .iter()
        .map(|(k, v)| format!("\"{k}\":\"{v}\""))
        .collect();
    json.push_str(&pairs.join(","));
    json.push('}');
    let mut data = Vec::new();
    for t in tensors {
        let shape: Vec<String> = t.shape.iter().map(|d| d.to_string()).collect();
        json.push_str(&format!(
            ",\"{}\":{{\"dtype\":\"{}\",\"shape\":[{}],\"data_offsets\":[{},{}]}}",
            t.name,
            t.dtype.name(),
            shape.join(","),
            data.len(),
            data.len() + t.data.len()
        ));
        data.extend_from_slice(&t.data);
    }
    json.push('}');
    while json.len() % 8 != 0 {
        json.push(' ');
    }
    let mut file = (json.len() as u64).to_le_bytes().to_vec();
    file.extend_from_slice(json.as_bytes());
    file.extend_from_slice(&data);
    file
}

/// `n` glimpses (concatenated HWC bytes) at random cells of test scene `seed`.
pub fn calibration_glimpses(seed: u64, n: usize) -> Vec<u8> {
    let px = test_scene(seed);
    let scene = Scene::new(&px).unwrap();
    let mut rng = Rng::seed(seed);
    let mut obs = [0u8; OBS_LEN];
    let mut out = Vec::with_capacity(n * OBS_LEN);
    for _ in 0..n {
        let cell = Cell::clipped(rng.below(33) as i32, rng.below(22) as i32);
        foveate(&scene, cell, &mut obs);
        out.extend_from_slice(&obs);
    }
    out
}

/// The q8 file of [`random_weights`]`(arch, seed)`, calibrated on 16 glimpses of test scene
/// `100 + seed`.
pub fn q8_file(arch: &ModelArch, seed: u64) -> Vec<u8> {
    let entries = random_weights(arch, seed);
    let q = quantize::quantize(
        arch,
        entries
            .iter()
            .map(|e| (e.name.as_str(), e.shape.as_slice(), e.values.as_slice())),
        &calibration_glimpses(100 + seed, 16),
    )
    .unwrap();
    write_raw(&q, arch)
}
