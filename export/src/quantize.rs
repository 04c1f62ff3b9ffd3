//! The q8 quantizer: f32 tensors in the core's layout + calibration observations -> the tensors
//! of a q8 weight file (layout and number formats: `cawm_core::weights::q8`).
//!
//! ```text
//! quantize(arch, tensors, calibration)
//!   1. check the decision tensors (names and shapes of ModelArch::for_each_tensor, finite)
//!   2. calibrate: run the float encoder on every calibration observation and take, per
//!      activation, its largest value: conv outputs (u8 scales s_1..), the fc output (s_fc),
//!      and the LSTM input x = [z, e(a), c_task] (s_x, which also covers the embedding table
//!      and the context: `cawm`'s context convolutions run on the same observations, any of
//!      which could be an o_0; the oracle's table; NOISE_BOUND for `noise`)
//!   3. quantize: i8 weights with per-row scales, i32 biases in the accumulator's scale,
//!      fixed-point multipliers (Requant::from_real), the integer layer norm's G, B, E
//!   4. return the tensors in cawm_core::weights::q8::for_each_q8_tensor order
//! ```
//!
//! The h, c, gate and logit formats are fixed (Q15, Q12, Q16), so nothing after the encoder is
//! calibrated and the observations may come in any order. The same inputs give the same bytes.
//!
//! This file depends on `cawm_core` and `std` only (the core's tests include it to build their
//! q8 fixtures), so the caller converts its own tensor type:
//!
//! ```ignore
//! let q = quantize::quantize(
//!     &arch,
//!     tensors.iter().map(|t| (t.name.as_str(), t.shape.as_slice(), t.values.as_slice())),
//!     &calibration, // OBS_LEN-byte HWC u8 observations, concatenated
//! )?;
//! let stored: Vec<StoredTensor> = q
//!     .into_iter()
//!     .map(|t| StoredTensor { name: t.name, dtype: t.dtype, shape: t.shape, data: t.data })
//!     .collect();
//! ```
//!
//! The file's metadata is `cawm_core::weights::for_each_metadata(arch, Precision::Q8, ..)`.

use std::collections::BTreeMap;
use std::fmt;

use cawm_core::env::OBS_LEN;
use cawm_core::model::{
    ConvLayer, EncoderArch, LAYER_NORM_EPS, ModelArch, ResNetArch, ResNetConv, TensorName, Variant,
    for_each_resnet_conv,
};
use cawm_core::weights::DType;
use cawm_core::weights::q8::{
    FC_OUT_MAX, GATE_FRAC_BITS, LOGIT_FRAC_BITS, NORM_FRAC_BITS, Q8TensorSpec, Requant,
    STATE_FRAC_BITS, for_each_q8_tensor,
};

/// The quantile of the calibration activations that maps to the top of their integer range
/// (larger values saturate): slightly below the maximum, so that one outlier does not coarsen
/// every other value's step.
pub const CALIBRATION_QUANTILE: f64 = 0.9999;

/// A ResNet-18's maps are calibrated on every `RESNET_SAMPLE_STRIDE`-th value of each (a
/// ResNet-18 decision has about 300 000 activations; the quantile of a regular subsample is as
/// good and keeps 512 observations' worth in memory).
pub const RESNET_SAMPLE_STRIDE: usize = 4;

/// The largest `noise` context value the LSTM input's scale covers (standard normal draws
/// beyond it, 6 in 100 000, saturate).
pub const NOISE_BOUND: f64 = 4.0;

/// The `q` quantile of `v` (sorted in place; 0 when empty).
fn quantile(v: &mut [f32], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_unstable_by(f32::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize] as f64
}

/// One tensor of a q8 file, ready to write: little-endian bytes of `dtype`.
#[derive(Clone, Debug, PartialEq)]
pub struct QTensor {
    /// The name in the file.
    pub name: String,
    /// Element type (`I8`, `I32`, `I64` or `F32`).
    pub dtype: DType,
    /// Shape.
    pub shape: Vec<usize>,
    /// Row-major little-endian bytes.
    pub data: Vec<u8>,
}

/// Why tensors could not be quantized. Each names the tensor or the input at fault.
#[derive(Clone, Debug, PartialEq)]
pub enum QuantizeError {
    /// A decision tensor is absent.
    MissingTensor(String),
    /// A tensor of another shape than the architecture's.
    Shape {
        /// Its name.
        name: String,
        /// Shape given.
        found: Vec<usize>,
        /// Shape of the architecture.
        expected: Vec<usize>,
    },
    /// A NaN or infinite value.
    NonFinite {
        /// Its name.
        name: String,
        /// Flat index.
        index: usize,
    },
    /// The calibration observations are unusable (none, or not whole observations).
    Calibration(String),
    /// A quantized value does not fit its integer type (a bias far larger than its weights).
    Range {
        /// The tensor.
        name: String,
        /// What overflowed.
        what: String,
    },
}

impl fmt::Display for QuantizeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            QuantizeError::MissingTensor(n) => write!(f, "tensor {n}: missing"),
            QuantizeError::Shape {
                name,
                found,
                expected,
            } => write!(f, "tensor {name}: shape {found:?}, expected {expected:?}"),
            QuantizeError::NonFinite { name, index } => {
                write!(f, "tensor {name}: element {index} is NaN or infinite")
            }
            QuantizeError::Calibration(s) => write!(f, "q8 calibration: {s}"),
            QuantizeError::Range { name, what } => write!(f, "tensor {name}: {what}"),
        }
    }
}

impl std::error::Error for QuantizeError {}

/// The calibrated activation scales (real value = integer * scale).
#[derive(Clone, Debug, PartialEq)]
pub struct Scales {
    /// Input scale of each convolution (`1/255` for the first), then the input of the fc layer.
    pub conv_in: Vec<f64>,
    /// The fc output (before the layer norm), `0..=32767`.
    pub fc: f64,
    /// The LSTM input `x`, `-127..=127`.
    pub x: f64,
    /// `cawm`: input scale of each context convolution (`1/255` for the first), then the
    /// scale of the last one's output (empty for other variants).
    pub context_in: Vec<f64>,
    /// ResNet-18 (`paper`): the output scale of each convolution, by name (`encoder.stem`,
    /// `context.encoder.layer1.0.conv2`, ...): after ReLU, the block's output for a `conv2`
    /// (after the residual add), `i8` steps for a `down`.
    pub resnet: BTreeMap<String, f64>,
}

/// The q8 tensors for `arch` from its f32 `tensors` (name, shape, row-major values in the
/// core's layout: names and shapes of `ModelArch::for_each_tensor`; the training-only ones are
/// ignored) and `calibration` (`OBS_LEN`-byte HWC u8 observations, concatenated, e.g. glimpses
/// of evaluation rollouts). In `for_each_q8_tensor` order.
pub fn quantize<'a>(
    arch: &ModelArch,
    tensors: impl IntoIterator<Item = (&'a str, &'a [usize], &'a [f32])>,
    calibration: &[u8],
) -> Result<Vec<QTensor>, QuantizeError> {
    let net = Float::new(arch, tensors)?;
    let scales = net.calibrate(calibration)?;
    net.quantize(&scales)
}

/// The scales [`quantize`] would use (for reports).
pub fn calibrate<'a>(
    arch: &ModelArch,
    tensors: impl IntoIterator<Item = (&'a str, &'a [usize], &'a [f32])>,
    calibration: &[u8],
) -> Result<Scales, QuantizeError> {
    Float::new(arch, tensors)?.calibrate(calibration)
}

/// The decision tensors, checked, and the float encoder that calibrates on them.
struct Float<'a> {
    arch: ModelArch,
    convs: Vec<ConvLayer>,
    /// The context convolutions (`cawm`; empty otherwise).
    ctx_convs: Vec<ConvLayer>,
    t: BTreeMap<&'a str, &'a [f32]>,
}

impl<'a> Float<'a> {
    fn new(
        arch: &ModelArch,
        tensors: impl IntoIterator<Item = (&'a str, &'a [usize], &'a [f32])>,
    ) -> Result<Float<'a>, QuantizeError> {
        let given: BTreeMap<&str, (&[usize], &[f32])> =
            tensors.into_iter().map(|(n, s, v)| (n, (s, v))).collect();
        let mut t = BTreeMap::new();
        let mut err = None;
        arch.for_each_tensor(|spec| {
            if !spec.decision || err.is_some() {
                return;
            }
            let name = spec.name.as_str();
            let Some((&key, &(shape, values))) = given.get_key_value(name) else {
                err = Some(QuantizeError::MissingTensor(name.to_string()));
                return;
            };
            if shape != spec.shape() || values.len() != spec.num_elements() {
                err = Some(QuantizeError::Shape {
                    name: name.to_string(),
                    found: shape.to_vec(),
                    expected: spec.shape().to_vec(),
                });
                return;
            }
            if let Some(index) = values.iter().position(|v| !v.is_finite()) {
                err = Some(QuantizeError::NonFinite {
                    name: name.to_string(),
                    index,
                });
                return;
            }
            t.insert(key, values);
        });
        match err {
            Some(e) => Err(e),
            None => Ok(Float {
                arch: *arch,
                convs: match arch.encoder {
                    EncoderArch::Conv { convs, .. } => convs.layers().to_vec(),
                    EncoderArch::ResNet18(_) => Vec::new(),
                },
                ctx_convs: arch
                    .context_convs()
                    .map_or(Vec::new(), |c| c.layers().to_vec()),
                t,
            }),
        }
    }

    fn get(&self, name: &str) -> &'a [f32] {
        // Every decision tensor was checked in `new`.
        self.t.get(name).copied().unwrap_or(&[])
    }

    /// The float encoder on one observation: appends each conv output's and the fc output's
    /// values to `samples[i]` (a ResNet-18's to `taps`), writes z.
    fn encode(
        &self,
        obs: &[u8],
        samples: &mut [Vec<f32>],
        taps: &mut BTreeMap<String, Vec<f32>>,
        z: &mut Vec<f32>,
    ) {
        if let EncoderArch::ResNet18(r) = self.arch.encoder {
            *z = self.resnet("encoder", r, obs, taps);
            return;
        }
        let size = self.arch.obs_size;
        let mut x = chw(obs, size);
        let mut side = size;
        for (i, l) in self.convs.iter().enumerate() {
            let w = self.get(&format!("encoder.conv{i}.w"));
            let b = self.get(&format!("encoder.conv{i}.b"));
            x = conv(l, &x, side, w, b);
            relu(&mut x);
            side = l.out_size(side);
            samples[i].extend_from_slice(&x);
        }
        let f = self.arch.feature_dim();
        let fc = matvec(self.get("encoder.fc.w"), self.get("encoder.fc.b"), &x, f);
        let fc: Vec<f32> = fc.into_iter().map(|v| v.max(0.0)).collect();
        samples[self.convs.len()].extend_from_slice(&fc);
        let n = f as f64;
        let mean = fc.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = fc.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        let inv = 1.0 / (var + LAYER_NORM_EPS as f64).sqrt();
        let (g, b) = (self.get("encoder.norm.w"), self.get("encoder.norm.b"));
        z.clear();
        z.extend(
            fc.iter()
                .enumerate()
                .map(|(i, &v)| ((v as f64 - mean) * inv * g[i] as f64 + b[i] as f64) as f32),
        );
    }

    /// `cawm`: the float context encoder on one observation (the core's docs): appends each
    /// context convolution's outputs to `samples[i]` (a ResNet-18's to `taps`), returns
    /// `c_task`.
    fn context(
        &self,
        obs: &[u8],
        samples: &mut [Vec<f32>],
        taps: &mut BTreeMap<String, Vec<f32>>,
    ) -> Vec<f32> {
        let pooled: Vec<f64> = match self.arch.context_resnet() {
            Some(r) => self
                .resnet("context.encoder", r, obs, taps)
                .into_iter()
                .map(f64::from)
                .collect(),
            None => {
                let mut x = chw(obs, self.arch.obs_size);
                let mut side = self.arch.obs_size;
                for (i, l) in self.ctx_convs.iter().enumerate() {
                    let w = self.get(&format!("context.encoder.conv{i}.w"));
                    let b = self.get(&format!("context.encoder.conv{i}.b"));
                    x = conv(l, &x, side, w, b);
                    relu(&mut x);
                    side = l.out_size(side);
                    samples[i].extend_from_slice(&x);
                }
                let n = (side * side).max(1);
                x.chunks(n)
                    .map(|p| p.iter().map(|&v| v as f64).sum::<f64>() / n as f64)
                    .collect()
            }
        };
        let d = pooled.len().max(1) as f64;
        let mean = pooled.iter().sum::<f64>() / d;
        let var = pooled.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / d;
        let inv = 1.0 / (var + LAYER_NORM_EPS as f64).sqrt();
        pooled.iter().map(|v| ((v - mean) * inv) as f32).collect()
    }

    fn calibrate(&self, calibration: &[u8]) -> Result<Scales, QuantizeError> {
        if calibration.is_empty() || !calibration.len().is_multiple_of(OBS_LEN) {
            return Err(QuantizeError::Calibration(format!(
                "{} bytes: expected a positive whole number of {OBS_LEN}-byte observations",
                calibration.len()
            )));
        }
        let k = self.convs.len();
        let mut samples: Vec<Vec<f32>> = vec![Vec::new(); k + 2];
        let mut z = Vec::new();
        let kc = self.ctx_convs.len();
        let mut ctx_samples: Vec<Vec<f32>> = vec![Vec::new(); kc];
        let mut taps = BTreeMap::new();
        for obs in calibration.chunks_exact(OBS_LEN) {
            self.encode(obs, &mut samples, &mut taps, &mut z);
            samples[k + 1].extend(z.iter().map(|v| v.abs()));
            if self.arch.context().is_some() {
                let c = self.context(obs, &mut ctx_samples, &mut taps);
                samples[k + 1].extend(c.iter().map(|v| v.abs()));
            }
        }
        let maxima: Vec<f64> = samples
            .iter_mut()
            .map(|s| quantile(s, CALIBRATION_QUANTILE))
            .collect();
        let mut x_max = maxima[k + 1];
        let embed = self.get("wm.action_embed.w");
        x_max = embed.iter().fold(x_max, |m, &v| m.max(v.abs() as f64));
        match self.arch.variant {
            Variant::Oracle => {
                let table = self.get("context.oracle.w");
                x_max = table.iter().fold(x_max, |m, &v| m.max(v.abs() as f64));
            }
            Variant::Noise => x_max = x_max.max(NOISE_BOUND),
            Variant::Cawm | Variant::Byol => {}
        }
        let positive = |m: f64, steps: f64| if m > 0.0 { m / steps } else { 1.0 };
        let mut conv_in = vec![1.0 / 255.0];
        conv_in.extend(maxima[..k].iter().map(|&m| positive(m, 255.0)));
        let mut context_in = Vec::new();
        if kc > 0 {
            context_in.push(1.0 / 255.0);
            context_in.extend(
                ctx_samples
                    .iter_mut()
                    .map(|s| positive(quantile(s, CALIBRATION_QUANTILE), 255.0)),
            );
        }
        let resnet = taps
            .into_iter()
            .map(|(name, mut v)| {
                let steps = if name.ends_with(".down") {
                    127.0
                } else {
                    255.0
                };
                let s = positive(quantile(&mut v, CALIBRATION_QUANTILE), steps);
                (name, s)
            })
            .collect();
        Ok(Scales {
            conv_in,
            fc: positive(maxima[k], FC_OUT_MAX as f64),
            x: positive(x_max, 127.0),
            context_in,
            resnet,
        })
    }

    fn quantize(&self, s: &Scales) -> Result<Vec<QTensor>, QuantizeError> {
        let arch = &self.arch;
        let mut out: BTreeMap<String, (DType, Vec<u8>)> = BTreeMap::new();
        match arch.encoder {
            EncoderArch::Conv { .. } => self.quantize_conv_encoder(&mut out, s)?,
            EncoderArch::ResNet18(r) => {
                let (s_y, n) = self.quantize_resnet(&mut out, "encoder", r, s)?;
                // z = the pooled mean in the LSTM input's scale.
                let name = "encoder.pool.requant";
                let real = s_y / (n as f64 * s.x);
                let r = Requant::from_real(real).ok_or_else(|| QuantizeError::Range {
                    name: name.into(),
                    what: format!("factor {real} has no fixed-point encoding"),
                })?;
                out.insert(name.into(), (DType::I32, le_i32(&[r.multiplier, r.shift])));
            }
        }
        self.quantize_context(&mut out, s)?;
        self.quantize_decision(out, s)
    }

    /// The conv encoder's q8 tensors: convolutions and fc (input scale `s_in`, output scale
    /// `s_out`), and the integer layer norm.
    fn quantize_conv_encoder(
        &self,
        out: &mut BTreeMap<String, (DType, Vec<u8>)>,
        s: &Scales,
    ) -> Result<(), QuantizeError> {
        let arch = &self.arch;
        let k = self.convs.len();
        for i in 0..=k {
            let base = if i < k {
                format!("encoder.conv{i}")
            } else {
                "encoder.fc".to_string()
            };
            let s_out = if i < k { s.conv_in[i + 1] } else { s.fc };
            layer(out, &base, self, s.conv_in[i], s_out, None)?;
        }
        // Layer norm.
        let f = arch.feature_dim();
        let q16 = (1u64 << NORM_FRAC_BITS) as f64;
        let fixed = |name: &str, v: &[f32]| -> Result<Vec<i32>, QuantizeError> {
            v.iter()
                .map(|&x| to_i32(x as f64 / s.x * q16, name, "layer-norm factor"))
                .collect()
        };
        let g = fixed("encoder.norm.w", self.get("encoder.norm.w"))?;
        let b = fixed("encoder.norm.b", self.get("encoder.norm.b"))?;
        out.insert("encoder.norm.w".into(), (DType::I32, le_i32(&g)));
        out.insert("encoder.norm.b".into(), (DType::I32, le_i32(&b)));
        let e = ((f * f) as f64 * LAYER_NORM_EPS as f64 / (s.fc * s.fc))
            .round()
            .min((1u64 << 62) as f64) as i64;
        out.insert(
            "encoder.norm.eps".into(),
            (DType::I64, e.to_le_bytes().to_vec()),
        );
        Ok(())
    }

    /// The rest of [`Float::quantize`]: embedding, LSTM, actor, in file order.
    fn quantize_decision(
        &self,
        mut out: BTreeMap<String, (DType, Vec<u8>)>,
        s: &Scales,
    ) -> Result<Vec<QTensor>, QuantizeError> {
        let arch = &self.arch;
        // Action embedding, in the LSTM input's scale.
        let embed: Vec<i8> = self
            .get("wm.action_embed.w")
            .iter()
            .map(|&v| (v as f64 / s.x).round().clamp(-127.0, 127.0) as i8)
            .collect();
        out.insert("wm.action_embed.w".into(), (DType::I8, le_i8(&embed)));
        out.insert(
            "wm.lstm.x_scale".into(),
            (DType::F32, (s.x as f32).to_le_bytes().to_vec()),
        );
        // LSTM: per-row weight scales, gates in Q12.
        let gates = arch.lstm.gates();
        let (wih, sih) = rows_i8(self.get("wm.lstm.w_ih"), arch.lstm.input_dim);
        let (whh, shh) = rows_i8(self.get("wm.lstm.w_hh"), arch.lstm.hidden);
        let gate_one = (1u64 << GATE_FRAC_BITS) as f64;
        let h_scale = 1.0 / (1u64 << STATE_FRAC_BITS) as f64;
        let mut rq = Vec::with_capacity(3 * gates);
        for r in 0..gates {
            let mut m = [0i32; 2];
            let reals = [s.x * sih[r] * gate_one, h_scale * shh[r] * gate_one];
            let shift =
                Requant::shared_into(&reals, &mut m).ok_or_else(|| QuantizeError::Range {
                    name: "wm.lstm.requant".into(),
                    what: format!("row {r}: factors {reals:?} have no fixed-point encoding"),
                })?;
            rq.extend([m[0], m[1], shift]);
        }
        let lb: Vec<i32> = self
            .get("wm.lstm.b")
            .iter()
            .map(|&v| to_i32(v as f64 * gate_one, "wm.lstm.b", "gate bias"))
            .collect::<Result<_, _>>()?;
        out.insert("wm.lstm.w_ih".into(), (DType::I8, le_i8(&wih)));
        out.insert("wm.lstm.w_hh".into(), (DType::I8, le_i8(&whh)));
        out.insert("wm.lstm.b".into(), (DType::I32, le_i32(&lb)));
        out.insert("wm.lstm.requant".into(), (DType::I32, le_i32(&rq)));
        // Actor: input h in Q15, logits in Q16.
        let logit_scale = 1.0 / (1u64 << LOGIT_FRAC_BITS) as f64;
        layer(&mut out, "policy.actor", self, h_scale, logit_scale, None)?;

        let mut tensors = Vec::new();
        let mut missing = None;
        for_each_q8_tensor(arch, |spec: &Q8TensorSpec| {
            let name = spec.name.as_str();
            match out.remove(name) {
                Some((dtype, data)) if dtype == spec.dtype => {
                    debug_assert_eq!(data.len(), spec.num_elements() * dtype.size(), "{name}");
                    tensors.push(QTensor {
                        name: name.to_string(),
                        dtype,
                        shape: spec.shape().to_vec(),
                        data,
                    });
                }
                _ => {
                    if missing.is_none() {
                        missing = Some(name.to_string());
                    }
                }
            }
        });
        match missing {
            // An internal inconsistency with the core's list: say which tensor.
            Some(name) => Err(QuantizeError::MissingTensor(name)),
            None => Ok(tensors),
        }
    }
}

impl Float<'_> {
    /// The context source's q8 tensors: `cawm`'s convolutions and the integer norm's `G`, `B`,
    /// `E` (pooled sums of the last convolution's `N` outputs, scale `c_L / N`), or the
    /// oracle's table in the LSTM input's scale.
    fn quantize_context(
        &self,
        out: &mut BTreeMap<String, (DType, Vec<u8>)>,
        s: &Scales,
    ) -> Result<(), QuantizeError> {
        let d = self.arch.context_dim;
        match self.arch.variant {
            Variant::Cawm => {
                // The scale of the last map and its positions per channel.
                let (last, n) = match self.arch.context_resnet() {
                    Some(r) => self.quantize_resnet(out, "context.encoder", r, s)?,
                    None => {
                        let kc = self.ctx_convs.len();
                        for i in 0..kc {
                            let base = format!("context.encoder.conv{i}");
                            layer(out, &base, self, s.context_in[i], s.context_in[i + 1], None)?;
                        }
                        let mut side = self.arch.obs_size;
                        for l in &self.ctx_convs {
                            side = l.out_size(side);
                        }
                        (s.context_in[kc], side * side)
                    }
                };
                let n = n as f64;
                let g = to_i32(
                    (1u64 << NORM_FRAC_BITS) as f64 / s.x,
                    "context.norm.w",
                    "layer-norm factor",
                )?;
                out.insert("context.norm.w".into(), (DType::I32, le_i32(&vec![g; d])));
                out.insert("context.norm.b".into(), (DType::I32, le_i32(&vec![0; d])));
                let unit = last / n;
                let e = ((d * d) as f64 * LAYER_NORM_EPS as f64 / (unit * unit))
                    .round()
                    .min((1u64 << 62) as f64) as i64;
                out.insert(
                    "context.norm.eps".into(),
                    (DType::I64, e.to_le_bytes().to_vec()),
                );
            }
            Variant::Oracle => {
                let table: Vec<i8> = self
                    .get("context.oracle.w")
                    .iter()
                    .map(|&v| (v as f64 / s.x).round().clamp(-127.0, 127.0) as i8)
                    .collect();
                out.insert("context.oracle.w".into(), (DType::I8, le_i8(&table)));
            }
            Variant::Byol | Variant::Noise => {}
        }
        Ok(())
    }

    /// A ResNet-18's q8 tensors under `prefix` (formats in `cawm_core::weights::q8`): each
    /// convolution from its input's scale to its calibrated output scale, each `conv2` with
    /// its shortcut's rescaling. Returns the last block's output scale and positions per channel.
    fn quantize_resnet(
        &self,
        out: &mut BTreeMap<String, (DType, Vec<u8>)>,
        prefix: &str,
        r: ResNetArch,
        s: &Scales,
    ) -> Result<(f64, usize), QuantizeError> {
        let scale = |name: &str| {
            s.resnet.get(name).copied().ok_or_else(|| {
                QuantizeError::Calibration(format!("no calibrated scale for {name}"))
            })
        };
        let mut side = self.arch.obs_size;
        // The scale of the current map, and of the current block's input (the projection,
        // after conv2 in file order, reads the block input too).
        let (mut s_x, mut s_block) = (1.0 / 255.0, 1.0 / 255.0);
        let mut result = Ok(());
        for_each_resnet_conv(TensorName::new(prefix), r, &mut |name, l, role| {
            if result.is_err() {
                return;
            }
            let name = name.as_str();
            let conv1 = name.replace(".conv2", ".conv1");
            result = match role {
                ResNetConv::Stem => {
                    scale(name).and_then(|s_out| layer(out, name, self, s_x, s_out, None))
                }
                ResNetConv::Conv1 | ResNetConv::Down => {
                    if role == ResNetConv::Conv1 {
                        s_block = s_x;
                    }
                    scale(name).and_then(|s_out| layer(out, name, self, s_block, s_out, None))
                }
                ResNetConv::Conv2 => {
                    // The shortcut: the projection (after conv2 in file order, so by name) or
                    // the block input.
                    let down = name.replace(".conv2", ".down");
                    let skip = s.resnet.get(&down).copied().unwrap_or(s_block);
                    scale(&conv1)
                        .and_then(|s_in| layer(out, name, self, s_in, scale(name)?, Some(skip)))
                }
            };
            match role {
                ResNetConv::Stem => {
                    s_x = scale(name).unwrap_or(s_x);
                    side = ResNetArch::pool_out_size(l.out_size(side));
                }
                // conv1 carries the block's stride.
                ResNetConv::Conv1 => side = l.out_size(side),
                ResNetConv::Conv2 => s_x = scale(name).unwrap_or(s_x),
                ResNetConv::Down => {}
            }
        });
        result?;
        Ok((s_x, side * side))
    }

    /// The float ResNet-18 under `prefix` on one observation, as the core computes it
    /// (`nn::resnet`): appends every `RESNET_SAMPLE_STRIDE`-th value of each convolution's
    /// output to `taps[name]` (after ReLU; a `conv2`'s after the residual add; a `down`'s as
    /// magnitudes) and returns the pooled feature.
    fn resnet(
        &self,
        prefix: &str,
        r: ResNetArch,
        obs: &[u8],
        taps: &mut BTreeMap<String, Vec<f32>>,
    ) -> Vec<f32> {
        let mut tap = |name: &str, v: &[f32]| {
            let t = taps.entry(name.to_string()).or_default();
            t.extend(v.iter().step_by(RESNET_SAMPLE_STRIDE).map(|x| x.abs()));
        };
        let conv = |name: &str, l: &ConvLayer, x: &[f32], side: usize| {
            let (w, b) = (
                self.get(&format!("{name}.w")),
                self.get(&format!("{name}.b")),
            );
            conv(l, x, side, w, b)
        };
        let size = self.arch.obs_size;
        let stem = format!("{prefix}.stem");
        let mut y = conv(&stem, &r.stem, &chw(obs, size), size);
        relu(&mut y);
        tap(&stem, &y);
        let s = r.stem.out_size(size);
        let mut side = ResNetArch::pool_out_size(s);
        let mut x = max_pool_f32(&y, r.stem.out_channels, s, side);
        for stage in 0..4 {
            for j in 0..r.blocks[stage] {
                let b = r.block(stage, j);
                let base = format!("{prefix}.layer{}.{j}", stage + 1);
                let (c1, c2, d) = (
                    format!("{base}.conv1"),
                    format!("{base}.conv2"),
                    format!("{base}.down"),
                );
                let mut t = conv(&c1, &b.conv1, &x, side);
                relu(&mut t);
                tap(&c1, &t);
                let os = b.conv1.out_size(side);
                let skip = match b.down {
                    Some(l) => {
                        let v = conv(&d, &l, &x, side);
                        tap(&d, &v);
                        v
                    }
                    None => x,
                };
                let mut y = conv(&c2, &b.conv2, &t, os);
                for (v, s) in y.iter_mut().zip(&skip) {
                    *v = (*v + s).max(0.0);
                }
                tap(&c2, &y);
                x = y;
                side = os;
            }
        }
        let n = (side * side).max(1);
        x.chunks(n)
            .map(|p| p.iter().sum::<f32>() / n as f32)
            .collect()
    }
}

fn relu(v: &mut [f32]) {
    for x in v {
        *x = x.max(0.0);
    }
}

/// The ResNet stem's max-pool (`ResNetArch::POOL_*`) over the taps inside each window.
fn max_pool_f32(x: &[f32], channels: usize, side: usize, os: usize) -> Vec<f32> {
    let (k, st, p) = (
        ResNetArch::POOL_KERNEL,
        ResNetArch::POOL_STRIDE,
        ResNetArch::POOL_PADDING as isize,
    );
    let mut y = vec![f32::NEG_INFINITY; channels * os * os];
    for c in 0..channels {
        for oy in 0..os {
            for ox in 0..os {
                let m = &mut y[(c * os + oy) * os + ox];
                for ky in 0..k {
                    for kx in 0..k {
                        let iy = (oy * st + ky) as isize - p;
                        let ix = (ox * st + kx) as isize - p;
                        if iy >= 0 && ix >= 0 && iy < side as isize && ix < side as isize {
                            *m = m.max(x[(c * side + iy as usize) * side + ix as usize]);
                        }
                    }
                }
            }
        }
    }
    y
}

/// An HWC `u8` observation as CHW f32 planes in `[0, 1]`.
fn chw(obs: &[u8], size: usize) -> Vec<f32> {
    let mut x = vec![0.0f32; OBS_LEN];
    for y in 0..size {
        for xx in 0..size {
            for c in 0..3 {
                x[(c * size + y) * size + xx] = obs[(y * size + xx) * 3 + c] as f32 / 255.0;
            }
        }
    }
    x
}

/// `base.w` (I8, per-row scales), `base.b` (I32, scale `s_in * s_w[o]`), `base.requant`
/// (`s_in * s_w[o] / s_out`; with a residual shortcut of scale `s_skip`, rows
/// `(M, M_s, shift)`, `M_s` encoding `s_skip / s_out` with the same shift).
fn layer(
    out: &mut BTreeMap<String, (DType, Vec<u8>)>,
    base: &str,
    net: &Float<'_>,
    s_in: f64,
    s_out: f64,
    s_skip: Option<f64>,
) -> Result<(), QuantizeError> {
    let (w_name, b_name, rq_name) = (
        format!("{base}.w"),
        format!("{base}.b"),
        format!("{base}.requant"),
    );
    let (w, b) = (net.get(&w_name), net.get(&b_name));
    let rows = b.len();
    let (wq, sw) = rows_i8(w, w.len() / rows.max(1));
    let mut bq = Vec::with_capacity(rows);
    let mut rq = Vec::with_capacity(2 * rows);
    for o in 0..rows {
        let acc_scale = s_in * sw[o];
        bq.push(to_i32(b[o] as f64 / acc_scale, &b_name, "bias")?);
        let mut m = [0i32; 2];
        let reals = [acc_scale / s_out, s_skip.unwrap_or(1.0) / s_out];
        let reals = if s_skip.is_some() {
            &reals[..]
        } else {
            &reals[..1]
        };
        let shift = Requant::shared_into(reals, &mut m).ok_or_else(|| QuantizeError::Range {
            name: rq_name.clone(),
            what: format!("row {o}: factors {reals:?} have no fixed-point encoding"),
        })?;
        rq.extend(&m[..reals.len()]);
        rq.push(shift);
    }
    out.insert(w_name, (DType::I8, le_i8(&wq)));
    out.insert(b_name, (DType::I32, le_i32(&bq)));
    out.insert(rq_name, (DType::I32, le_i32(&rq)));
    Ok(())
}

/// Symmetric per-row quantization of a `[rows, cols]` matrix: `(q, scales)`, scale
/// `max |row| / 127` (1 for a zero row).
fn rows_i8(w: &[f32], cols: usize) -> (Vec<i8>, Vec<f64>) {
    let mut q = Vec::with_capacity(w.len());
    let mut scales = Vec::new();
    for row in w.chunks(cols.max(1)) {
        let top = row.iter().fold(0.0f64, |m, &v| m.max(v.abs() as f64));
        let s = if top > 0.0 { top / 127.0 } else { 1.0 };
        q.extend(
            row.iter()
                .map(|&v| (v as f64 / s).round().clamp(-127.0, 127.0) as i8),
        );
        scales.push(s);
    }
    (q, scales)
}

fn to_i32(v: f64, name: &str, what: &str) -> Result<i32, QuantizeError> {
    let r = v.round();
    if r >= i32::MIN as f64 && r <= i32::MAX as f64 {
        Ok(r as i32)
    } else {
        Err(QuantizeError::Range {
            name: name.to_string(),
            what: format!("{what} {v:e} does not fit i32"),
        })
    }
}

fn le_i8(v: &[i8]) -> Vec<u8> {
    v.iter().map(|&x| x as u8).collect()
}

fn le_i32(v: &[i32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// `conv(x, w) + b` on `[c, side, side]` f32 planes with zero padding: the quantizer's one
/// float convolution (and the core tests' float reference, `core/tests/common`). Each output
/// is the bias plus its products in the weight's `[in, kh, kw]` order, summed one after the
/// other (the textbook loop's sums, a padded tap adding a zero). Vectorized across `LANES`
/// output positions, whose patches are gathered transposed (`[in * k * k, positions]`), so
/// that a ResNet-18 on hundreds of calibration glimpses stays fast without reordering a sum.
pub(crate) fn conv(l: &ConvLayer, x: &[f32], side: usize, w: &[f32], b: &[f32]) -> Vec<f32> {
    const LANES: usize = 8;
    let os = l.out_size(side);
    let (k, st, p) = (l.kernel, l.stride, l.padding as isize);
    let kk = l.in_channels * k * k;
    let n = os * os;
    // Patch rows padded to whole tiles; padded taps and positions stay 0.
    let pitch = n.div_ceil(LANES) * LANES;
    let mut patches = vec![0.0f32; kk * pitch];
    for c in 0..l.in_channels {
        for ky in 0..k {
            for kx in 0..k {
                let row = &mut patches[((c * k + ky) * k + kx) * pitch..][..n];
                for oy in 0..os {
                    let iy = (oy * st + ky) as isize - p;
                    if iy < 0 || iy >= side as isize {
                        continue;
                    }
                    for ox in 0..os {
                        let ix = (ox * st + kx) as isize - p;
                        if ix >= 0 && ix < side as isize {
                            row[oy * os + ox] = x[(c * side + iy as usize) * side + ix as usize];
                        }
                    }
                }
            }
        }
    }
    let mut y = vec![0.0f32; l.out_channels * n];
    for (o, wr) in w.chunks_exact(kk).enumerate() {
        let out = &mut y[o * n..(o + 1) * n];
        for p0 in (0..n).step_by(LANES) {
            let mut acc = [b[o]; LANES];
            for (t, &wv) in wr.iter().enumerate() {
                let col = &patches[t * pitch + p0..][..LANES];
                for j in 0..LANES {
                    acc[j] += wv * col[j];
                }
            }
            let m = LANES.min(n - p0);
            out[p0..p0 + m].copy_from_slice(&acc[..m]);
        }
    }
    y
}

/// `w x + b`, `w` `[rows, x.len()]` (each row summed in order).
pub(crate) fn matvec(w: &[f32], b: &[f32], x: &[f32], rows: usize) -> Vec<f32> {
    (0..rows)
        .map(|r| {
            w[r * x.len()..(r + 1) * x.len()]
                .iter()
                .zip(x)
                .map(|(a, b)| a * b)
                .sum::<f32>()
                + b[r]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use cawm_core::model::{Preset, Variant};

    fn tiny_tensors(arch: &ModelArch) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        let mut out = Vec::new();
        let mut state = 7u64;
        arch.for_each_tensor(|t| {
            let v = (0..t.num_elements())
                .map(|_| {
                    state = state
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.3
                })
                .collect();
            out.push((t.name.as_str().to_string(), t.shape().to_vec(), v));
        });
        out
    }

    fn view(
        t: &[(String, Vec<usize>, Vec<f32>)],
    ) -> impl Iterator<Item = (&str, &[usize], &[f32])> {
        t.iter()
            .map(|(n, s, v)| (n.as_str(), s.as_slice(), v.as_slice()))
    }

    #[test]
    fn tensors_follow_the_core_list_and_calibration_is_checked() {
        let arch = ModelArch::new(Preset::Tiny, Variant::Byol);
        let t = tiny_tensors(&arch);
        let calib: Vec<u8> = (0..2 * OBS_LEN).map(|i| (i * 7 % 251) as u8).collect();
        let q = quantize(&arch, view(&t), &calib).unwrap();
        let mut names = Vec::new();
        for_each_q8_tensor(&arch, |s| names.push(s.name.as_str().to_string()));
        assert_eq!(q.iter().map(|t| t.name.clone()).collect::<Vec<_>>(), names);
        assert_eq!(
            quantize(&arch, view(&t), &calib).unwrap(),
            q,
            "deterministic"
        );
        assert!(matches!(
            quantize(&arch, view(&t), &calib[..OBS_LEN + 1]),
            Err(QuantizeError::Calibration(_))
        ));
        let mut bad = t.clone();
        bad.retain(|(n, _, _)| n != "wm.lstm.w_hh");
        assert_eq!(
            quantize(&arch, view(&bad), &calib).unwrap_err(),
            QuantizeError::MissingTensor("wm.lstm.w_hh".into())
        );
        let mut bad = t.clone();
        bad[0].2[3] = f32::NAN;
        assert_eq!(
            quantize(&arch, view(&bad), &calib).unwrap_err().to_string(),
            "tensor encoder.conv0.w: element 3 is NaN or infinite"
        );
        // Tensors of another architecture are refused by name.
        let small = ModelArch::new(Preset::Small, Variant::Byol);
        assert!(matches!(
            quantize(&small, view(&t), &calib),
            Err(QuantizeError::Shape { .. })
        ));
    }
}
