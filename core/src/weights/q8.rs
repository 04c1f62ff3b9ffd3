//! The `q8` weight format: integer fixed point, described once for the loader and the exporter.
//!
//! A `q8` file is a deployment artifact: it holds the decision path only (encoder, action
//! embedding, closed-loop LSTM, actor), every tensor in integers except one scale kept for tools.
//! The training-only tensors of [`ModelArch::for_each_tensor`] (critic, open-loop LSTM,
//! predictor) are not in it. [`for_each_q8_tensor`] lists its tensors, in file order; the loader
//! accepts exactly these names, dtypes and shapes, and the export tool writes exactly these.
//!
//! # Number formats
//!
//! | value | type | real value |
//! |-------|------|------------|
//! | observation pixel `p` | `u8` | `p / 255` (scale `s_0 = 1/255`) |
//! | output of convolution `i` (after ReLU) | `u8` | `q * s_{i+1}` (calibrated per layer) |
//! | `encoder.fc` output (after ReLU) | `i32` in `0..=32767` | `q * s_fc` (calibrated) |
//! | LSTM input `x = [z, e(a), c_task]` | `i8` in `-127..=127` | `q * s_x` (one calibrated scale) |
//! | gate pre-activations | `i32` | `q / 2^12` ([`GATE_FRAC_BITS`]) |
//! | `h` (state) | `i16` | `q / 2^15` ([`STATE_FRAC_BITS`]) |
//! | `c` (state) | `i32`, clamped to `±2^24` | `q / 2^15` |
//! | logits | `i32` | `q / 2^16` ([`LOGIT_FRAC_BITS`]) |
//!
//! Weights are `i8` in `-127..=127`, symmetric, with one scale per output channel (row):
//! `s_w[o] = max |w[o, ..]| / 127` (1 for an all-zero row), `q = round(w / s_w[o])`.
//!
//! # Requantization
//!
//! A layer accumulates `acc = sum q_w * q_x` in `i32` (the architecture bounds it, checked at
//! load), adds its `i32` bias (in the accumulator's scale `s_in * s_w[o]`), saturates to `i32`,
//! and rescales by a fixed-point multiplier: `y = round(acc * M / 2^shift)`, computed in `i64`,
//! rounding half away from zero, with `0 <= M < 2^31` and `1 <= shift <= 62`. The real factor is
//! `s_in * s_w[o] / s_out`; [`Requant::from_real`] encodes it (`M` in `[2^30, 2^31)` unless the
//! shift is at its bounds). Outputs are then clamped to their type's range (`0..=255` for a
//! ReLU'd `u8`, which is the ReLU).
//!
//! # Tensors (conv encoders)
//!
//! | name | dtype | shape | content |
//! |------|-------|-------|---------|
//! | `encoder.conv{i}.w` | I8 | `[o, in, k, k]` | `q = round(w / s_w[o])` |
//! | `encoder.conv{i}.b` | I32 | `[o]` | `round(b / (s_i * s_w[o]))` |
//! | `encoder.conv{i}.requant` | I32 | `[o, 2]` | `(M, shift)` of `s_i * s_w[o] / s_{i+1}` |
//! | `encoder.fc.w`, `.b`, `.requant` | I8, I32, I32 | `[F, flat]`, `[F]`, `[F, 2]` | the same, output scale `s_fc` |
//! | `encoder.norm.w` | I32 | `[F]` | `G = round(w / s_x * 2^16)` |
//! | `encoder.norm.b` | I32 | `[F]` | `B = round(b / s_x * 2^16)` |
//! | `encoder.norm.eps` | I64 | `[1]` | `E = round(F^2 * eps / s_fc^2)` ([`LAYER_NORM_EPS`](crate::model::LAYER_NORM_EPS)) |
//! | `wm.action_embed.w` | I8 | `[82, E]` | `round(e / s_x)` (shares the LSTM input's scale) |
//! | `wm.lstm.x_scale` | F32 | `[1]` | `s_x`, to quantize a given `c_task`; never read when deciding |
//! | `wm.lstm.w_ih` | I8 | `[4H, in]` | per-row scales `s_ih[r]` |
//! | `wm.lstm.w_hh` | I8 | `[4H, H]` | per-row scales `s_hh[r]` |
//! | `wm.lstm.b` | I32 | `[4H]` | `round(b * 2^12)` (gate pre-activation format) |
//! | `wm.lstm.requant` | I32 | `[4H, 3]` | `(M_ih, M_hh, shift)` of `s_x * s_ih[r] * 2^12` and `2^-15 * s_hh[r] * 2^12`, one shift |
//! | `policy.actor.w`, `.b`, `.requant` | I8, I32, I32 | `[81, H]`, `[81]`, `[81, 2]` | input `h` (`2^-15`), output logits (`2^-16`) |
//!
//! The context source (after `encoder.norm.eps`, see `model::arch`, "The context module"):
//!
//! | name | dtype | shape | content |
//! |------|-------|-------|---------|
//! | `context.encoder.conv{i}.w`, `.b`, `.requant` | I8, I32, I32 | as `encoder.conv{i}` | `cawm`: the context convolutions, input scale `c_0 = 1/255`, output scales `c_{i+1}` (calibrated) |
//! | `context.norm.w` | I32 | `[D]` | `cawm`: `G = round(2^16 / s_x)` (the norm has no scale: 1 in `x`'s units) |
//! | `context.norm.b` | I32 | `[D]` | `cawm`: 0 (no shift) |
//! | `context.norm.eps` | I64 | `[1]` | `cawm`: `E = round(D^2 * eps * (N / c_L)^2)`, `N` the last convolution's positions |
//! | `context.oracle.w` | I8 | `[ORACLE_TABLE_ROWS, D]` | `oracle`: `round(e / s_x)` (the LSTM input's scale) |
//!
//! `cawm` pools in integers: the sum `S_c` of the last convolution's `u8` outputs over its `N`
//! positions (`S_c * c_L / N` is the mean, and `S_c <= 255 N <= 32767`), then the integer layer
//! norm below on `S` (`n = D`), which writes `c_task` as `i8` straight into the LSTM input: the
//! norm is scale-free, so the mean's `1 / N` only enters through `E`. A `noise` file has no
//! context tensor: its Gaussian draws are quantized with `s_x` (`wm.lstm.x_scale`), the one use
//! of float in a q8 agent besides sampled actions, once per episode start.
//!
//! # The ResNet-18 encoder (`paper`)
//!
//! In place of `encoder.conv{i}`, `encoder.fc` and `encoder.norm` (the f32 encoder has no fc
//! or norm: `z` is the pooled feature), every convolution of `nn::resnet`'s trunk, BatchNorm
//! folded, under its f32 name with `.w`, `.b` and `.requant` as above; the `cawm` context
//! encoder the same under `context.encoder`:
//!
//! | convolution | output | `requant` |
//! |-------------|--------|-----------|
//! | `stem` | `u8` after ReLU, scale `r` (the max-pool keeps it: a max of `u8` values) | `[o, 2]` |
//! | `layer{l}.{j}.conv1` | `u8` after ReLU, calibrated scale | `[o, 2]` |
//! | `layer{l}.0.down` | `i8` in `-127..=127` (no ReLU), calibrated scale `s_d` | `[o, 2]` |
//! | `layer{l}.{j}.conv2` | the block output: `u8` after the residual add and ReLU, calibrated scale `s_y` | `[o, 3]`: `(M, M_s, shift)` |
//!
//! The residual add is part of `conv2`'s requantization, in one rounding:
//! `y = clamp(round((sat32(acc + b) * M + s * M_s) / 2^shift), 0, 255)`, where `s` is the
//! shortcut (the block input `u8`, or `down`'s `i8` output) and `M / 2^shift`,
//! `M_s / 2^shift` encode `s_in * s_w[o] / s_y` and `s_s / s_y` with one shift
//! ([`Requant::shared_into`]; the product sum stays below `2^63`).
//!
//! The pool sums the last block's `u8` outputs per channel (`S_c <= 255 N`, `N` = 9 on 84x84):
//! for `z`, `encoder.pool.requant` (`I32 [1, 2]`) encodes `s_y / (N s_x)` and
//! `z_c = clamp(round(S_c * M / 2^shift), 0, 127)` goes straight into the LSTM input; for
//! `c_task`, the sums go to `context.norm` as with the pooled conv context encoder.
//!
//! # The integer layer norm
//!
//! On the fc output `q` (`n = F` values): `S = sum q`, `D_i = n * q_i - S` (exactly `n` times
//! the deviation from the mean), `V = sum D_i^2` (`n^3` times the biased variance), and
//! `T = floor(V / n) + E` (`n^2 * (var + eps)` in `q`'s units). The integer inverse square root
//! `inv = round(2^62 / isqrt(T * 2^32))` (`isqrt` the exact floor square root) gives the
//! normalized value `u_i = D_i / sqrt(T)` in Q16 as `round(D_i * inv / 2^30)`, and the output
//! `y_i = clamp(round((u_i * G_i + B_i * 2^16) / 2^32), -127, 127)`. When `T` is 0 (a constant
//! input and `E = 0`) the normalized values are 0.
//!
//! # The integer LSTM cell
//!
//! `gates[r] = round((acc_ih * M_ih + acc_hh * M_hh) / 2^shift) + b[r]` (Q12), then with
//! `sigma` read from the fixed table [`SIGMOID_Q15`] (513 entries over `[-16, 16]` in steps of
//! 1/16 of the Q12 input... see `nn::q8::lut`) with linear interpolation, and
//! `tanh(x) = 2 sigma(2x) - 1`:
//! `c' = round((sigma(f) * c + sigma(i) * tanh(g)) / 2^15)` clamped to `±2^24`,
//! `h' = round(sigma(o) * tanh(c') / 2^15)` (Q15), all products in `i64`, rounding half away
//! from zero.
//!
//! Logits are compared as integers: the action is the lowest index of the largest logit.

use super::header::DType;
use crate::model::{
    ContextEncoderArch, EncoderArch, ModelArch, ORACLE_TABLE_ROWS, ResNetArch, ResNetConv,
    TensorName, Variant, for_each_resnet_conv,
};

pub use crate::nn::q8::lut::SIGMOID_Q15;

/// Fractional bits of the LSTM gate pre-activations (Q12).
pub const GATE_FRAC_BITS: u32 = 12;
/// Fractional bits of `h` and `c` (Q15).
pub const STATE_FRAC_BITS: u32 = 15;
/// Fractional bits of the logits (Q16).
pub const LOGIT_FRAC_BITS: u32 = 16;
/// Fractional bits of the layer norm's `G` and `B` (Q16).
pub const NORM_FRAC_BITS: u32 = 16;
/// Largest value of the fc output before the layer norm.
pub const FC_OUT_MAX: i32 = 32767;
/// Largest magnitude of the cell state `c` (Q15, i.e. 512).
pub const CELL_MAX: i32 = 1 << 24;
/// Smallest and largest shift of a requantization.
pub const SHIFT_RANGE: (i32, i32) = (1, 62);

/// One tensor of a q8 file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Q8TensorSpec {
    /// Stable dotted name.
    pub name: TensorName,
    /// Element type.
    pub dtype: DType,
    /// Shape; entries past `rank` are 0.
    pub dims: [usize; 4],
    /// Number of dimensions.
    pub rank: usize,
    /// What a loader checks about the values, beyond dtype and shape.
    pub kind: Q8Kind,
}

impl Q8TensorSpec {
    /// The shape, `rank` entries.
    pub fn shape(&self) -> &[usize] {
        &self.dims[..self.rank]
    }

    /// Number of elements.
    pub fn num_elements(&self) -> usize {
        self.shape().iter().product()
    }
}

/// The role of a q8 tensor, which fixes the values it may hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Q8Kind {
    /// `i8` weights in `-127..=127`.
    Weight,
    /// `i32` biases or layer-norm factors (any value).
    Bias,
    /// Rows of `(M, shift)` (or `(M_ih, M_hh, shift)`): `0 <= M < 2^31`, shift in
    /// [`SHIFT_RANGE`].
    Requant,
    /// The layer norm's `E`: `0 <= E <= 2^62`.
    Eps,
    /// A positive finite f32 scale (tools only).
    Scale,
}

/// Every tensor of a q8 file for `arch`, in file order (see the module docs).
pub fn for_each_q8_tensor(arch: &ModelArch, mut f: impl FnMut(&Q8TensorSpec)) {
    let mut emit = |name: TensorName, dtype: DType, kind: Q8Kind, shape: &[usize]| {
        let mut dims = [0; 4];
        dims[..shape.len()].copy_from_slice(shape);
        f(&Q8TensorSpec {
            name,
            dtype,
            dims,
            rank: shape.len(),
            kind,
        });
    };
    let layer = |emit: &mut Emit<'_>, base: TensorName, w: &[usize], rq_width: usize| {
        emit(base.join("w"), DType::I8, Q8Kind::Weight, w);
        emit(base.join("b"), DType::I32, Q8Kind::Bias, &[w[0]]);
        emit(
            base.join("requant"),
            DType::I32,
            Q8Kind::Requant,
            &[w[0], rq_width],
        );
    };
    // A ResNet-18's convolutions; the second of each block also rescales its shortcut.
    let resnet = |emit: &mut Emit<'_>, prefix: &str, r: ResNetArch| {
        for_each_resnet_conv(TensorName::new(prefix), r, &mut |name, l, role| {
            let (o, c, k) = (l.out_channels, l.in_channels, l.kernel);
            let width = if role == ResNetConv::Conv2 { 3 } else { 2 };
            layer(emit, name, &[o, c, k, k], width);
        });
    };
    let n = TensorName::new;
    match arch.encoder {
        EncoderArch::Conv { convs, feature_dim } => {
            for (i, l) in convs.layers().iter().enumerate() {
                let (o, c, k) = (l.out_channels, l.in_channels, l.kernel);
                layer(
                    &mut emit,
                    TensorName::new("encoder").join("conv").index(i),
                    &[o, c, k, k],
                    2,
                );
            }
            let flat = convs.flat_dim(arch.obs_size);
            layer(
                &mut emit,
                TensorName::new("encoder.fc"),
                &[feature_dim, flat],
                2,
            );
            emit(
                n("encoder.norm.w"),
                DType::I32,
                Q8Kind::Bias,
                &[feature_dim],
            );
            emit(
                n("encoder.norm.b"),
                DType::I32,
                Q8Kind::Bias,
                &[feature_dim],
            );
            emit(n("encoder.norm.eps"), DType::I64, Q8Kind::Eps, &[1]);
        }
        EncoderArch::ResNet18(r) => {
            resnet(&mut emit, "encoder", r);
            emit(
                n("encoder.pool.requant"),
                DType::I32,
                Q8Kind::Requant,
                &[1, 2],
            );
        }
    }
    match (arch.context(), arch.variant) {
        (Some(ctx), _) => {
            match ctx.encoder {
                ContextEncoderArch::PooledConv { convs } => {
                    for (i, l) in convs.layers().iter().enumerate() {
                        let (o, c, k) = (l.out_channels, l.in_channels, l.kernel);
                        layer(
                            &mut emit,
                            TensorName::new("context.encoder").join("conv").index(i),
                            &[o, c, k, k],
                            2,
                        );
                    }
                }
                ContextEncoderArch::ResNet18(r) => resnet(&mut emit, "context.encoder", r),
                // Refused before any listing (`Unsupported::Q8Depthwise`).
                ContextEncoderArch::EfficientNet { .. } => {}
            }
            let d = arch.context_dim;
            emit(n("context.norm.w"), DType::I32, Q8Kind::Bias, &[d]);
            emit(n("context.norm.b"), DType::I32, Q8Kind::Bias, &[d]);
            emit(n("context.norm.eps"), DType::I64, Q8Kind::Eps, &[1]);
        }
        (None, Variant::Oracle) => emit(
            n("context.oracle.w"),
            DType::I8,
            Q8Kind::Weight,
            &[ORACLE_TABLE_ROWS, arch.context_dim],
        ),
        (None, _) => {}
    }
    emit(
        n("wm.action_embed.w"),
        DType::I8,
        Q8Kind::Weight,
        &[arch.action_embed_rows(), arch.action_embed_dim],
    );
    emit(n("wm.lstm.x_scale"), DType::F32, Q8Kind::Scale, &[1]);
    let (gates, hidden) = (arch.lstm.gates(), arch.lstm.hidden);
    emit(
        n("wm.lstm.w_ih"),
        DType::I8,
        Q8Kind::Weight,
        &[gates, arch.lstm.input_dim],
    );
    emit(
        n("wm.lstm.w_hh"),
        DType::I8,
        Q8Kind::Weight,
        &[gates, hidden],
    );
    emit(n("wm.lstm.b"), DType::I32, Q8Kind::Bias, &[gates]);
    emit(
        n("wm.lstm.requant"),
        DType::I32,
        Q8Kind::Requant,
        &[gates, 3],
    );
    layer(
        &mut emit,
        TensorName::new("policy.actor"),
        &[arch.num_actions, hidden],
        2,
    );
}

/// The tensor sink of [`for_each_q8_tensor`]'s helpers.
type Emit<'e> = dyn FnMut(TensorName, DType, Q8Kind, &[usize]) + 'e;

/// A fixed-point multiplier `M / 2^shift` standing for a positive real factor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Requant {
    /// `0 <= M < 2^31`.
    pub multiplier: i32,
    /// In [`SHIFT_RANGE`].
    pub shift: i32,
}

impl Requant {
    /// The encoding of `real` (> 0, finite): the shift that puts `M = round(real * 2^shift)` in
    /// `[2^30, 2^31)`, clamped to [`SHIFT_RANGE`] (a tiny factor then gets a small `M`, maybe 0).
    /// `None` for a factor of `2^30` or more (no layer has one) or a non-positive or non-finite
    /// one. Export-time helper (f64, exact powers of two): never on the decision path.
    pub fn from_real(real: f64) -> Option<Requant> {
        Requant::shared(&[real]).map(|(r, _)| r)
    }

    /// One shift for several factors (the LSTM's `M_ih`, `M_hh`): chosen for the largest, and
    /// the multipliers `round(real_k * 2^shift)` (written into `out`, as many as `reals`).
    /// Returns the first one's encoding and the shift.
    pub fn shared(reals: &[f64]) -> Option<(Requant, i32)> {
        let mut out = [0i32; 4];
        let shift = Requant::shared_into(reals, &mut out)?;
        Some((
            Requant {
                multiplier: out[0],
                shift,
            },
            shift,
        ))
    }

    /// [`Requant::shared`], writing every multiplier into `out` (at least `reals.len()` long).
    pub fn shared_into(reals: &[f64], out: &mut [i32]) -> Option<i32> {
        let mut top = 0.0f64;
        for &r in reals {
            if !(r.is_finite() && r > 0.0) {
                return None;
            }
            top = top.max(r);
        }
        if reals.is_empty() || top >= (1u64 << 30) as f64 || out.len() < reals.len() {
            return None;
        }
        // The largest shift keeping round(top * 2^shift) below 2^31.
        let mut shift = SHIFT_RANGE.0;
        while shift < SHIFT_RANGE.1 && round_f64(top * pow2(shift + 1)) < (1u64 << 31) as f64 {
            shift += 1;
        }
        for (o, &r) in out.iter_mut().zip(reals) {
            let m = round_f64(r * pow2(shift));
            if m >= (1u64 << 31) as f64 {
                return None;
            }
            *o = m as i32;
        }
        Some(shift)
    }

    /// The factor this stands for (for tools and tests).
    pub fn real(&self) -> f64 {
        self.multiplier as f64 / pow2(self.shift)
    }
}

/// `2^e` for `0 <= e <= 62`, exactly.
fn pow2(e: i32) -> f64 {
    (1u64 << e) as f64
}

/// Round half away from zero, without `libm` (values below 2^52 in magnitude).
fn round_f64(v: f64) -> f64 {
    let t = v.abs() + 0.5;
    let r = (t as u64) as f64;
    if v < 0.0 { -r } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{Preset, Variant};

    #[test]
    fn requant_encodes_factors_to_31_bits() {
        let r = Requant::from_real(0.75).unwrap();
        assert_eq!(r.multiplier, 3 << 29);
        assert_eq!(r.shift, 31);
        assert_eq!(r.real(), 0.75);
        let r = Requant::from_real(1.0e-3).unwrap();
        assert!((1 << 30..1 << 31).contains(&(r.multiplier as i64)));
        assert!((r.real() - 1.0e-3).abs() < 1e-12);
        assert_eq!(Requant::from_real(0.0), None);
        assert_eq!(Requant::from_real(f64::NAN), None);
        assert_eq!(Requant::from_real(2.0e9), None);
        let mut m = [0; 2];
        let shift = Requant::shared_into(&[0.5, 0.125], &mut m).unwrap();
        assert_eq!((m, shift), ([1 << 30, 1 << 28], 31));
    }

    #[test]
    fn small_q8_file_lists_the_decision_path_only() {
        let arch = ModelArch::new(Preset::Small, Variant::Byol);
        let mut names = [TensorName::new(""); 32];
        let mut n = 0;
        let mut bytes = 0;
        for_each_q8_tensor(&arch, |t| {
            names[n] = t.name;
            n += 1;
            bytes += t.num_elements() * t.dtype.size();
        });
        assert_eq!(n, 3 * 3 + 3 + 3 + 1 + 1 + 4 + 3);
        assert_eq!(names[2].as_str(), "encoder.conv0.requant");
        assert_eq!(names[n - 1].as_str(), "policy.actor.requant");
        // About a quarter of the f32 decision weights.
        let f32_bytes = arch.num_params(true) * 4;
        assert!(bytes < f32_bytes / 4 + 64 * 1024, "{bytes} vs {f32_bytes}");
    }
}
