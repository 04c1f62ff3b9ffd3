//! Decision-latency bookkeeping shared by the decision bench and the gaze-controller example:
//! percentiles of timed samples, the arithmetic of one decision, and the fraction of one core's
//! f32 arithmetic limit that a latency reaches.

use cawm_core::model::{ConvLayer, EncoderArch, ModelArch, ResNetArch};

/// One core's f32 arithmetic limit on the project's first machine, in FLOP/s: the issue's
/// anchor of about 0.13 ms for the `small` preset's 17 MFLOP (Sapphire Rapids, AVX-512, two FMA
/// ports). Used only where the limit cannot be measured ([`measured_peak_flops`]: off x86_64).
pub const PEAK_F32_FLOPS: f64 = 17.0e6 / 0.13e-3;

/// The f32 limit in force: `CAWM_PEAK_GFLOPS` (GFLOP/s) if set, else this core's measured FMA
/// throughput ([`measured_peak_flops`], once per process), else [`PEAK_F32_FLOPS`].
pub fn peak_flops() -> f64 {
    peak_flops_and_source().0
}

/// [`peak_flops`] and where it came from, in words (for the tables that print it).
pub fn peak_flops_and_source() -> (f64, &'static str) {
    static MEASURED: std::sync::OnceLock<Option<f64>> = std::sync::OnceLock::new();
    if let Some(g) = std::env::var("CAWM_PEAK_GFLOPS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
    {
        return (g * 1e9, "CAWM_PEAK_GFLOPS");
    }
    match *MEASURED.get_or_init(measured_peak_flops) {
        Some(f) => (f, "measured: FMA chains of its widest vectors"),
        None => (
            PEAK_F32_FLOPS,
            "not measurable here: the Sapphire Rapids anchor",
        ),
    }
}

/// This core's f32 limit, measured: independent chains of fused multiply-adds of the widest
/// vectors the CPU has (AVX-512, else AVX2 + FMA), enough chains to hide the FMA latency on
/// two FMA ports, best of five runs of about 5 ms. `None` off x86_64 or without FMA. The
/// machines here differ (a Zen 5 core does about twice the Sapphire Rapids anchor), so
/// a fraction of a fixed constant would say little.
pub fn measured_peak_flops() -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    {
        let (lanes, run): (usize, fn(usize) -> f32) = if std::is_x86_feature_detected!("avx512f") {
            (16, fma::avx512)
        } else if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            (8, fma::avx2)
        } else {
            return None;
        };
        const ITERS: usize = 500_000;
        let mut best = f64::INFINITY;
        for _ in 0..5 {
            let t = std::time::Instant::now();
            std::hint::black_box(run(std::hint::black_box(ITERS)));
            best = best.min(t.elapsed().as_secs_f64());
        }
        Some((ITERS * fma::CHAINS * lanes * 2) as f64 / best)
    }
    #[cfg(not(target_arch = "x86_64"))]
    None
}

/// The FMA loops of [`measured_peak_flops`].
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod fma {
    use std::arch::x86_64::*;

    /// Independent accumulator chains: FMA latency (4 cycles) x 2 ports needs 8; 12 leaves room.
    pub(super) const CHAINS: usize = 12;

    /// `n` rounds of `CHAINS` 16-lane FMAs; the sum, so that nothing is optimized away.
    pub(super) fn avx512(n: usize) -> f32 {
        #[target_feature(enable = "avx512f")]
        fn inner(n: usize) -> f32 {
            let (a, b) = (_mm512_set1_ps(0.999_999), _mm512_set1_ps(1e-7));
            let mut acc = [_mm512_set1_ps(1.0); CHAINS];
            for _ in 0..n {
                for v in acc.iter_mut() {
                    *v = _mm512_fmadd_ps(*v, a, b);
                }
            }
            let mut sum = _mm512_setzero_ps();
            for v in acc {
                sum = _mm512_add_ps(sum, v);
            }
            _mm512_reduce_add_ps(sum)
        }
        // SAFETY: only called after `is_x86_feature_detected!("avx512f")`.
        unsafe { inner(n) }
    }

    /// `n` rounds of `CHAINS` 8-lane FMAs; the sum.
    pub(super) fn avx2(n: usize) -> f32 {
        #[target_feature(enable = "avx2,fma")]
        fn inner(n: usize) -> f32 {
            let (a, b) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
            let mut acc = [_mm256_set1_ps(1.0); CHAINS];
            for _ in 0..n {
                for v in acc.iter_mut() {
                    *v = _mm256_fmadd_ps(*v, a, b);
                }
            }
            let mut lanes = [0.0f32; 8];
            let mut sum = _mm256_setzero_ps();
            for v in acc {
                sum = _mm256_add_ps(sum, v);
            }
            // SAFETY: `lanes` is 8 writable floats; the store is unaligned.
            unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), sum) };
            lanes.iter().sum()
        }
        // SAFETY: only called after `is_x86_feature_detected!("avx2")` and `("fma")`.
        unsafe { inner(n) }
    }
}

/// Multiply-adds of one decision (encoder, LSTM step, actor; biases, activations and pooling
/// not counted). The `small` preset: 8.4 M, i.e. 16.8 MFLOP; `paper` (ResNet-18): 298 M, i.e.
/// 0.6 GFLOP.
pub fn decision_macs(arch: &ModelArch) -> u64 {
    let mut macs = 0u64;
    if let EncoderArch::Conv { convs, feature_dim } = arch.encoder {
        let mut side = arch.obs_size;
        for l in convs.layers() {
            let os = l.out_size(side);
            macs += (l.out_channels * os * os * l.in_channels * l.kernel * l.kernel) as u64;
            side = os;
        }
        macs += (convs.flat_dim(arch.obs_size) * feature_dim) as u64;
    }
    if let EncoderArch::ResNet18(resnet) = arch.encoder {
        let conv = |l: &ConvLayer, side: usize| {
            let os = l.out_size(side);
            (l.out_channels * os * os * l.in_channels * l.kernel * l.kernel) as u64
        };
        macs += conv(&resnet.stem, arch.obs_size);
        let mut side = ResNetArch::pool_out_size(resnet.stem.out_size(arch.obs_size));
        for stage in 0..4 {
            for block in 0..resnet.blocks[stage] {
                let b = resnet.block(stage, block);
                let os = b.conv1.out_size(side);
                macs += conv(&b.conv1, side) + conv(&b.conv2, os);
                macs += b.down.map_or(0, |d| conv(&d, side));
                side = os;
            }
        }
    }
    let h = arch.lstm.hidden;
    macs += (4 * h * (arch.lstm.input_dim + h)) as u64;
    macs += (arch.num_actions * h) as u64;
    macs
}

/// The fraction of the f32 limit ([`peak_flops`]) that one decision in `seconds` reaches.
pub fn fraction_of_limit(arch: &ModelArch, seconds: f64) -> f64 {
    2.0 * decision_macs(arch) as f64 / seconds / peak_flops()
}

/// Percentiles of a set of samples (any unit).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Percentiles {
    /// Number of samples.
    pub n: usize,
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest sample.
    pub max: f64,
}

impl Percentiles {
    /// Nearest-rank percentiles of `samples` (sorted in place); `None` when empty.
    pub fn of(samples: &mut [f64]) -> Option<Percentiles> {
        if samples.is_empty() {
            return None;
        }
        samples.sort_by(f64::total_cmp);
        let q = |p: f64| samples[((samples.len() - 1) as f64 * p).round() as usize];
        Some(Percentiles {
            n: samples.len(),
            p50: q(0.5),
            p99: q(0.99),
            max: samples[samples.len() - 1],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cawm_core::model::{Preset, Variant};

    #[test]
    fn small_decision_is_about_17_mflop() {
        // conv 2.46 M + 2.65 M + 1.81 M, fc 0.80 M, LSTM 0.66 M, actor 0.02 M multiply-adds.
        let macs = decision_macs(&ModelArch::new(Preset::Small, Variant::Byol));
        assert_eq!(macs, 8_397_056);
    }

    #[test]
    fn paper_decision_is_about_0_6_gflop() {
        // ResNet-18 on 84x84: stem 64*42*42*147 = 16.6 M; layer1 4 x 64*21*21*576 = 65.0 M;
        // layer2 8.9 + 3 x 17.8 + 1.0 (down) M; layer3 10.6 + 3 x 21.2 + 1.2 M; layer4 the
        // same; LSTM 4*512*(640+512) = 2.4 M; actor 81*512.
        let macs = decision_macs(&ModelArch::new(Preset::Paper, Variant::Byol));
        let resnet = 16_595_712
            + 4 * 16_257_024
            + (8_921_088 + 3 * 17_842_176 + 991_232)
            + 2 * (10_616_832 + 3 * 21_233_664 + 1_179_648);
        assert_eq!(macs, resnet + 4 * 512 * (640 + 512) + 81 * 512);
    }

    #[test]
    fn percentiles_by_nearest_rank() {
        let mut v: Vec<f64> = (1..=100).rev().map(f64::from).collect();
        let p = Percentiles::of(&mut v).unwrap();
        assert_eq!((p.n, p.p50, p.p99, p.max), (100, 51.0, 99.0, 100.0));
        assert_eq!(Percentiles::of(&mut []), None);
    }
}
