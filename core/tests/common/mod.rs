//! Shared fixtures: weight files written from the architecture description itself, and a
//! textbook forward pass to check the core against.

#![allow(dead_code)]

pub mod q8;

// The float reference's convolution and matrix-vector product are the quantizer's (one float
// convolution in the house; an implementation apart from the core's kernels).
use q8::quantize::{conv, matvec};

use cawm_core::env::{OBS_LEN, Observation, SCENE_LEN, hwc_to_chw_f32};
use cawm_core::model::{
    ContextEncoderArch, ConvLayer, ConvStack, EncoderArch, ModelArch, ResNetArch, START_TOKEN,
};
use cawm_core::rng::Rng;
use cawm_core::weights::{Precision, for_each_metadata};
use std::collections::BTreeMap;

/// One tensor of a fixture file: name, dtype name, shape, f32 values.
#[derive(Clone, Debug)]
pub struct Entry {
    pub name: String,
    pub dtype: String,
    pub shape: Vec<usize>,
    pub values: Vec<f32>,
}

impl Entry {
    pub fn bytes(&self) -> Vec<u8> {
        match self.dtype.as_str() {
            "F16" => self
                .values
                .iter()
                .flat_map(|&v| half::f16::from_f32(v).to_bits().to_le_bytes())
                .collect(),
            "F64" => self
                .values
                .iter()
                .flat_map(|&v| (v as f64).to_le_bytes())
                .collect(),
            _ => self.values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }
}

/// Deterministic pseudo-random weights for every tensor of `arch`, uniform in
/// `±sqrt(3 / fan_in)` (biases `±0.1`), so activations stay of order one.
pub fn random_weights(arch: &ModelArch, seed: u64) -> Vec<Entry> {
    let mut rng = Rng::seed(seed);
    let mut out = Vec::new();
    arch.for_each_tensor(|t| {
        let shape = t.shape().to_vec();
        let fan_in: usize = if shape.len() > 1 {
            shape[1..].iter().product()
        } else {
            1
        };
        let scale = if shape.len() > 1 {
            (3.0 / fan_in as f32).sqrt()
        } else {
            0.1
        };
        let values = (0..t.num_elements())
            .map(|_| (rng.next_f32() * 2.0 - 1.0) * scale)
            .collect();
        out.push(Entry {
            name: t.name.as_str().to_string(),
            dtype: "F32".into(),
            shape,
            values,
        });
    });
    out
}

/// The same entries with every value rounded to f16 (still stored as F32).
pub fn rounded_to_f16(entries: &[Entry]) -> Vec<Entry> {
    entries
        .iter()
        .map(|e| Entry {
            values: e
                .values
                .iter()
                .map(|&v| half::f16::from_f32(v).to_f32())
                .collect(),
            ..e.clone()
        })
        .collect()
}

/// The same entries stored as F16.
pub fn as_f16(entries: &[Entry]) -> Vec<Entry> {
    entries
        .iter()
        .map(|e| Entry {
            dtype: "F16".into(),
            ..e.clone()
        })
        .collect()
}

/// The metadata the core expects for `arch` at `precision`.
pub fn metadata(arch: &ModelArch, precision: Precision) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    for_each_metadata(arch, precision, |k, v| {
        m.insert(k.to_string(), v.to_string());
    });
    m
}

/// A safetensors file written by hand (tensors in the given order, contiguous, header padded
/// to 8 bytes), so that tests can also write what the `safetensors` crate never would.
pub fn write(entries: &[Entry], meta: &BTreeMap<String, String>) -> Vec<u8> {
    let mut json = String::from("{");
    if !meta.is_empty() {
        json.push_str("\"__metadata__\":{");
        let pairs: Vec<String> = meta
            .iter()
            .map(|(k, v)| format!("\"{k}\":\"{v}\""))
            .collect();
        json.push_str(&pairs.join(","));
        json.push_str("},");
    }
    let mut data = Vec::new();
    let mut parts = Vec::new();
    for e in entries {
        let b = e.bytes();
        let shape: Vec<String> = e.shape.iter().map(|d| d.to_string()).collect();
        parts.push(format!(
            "\"{}\":{{\"dtype\":\"{}\",\"shape\":[{}],\"data_offsets\":[{},{}]}}",
            e.name,
            e.dtype,
            shape.join(","),
            data.len(),
            data.len() + b.len()
        ));
        data.extend_from_slice(&b);
    }
    json.push_str(&parts.join(","));
    json.push('}');
    while json.len() % 8 != 0 {
        json.push(' ');
    }
    let mut file = (json.len() as u64).to_le_bytes().to_vec();
    file.extend_from_slice(json.as_bytes());
    file.extend_from_slice(&data);
    file
}

/// A valid file for `arch` at `precision` (F32 or F16), weights from `seed`.
pub fn valid_file(arch: &ModelArch, precision: Precision, seed: u64) -> Vec<u8> {
    let entries = random_weights(arch, seed);
    let entries = match precision {
        Precision::F16 => as_f16(&entries),
        _ => entries,
    };
    write(&entries, &metadata(arch, precision))
}

/// The file's JSON header, as text.
pub fn header_text(file: &[u8]) -> String {
    let n = u64::from_le_bytes(file[..8].try_into().unwrap()) as usize;
    String::from_utf8(file[8..8 + n].to_vec()).unwrap()
}

/// `file` with its header replaced by `edit(header)` (the data section kept).
pub fn with_header(file: &[u8], edit: impl FnOnce(String) -> String) -> Vec<u8> {
    let n = u64::from_le_bytes(file[..8].try_into().unwrap()) as usize;
    let json = edit(header_text(file));
    let mut out = (json.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(json.as_bytes());
    out.extend_from_slice(&file[8 + n..]);
    out
}

/// A scene with structure at every scale (smooth gradients plus pseudo-random texture).
pub fn test_scene(seed: u64) -> Vec<u8> {
    let mut rng = Rng::seed(seed);
    let mut v = Vec::with_capacity(SCENE_LEN);
    for i in 0..SCENE_LEN / 3 {
        let (x, y) = (i % 1200, i / 1200);
        let noise = rng.below(64) as usize;
        v.push(((x / 5 + noise) % 256) as u8);
        v.push(((y / 3 + noise * 2) % 256) as u8);
        v.push((((x + y) / 7 + noise) % 256) as u8);
    }
    v
}

/// The textbook forward pass, straight from the architecture docs, on named f32 tensors.
pub struct Reference<'a> {
    pub arch: ModelArch,
    tensors: BTreeMap<&'a str, &'a Entry>,
    pub h: Vec<f32>,
    pub c: Vec<f32>,
    pub prev: usize,
}

impl<'a> Reference<'a> {
    pub fn new(arch: ModelArch, entries: &'a [Entry]) -> Self {
        let tensors = entries.iter().map(|e| (e.name.as_str(), e)).collect();
        let hidden = arch.lstm.hidden;
        Reference {
            arch,
            tensors,
            h: vec![0.0; hidden],
            c: vec![0.0; hidden],
            prev: START_TOKEN,
        }
    }

    fn t(&self, name: &str) -> &[f32] {
        &self.tensors[name].values
    }

    /// `prefix.conv{i}` + ReLU of `convs` on CHW planes `x` of side `obs_size`.
    fn conv_stack(&self, prefix: &str, convs: &ConvStack, mut x: Vec<f32>) -> Vec<f32> {
        let mut side = self.arch.obs_size;
        for (i, l) in convs.layers().iter().enumerate() {
            let w = self.t(&format!("{prefix}.conv{i}.w"));
            let b = self.t(&format!("{prefix}.conv{i}.b"));
            x = conv(l, &x, side, w, b)
                .into_iter()
                .map(|v| v.max(0.0))
                .collect();
            side = l.out_size(side);
        }
        x
    }

    /// The pooled ResNet-18 feature of CHW planes `x` (side `obs_size`), tensors under
    /// `prefix`, from the architecture docs: stem + ReLU, 3x3/2 max-pool (padding 1, over the
    /// taps inside), BasicBlocks `relu(conv2(relu(conv1(x))) + shortcut(x))`, mean per channel.
    pub fn resnet(&self, prefix: &str, resnet: &ResNetArch, x: Vec<f32>) -> Vec<f32> {
        let conv_named = |name: &str, l: &ConvLayer, x: &[f32], side: usize| {
            conv(
                l,
                x,
                side,
                self.t(&format!("{prefix}.{name}.w")),
                self.t(&format!("{prefix}.{name}.b")),
            )
        };
        let relu = |v: Vec<f32>| -> Vec<f32> { v.into_iter().map(|v| v.max(0.0)).collect() };
        let stem = resnet.stem;
        let mut side = stem.out_size(self.arch.obs_size);
        let y = relu(conv_named("stem", &stem, &x, self.arch.obs_size));
        // Max-pool 3x3, stride 2, padding 1.
        let os = (side + 2 - 3) / 2 + 1;
        let ch = stem.out_channels;
        let mut x = vec![f32::NEG_INFINITY; ch * os * os];
        for c in 0..ch {
            for oy in 0..os {
                for ox in 0..os {
                    for ky in 0..3 {
                        for kx in 0..3 {
                            let (iy, ix) = ((oy * 2 + ky) as isize - 1, (ox * 2 + kx) as isize - 1);
                            if iy >= 0 && ix >= 0 && (iy as usize) < side && (ix as usize) < side {
                                let v = y[(c * side + iy as usize) * side + ix as usize];
                                let o = &mut x[(c * os + oy) * os + ox];
                                *o = o.max(v);
                            }
                        }
                    }
                }
            }
        }
        side = os;
        for stage in 0..4 {
            for block in 0..resnet.blocks[stage] {
                let b = resnet.block(stage, block);
                let base = format!("layer{}.{block}", stage + 1);
                let t = relu(conv_named(&format!("{base}.conv1"), &b.conv1, &x, side));
                let os = b.conv1.out_size(side);
                let y = conv_named(&format!("{base}.conv2"), &b.conv2, &t, os);
                let skip = match &b.down {
                    Some(d) => conv_named(&format!("{base}.down"), d, &x, side),
                    None => x.clone(),
                };
                x = y.iter().zip(&skip).map(|(a, s)| (a + s).max(0.0)).collect();
                side = os;
            }
        }
        let n = side * side;
        x.chunks(n)
            .map(|p| p.iter().sum::<f32>() / n as f32)
            .collect()
    }

    /// `cawm`'s `c_task` of a first observation, from the docs: the context convolutions, the
    /// mean over positions, the layer norm without scale or shift (f64 statistics).
    pub fn context(&self, obs: &Observation) -> Vec<f32> {
        let mut x = vec![0.0f32; OBS_LEN];
        hwc_to_chw_f32(obs, &mut x).unwrap();
        let p: Vec<f64> = match self.arch.context().expect("cawm").encoder {
            ContextEncoderArch::PooledConv { convs } => {
                let y = self.conv_stack("context.encoder", &convs, x);
                let n = y.len() / convs.out_channels();
                y.chunks(n)
                    .map(|c| c.iter().map(|&v| v as f64).sum::<f64>() / n as f64)
                    .collect()
            }
            ContextEncoderArch::ResNet18(r) => self
                .resnet("context.encoder", &r, x)
                .into_iter()
                .map(f64::from)
                .collect(),
            ContextEncoderArch::EfficientNet { .. } => {
                panic!(
                    "no textbook EfficientNet here: tests/context.rs checks it against the classifier path"
                )
            }
        };
        let d = p.len() as f64;
        let mean = p.iter().sum::<f64>() / d;
        let var = p.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / d;
        let inv = 1.0 / (var + cawm_core::model::LAYER_NORM_EPS as f64).sqrt();
        p.iter().map(|v| ((v - mean) * inv) as f32).collect()
    }

    /// Logits for `obs`, advancing the state; the next previous action is `argmax`.
    pub fn step(&mut self, obs: &Observation, context: &[f32]) -> Vec<f32> {
        assert_eq!(obs.len(), OBS_LEN);
        let mut x = vec![0.0f32; OBS_LEN];
        hwc_to_chw_f32(obs, &mut x).unwrap();
        let (convs, feature_dim) = match self.arch.encoder {
            EncoderArch::Conv { convs, feature_dim } => (convs, feature_dim),
            EncoderArch::ResNet18(r) => {
                let z = self.resnet("encoder", &r, x);
                return self.decide_on(&z, context);
            }
        };
        let x = self.conv_stack("encoder", &convs, x);
        let z = matvec(
            self.t("encoder.fc.w"),
            self.t("encoder.fc.b"),
            &x,
            feature_dim,
        )
        .into_iter()
        .map(|v| v.max(0.0))
        .collect::<Vec<_>>();
        // Layer norm (f64 statistics: the textbook, not the kernel's summation order).
        let n = z.len() as f64;
        let mean = z.iter().map(|&v| v as f64).sum::<f64>() / n;
        let var = z.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
        let inv = 1.0 / (var + cawm_core::model::LAYER_NORM_EPS as f64).sqrt();
        let (gw, gb) = (self.t("encoder.norm.w"), self.t("encoder.norm.b"));
        let z: Vec<f32> = z
            .iter()
            .enumerate()
            .map(|(i, &v)| ((v as f64 - mean) * inv * gw[i] as f64 + gb[i] as f64) as f32)
            .collect();
        self.decide_on(&z, context)
    }

    /// The LSTM step and the actor on the encoder's `z`, advancing the state.
    fn decide_on(&mut self, z: &[f32], context: &[f32]) -> Vec<f32> {
        let e_dim = self.arch.action_embed_dim;
        let e = &self.t("wm.action_embed.w")[self.prev * e_dim..(self.prev + 1) * e_dim];
        let input: Vec<f32> = z.iter().chain(e).chain(context).copied().collect();
        let hidden = self.arch.lstm.hidden;
        let gi = matvec(
            self.t("wm.lstm.w_ih"),
            self.t("wm.lstm.b"),
            &input,
            4 * hidden,
        );
        let zero = vec![0.0; 4 * hidden];
        let gh = matvec(self.t("wm.lstm.w_hh"), &zero, &self.h, 4 * hidden);
        let sig = |v: f32| 1.0 / (1.0 + (-v).exp());
        for j in 0..hidden {
            let g = |k: usize| gi[k * hidden + j] + gh[k * hidden + j];
            self.c[j] = sig(g(1)) * self.c[j] + sig(g(0)) * g(2).tanh();
            self.h[j] = sig(g(3)) * self.c[j].tanh();
        }
        let logits = matvec(
            self.t("policy.actor.w"),
            self.t("policy.actor.b"),
            &self.h,
            81,
        );
        self.prev = argmax(&logits);
        logits
    }
}

pub fn argmax(v: &[f32]) -> usize {
    let mut best = 0;
    for (i, &x) in v.iter().enumerate() {
        if x > v[best] {
            best = i;
        }
    }
    best
}

/// Largest `|a - b|` relative to `max(1, max |b|)`.
pub fn max_rel_err(a: &[f32], b: &[f32]) -> f32 {
    let scale = b.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    a.iter()
        .zip(b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
        / scale
}
