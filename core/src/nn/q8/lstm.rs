//! The integer LSTM cell (gates i, f, g, o; formats in [`crate::weights::q8`]).

use super::dot::dot_rows;
use super::lut::{sigmoid_q15, tanh_q15};
use super::{as_i8, i32_at, round_shift};
use crate::weights::q8::CELL_MAX;

/// One step in place. `gates[r] = round((W_ih[r] . x * M_ih + W_hh[r] . h * M_hh) / 2^shift)
/// + b[r]` (Q12), then `c = round((sigmoid(f) c + sigmoid(i) tanh(g)) / 2^15)` clamped to
/// `±CELL_MAX`, `h = round(sigmoid(o) tanh(c) / 2^15)` (Q15).
///
/// # Shapes
///
/// `w_ih` I8 `[4H, x.len()]`, `w_hh` I8 `[4H, H]`, `b` I32 `[4H]`, `rq` I32 `[4H, 3]` (file
/// bytes); `x` the `i8` input widened to `i16`, `h` `[H]` Q15, `c` `[H]` Q15, `gates` `[4H]`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn lstm_cell_q8(
    w_ih: &[u8],
    w_hh: &[u8],
    b: &[u8],
    rq: &[u8],
    x: &[i16],
    h: &mut [i16],
    c: &mut [i32],
    gates: &mut [i32],
) {
    let (w_ih, w_hh) = (as_i8(w_ih), as_i8(w_hh));
    let (ni, nh) = (x.len(), h.len());
    let gate = |r: usize, ai: i32, ah: i32| {
        let (mi, mh, shift) = (
            i32_at(rq, 3 * r) as i64,
            i32_at(rq, 3 * r + 1) as i64,
            i32_at(rq, 3 * r + 2) as u32,
        );
        // |acc| < 2^31 and M < 2^31: each product below 2^62, the sum below 2^63.
        let v = round_shift(ai as i64 * mi + ah as i64 * mh, shift) + i32_at(b, r) as i64;
        v.clamp(i32::MIN as i64, i32::MAX as i64) as i32
    };
    let ih = |r: usize| &w_ih[r * ni..(r + 1) * ni];
    let hh = |r: usize| &w_hh[r * nh..(r + 1) * nh];
    let mut r = 0;
    while r + 4 <= gates.len() {
        let ai = dot_rows([ih(r), ih(r + 1), ih(r + 2), ih(r + 3)], x);
        let ah = dot_rows([hh(r), hh(r + 1), hh(r + 2), hh(r + 3)], h);
        for k in 0..4 {
            gates[r + k] = gate(r + k, ai[k], ah[k]);
        }
        r += 4;
    }
    while r < gates.len() {
        gates[r] = gate(r, dot_rows([ih(r)], x)[0], dot_rows([hh(r)], h)[0]);
        r += 1;
    }
    let hidden = nh;
    let (i, rest) = gates.split_at(hidden);
    let (f, rest) = rest.split_at(hidden);
    let (g, o) = rest.split_at(hidden);
    for j in 0..hidden {
        let keep = sigmoid_q15(f[j]) as i64 * c[j] as i64;
        let write = sigmoid_q15(i[j]) as i64 * tanh_q15(g[j]) as i64;
        let cj = round_shift(keep + write, 15).clamp(-(CELL_MAX as i64), CELL_MAX as i64) as i32;
        c[j] = cj;
        // c in Q15 -> Q12 for the table.
        let tc = tanh_q15(round_shift(cj as i64, 3) as i32) as i64;
        h[j] = round_shift(sigmoid_q15(o[j]) as i64 * tc, 15).clamp(-32767, 32767) as i16;
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::rng::Rng;
    use crate::weights::q8::Requant;
    use std::vec;
    use std::vec::Vec;

    fn sig(v: f64) -> f64 {
        1.0 / (1.0 + libm::exp(-v))
    }

    /// The float cell on the dequantized weights and inputs.
    #[test]
    fn integer_cell_tracks_the_float_cell_over_steps() {
        let mut rng = Rng::seed(21);
        let (ni, nh) = (48usize, 32usize);
        let s_x = 3.0 / 127.0;
        let wih: Vec<i8> = (0..4 * nh * ni)
            .map(|_| (rng.below(255) as i32 - 127) as i8)
            .collect();
        let whh: Vec<i8> = (0..4 * nh * nh)
            .map(|_| (rng.below(255) as i32 - 127) as i8)
            .collect();
        let s_ih: Vec<f64> = (0..4 * nh)
            .map(|_| (0.2 + rng.next_f32() as f64) / 127.0 / 4.0)
            .collect();
        let s_hh: Vec<f64> = (0..4 * nh)
            .map(|_| (0.2 + rng.next_f32() as f64) / 127.0 / 3.0)
            .collect();
        let bias: Vec<f64> = (0..4 * nh).map(|_| rng.next_f32() as f64 - 0.5).collect();
        let mut rq = Vec::new();
        for r in 0..4 * nh {
            let mut m = [0i32; 2];
            let shift = Requant::shared_into(
                &[s_x * s_ih[r] * 4096.0, s_hh[r] / 32768.0 * 4096.0],
                &mut m,
            )
            .unwrap();
            rq.extend([m[0], m[1], shift]);
        }
        let bytes = |v: &[i32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let bq: Vec<i32> = bias
            .iter()
            .map(|&v| libm::round(v * 4096.0) as i32)
            .collect();
        let (wb, hb) = (
            wih.iter().map(|&v| v as u8).collect::<Vec<u8>>(),
            whh.iter().map(|&v| v as u8).collect::<Vec<u8>>(),
        );
        let (mut h, mut c, mut gates) = (vec![0i16; nh], vec![0i32; nh], vec![0i32; 4 * nh]);
        let (mut hf, mut cf) = (vec![0f64; nh], vec![0f64; nh]);
        let mut worst = 0f64;
        for _ in 0..20 {
            let x: Vec<i8> = (0..ni)
                .map(|_| (rng.below(255) as i32 - 127) as i8)
                .collect();
            let x16: Vec<i16> = x.iter().map(|&v| v as i16).collect();
            lstm_cell_q8(
                &wb,
                &hb,
                &bytes(&bq),
                &bytes(&rq),
                &x16,
                &mut h,
                &mut c,
                &mut gates,
            );
            let mut gf = vec![0f64; 4 * nh];
            for r in 0..4 * nh {
                let a: f64 = (0..ni)
                    .map(|k| wih[r * ni + k] as f64 * s_ih[r] * x[k] as f64 * s_x)
                    .sum();
                let b: f64 = (0..nh)
                    .map(|k| whh[r * nh + k] as f64 * s_hh[r] * hf[k])
                    .sum();
                gf[r] = a + b + bias[r];
            }
            for j in 0..nh {
                cf[j] = sig(gf[nh + j]) * cf[j] + sig(gf[j]) * libm::tanh(gf[2 * nh + j]);
                hf[j] = sig(gf[3 * nh + j]) * libm::tanh(cf[j]);
                worst = worst.max((h[j] as f64 / 32768.0 - hf[j]).abs());
                worst = worst.max((c[j] as f64 / 32768.0 - cf[j]).abs());
            }
        }
        // The integer state drifts from the float one by table and rounding error only.
        assert!(worst < 2e-3, "{worst}");
    }
}
