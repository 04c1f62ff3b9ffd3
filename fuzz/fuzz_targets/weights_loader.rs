//! Any bytes given to the weights loader give a `Weights` or a `WeightsError`, never a panic,
//! a hang or an out-of-bounds read; and a file that loads also runs: an agent on it starts an
//! episode and decides (an error is fine, a panic is not); an error's message formats.
#![no_main]

use cawm_core::agent::{Agent, workspace_len_for};
use cawm_core::env::OBS_LEN;
use cawm_core::weights::Weights;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let weights = match Weights::from_bytes(data) {
        Ok(w) => w,
        Err(e) => {
            // The error's message (it names tensors and offsets from the file) must not panic.
            let _ = format!("{e}");
            return;
        }
    };
    // Display of every accepted file's metadata must not panic either.
    let _ = weights.metadata("format_version");
    let mut ws = vec![0.0f32; workspace_len_for(weights.arch(), weights.precision())];
    let Ok(mut agent) = Agent::new(weights, &mut ws) else {
        return;
    };
    if agent.begin_episode_without_context().is_ok() {
        let obs = [128u8; OBS_LEN];
        let _ = agent.decide(&obs);
    }
});
