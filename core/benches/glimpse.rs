//! Where a vector environment's step time goes when its scenes do not fit in the cache: 64
//! glimpses per iteration (a 64-slot vector environment's observations), side by side in one
//! run:
//!
//! - `foveate_20_scenes`: [`foveate`] at uniformly random cells of 20 scenes (58 MB of pixels,
//!   more than the L3 of the machines here), as `multifoe.VectorEnv` and the trainer's rollouts
//!   write them;
//! - `foveate_1_scene`: the same from one scene (2.9 MB, which stays in L3): the cost without
//!   the memory traffic;
//! - `strips_20_scenes`: [`Strips::foveate`] from the same 20 scenes cut into column strips
//!   (141 MB), the same bytes as `foveate_20_scenes` in one contiguous copy per glimpse, in
//!   4 KB pages and (`_huge_pages`, Linux) in transparent huge pages;
//! - `contiguous_copies_58_mb`: plain copies of the same byte count (21 168 per glimpse) from
//!   random offsets of the same 58 MB: what the memory system gives a sequential reader, the
//!   bound for any layout of the same pixels.
//!
//! Pixels are pseudo-random: only the footprint matters. `cargo bench -p cawm-core --bench glimpse`

use std::hint::black_box;

use cawm_core::env::{Cell, NUM_CELLS, OBS_LEN, SCENE_LEN, STRIPS_LEN, Scene, Strips, foveate};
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
    // The strips twice: in 4 KB pages, and in 2 MB transparent huge pages (Linux; as
    // `multifoe.VectorEnv` keeps them), which take the TLB misses out of the copies.
    for (name, huge) in [
        ("strips_20_scenes", false),
        ("strips_20_scenes_huge_pages", true),
    ] {
        if huge && !cfg!(target_os = "linux") {
            continue;
        }
        let mut buf = vec![0u8; SCENES * STRIPS_LEN + HUGE_PAGE];
        let start = buf.as_ptr().align_offset(HUGE_PAGE).min(HUGE_PAGE);
        let cut = &mut buf[start..start + SCENES * STRIPS_LEN];
        if huge {
            advise_huge_pages(cut);
        }
        let strips: Vec<Strips<'_>> = cut
            .chunks_exact_mut(STRIPS_LEN)
            .zip(&scenes)
            .map(|(buf, scene)| Strips::cut(scene, buf).unwrap())
            .collect();
        let mut at = 0;
        g.bench_function(name, |b| {
            b.iter(|| {
                for (o, &(s, cell, _)) in obs.chunks_exact_mut(OBS_LEN).zip(&draws[at..]) {
                    strips[s].foveate(cell, o.try_into().unwrap());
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

const HUGE_PAGE: usize = 1 << 21;

/// Ask Linux for transparent huge pages under `bytes` (untouched, huge-page aligned).
#[cfg(target_os = "linux")]
fn advise_huge_pages(bytes: &mut [u8]) {
    // SAFETY: madvise only changes how the kernel backs pages this buffer owns.
    let rc = unsafe { libc::madvise(bytes.as_mut_ptr().cast(), bytes.len(), libc::MADV_HUGEPAGE) };
    assert_eq!(rc, 0, "madvise(MADV_HUGEPAGE)");
}
#[cfg(not(target_os = "linux"))]
fn advise_huge_pages(_: &mut [u8]) {}

criterion_group!(benches, glimpses);
criterion_main!(benches);
