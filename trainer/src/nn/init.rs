//! Seeded initialization. burn's device RNG is one process-global stream (`Backend::seed`), so
//! two runs in parallel threads of one process (tests do that) would draw from each other's
//! stream, and the same seed would stop giving the same weights.
//!
//! burn also initializes most parameters lazily, at their first use, so a run keeps drawing
//! from that stream during its first rollout and update. Hence the rule: **a whole training run
//! holds [`DeviceRng`]**, the one lock over the stream (`train::train` takes it before seeding),
//! and every other draw in this crate takes it too, through [`drawing`] or [`seeded`], with any
//! module built there passed through [`materialize`] so that it has drawn before the lock is
//! released. A run in its own process (the CLI) draws exactly as it would without the lock.

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Bool, Device, Int, Tensor};
use std::sync::{Mutex, MutexGuard};

static DEVICE_RNG: Mutex<()> = Mutex::new(());

std::thread_local! {
    /// Whether this thread holds [`DeviceRng`]: taking it twice would deadlock.
    static HELD: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Exclusive use of burn's process-global device RNG while it lives.
pub struct DeviceRng(#[allow(dead_code)] MutexGuard<'static, ()>);

impl DeviceRng {
    /// Wait for the device RNG (blocks while another thread holds it).
    ///
    /// # Panics
    ///
    /// When this thread holds it already (a deadlock otherwise): draw inside the held section.
    pub fn lock() -> DeviceRng {
        assert!(
            !HELD.get(),
            "the device RNG is already held by this thread (DeviceRng is not reentrant)"
        );
        // A panic while holding the lock leaves nothing broken: the next holder reseeds.
        let guard = DEVICE_RNG.lock().unwrap_or_else(|e| e.into_inner());
        HELD.set(true);
        DeviceRng(guard)
    }

    /// Seed the device RNG (of every device: the stream is global).
    pub fn seed(&self, device: &Device, seed: u64) {
        device.seed(seed);
    }
}

impl Drop for DeviceRng {
    fn drop(&mut self) {
        HELD.set(false);
    }
}

/// Seed `device`'s RNG with `seed` and run `f`, with no other draw in between or during.
pub fn seeded<T>(device: &Device, seed: u64, f: impl FnOnce() -> T) -> T {
    let rng = DeviceRng::lock();
    rng.seed(device, seed);
    f()
}

/// Run `f`, which draws from the device RNG without caring about its seed, without disturbing a
/// seeded run in another thread.
pub fn drawing<T>(f: impl FnOnce() -> T) -> T {
    let _rng = DeviceRng::lock();
    f()
}

/// Build a module that draws from the device RNG (under the lock), drawing all its parameters
/// now: for modules whose seed does not matter (tests).
pub fn module<M: Module>(f: impl FnOnce() -> M) -> M {
    drawing(|| materialize(f()))
}

/// Touches every parameter, which runs burn's deferred initializations now.
struct Materialize;

impl ModuleVisitor for Materialize {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let _ = param.val();
    }
    fn visit_int<const D: usize>(&mut self, param: &Param<Tensor<D, Int>>) {
        let _ = param.val();
    }
    fn visit_bool<const D: usize>(&mut self, param: &Param<Tensor<D, Bool>>) {
        let _ = param.val();
    }
}

/// `module` with every lazily initialized parameter drawn now (call it inside [`seeded`] or
/// [`drawing`]).
pub fn materialize<M: Module>(module: M) -> M {
    module.visit(&mut Materialize);
    module
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::LinearConfig;
    use burn::tensor::Distribution;

    fn draw(device: &Device, seed: u64) -> Vec<f32> {
        seeded(device, seed, || {
            (0..8)
                .flat_map(|_| {
                    Tensor::<1>::random([16], Distribution::Default, device)
                        .into_data()
                        .try_to_vec::<f32>()
                        .unwrap()
                })
                .collect()
        })
    }

    #[test]
    fn materialized_modules_draw_inside_the_section() {
        let device = Device::flex();
        let weights = |seed| {
            let lin = seeded(&device, seed, || {
                materialize(LinearConfig::new(4, 3).init(&device))
            });
            // Draws between the section and the first use must not change the weights.
            drawing(|| Tensor::<1>::random([64], Distribution::Default, &device).into_data());
            lin.weight.val().into_data().try_to_vec::<f32>().unwrap()
        };
        assert_eq!(weights(5), weights(5));
        assert_ne!(weights(5), weights(6));
    }

    #[test]
    #[should_panic(expected = "already held by this thread")]
    fn taking_it_twice_in_one_thread_panics_instead_of_deadlocking() {
        let _rng = DeviceRng::lock();
        drawing(|| ());
    }

    #[test]
    fn parallel_seeded_sections_give_the_single_threaded_numbers() {
        let device = Device::flex();
        let want = [draw(&device, 0), draw(&device, 1)];
        std::thread::scope(|s| {
            let handles: Vec<_> = (0..4u64)
                .map(|i| {
                    let (device, want) = (device.clone(), &want);
                    s.spawn(move || {
                        for round in 0..50u64 {
                            let seed = (i + round) % 2;
                            assert_eq!(draw(&device, seed), want[seed as usize]);
                            drawing(|| {
                                Tensor::<1>::random([4], Distribution::Default, &device).into_data()
                            });
                        }
                    })
                })
                .collect();
            for h in handles {
                h.join().unwrap();
            }
        });
    }
}
