//! A counting global allocator: loading may not allocate either, and deciding never does.

mod common;

use cawm_core::agent::{Agent, workspace_len};
use cawm_core::env::{Cell, OBS_LEN, Scene};
use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::rng::Rng;
use cawm_core::weights::{Precision, Weights};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell as StdCell;
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // Only this test's thread is counted (the harness may allocate on its own threads).
    static COUNTING: StdCell<bool> = const { StdCell::new(false) };
}

// SAFETY: every call is forwarded unchanged to the system allocator; only a counter is added.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same layout contract as the caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn counted<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    COUNTING.with(|c| c.set(true));
    let out = f();
    COUNTING.with(|c| c.set(false));
    (out, ALLOCATIONS.load(Ordering::Relaxed) - before)
}

#[test]
fn loading_and_deciding_allocate_nothing() {
    for (preset, precision) in [
        (Preset::Tiny, Precision::F32),
        (Preset::Small, Precision::F16),
    ] {
        let arch = ModelArch::new(preset, Variant::Byol);
        let file = common::valid_file(&arch, precision, 1);
        let scene_px = common::test_scene(1);
        let mut ws = vec![0.0f32; workspace_len(&arch)];
        let (weights, n) = counted(|| Weights::from_bytes(&file).unwrap());
        assert_eq!(n, 0, "allocations while loading");
        let mut agent = Agent::new(weights, &mut ws).unwrap();
        let scene = Scene::new(&scene_px).unwrap();
        let obs = [90u8; OBS_LEN];
        let mut rng = Rng::seed(3);
        let ((), n) = counted(|| {
            let mut cell = Cell::new(10, 10).unwrap();
            agent.begin_episode(&obs).unwrap();
            for _ in 0..25 {
                agent.decide(&obs).unwrap();
                agent.decide_sampled(&obs, &mut rng).unwrap();
                cell = agent.step(&scene, cell).unwrap().apply(cell);
            }
        });
        assert_eq!(n, 0, "allocations while deciding ({preset})");
    }
}
