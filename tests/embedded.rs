//! The embedded example's weights and glimpse on the host, against what its two firmware
//! images printed on an emulated Cortex-M4F (QEMU `netduinoplus2`, `embedded/README.md`):
//!
//! - `cawm-embedded-gaze` (`byol`, f16): the same five actions on every kernel path this CPU
//!   has (each run in turn), and on the portable path the very same logit bits, so the portable
//!   arithmetic is identical across targets;
//! - `cawm-embedded-context` (`cawm`, q8): the same context inferred from the first glimpse,
//!   and the same five actions and integer logits on every kernel path (q8 is bit-exact on
//!   every platform).

use cawm_core::agent::{Agent, workspace_len, workspace_len_for};
use cawm_core::env::{OBS_LEN, OBS_SIZE};
use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::weights::{Precision, Weights};
use cawm_core::{KernelPath, with_kernel_path};

/// What `cawm-embedded-gaze` printed under QEMU (semihosting), 2026-12-13: actions, and
/// FNV-1a of the logits' little-endian bits.
const CORTEX_M4_ACTIONS: [usize; 5] = [2, 29, 50, 50, 50];
const CORTEX_M4_LOGITS_FNV: [u32; 5] = [0xa1ba745a, 0x4c07f41a, 0xf85f8914, 0x80dd0b19, 0x23cb6b0f];

/// What `cawm-embedded-context` printed under QEMU, 2026-12-13: FNV-1a of the q8 context (each
/// `i8` as a `u32` of its byte), actions, and FNV-1a of the Q16 integer logits.
const CORTEX_M4_CONTEXT_Q8_FNV: u32 = 0x08fbc74c;
const CORTEX_M4_CAWM_ACTIONS: [usize; 5] = [40, 40, 77, 77, 75];
const CORTEX_M4_CAWM_LOGITS_FNV: [u32; 5] =
    [0xf1e04da3, 0xd76da18e, 0xa5d32517, 0xf534443d, 0x43a55705];

/// `embedded/src/lib.rs`, `fnv1a`: FNV-1a of 32-bit words' little-endian bytes.
fn fnv1a(words: impl IntoIterator<Item = u32>) -> u32 {
    let mut h = 0x811c_9dc5u32;
    for w in words {
        for b in w.to_le_bytes() {
            h = (h ^ u32::from(b)).wrapping_mul(0x0100_0193);
        }
    }
    h
}

/// The firmware's synthetic glimpse (`embedded/src/lib.rs`, `glimpse`).
fn glimpse() -> [u8; OBS_LEN] {
    let mut obs = [0u8; OBS_LEN];
    for (i, v) in obs.iter_mut().enumerate() {
        let (px, c) = (i / 3, i % 3);
        let (x, y) = (px % OBS_SIZE, px / OBS_SIZE);
        *v = ((x * 3 + y * 2 + c * 40) % 256) as u8;
    }
    obs
}

fn read(path: &str) -> Vec<u8> {
    std::fs::read(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(path)).unwrap()
}

/// Run `f` on every kernel path this CPU has (this thread only), saying which were skipped.
fn on_every_path(what: &str, f: impl Fn(KernelPath)) {
    for p in KernelPath::ALL {
        match with_kernel_path(p, || f(p)) {
            Ok(()) => eprintln!("{what}: kernel path `{p}` checked"),
            Err(e) => eprintln!("{what}: kernel path `{p}` SKIPPED: {e}"),
        }
    }
}

#[test]
fn embedded_weights_decide_as_on_the_cortex_m4() {
    on_every_path("embedded f16", f16_decides_as_on_the_cortex_m4);
}

fn f16_decides_as_on_the_cortex_m4(path: KernelPath) {
    let file = read("embedded/weights/tiny-f16.safetensors");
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
        hashes.push(fnv1a(agent.logits().iter().map(|v| v.to_bits())));
    }
    assert_eq!(actions, CORTEX_M4_ACTIONS, "kernel path {path}");
    if path == KernelPath::Portable {
        assert_eq!(
            hashes, CORTEX_M4_LOGITS_FNV,
            "logit bits differ from the Cortex-M4F's"
        );
    } else {
        eprintln!("kernel path {path}: logit bits not compared (they differ in the last bits)");
    }
}

#[test]
fn embedded_cawm_q8_infers_the_context_and_decides_as_on_the_cortex_m4() {
    on_every_path("embedded q8", q8_decides_as_on_the_cortex_m4);
}

fn q8_decides_as_on_the_cortex_m4(path: KernelPath) {
    // The file `embedded/src/bin/cawm-embedded-context.rs` includes.
    let file = read("core/tests/golden/tiny-cawm-q8.safetensors");
    let arch = ModelArch::new(Preset::Tiny, Variant::Cawm);
    let weights = Weights::from_bytes_for(&file, &arch).unwrap();
    assert_eq!(weights.precision(), Precision::Q8);
    // The firmware's static workspace: `workspace_len_for(&ARCH, Precision::Q8)` slots.
    let mut ws = vec![0.0f32; workspace_len_for(&arch, Precision::Q8)];
    let mut agent = Agent::new(weights, &mut ws).unwrap();
    let obs = glimpse();
    agent.begin_episode(&obs).unwrap();
    let context = agent.context_q8().unwrap();
    assert_eq!(
        fnv1a(context.iter().map(|&v| u32::from(v as u8))),
        CORTEX_M4_CONTEXT_Q8_FNV,
        "kernel path {path}: context differs from the Cortex-M4F's"
    );
    let mut actions = Vec::new();
    let mut hashes = Vec::new();
    for _ in 0..5 {
        actions.push(agent.decide(&obs).unwrap().index());
        hashes.push(fnv1a(agent.logits_q8().unwrap().iter().map(|&v| v as u32)));
    }
    assert_eq!(actions, CORTEX_M4_CAWM_ACTIONS, "kernel path {path}");
    assert_eq!(
        hashes, CORTEX_M4_CAWM_LOGITS_FNV,
        "kernel path {path}: integer logits differ from the Cortex-M4F's"
    );
}
