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
use cawm_core::model::{ConvLayer, EncoderArch, LAYER_NORM_EPS, ModelArch, Variant};
use cawm_core::weights::DType;
use cawm_core::weights::q8::{
    FC_OUT_MAX, GATE_FRAC_BITS, LOGIT_FRAC_BITS, NORM_FRAC_BITS, Q8TensorSpec, Requant,
    STATE_FRAC_BITS, for_each_q8_tensor,
};

/// The quantile of the calibration activations that maps to the top of their integer range
/// (larger values saturate): slightly below the maximum, so that one outlier does not coarsen
/// every other value's step.
pub const CALIBRATION_QUANTILE: f64 = 0.9999;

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
    /// The architecture has no q8 format (the ResNet-18 encoder of `paper`).
    Unsupported(String),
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
            QuantizeError::Unsupported(s) => write!(f, "q8: {s}"),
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
        let EncoderArch::Conv { convs, .. } = arch.encoder else {
            return Err(QuantizeError::Unsupported(format!(
                "the {} preset's ResNet-18 encoder has no q8 format",
                arch.preset
            )));
        };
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
                convs: convs.layers().to_vec(),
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
    /// values to `samples[i]`, writes z.
    fn encode(&self, obs: &[u8], samples: &mut [Vec<f32>], z: &mut Vec<f32>) {
        let size = self.arch.obs_size;
        let mut x = chw(obs, size);
        let mut side = size;
        for (i, l) in self.convs.iter().enumerate() {
            let w = self.get(&format!("encoder.conv{i}.w"));
            let b = self.get(&format!("encoder.conv{i}.b"));
            x = conv_relu(l, &x, side, w, b);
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
    /// context convolution's outputs to `samples[i]`, returns `c_task`.
    fn context(&self, obs: &[u8], samples: &mut [Vec<f32>]) -> Vec<f32> {
        let mut x = chw(obs, self.arch.obs_size);
        let mut side = self.arch.obs_size;
        for (i, l) in self.ctx_convs.iter().enumerate() {
            let w = self.get(&format!("context.encoder.conv{i}.w"));
            let b = self.get(&format!("context.encoder.conv{i}.b"));
            x = conv_relu(l, &x, side, w, b);
            side = l.out_size(side);
            samples[i].extend_from_slice(&x);
        }
        let n = (side * side).max(1);
        let pooled: Vec<f64> = x
            .chunks(n)
            .map(|p| p.iter().map(|&v| v as f64).sum::<f64>() / n as f64)
            .collect();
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
        for obs in calibration.chunks_exact(OBS_LEN) {
            self.encode(obs, &mut samples, &mut z);
            samples[k + 1].extend(z.iter().map(|v| v.abs()));
            if kc > 0 {
                let c = self.context(obs, &mut ctx_samples);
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
        Ok(Scales {
            conv_in,
            fc: positive(maxima[k], FC_OUT_MAX as f64),
            x: positive(x_max, 127.0),
            context_in,
        })
    }

    fn quantize(&self, s: &Scales) -> Result<Vec<QTensor>, QuantizeError> {
        let arch = &self.arch;
        let mut out: BTreeMap<String, (DType, Vec<u8>)> = BTreeMap::new();
        let k = self.convs.len();
        // Convolutions and fc: input scale s_in, output scale s_out.
        for i in 0..=k {
            let base = if i < k {
                format!("encoder.conv{i}")
            } else {
                "encoder.fc".to_string()
            };
            let s_out = if i < k { s.conv_in[i + 1] } else { s.fc };
            layer(&mut out, &base, self, s.conv_in[i], s_out)?;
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
        self.quantize_context(&mut out, s)?;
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
        layer(&mut out, "policy.actor", self, h_scale, logit_scale)?;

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
                let kc = self.ctx_convs.len();
                for i in 0..kc {
                    let base = format!("context.encoder.conv{i}");
                    layer(out, &base, self, s.context_in[i], s.context_in[i + 1])?;
                }
                let mut side = self.arch.obs_size;
                for l in &self.ctx_convs {
                    side = l.out_size(side);
                }
                let n = (side * side) as f64;
                let g = to_i32(
                    (1u64 << NORM_FRAC_BITS) as f64 / s.x,
                    "context.norm.w",
                    "layer-norm factor",
                )?;
                out.insert("context.norm.w".into(), (DType::I32, le_i32(&vec![g; d])));
                out.insert("context.norm.b".into(), (DType::I32, le_i32(&vec![0; d])));
                let unit = s.context_in[kc] / n;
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
/// (`s_in * s_w[o] / s_out`).
fn layer(
    out: &mut BTreeMap<String, (DType, Vec<u8>)>,
    base: &str,
    net: &Float<'_>,
    s_in: f64,
    s_out: f64,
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
        let r = Requant::from_real(acc_scale / s_out).ok_or_else(|| QuantizeError::Range {
            name: rq_name.clone(),
            what: format!(
                "row {o}: factor {} has no fixed-point encoding",
                acc_scale / s_out
            ),
        })?;
        rq.extend([r.multiplier, r.shift]);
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

/// `relu(conv(x, w) + b)` on `[c, side, side]` f32 planes.
fn conv_relu(l: &ConvLayer, x: &[f32], side: usize, w: &[f32], b: &[f32]) -> Vec<f32> {
    let os = l.out_size(side);
    let (k, st, p) = (l.kernel, l.stride, l.padding as isize);
    let mut y = vec![0.0f32; l.out_channels * os * os];
    for o in 0..l.out_channels {
        let plane = &mut y[o * os * os..(o + 1) * os * os];
        plane.fill(b[o]);
        for c in 0..l.in_channels {
            let xin = &x[c * side * side..(c + 1) * side * side];
            for ky in 0..k {
                for kx in 0..k {
                    let wv = w[((o * l.in_channels + c) * k + ky) * k + kx];
                    for oy in 0..os {
                        let iy = (oy * st + ky) as isize - p;
                        if iy < 0 || iy >= side as isize {
                            continue;
                        }
                        let xrow = &xin[iy as usize * side..(iy as usize + 1) * side];
                        let yrow = &mut plane[oy * os..(oy + 1) * os];
                        for (ox, yv) in yrow.iter_mut().enumerate() {
                            let ix = (ox * st + kx) as isize - p;
                            if ix >= 0 && ix < side as isize {
                                *yv += wv * xrow[ix as usize];
                            }
                        }
                    }
                }
            }
        }
        for v in plane.iter_mut() {
            *v = v.max(0.0);
        }
    }
    y
}

fn matvec(w: &[f32], b: &[f32], x: &[f32], rows: usize) -> Vec<f32> {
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
        let paper = ModelArch::new(Preset::Paper, Variant::Byol);
        assert!(matches!(
            quantize(&paper, view(&t), &calib),
            Err(QuantizeError::Unsupported(_))
        ));
    }
}
