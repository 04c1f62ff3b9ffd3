//! Environment throughput: one env step with its observation written, a vectorized step of
//! M = 16 episodes, and, in the same run, a plain `copy_from_slice` of the same number of
//! bytes as the yardstick (an observation is a 21 168-byte crop, so the copy bounds what a
//! step can cost). Run with `cargo bench --bench env`.

use std::hint::black_box;

use cawm_core::env::{
    Action, Cell, EnvStep, Episode, NUM_ACTIONS, NUM_CELLS, OBS_LEN, Scene, Task, VecEnv, foveate,
};
use cawm_core::rng::Rng;
use criterion::{Criterion, Throughput, criterion_group, criterion_main};

fn scene_pixels() -> Vec<u8> {
    let set = cawm_core::assets::TaskSet::load(&cawm::assets_dir().join("tasks.toml"))
        .expect("shipped assets load");
    set.pixels(0).to_vec()
}

fn single_step(c: &mut Criterion) {
    let pixels = scene_pixels();
    let scene = Scene::new(&pixels).unwrap();
    let target = Cell::new(15, 13).unwrap();
    let mut rng = Rng::seed(0);
    let mut obs = [0u8; OBS_LEN];
    let mut episode = Episode::new(target, Cell::new(0, 0).unwrap());
    let mut g = c.benchmark_group("env_step");
    g.throughput(Throughput::Elements(1));
    g.bench_function("step+foveate", |b| {
        b.iter(|| {
            if episode.is_done() {
                let start = Cell::from_index(rng.below(NUM_CELLS as u32) as usize).unwrap();
                episode = Episode::new(target, start);
            }
            let a = Action::new(rng.below(NUM_ACTIONS as u32)).unwrap();
            let s = episode.step(a).unwrap();
            foveate(&scene, s.cell, &mut obs);
            black_box(&obs);
        })
    });
    // Yardstick: copy one observation's bytes out of the scene, row by row like a crop.
    g.bench_function("copy_obs_bytes", |b| {
        let mut row = 0usize;
        b.iter(|| {
            for (r, dst) in obs.chunks_exact_mut(84 * 3).enumerate() {
                let src = ((row + r) * 1200 + 300) * 3;
                dst.copy_from_slice(&pixels[src..src + 84 * 3]);
            }
            row = (row + 37) % 700;
            black_box(&obs);
        })
    });
    g.bench_function("copy_obs_bytes_contiguous", |b| {
        let mut off = 0usize;
        b.iter(|| {
            obs.copy_from_slice(&pixels[off..off + OBS_LEN]);
            off = (off + 104_729) % (pixels.len() - OBS_LEN);
            black_box(&obs);
        })
    });
    g.finish();
}

fn vector_step(c: &mut Criterion) {
    const M: usize = 16;
    let set = cawm_core::assets::TaskSet::load(&cawm::assets_dir().join("tasks.toml")).unwrap();
    let tasks: Vec<Task<'_>> = set.tasks();
    let active: Vec<u16> = (0..tasks.len() as u16).collect();
    let mut env = VecEnv::new(&tasks, &active, M, M, Rng::seed(1)).unwrap();
    let mut obs = vec![0u8; M * OBS_LEN];
    let mut out = vec![EnvStep::default(); M];
    let mut actions = [0u32; M];
    let mut rng = Rng::seed(2);
    env.reset_round(&mut obs).unwrap();
    let mut g = c.benchmark_group("vec_env_step_m16");
    g.throughput(Throughput::Elements(M as u64));
    g.bench_function("step+foveate", |b| {
        b.iter(|| {
            if env.round_done() {
                env.reset_round(&mut obs).unwrap();
            }
            for a in actions.iter_mut() {
                *a = rng.below(NUM_ACTIONS as u32);
            }
            black_box(env.step(&actions, &mut obs, &mut out).unwrap());
        })
    });
    let pixels = set.pixels(0);
    g.bench_function("copy_obs_bytes", |b| {
        let mut row = 0usize;
        b.iter(|| {
            for o in obs.chunks_exact_mut(OBS_LEN) {
                for (r, dst) in o.chunks_exact_mut(84 * 3).enumerate() {
                    let src = ((row + r) * 1200 + 300) * 3;
                    dst.copy_from_slice(&pixels[src..src + 84 * 3]);
                }
                row = (row + 37) % 700;
            }
            black_box(&obs);
        })
    });
    // Second yardstick: the same row copies, from the crops of 16 uniformly random cells, so
    // that the scene is read with the same cache behaviour as the environment's own steps.
    g.bench_function("copy_obs_bytes_random_cells", |b| {
        b.iter(|| {
            for o in obs.chunks_exact_mut(OBS_LEN) {
                let cell = Cell::new(1 + rng.below(31) as i32, 1 + rng.below(20) as i32).unwrap();
                let (x0, y0) = cell.crop_origin();
                for (r, dst) in o.chunks_exact_mut(84 * 3).enumerate() {
                    let src = ((y0 as usize + r) * 1200 + x0 as usize) * 3;
                    dst.copy_from_slice(&pixels[src..src + 84 * 3]);
                }
            }
            black_box(&obs);
        })
    });
    g.finish();
}

criterion_group!(benches, single_step, vector_step);
criterion_main!(benches);
