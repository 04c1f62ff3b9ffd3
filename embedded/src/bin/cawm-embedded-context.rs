//! A `cawm` agent on a Cortex-M4F in q8: integer weights, activations and accumulators, so the
//! decision path and the context inference run without a float operation. As `src/main.rs`
//! (weights `include_bytes!`-ed into flash, a `static` workspace, no allocator), plus the
//! step that a context variant adds: at the episode start, `begin_episode` infers `c_task`
//! from the first glimpse with the context encoder, and every decision of the episode is
//! conditioned on it.
//!
//! The weights are the tiny `cawm` agent of the core's golden vectors
//! (`core/tests/golden/tiny-cawm-q8.safetensors`, a 64-episode training run exported to q8),
//! borrowed from there rather than copied. See `README.md`.
#![no_std]
#![no_main]

use cawm_core::agent::{Agent, workspace_len_for};
use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::weights::{Precision, Weights};
use cawm_embedded_gaze::{DECISIONS, GLIMPSE, halt, report};
use core::hint::black_box;
use cortex_m_rt::entry;

/// The network in the file: checked against the file's metadata at load.
const ARCH: ModelArch = ModelArch::new(Preset::Tiny, Variant::Cawm);

/// f32 slots of the q8 workspace (its activations are bytes, four to a slot).
const WORKSPACE_LEN: usize = workspace_len_for(&ARCH, Precision::Q8);

/// The weights, in flash.
static WEIGHTS: &[u8] = include_bytes!("../../../core/tests/golden/tiny-cawm-q8.safetensors");

#[entry]
fn main() -> ! {
    // cortex-m-rt turns this into a `&'static mut` to a zero-initialized buffer in .bss.
    static mut WORKSPACE: [f32; WORKSPACE_LEN] = [0.0; WORKSPACE_LEN];

    let Ok(weights) = Weights::from_bytes_for(WEIGHTS, &ARCH) else {
        halt()
    };
    if weights.precision() != Precision::Q8 {
        halt();
    }
    let Ok(mut agent) = Agent::new(weights, WORKSPACE) else {
        halt()
    };
    // Once per episode: c_task from the first glimpse (i8, in the LSTM input's scale).
    if agent.begin_episode(&GLIMPSE).is_err() {
        halt();
    }
    if let Some(c) = agent.context_q8() {
        report(
            format_args!("context"),
            c.iter().map(|&v| u32::from(v as u8)),
        );
    }
    for _ in 0..DECISIONS {
        let Ok(action) = agent.decide(&GLIMPSE) else {
            halt()
        };
        black_box(action.offset());
        if let Some(l) = agent.logits_q8() {
            report(
                format_args!("action {} logits", action.index()),
                l.iter().map(|&v| v as u32),
            );
        }
    }
    halt()
}
