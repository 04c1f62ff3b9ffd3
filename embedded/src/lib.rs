//! What the two firmware images of this crate share: the synthetic glimpse in flash, the
//! report of each decision (semihosting), the halt and the panic handler. The images are
//! `src/main.rs` (`byol`, f16: no context) and `src/bin/cawm-embedded-context.rs` (`cawm`, q8:
//! the context inferred from the first glimpse); see `README.md`.
#![no_std]

use cawm_core::env::{OBS_LEN, OBS_SIZE, Observation};
use core::panic::PanicInfo;

/// A synthetic 84x84 RGB glimpse (a diagonal gradient), computed at compile time into flash.
pub static GLIMPSE: Observation = glimpse();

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

/// Decisions each image makes before it sleeps.
pub const DECISIONS: usize = 5;

/// FNV-1a of 32-bit words' little-endian bytes (logit bits, or integer logits): compared with
/// the host's in `tests/embedded.rs`.
pub fn fnv1a(words: impl IntoIterator<Item = u32>) -> u32 {
    let mut h = 0x811c_9dc5u32;
    for w in words {
        for b in w.to_le_bytes() {
            h = (h ^ u32::from(b)).wrapping_mul(0x0100_0193);
        }
    }
    h
}

/// With the `semihosting` feature, print `what` and the FNV-1a of `words` (`what` is e.g.
/// `action 29 logits`); without it, nothing (a real controller would command the saccade).
#[cfg_attr(not(feature = "semihosting"), allow(unused_variables))]
pub fn report(what: core::fmt::Arguments<'_>, words: impl IntoIterator<Item = u32>) {
    #[cfg(feature = "semihosting")]
    cortex_m_semihosting::hprintln!("{} fnv1a {:08x}", what, fnv1a(words));
}

/// Sleep forever (the end of the demo, and what a bad weight file leads to); with the
/// `semihosting` feature, say so and leave the emulator.
pub fn halt() -> ! {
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
