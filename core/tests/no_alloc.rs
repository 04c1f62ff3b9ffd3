//! Zero allocations: a counting global allocator (this test binary's own) shows that loading a
//! weight file and every kind of decision (`decide`, `decide_sampled`, `step`, `step_sampled`,
//! episode starts, context inference included) allocate nothing, for every preset the core runs,
//! every precision and every variant.
//!
//! To cover another precision, add its files to [`cases`]: the checks are shared.

mod common;

use cawm_core::agent::{Agent, workspace_len_for};
use cawm_core::env::{Cell, OBS_LEN, Scene};
use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::rng::Rng;
use cawm_core::weights::{Precision, Weights};
use cawm_core::{KernelPath, kernel_path, with_kernel_path};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell as StdCell;

struct Counting;

thread_local! {
    // Only this test's thread is counted (the harness may allocate on its own threads), in a
    // counter of its own: one shared counter made a test running beside another count the
    // other's allocations too (a flaky failure, seen once in five runs).
    static COUNTING: StdCell<bool> = const { StdCell::new(false) };
    static ALLOCATIONS: StdCell<usize> = const { StdCell::new(0) };
}

// SAFETY: every call is forwarded unchanged to the system allocator; only a counter is added.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCATIONS.with(|n| n.set(n.get() + 1));
        }
        // SAFETY: same layout contract as the caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCATIONS.with(|n| n.set(n.get() + 1));
        }
        // SAFETY: `ptr` came from this allocator with `layout`; same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// `f()` and the number of allocations (and reallocations) it made on this thread.
fn counted<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let before = ALLOCATIONS.with(|n| n.get());
    COUNTING.with(|c| c.set(true));
    let out = f();
    COUNTING.with(|c| c.set(false));
    (out, ALLOCATIONS.with(|n| n.get()) - before)
}

/// One kind of decision, on the agent and its gaze cell.
type Decide<'a> = dyn FnMut(&mut Agent<'_, '_>, &mut Cell) + 'a;

/// Every (architecture, precision, file) the checks run on.
fn cases() -> Vec<(ModelArch, Precision, Vec<u8>)> {
    let mut out = Vec::new();
    for preset in [Preset::Tiny, Preset::Small] {
        for variant in Variant::ALL {
            // Every variant on tiny; small's byol and cawm (the context encoder's regions).
            if preset == Preset::Small && !matches!(variant, Variant::Byol | Variant::Cawm) {
                continue;
            }
            let arch = ModelArch::new(preset, variant);
            for precision in [Precision::F32, Precision::F16] {
                out.push((arch, precision, common::valid_file(&arch, precision, 1)));
            }
            out.push((arch, Precision::Q8, common::q8::q8_file(&arch, 1)));
        }
    }
    out
}

/// Run `f` on every kernel path this CPU has (this thread only). The process's path is chosen
/// first: that happens once, at the first layer, and reads `CAWM_KERNEL_PATH` (a `String`).
fn on_every_path(what: &str, f: impl Fn(KernelPath)) {
    eprintln!("{what}: process kernel path `{}`", kernel_path());
    for p in KernelPath::ALL {
        match with_kernel_path(p, || f(p)) {
            Ok(()) => eprintln!("{what}: kernel path `{p}` checked"),
            Err(e) => eprintln!("{what}: kernel path `{p}` SKIPPED: {e}"),
        }
    }
}

#[test]
fn loading_and_every_kind_of_decision_allocate_nothing() {
    on_every_path("no_alloc", every_kind_of_decision_allocates_nothing);
}

fn every_kind_of_decision_allocates_nothing(path: KernelPath) {
    let (_, n) = counted(|| std::hint::black_box(Vec::<u8>::with_capacity(8)));
    assert_eq!(n, 1, "the counter sees an allocation");
    let scene_px = common::test_scene(1);
    let scene = Scene::new(&scene_px).unwrap();
    let obs = [90u8; OBS_LEN];
    for (arch, precision, file) in cases() {
        let case = format!(
            "{} {} {} on {path}",
            arch.preset,
            arch.variant,
            precision.name()
        );
        let mut ws = vec![0.0f32; workspace_len_for(&arch, precision)];
        let (weights, n) = counted(|| Weights::from_bytes(&file).unwrap());
        assert_eq!(n, 0, "{case}: allocations while loading");
        let mut agent = Agent::new(weights, &mut ws).unwrap();
        let mut rng = Rng::seed(3);
        let mut cell = Cell::new(10, 10).unwrap();
        let ((), n) = counted(|| {
            match arch.variant {
                Variant::Oracle => agent.begin_episode_for_task(3),
                Variant::Noise => agent.begin_episode_with_noise(&mut rng),
                Variant::Byol | Variant::Cawm => agent.begin_episode(&obs),
            }
            .unwrap();
        });
        assert_eq!(n, 0, "{case}: allocations in begin_episode");
        // Each kind of decision alone, 25 times (an episode's worth).
        let kinds: [(&str, &mut Decide<'_>); 4] = [
            ("decide", &mut |a, _| {
                a.decide(&obs).unwrap();
            }),
            ("decide_sampled", &mut |a, _| {
                a.decide_sampled(&obs, &mut rng).unwrap();
            }),
            ("step", &mut |a, c| {
                *c = a.step(&scene, *c).unwrap().apply(*c);
            }),
            ("step_sampled", &mut |a, c| {
                let mut r = Rng::seed(c.col() as u64);
                *c = a.step_sampled(&scene, *c, &mut r).unwrap().apply(*c);
            }),
        ];
        for (name, decide) in kinds {
            let ((), n) = counted(|| {
                for _ in 0..25 {
                    decide(&mut agent, &mut cell);
                }
            });
            assert_eq!(n, 0, "{case}: allocations in {name} (25 calls)");
        }
    }
}

#[test]
fn paper_resnet18_decisions_allocate_nothing() {
    on_every_path("no_alloc paper", paper_decisions_allocate_nothing);
}

fn paper_decisions_allocate_nothing(_path: KernelPath) {
    // ResNet-18 is ~0.6 GFLOP a decision: an episode start and two decisions per precision.
    let scene_px = common::test_scene(1);
    let scene = Scene::new(&scene_px).unwrap();
    let obs = [90u8; OBS_LEN];
    let arch = ModelArch::new(Preset::Paper, Variant::Cawm);
    for precision in [Precision::F32, Precision::F16] {
        let file = common::valid_file(&arch, precision, 1);
        let mut ws = vec![0.0f32; workspace_len_for(&arch, precision)];
        let (weights, n) = counted(|| Weights::from_bytes(&file).unwrap());
        assert_eq!(
            n,
            0,
            "paper {}: allocations while loading",
            precision.name()
        );
        let mut agent = Agent::new(weights, &mut ws).unwrap();
        let ((), n) = counted(|| {
            agent.begin_episode(&obs).unwrap();
            agent.decide(&obs).unwrap();
            agent.step(&scene, Cell::new(0, 21).unwrap()).unwrap();
        });
        assert_eq!(
            n,
            0,
            "paper {}: allocations in a decision",
            precision.name()
        );
    }
}
