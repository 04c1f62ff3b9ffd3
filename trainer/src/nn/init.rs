//! Seeded initialization. burn's device RNG is one process-global stream (`Backend::seed`), so
//! two runs initializing in parallel threads (tests do) would draw from each other's stream and
//! the same seed would stop giving the same weights. Every draw from that stream in this crate
//! goes through [`seeded`] or [`drawing`], which hold one lock around "seed, then draw".

use burn::tensor::Device;
use std::sync::{Mutex, MutexGuard};

static DEVICE_RNG: Mutex<()> = Mutex::new(());

fn lock() -> MutexGuard<'static, ()> {
    // A panic while holding the lock leaves no broken state behind: the next user reseeds.
    DEVICE_RNG.lock().unwrap_or_else(|e| e.into_inner())
}

/// Seed `device`'s RNG with `seed` and run `f` (which draws from it) with no other draw between.
pub fn seeded<T>(device: &Device, seed: u64, f: impl FnOnce() -> T) -> T {
    let _guard = lock();
    device.seed(seed);
    f()
}

/// Run `f`, which draws from the device RNG without caring about its seed, without disturbing a
/// [`seeded`] section in another thread.
pub fn drawing<T>(f: impl FnOnce() -> T) -> T {
    let _guard = lock();
    f()
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, Tensor};

    fn draw(device: &Device, seed: u64) -> Vec<f32> {
        seeded(device, seed, || {
            (0..8)
                .flat_map(|_| {
                    Tensor::<1>::random([16], Distribution::Default, device)
                        .into_data()
                        .to_vec::<f32>()
                        .unwrap()
                })
                .collect()
        })
    }

    #[test]
    fn parallel_seeded_sections_give_the_single_threaded_numbers() {
        let device = Device::default();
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
