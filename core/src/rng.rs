//! The core's own seeded PRNG: xoshiro256** seeded through SplitMix64.
//!
//! Own code, not a crate, so that the same seed gives the same numbers on every platform and
//! every version of this project (start cells, task draws and sampled actions depend on it).

/// xoshiro256** (Blackman & Vigna), 256 bits of state, period 2^256 - 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rng {
    s: [u64; 4],
}

fn splitmix64(x: &mut u64) -> u64 {
    *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Rng {
    /// A generator seeded from `seed`.
    ///
    /// ```
    /// use cawm_core::rng::Rng;
    /// let (mut a, mut b) = (Rng::seed(7), Rng::seed(7));
    /// assert_eq!(a.next_u64(), b.next_u64());
    /// ```
    pub fn seed(seed: u64) -> Rng {
        let mut x = seed;
        let s = [
            splitmix64(&mut x),
            splitmix64(&mut x),
            splitmix64(&mut x),
            splitmix64(&mut x),
        ];
        Rng { s }
    }

    /// An independent stream for `(seed, stream)`: e.g. one per evaluation task, so that the
    /// start cells of one task do not depend on how many draws another task made.
    pub fn stream(seed: u64, stream: u64) -> Rng {
        let mut x = seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03);
        Rng::seed(splitmix64(&mut x))
    }

    /// The full state, for checkpoints (resume reproduces the same numbers).
    pub const fn state(&self) -> [u64; 4] {
        self.s
    }

    /// A generator at a saved state. An all-zero state is invalid for xoshiro and is replaced by
    /// the state of `Rng::seed(0)`.
    pub fn from_state(s: [u64; 4]) -> Rng {
        if s == [0; 4] { Rng::seed(0) } else { Rng { s } }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// The next 32 random bits (the high half, the better half).
    pub fn next_u32(&mut self) -> u32 {
        (self.next_u64() >> 32) as u32
    }

    /// Uniform in `0..n`, unbiased (Lemire's multiply-and-reject). `n == 0` gives 0.
    pub fn below(&mut self, n: u32) -> u32 {
        if n == 0 {
            return 0;
        }
        let mut m = self.next_u32() as u64 * n as u64;
        if (m as u32) < n {
            let threshold = n.wrapping_neg() % n;
            while (m as u32) < threshold {
                m = self.next_u32() as u64 * n as u64;
            }
        }
        (m >> 32) as u32
    }

    /// Uniform in `[0, 1)`, 24 random bits.
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u32() >> 8) as f32 * (1.0 / (1u32 << 24) as f32)
    }

    /// A standard normal draw: Box-Muller on two [`Rng::next_f32`] draws, in f64 with `libm`
    /// (`sqrt(-2 ln u1) cos(2 pi u2)`, `u1` at least 1e-12). The `noise` variant's context:
    /// the trainer draws it with this very function, so the same stream gives the same noise
    /// in burn and in the core.
    pub fn gaussian(&mut self) -> f32 {
        let u1 = libm::fmax(self.next_f32() as f64, 1e-12);
        let u2 = self.next_f32() as f64;
        (libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(2.0 * core::f64::consts::PI * u2)) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_numbers_and_streams_differ() {
        let mut a = Rng::seed(42);
        let mut b = Rng::seed(42);
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
        assert_ne!(Rng::stream(1, 0).next_u64(), Rng::stream(1, 1).next_u64());
        assert_ne!(Rng::seed(1).next_u64(), Rng::seed(2).next_u64());
    }

    #[test]
    fn known_first_output_is_stable_across_platforms() {
        // Pinned so that a change of the generator (which would change every result) is seen.
        let mut r = Rng::seed(0);
        let first = r.next_u64();
        let mut again = Rng::from_state(Rng::seed(0).state());
        assert_eq!(again.next_u64(), first);
        assert_eq!(first, 0x99EC_5F36_CB75_F2B4);
    }

    #[test]
    fn below_is_in_range_and_roughly_uniform() {
        let mut r = Rng::seed(3);
        let mut counts = [0u32; 81];
        for _ in 0..81_000 {
            let v = r.below(81);
            counts[v as usize] += 1;
        }
        // Each bin expects 1000; 5 sigma is about 160.
        assert!(
            counts.iter().all(|&c| (840..1160).contains(&c)),
            "{counts:?}"
        );
        assert_eq!(r.below(0), 0);
        assert_eq!(r.below(1), 0);
    }

    #[test]
    fn gaussian_draws_have_zero_mean_and_unit_variance() {
        let mut r = Rng::seed(11);
        let n = 20_000;
        let (mut sum, mut sq) = (0.0f64, 0.0f64);
        for _ in 0..n {
            let g = r.gaussian() as f64;
            sum += g;
            sq += g * g;
        }
        let mean = sum / n as f64;
        assert!(mean.abs() < 0.03, "{mean}");
        assert!((sq / n as f64 - mean * mean - 1.0).abs() < 0.05);
        assert_eq!(Rng::seed(3).gaussian(), Rng::seed(3).gaussian());
    }

    #[test]
    fn next_f32_is_in_unit_interval() {
        let mut r = Rng::seed(9);
        let mut sum = 0.0;
        for _ in 0..10_000 {
            let x = r.next_f32();
            assert!((0.0..1.0).contains(&x));
            sum += x;
        }
        assert!((sum / 10_000.0 - 0.5).abs() < 0.02);
    }
}
