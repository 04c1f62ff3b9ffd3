//! The integer layer norm (see [`crate::weights::q8`] for the derivation): integer mean and
//! variance, an integer inverse square root, one rounding per output.

use super::{i32_at, i64_at, round_shift};

/// The floor square root of `v`, digit by digit (exact, no float).
pub(crate) const fn isqrt_u128(v: u128) -> u128 {
    let mut rem = v;
    let mut root = 0u128;
    let mut bit = 1u128 << 126;
    while bit > v {
        bit >>= 2;
    }
    while bit != 0 {
        if rem >= root + bit {
            rem -= root + bit;
            root = (root >> 1) + bit;
        } else {
            root >>= 1;
        }
        bit >>= 2;
    }
    root
}

/// `out[i] = clamp(round((u_i * G_i + B_i * 2^16) / 2^32), -127, 127)` with `u` the Q16
/// normalized input: `g` and `b` I32 `[n]`, `eps` I64 `[1]` (file bytes), `q` the fc output
/// (each in `0..=32767`, `n = q.len() <= 512`).
pub(crate) fn layer_norm_q8(g: &[u8], b: &[u8], eps: &[u8], q: &[i32], out: &mut [i8]) {
    let n = q.len() as i64;
    let s: i64 = q.iter().map(|&v| v as i64).sum();
    // D_i = n q_i - S: |D_i| <= 2^24, D_i^2 <= 2^48, the sum over 512 below 2^57.
    let v: u64 = q
        .iter()
        .map(|&x| {
            let d = n * x as i64 - s;
            (d * d) as u64
        })
        .sum();
    let t = v / n.max(1) as u64 + i64_at(eps, 0) as u64;
    // R = floor(sqrt(T) * 2^16) <= 2^47; inv = round(2^62 / R) ~ 2^46 / sqrt(T).
    let r = isqrt_u128((t as u128) << 32) as u64;
    let inv = ((1u64 << 62) + r / 2).checked_div(r).unwrap_or(0) as i64;
    for (i, (o, &x)) in out.iter_mut().zip(q).enumerate() {
        let d = n * x as i64 - s;
        // u = D / sqrt(T) in Q16 = D * 2^32 / R = D * inv / 2^30; |D * inv| <= 2^51.
        let u = round_shift(d * inv, 30);
        let y = round_shift(u * i32_at(g, i) as i64 + ((i32_at(b, i) as i64) << 16), 32);
        *o = y.clamp(-127, 127) as i8;
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::rng::Rng;
    use std::vec::Vec;

    #[test]
    fn isqrt_is_the_floor_square_root() {
        for v in [
            0u128,
            1,
            2,
            3,
            4,
            15,
            16,
            17,
            1 << 40,
            (1 << 80) - 1,
            u64::MAX as u128,
        ] {
            let r = isqrt_u128(v);
            assert!(r * r <= v && (r + 1) * (r + 1) > v, "{v}");
        }
    }

    #[test]
    fn integer_layer_norm_is_within_a_quantization_step_of_the_float_one() {
        let mut rng = Rng::seed(4);
        for &(n, top) in &[(32usize, 32767u32), (256, 3000), (256, 40)] {
            let q: Vec<i32> = (0..n)
                .map(|_| rng.below(top) as i32 * (rng.below(3) as i32).min(1))
                .collect();
            let (s_fc, s_x) = (0.01f64, 4.0 / 127.0);
            let w: Vec<f64> = (0..n).map(|_| 0.5 + rng.next_f32() as f64).collect();
            let bias: Vec<f64> = (0..n).map(|_| rng.next_f32() as f64 - 0.5).collect();
            let gb: Vec<u8> = w
                .iter()
                .flat_map(|v| (libm::round(v / s_x * 65536.0) as i32).to_le_bytes())
                .collect();
            let bb: Vec<u8> = bias
                .iter()
                .flat_map(|v| (libm::round(v / s_x * 65536.0) as i32).to_le_bytes())
                .collect();
            let e = libm::round((n * n) as f64 * 1e-5 / (s_fc * s_fc)) as i64;
            let mut out = std::vec![0i8; n];
            layer_norm_q8(&gb, &bb, &e.to_le_bytes(), &q, &mut out);
            let x: Vec<f64> = q.iter().map(|&v| v as f64 * s_fc).collect();
            let mean = x.iter().sum::<f64>() / n as f64;
            let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n as f64;
            for i in 0..n {
                let want = ((x[i] - mean) / libm::sqrt(var + 1e-5) * w[i] + bias[i]) / s_x;
                let want = want.clamp(-127.0, 127.0);
                assert!(
                    (out[i] as f64 - want).abs() <= 0.51 + 1e-3 * want.abs(),
                    "n {n} i {i}: {} vs {want}",
                    out[i]
                );
            }
        }
    }
}
