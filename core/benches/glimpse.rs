//! Where a vector environment's step time goes when its scenes do not fit in the cache: 64
//! glimpses per iteration (a 64-slot vector environment's observations), side by side in one
//! run:
//!
//! - `foveate_20_scenes`: [`foveate`] at uniformly random cells of 20 scenes (58 MB of pixels,
//!   more than the L3 of the machines here), as `multifoe.VectorEnv` and the trainer's rollouts
//!   write them;
//! - `foveate_1_scene`: the same from one scene (2.9 MB, which stays in L3): the cost without
//!   the memory traffic;
//! - `contiguous_copies_58_mb`: plain copies of the same byte count (21 168 per glimpse) from
//!   random offsets of the same 58 MB: what the memory system gives a sequential reader, the
//!   bound for any layout of the same pixels.
//!
//! Pixels are pseudo-random: only the footprint matters. `cargo bench -p cawm-core --bench glimpse`

use std::hint::black_box;

use cawm_core::env::{Cell, NUM_CELLS, OBS_LEN, SCENE_LEN, Scene, foveate};
use cawm_core::rng::Rng;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

const SCENES: usize = 20;
const SLOTS: usize = 64;
/// Draws made up front and cycled through, so that the generator is not timed.
const DRAWS: usize = 1 << 14;

fn glimpses(c: &mut Criterion) {
    let mut rng = Rng::seed(7);
    let pixels: Vec<u8> = (0..SCENES * SCENE_LEN)
        .map(|_| rng.below(256) as u8)
        .collect();
    let scenes: Vec<Scene<'_>> = pixels
        .chunks_exact(SCENE_LEN)
        .map(|p| Scene::new(p).unwrap())
        .collect();
    let draws: Vec<(usize, Cell, usize)> = (0..DRAWS)
        .map(|_| {
            let s = rng.below(SCENES as u32) as usize;
            let cell = Cell::from_index(rng.below(NUM_CELLS as u32) as usize).unwrap();
            let offset = rng.below((pixels.len() - OBS_LEN) as u32) as usize;
            (s, cell, offset)
        })
        .collect();
    let mut obs = vec![0u8; SLOTS * OBS_LEN];
    let mut g = c.benchmark_group("glimpses_64");
    g.throughput(Throughput::Elements(SLOTS as u64));
    for (name, scenes_used) in [("foveate_20_scenes", SCENES), ("foveate_1_scene", 1)] {
        let mut at = 0;
        g.bench_function(name, |b| {
            b.iter(|| {
                for (o, &(s, cell, _)) in obs.chunks_exact_mut(OBS_LEN).zip(&draws[at..]) {
                    foveate(&scenes[s % scenes_used], cell, o.try_into().unwrap());
                }
                at = (at + SLOTS) % (DRAWS - SLOTS);
                black_box(&obs);
            })
        });
    }
    let mut at = 0;
    g.bench_function("contiguous_copies_58_mb", |b| {
        b.iter(|| {
            for (o, &(_, _, off)) in obs.chunks_exact_mut(OBS_LEN).zip(&draws[at..]) {
                o.copy_from_slice(&pixels[off..off + OBS_LEN]);
            }
            at = (at + SLOTS) % (DRAWS - SLOTS);
            black_box(&obs);
        })
    });
    g.finish();
}

criterion_group!(benches, glimpses);
criterion_main!(benches);
