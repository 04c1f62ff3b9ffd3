//! A CaWM agent on a Cortex-M4F (`thumbv7em-none-eabihf`), the way firmware links the core:
//! the weight file is `include_bytes!`-ed into flash and borrowed in place, the activations
//! live in a `static` workspace sized by the core's `const fn workspace_len`, nothing is
//! allocated (no allocator exists here) and a bad file halts instead of panicking.
//!
//! The entry point loads the tiny-preset `byol` weights (f16, no context), starts an episode
//! and decides a few saccades on a synthetic glimpse held in flash, then sleeps. The `cawm`
//! image (`src/bin/cawm-embedded-context.rs`) does the same with context inference, in q8. See
//! `README.md` for building, the sizes and how the weights file was made.
#![no_std]
#![no_main]

use cawm_core::agent::{Agent, workspace_len};
use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::weights::Weights;
use cawm_embedded_gaze::{DECISIONS, GLIMPSE, halt, report};
use core::hint::black_box;
use cortex_m_rt::entry;

/// The network in the file: checked against the file's metadata at load.
const ARCH: ModelArch = ModelArch::new(Preset::Tiny, Variant::Byol);

/// f32s of activations the agent needs, known at compile time.
const WORKSPACE_LEN: usize = workspace_len(&ARCH);

/// The weights, in flash (random tiny-preset f16 weights; see README.md).
static WEIGHTS: &[u8] = include_bytes!("../weights/tiny-f16.safetensors");

#[entry]
fn main() -> ! {
    // cortex-m-rt turns this into a `&'static mut` to a zero-initialized buffer in .bss.
    static mut WORKSPACE: [f32; WORKSPACE_LEN] = [0.0; WORKSPACE_LEN];

    let Ok(weights) = Weights::from_bytes_for(WEIGHTS, &ARCH) else {
        halt()
    };
    let Ok(mut agent) = Agent::new(weights, WORKSPACE) else {
        halt()
    };
    if agent.begin_episode_without_context().is_err() {
        halt();
    }
    for _ in 0..DECISIONS {
        let Ok(action) = agent.decide(&GLIMPSE) else {
            halt()
        };
        // A real controller would command the saccade here.
        black_box(action.offset());
        report(
            format_args!("action {} logits", action.index()),
            agent.logits().iter().map(|v| v.to_bits()),
        );
    }
    halt()
}
