//! The embedded example's weights and glimpse on the host: the same five actions as the
//! firmware decided on an emulated Cortex-M4F (QEMU `netduinoplus2`, `embedded/README.md`), on
//! every kernel path; and on the portable path the very same logit bits, so the portable
//! arithmetic is identical across targets.

use cawm_core::agent::{Agent, workspace_len};
use cawm_core::env::{OBS_LEN, OBS_SIZE};
use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::weights::Weights;

/// What `embedded/` printed under QEMU (semihosting), 2026-12-13: actions, and FNV-1a of the
/// logits' little-endian bits.
const CORTEX_M4_ACTIONS: [usize; 5] = [2, 29, 50, 50, 50];
const CORTEX_M4_LOGITS_FNV: [u32; 5] = [0xa1ba745a, 0x4c07f41a, 0xf85f8914, 0x80dd0b19, 0x23cb6b0f];

fn fnv1a(logits: &[f32]) -> u32 {
    let mut h = 0x811c_9dc5u32;
    for v in logits {
        for b in v.to_bits().to_le_bytes() {
            h = (h ^ u32::from(b)).wrapping_mul(0x0100_0193);
        }
    }
    h
}

/// The firmware's synthetic glimpse (`embedded/src/main.rs`, `glimpse`).
fn glimpse() -> [u8; OBS_LEN] {
    let mut obs = [0u8; OBS_LEN];
    for (i, v) in obs.iter_mut().enumerate() {
        let (px, c) = (i / 3, i % 3);
        let (x, y) = (px % OBS_SIZE, px / OBS_SIZE);
        *v = ((x * 3 + y * 2 + c * 40) % 256) as u8;
    }
    obs
}

#[test]
fn embedded_weights_decide_as_on_the_cortex_m4() {
    let file = std::fs::read(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("embedded/weights/tiny-f16.safetensors"),
    )
    .unwrap();
    let arch = ModelArch::new(Preset::Tiny, Variant::Byol);
    let weights = Weights::from_bytes_for(&file, &arch).unwrap();
    let mut ws = vec![0.0f32; workspace_len(&arch)];
    let mut agent = Agent::new(weights, &mut ws).unwrap();
    agent.begin_episode_without_context().unwrap();
    let obs = glimpse();
    let mut actions = Vec::new();
    let mut hashes = Vec::new();
    for _ in 0..5 {
        actions.push(agent.decide(&obs).unwrap().index());
        hashes.push(fnv1a(agent.logits()));
    }
    let path = cawm_core::KERNEL_PATH;
    assert_eq!(actions, CORTEX_M4_ACTIONS, "kernel path {path}");
    if path == "portable" {
        assert_eq!(
            hashes, CORTEX_M4_LOGITS_FNV,
            "logit bits differ from the Cortex-M4F's"
        );
    } else {
        eprintln!("kernel path {path}: logit bits not compared (they differ in the last bits)");
    }
}
