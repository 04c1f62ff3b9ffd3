//! EfficientNet-Lite0 in burn, the ImageNet-pretrained context encoder (`context_encoder =
//! "efficientnet-lite0"`), built from the core's description
//! (`cawm_core::model::efficientnet`: shapes, padding rule, input normalization, resize, names)
//! and loaded from the converted checkpoint (`scripts/convert-efficientnet.py`:
//! lukemelas names, BatchNorm unfolded).
//!
//! ```text
//! o [B, 3, s, s] in [0, 1] -> bilinear resize to side (core's taps; none when s == side)
//!   -> (255 o - 127) / 128 -> stem 3x3/2 + ReLU6 -> 16 MBConv -> head 1x1 + ReLU6
//!   -> mean over positions [B, 1280] (-> fc [B, 1000], the classifier check only)
//! ```
//!
//! Choices:
//! - **Frozen backbone, BatchNorm folded at load.** On 2 CPU cores a backward pass through
//!   EfficientNet-Lite0 for every DINO step is the cost that decides (the forward alone is about
//!   0.4 GFLOP per glimpse at 224, 0.06 at 84); frozen, the encoder costs one forward per
//!   episode start and nothing in training. Frozen also keeps what the paper's argument needs:
//!   features that tell natural scenes apart before any RL, which a few thousand DINO steps on
//!   20 scenes could only erode. With the weights fixed, BatchNorm in inference mode is an
//!   affine map per channel, so it is folded into each convolution here (`w * g / sqrt(v +
//!   1e-3)`, bias `b - m * g / sqrt(v + 1e-3)`, in f64): the burn forward is then the core's
//!   forward, convolution for convolution, and its parameters carry no gradient.
//! - **TensorFlow "same" padding** from the actual input side at every convolution
//!   (`same_padding`: asymmetric at stride 2, the extra row and column after), passed to burn's
//!   convolution as explicit `(before, after)` pairs, so one module runs at 84 and at 224.
//! - Depthwise convolution: burn's convolution with `groups` = channels. ReLU6: `clamp(0, 6)`.

use std::path::Path;

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Tensor, TensorData};
use cawm_core::model::efficientnet::{
    BN_EPS, EfficientNetConv, INPUT_MEAN, INPUT_STD, bilinear_taps, same_padding,
};
use cawm_core::model::{EfficientNetArch, TensorName};

/// A convolution with its BatchNorm folded in, TensorFlow "same" padding.
#[derive(Module, Debug)]
pub struct SameConv {
    /// `[out, in / groups, k, k]`.
    pub weight: Param<Tensor<4>>,
    /// `[out]`.
    pub bias: Param<Tensor<1>>,
    /// Stride (both axes).
    pub stride: usize,
    /// Groups (the channels for a depthwise convolution, else 1).
    pub groups: usize,
}

impl SameConv {
    /// # Shapes
    ///
    /// - `x`: `[batch, in, height, width]`
    /// - output: `[batch, out, ceil(height / stride), ceil(width / stride)]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [_, _, h, w] = x.dims();
        let k = self.weight.val().dims()[2];
        let options = ConvOptions::new_with_padding(
            [self.stride, self.stride],
            [
                same_padding(h, k, self.stride),
                same_padding(w, k, self.stride),
            ],
            [1, 1],
            self.groups,
        );
        conv2d(x, self.weight.val(), Some(self.bias.val()), options)
    }
}

/// One MBConv block: expand 1x1 (absent at ratio 1), depthwise, project 1x1, residual add.
#[derive(Module, Debug)]
pub struct MbConv {
    /// Expand convolution (then ReLU6).
    pub expand: Option<SameConv>,
    /// Depthwise convolution (then ReLU6).
    pub depthwise: SameConv,
    /// Projection (no activation).
    pub project: SameConv,
    /// Whether the input is added to the output.
    pub residual: bool,
}

impl MbConv {
    /// # Shapes
    ///
    /// - `x`: `[batch, in, h, w]`
    /// - output: `[batch, out, ceil(h / stride), ceil(w / stride)]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut h = x.clone();
        if let Some(e) = &self.expand {
            h = relu6(e.forward(h)); // [batch, in * e, h, w]
        }
        h = relu6(self.depthwise.forward(h)); // [batch, in * e, h / s, w / s]
        let y = self.project.forward(h); // [batch, out, h / s, w / s]
        if self.residual { y + x } else { y }
    }
}

fn relu6<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    x.clamp(0.0, 6.0)
}

/// EfficientNet-Lite0, frozen, BatchNorm folded (see the module docs).
#[derive(Module, Debug)]
pub struct EfficientNet {
    /// Stem 3x3/2.
    pub stem: SameConv,
    /// The MBConv blocks.
    pub blocks: Vec<MbConv>,
    /// Head 1x1.
    pub head: SameConv,
    /// The ImageNet classifier (`[1280] -> [1000]`), when loaded with it.
    pub fc: Option<Linear>,
    /// The side the input is resized to before the network (84: the glimpse as is; 224:
    /// ImageNet's).
    pub side: usize,
}

/// Where the weights come from: `(source name, dims)` -> values, row-major (PyTorch layout).
pub type Source<'a> = dyn FnMut(&str, &[usize]) -> Result<Vec<f32>, String> + 'a;

fn tensor<const D: usize>(v: Vec<f32>, dims: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(v, dims), device)
}

impl EfficientNet {
    /// Build `arch` from `source` (lukemelas names, BatchNorm unfolded; the names and shapes
    /// are the core's, `EfficientNetArch::for_each_conv`), folding every BatchNorm, with the
    /// classifier if `classifier`. The result has no gradients (frozen).
    pub fn from_source(
        arch: &EfficientNetArch,
        side: usize,
        classifier: bool,
        source: &mut Source<'_>,
        device: &Device,
    ) -> Result<EfficientNet, String> {
        let mut convs: Vec<(EfficientNetConv, SameConv)> = Vec::new();
        let mut error = None;
        arch.for_each_conv(TensorName::new(""), |c| {
            if error.is_some() {
                return;
            }
            match folded(arch, c, source, device) {
                Ok(conv) => convs.push((c.conv, conv)),
                Err(e) => error = Some(e),
            }
        });
        if let Some(e) = error {
            return Err(e);
        }
        let mut take = |want: EfficientNetConv| -> Result<SameConv, String> {
            let i = convs
                .iter()
                .position(|(c, _)| *c == want)
                .ok_or_else(|| format!("no {want:?} convolution in the description"))?;
            Ok(convs.remove(i).1)
        };
        let stem = take(EfficientNetConv::Stem)?;
        let mut blocks = Vec::with_capacity(arch.num_blocks());
        for i in 0..arch.num_blocks() {
            let b = arch.block(i);
            blocks.push(MbConv {
                expand: if b.has_expand() {
                    Some(take(EfficientNetConv::Expand(i))?)
                } else {
                    None
                },
                depthwise: take(EfficientNetConv::Depthwise(i))?,
                project: take(EfficientNetConv::Project(i))?,
                residual: b.residual(),
            });
        }
        let head = take(EfficientNetConv::Head)?;
        let fc = if classifier {
            let (c, f) = (arch.num_classes, arch.head_channels);
            let w = source("_fc.weight", &[c, f])?;
            // PyTorch's [out, in] -> burn's [in, out].
            let w = tensor(w, [c, f], device).transpose();
            let b = tensor(source("_fc.bias", &[c])?, [c], device);
            Some(Linear {
                weight: Param::from_tensor(w),
                bias: Some(Param::from_tensor(b)),
            })
        } else {
            None
        };
        Ok(EfficientNet {
            stem,
            blocks,
            head,
            fc,
            side,
        }
        .no_grad())
    }

    /// Load EfficientNet-Lite0 from the converted checkpoint at `path` (safetensors, f32), to
    /// run at input side `side`; errors name the file and the tensor.
    pub fn load(
        path: &Path,
        side: usize,
        classifier: bool,
        device: &Device,
    ) -> Result<EfficientNet, String> {
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let file = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| format!("{}: not a safetensors file: {e}", path.display()))?;
        let mut source = |name: &str, dims: &[usize]| -> Result<Vec<f32>, String> {
            let t = file.tensor(name).map_err(|_| {
                format!(
                    "{}: no tensor {name} (expected {dims:?}; is it the EfficientNet-Lite0 \
                     checkpoint of scripts/convert-efficientnet.py?)",
                    path.display()
                )
            })?;
            if t.dtype() != safetensors::Dtype::F32 || t.shape() != dims {
                return Err(format!(
                    "{}: tensor {name} is {:?} {:?}, expected F32 {dims:?}",
                    path.display(),
                    t.dtype(),
                    t.shape()
                ));
            }
            Ok(t.data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect())
        };
        EfficientNet::from_source(
            &EfficientNetArch::LITE0,
            side,
            classifier,
            &mut source,
            device,
        )
    }

    /// The folded tensors under the core's names (`EfficientNetArch::for_each_tensor` under
    /// `prefix`: `{prefix}.stem.w`, ..., with the classifier `{prefix}.fc.{w,b}` in the core's
    /// `[out, in]` layout when loaded with it), as `(name, dims, values)` in file order: what
    /// a core file holds for this encoder.
    pub fn folded_tensors(&self, prefix: TensorName) -> Vec<(String, Vec<usize>, Vec<f32>)> {
        let arch = EfficientNetArch::LITE0;
        let mut out = Vec::new();
        arch.for_each_conv(prefix, |c| {
            let conv = match c.conv {
                EfficientNetConv::Stem => Some(&self.stem),
                EfficientNetConv::Expand(i) => self.blocks[i].expand.as_ref(),
                EfficientNetConv::Depthwise(i) => Some(&self.blocks[i].depthwise),
                EfficientNetConv::Project(i) => Some(&self.blocks[i].project),
                EfficientNetConv::Head => Some(&self.head),
            };
            let conv = conv.expect("the module is built from the same description");
            out.push((
                c.name.join("w").as_str().to_string(),
                c.dims.to_vec(),
                to_f32(conv.weight.val()),
            ));
            out.push((
                c.name.join("b").as_str().to_string(),
                vec![c.dims[0]],
                to_f32(conv.bias.val()),
            ));
        });
        if let Some(fc) = &self.fc {
            let w = fc.weight.val().transpose(); // burn's [in, out] -> the core's [out, in]
            let dims = w.dims().to_vec();
            out.push((prefix.join("fc").join("w").as_str().into(), dims, to_f32(w)));
            let b = fc.bias.as_ref().expect("the classifier has a bias").val();
            out.push((
                prefix.join("fc").join("b").as_str().into(),
                b.dims().to_vec(),
                to_f32(b),
            ));
        }
        out
    }

    /// The map into the pool: resize, normalize, stem, blocks, head.
    fn trunk(&self, obs: Tensor<4>) -> Tensor<4> {
        let x = resize(obs, self.side); // [batch, 3, side, side]
        let x = (x * 255.0 - INPUT_MEAN as f64) / INPUT_STD as f64;
        let mut x = relu6(self.stem.forward(x)); // [batch, 32, side / 2, side / 2]
        for b in &self.blocks {
            x = b.forward(x);
        }
        relu6(self.head.forward(x)) // [batch, 1280, h, w]
    }

    /// The pooled feature (after the head's ReLU6).
    ///
    /// # Shapes
    ///
    /// - `obs`: `[batch, 3, s, s]`, RGB in `[0, 1]` (the trainer's glimpse layout)
    /// - output: `[batch, 1280]`
    pub fn forward(&self, obs: Tensor<4>) -> Tensor<2> {
        let x = self.trunk(obs);
        let [b, c, h, w] = x.dims();
        x.reshape([b, c, h * w]).mean_dim(2).reshape([b, c]) // [batch, 1280]
    }

    /// ImageNet-1k logits (`None` without the classifier).
    ///
    /// # Shapes
    ///
    /// - `obs`: `[batch, 3, s, s]`, RGB in `[0, 1]`
    /// - output: `[batch, 1000]`
    pub fn logits(&self, obs: Tensor<4>) -> Option<Tensor<2>> {
        let fc = self.fc.as_ref()?;
        Some(fc.forward(self.forward(obs)))
    }
}

fn to_f32<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("an f32 tensor")
}

/// One convolution of the description, BatchNorm folded (f64 arithmetic, f32 storage).
fn folded(
    arch: &EfficientNetArch,
    c: &cawm_core::model::efficientnet::ConvNames,
    source: &mut Source<'_>,
    device: &Device,
) -> Result<SameConv, String> {
    let out = c.dims[0];
    let w = source(&format!("{}.weight", c.source.as_str()), &c.dims)?;
    let bn = |part: &str, source: &mut Source<'_>| {
        source(&format!("{}.{part}", c.source_bn.as_str()), &[out])
    };
    let (g, b) = (bn("weight", source)?, bn("bias", source)?);
    let (m, v) = (bn("running_mean", source)?, bn("running_var", source)?);
    let per = w.len() / out;
    let mut wf = Vec::with_capacity(w.len());
    let mut bf = Vec::with_capacity(out);
    for o in 0..out {
        let scale = g[o] as f64 / (v[o] as f64 + BN_EPS).sqrt();
        wf.extend(
            w[o * per..(o + 1) * per]
                .iter()
                .map(|&x| (x as f64 * scale) as f32),
        );
        bf.push((b[o] as f64 - m[o] as f64 * scale) as f32);
    }
    let (stride, groups) = match c.conv {
        EfficientNetConv::Stem => (EfficientNetArch::STEM_STRIDE, 1),
        EfficientNetConv::Depthwise(i) => (arch.block(i).stride, out),
        _ => (1, 1),
    };
    Ok(SameConv {
        weight: Param::from_tensor(tensor(wf, c.dims, device)),
        bias: Param::from_tensor(tensor(bf, [out], device)),
        stride,
        groups,
    })
}

/// `[in, side]`: column `j` holds the weights of the source pixels of output pixel `j` of the
/// core's bilinear resize (`bilinear_taps`).
fn resize_matrix(input: usize, side: usize, device: &Device) -> Tensor<2> {
    let mut m = vec![0f32; input * side];
    for j in 0..side {
        let (i0, i1, t) = bilinear_taps(j, input, side);
        m[i0 * side + j] += 1.0 - t;
        m[i1 * side + j] += t;
    }
    tensor(m, [input, side], device)
}

/// Bilinear resize of square images to `side` (rows then columns, the core's taps); as is when
/// already `side`.
///
/// # Shapes
///
/// - `x`: `[batch, channels, s, s]`
/// - output: `[batch, channels, side, side]`
pub fn resize(x: Tensor<4>, side: usize) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    if h == side && w == side {
        return x;
    }
    let device = x.device();
    let mw = resize_matrix(w, side, &device)
        .unsqueeze::<4>()
        .expand([b, c, w, side]);
    let mh = resize_matrix(h, side, &device)
        .unsqueeze::<4>()
        .expand([b, c, h, side]);
    let x = x.matmul(mw); // [batch, c, h, side]: columns resized
    let x = x.swap_dims(2, 3).matmul(mh); // [batch, c, side(w), side(h)]
    x.swap_dims(2, 3) // [batch, c, side, side]
}

/// The converted checkpoint for tests and tools: `$CAWM_EFFICIENTNET`, else
/// `assets/pretrained/efficientnet-lite0.safetensors` of the workspace; `None` when absent.
pub fn pretrained_path() -> Option<std::path::PathBuf> {
    let path = std::env::var_os("CAWM_EFFICIENTNET")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../assets/pretrained/efficientnet-lite0.safetensors")
        });
    path.is_file().then_some(path)
}

/// For tests: the converted checkpoint ([`pretrained_path`]), or `None` with a loud SKIP on
/// stderr; under CI (`CI` or `CAWM_EFFICIENTNET` set) its absence panics, naming the converter.
pub fn pretrained_for_test(test: &str) -> Option<std::path::PathBuf> {
    let found = pretrained_path();
    if found.is_none() {
        let ci =
            std::env::var_os("CI").is_some() || std::env::var_os("CAWM_EFFICIENTNET").is_some();
        assert!(
            !ci,
            "{test}: the EfficientNet-Lite0 checkpoint is missing (run python3 \
             scripts/convert-efficientnet.py)"
        );
        eprintln!(
            "SKIPPED {test}: no assets/pretrained/efficientnet-lite0.safetensors (write it with \
             python3 scripts/convert-efficientnet.py, or set CAWM_EFFICIENTNET)"
        );
    }
    found
}

/// A scene's centre square resized to 224 with a triangle (bilinear, antialiased) filter, as
/// `[1, 3, 224, 224]` in `[0, 1]` (the port's classification check; PIL's `BILINEAR` resize in
/// `scripts/convert-efficientnet.py`).
pub fn centre_crop_224(path: &Path, device: &Device) -> Result<Tensor<4>, String> {
    let img = image::open(path)
        .map_err(|e| format!("{}: {e}", path.display()))?
        .to_rgb8();
    let (w, h) = img.dimensions();
    let s = w.min(h);
    let crop = image::imageops::crop_imm(&img, (w - s) / 2, (h - s) / 2, s, s).to_image();
    let side = cawm_core::model::efficientnet::IMAGENET_SIDE as u32;
    let small = image::imageops::resize(&crop, side, side, image::imageops::FilterType::Triangle);
    let n = (side * side) as usize;
    let mut chw = vec![0f32; 3 * n];
    for (i, p) in small.pixels().enumerate() {
        for c in 0..3 {
            chw[c * n + i] = p[c] as f32 / 255.0;
        }
    }
    Ok(tensor(chw, [1, 3, side as usize, side as usize], device))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rollout::to_vec;

    fn weights(test: &str) -> Option<std::path::PathBuf> {
        pretrained_for_test(test)
    }

    /// The port classifies like the original: scene_09 is a bee (ImageNet 309), scene_15 a
    /// paintbrush (696), on the centre square at 224.
    #[test]
    fn the_burn_port_classifies_scene_09_as_309_and_scene_15_as_696() {
        let Some(path) = weights("the_burn_port_classifies_scene_09_as_309_and_scene_15_as_696")
        else {
            return;
        };
        let d = Device::default();
        let net = EfficientNet::load(&path, 224, true, &d).unwrap();
        let scenes = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/scenes");
        for (scene, class) in [("scene_09.jpg", 309), ("scene_15.jpg", 696)] {
            let x = centre_crop_224(&scenes.join(scene), &d).unwrap();
            let logits = to_vec(net.logits(x).unwrap());
            let best = logits
                .iter()
                .enumerate()
                .fold((0, f32::MIN), |b, (i, &v)| if v > b.1 { (i, v) } else { b });
            assert_eq!(best.0, class, "{scene}");
        }
        // The glimpse path runs at both sides: 84 as is, and upsampled to 224.
        let x = Tensor::<4>::ones([2, 3, 84, 84], &d) * 0.5;
        assert_eq!(net.forward(x.clone()).dims(), [2, 1280]);
        let at84 = EfficientNet::load(&path, 84, false, &d).unwrap();
        assert_eq!(at84.forward(x).dims(), [2, 1280]);
        let err = EfficientNet::load(Path::new("Cargo.toml"), 84, false, &d).unwrap_err();
        assert!(err.contains("Cargo.toml: not a safetensors file"), "{err}");
    }

    fn conv(weight: Vec<f32>, dims: [usize; 4], stride: usize, groups: usize) -> SameConv {
        let d = Device::default();
        SameConv {
            weight: Param::from_tensor(tensor(weight, dims, &d)),
            bias: Param::from_tensor(tensor(vec![0.0; dims[0]], [dims[0]], &d)),
            stride,
            groups,
        }
    }

    /// The core's forward (`cawm_core::agent::efficientnet`) and burn's give the same pooled
    /// feature (f32, within 1e-4) on glimpses of three scenes, one at a corner (zero padding),
    /// at 84 and upsampled to 224, from the same folded weights written as a core classifier
    /// file; and the core's head picks the class burn's does.
    #[test]
    fn the_cores_features_equal_burns_within_1e_4_at_84_and_224() {
        use cawm_core::agent::efficientnet::{
            efficientnet_features, efficientnet_logits, efficientnet_workspace_len,
        };
        use cawm_core::env::{Cell, OBS_LEN, Observation, foveate};
        use cawm_core::weights::EfficientNetWeights;
        use cawm_core::weights::efficientnet::{CLASSIFIER_PREFIX, KEY_ARCHITECTURE, LITE0_NAME};
        let Some(path) = weights("the_cores_features_equal_burns_within_1e_4_at_84_and_224") else {
            return;
        };
        let d = Device::default();
        let set = cawm_core::assets::TaskSet::load(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/tasks.toml"),
        )
        .unwrap();
        let tasks = set.tasks();
        let glimpses = [
            (9u16, Cell::new(5, 5).unwrap()),
            (15, Cell::new(20, 10).unwrap()),
            (3, Cell::new(0, 0).unwrap()),
        ];
        let mut hwc = vec![0u8; glimpses.len() * OBS_LEN];
        for (o, &(t, cell)) in hwc.chunks_exact_mut(OBS_LEN).zip(&glimpses) {
            let o: &mut Observation = o.try_into().unwrap();
            foveate(&tasks[t as usize].scene, cell, o);
        }
        for side in [84, 224] {
            let net = EfficientNet::load(&path, side, true, &d).unwrap();
            let tensors = net.folded_tensors(TensorName::new(CLASSIFIER_PREFIX));
            let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = tensors
                .into_iter()
                .map(|(n, dims, v)| (n, v.iter().flat_map(|x| x.to_le_bytes()).collect(), dims))
                .collect();
            let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = bytes
                .iter()
                .map(|(n, b, dims)| {
                    let v = safetensors::tensor::TensorView::new(
                        safetensors::Dtype::F32,
                        dims.clone(),
                        b,
                    )
                    .unwrap();
                    (n.clone(), v)
                })
                .collect();
            let meta = std::collections::HashMap::from([
                (KEY_ARCHITECTURE.to_string(), LITE0_NAME.to_string()),
                ("precision".to_string(), "f32".to_string()),
            ]);
            let file = safetensors::serialize(views, Some(meta)).unwrap();
            let w = EfficientNetWeights::from_bytes(&file).unwrap();
            let burn_features = to_vec(net.forward(crate::context::render(&glimpses, &tasks, &d)));
            let burn_logits = to_vec(
                net.logits(crate::context::render(&glimpses, &tasks, &d))
                    .unwrap(),
            );
            let mut ws = vec![0f32; efficientnet_workspace_len(side)];
            let mut worst = 0f32;
            for (i, o) in hwc.chunks_exact(OBS_LEN).enumerate() {
                let mut core = vec![0f32; 1280];
                efficientnet_features(&w, o, 84, side, &mut ws, &mut core).unwrap();
                for (a, b) in core.iter().zip(&burn_features[i * 1280..(i + 1) * 1280]) {
                    worst = worst.max((a - b).abs());
                }
                let mut logits = vec![0f32; 1000];
                efficientnet_logits(&w, &core, &mut logits).unwrap();
                let best = |l: &[f32]| {
                    l.iter()
                        .enumerate()
                        .fold((0, f32::MIN), |b, (i, &v)| if v > b.1 { (i, v) } else { b })
                        .0
                };
                assert_eq!(best(&logits), best(&burn_logits[i * 1000..(i + 1) * 1000]));
            }
            assert!(worst < 1e-4, "side {side}: core and burn differ by {worst}");
            eprintln!("side {side}: largest |core - burn| = {worst:e}");
        }
    }

    /// A 4x4 map of ones, a 3x3 kernel of ones, stride 2: TF same pads (0, 1) per axis, so the
    /// first window sees rows and columns 0..3 (9 ones), the second columns 2..4 and the zero
    /// column 4 (6), the last 2x2 ones and zeros (4). Symmetric (1, 1) padding would give
    /// 4, 6, 6, 9.
    #[test]
    fn same_padding_at_stride_two_pads_after() {
        let d = Device::default();
        let c = conv(vec![1.0; 9], [1, 1, 3, 3], 2, 1);
        let y = c.forward(Tensor::<4>::ones([1, 1, 4, 4], &d));
        assert_eq!(y.dims(), [1, 1, 2, 2]);
        assert_eq!(to_vec(y), [9.0, 6.0, 6.0, 4.0]);
    }

    /// Depthwise: two channels, kernels of 1 and of 2 (centre tap only), stride 1: each channel
    /// scaled by its own kernel, no mixing.
    #[test]
    fn depthwise_keeps_channels_apart() {
        let d = Device::default();
        let mut k = vec![0.0; 18];
        k[4] = 1.0;
        k[13] = 2.0;
        let c = conv(k, [2, 1, 3, 3], 1, 2);
        let x = tensor(
            vec![1.0, 2.0, 3.0, 4.0, 10.0, 20.0, 30.0, 40.0],
            [1, 2, 2, 2],
            &d,
        );
        assert_eq!(
            to_vec(c.forward(x)),
            [1.0, 2.0, 3.0, 4.0, 20.0, 40.0, 60.0, 80.0]
        );
    }

    /// 2 -> 4 with the core's taps: `[a, b]` becomes `[a, 0.75 a + 0.25 b, 0.25 a + 0.75 b, b]`
    /// along each axis; a constant image stays constant.
    #[test]
    fn resize_uses_the_cores_bilinear_taps() {
        let d = Device::default();
        let x = tensor(vec![0.0, 4.0, 0.0, 4.0], [1, 1, 2, 2], &d);
        let y = to_vec(resize(x, 4));
        for row in y.chunks(4) {
            assert_eq!(row, [0.0, 1.0, 3.0, 4.0]);
        }
        let c = to_vec(resize(Tensor::<4>::ones([2, 3, 84, 84], &d), 224));
        assert!(c.iter().all(|&v| (v - 1.0).abs() < 1e-6));
    }
}
