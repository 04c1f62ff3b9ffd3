//! Decision-latency bookkeeping shared by the decision bench and the gaze-controller example:
//! percentiles of timed samples, the arithmetic of one decision, and the fraction of one core's
//! f32 arithmetic limit that a latency reaches.

use cawm_core::model::{ConvLayer, EncoderArch, ModelArch, ResNetArch};

/// One core's f32 arithmetic limit on the project machine, in FLOP/s: the anchor of
/// about 0.13 ms for the `small` preset's 17 MFLOP (AVX-512, two FMA ports). Override with
/// the environment variable `CAWM_PEAK_GFLOPS` on another machine.
pub const PEAK_F32_FLOPS: f64 = 17.0e6 / 0.13e-3;

/// The f32 limit in force: `CAWM_PEAK_GFLOPS` (GFLOP/s) if set, else [`PEAK_F32_FLOPS`].
pub fn peak_flops() -> f64 {
    std::env::var("CAWM_PEAK_GFLOPS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .map_or(PEAK_F32_FLOPS, |g| g * 1e9)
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
