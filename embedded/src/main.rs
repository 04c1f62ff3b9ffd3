//! A CaWM agent on a Cortex-M4F (`thumbv7em-none-eabihf`), the way firmware links the core:
//! the weight file is `include_bytes!`-ed into flash and borrowed in place, the activations
//! live in a `static` workspace sized by the core's `const fn workspace_len`, nothing is
//! allocated (no allocator exists here) and a bad file halts instead of panicking.
//!
//! The entry point loads the tiny-preset weights, starts an episode and decides a few saccades
//! on a synthetic glimpse held in flash, then sleeps. See `README.md` for building, the
//! sizes and how the weights file was made.
#![no_std]
#![no_main]

use cawm_core::agent::{Agent, workspace_len};
use cawm_core::env::{OBS_LEN, OBS_SIZE, Observation};
use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::weights::Weights;
use core::hint::black_box;
use core::panic::PanicInfo;
use cortex_m_rt::entry;

/// The network in the file: checked against the file's metadata at load.
const ARCH: ModelArch = ModelArch::new(Preset::Tiny, Variant::Byol);

/// f32s of activations the agent needs, known at compile time.
const WORKSPACE_LEN: usize = workspace_len(&ARCH);

/// The weights, in flash (random tiny-preset f16 weights; see README.md).
static WEIGHTS: &[u8] = include_bytes!("../weights/tiny-f16.safetensors");

/// A synthetic 84x84 RGB glimpse (a diagonal gradient), computed at compile time into flash.
static GLIMPSE: Observation = glimpse();

const fn glimpse() -> Observation {
    let mut obs = [0u8; OBS_LEN];
    let mut i = 0;
    while i < OBS_LEN {
        let (px, c) = (i / 3, i % 3);
        let (x, y) = (px % OBS_SIZE, px / OBS_SIZE);
        obs[i] = ((x * 3 + y * 2 + c * 40) % 256) as u8;
        i += 1;
    }
    obs
}

/// Decisions made before the core sleeps.
const DECISIONS: usize = 5;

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
        match agent.decide(&GLIMPSE) {
            // A real controller would command the saccade here.
            Ok(action) => {
                black_box(action.offset());
                #[cfg(feature = "semihosting")]
                cortex_m_semihosting::hprintln!(
                    "action {} logits fnv1a {:08x}",
                    action.index(),
                    fnv1a(agent.logits())
                );
            }
            Err(_) => halt(),
        }
    }
    halt()
}

/// FNV-1a of the logits' bits: compared with the host's in `tests/embedded.rs`.
#[cfg(feature = "semihosting")]
fn fnv1a(logits: &[f32]) -> u32 {
    let mut h = 0x811c_9dc5u32;
    for v in logits {
        for b in v.to_bits().to_le_bytes() {
            h = (h ^ u32::from(b)).wrapping_mul(0x0100_0193);
        }
    }
    h
}

/// Sleep forever (the end of the demo, and what a bad weight file leads to); with the
/// `semihosting` feature, say so and leave the emulator.
fn halt() -> ! {
    #[cfg(feature = "semihosting")]
    {
        cortex_m_semihosting::hprintln!("halt");
        cortex_m_semihosting::debug::exit(cortex_m_semihosting::debug::EXIT_SUCCESS);
    }
    loop {
        core::hint::spin_loop();
    }
}

#[panic_handler]
fn panic(_: &PanicInfo<'_>) -> ! {
    halt()
}
