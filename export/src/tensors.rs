//! The burn agent's parameters as named f32 tensors in the core's layout.
//!
//! Names, order and shapes come from [`ModelArch::for_each_tensor`]; this module only knows
//! where each one lives in the burn modules and how burn's layout differs from the file's:
//!
//! | file tensor | burn parameter | change |
//! |-------------|----------------|--------|
//! | `*.w` of a linear layer `[out, in]` | `Linear::weight` `[in, out]` | transposed |
//! | `policy.actor.w` `[81, h]`, `.b` | full, column and row terms of `PolicyHeads` | summed into one matrix by `PolicyHeads::dense_actor` |
//! | `wm.lstm.w_ih` `[4h, in]`, `w_hh` `[4h, h]` | `FusedLstm::w_ih` `[in, 4h]`, `w_hh` `[h, 4h]` | transposed (gate blocks i, f, g, o kept) |
//! | `encoder.conv{i}.w` `[out, in, k, k]` | `Conv2d::weight` | none |
//! | `encoder.norm.w`, `.b` | `LayerNorm::gamma`, `beta` | none |
//! | `wm.action_embed.w` `[82, e]` | `ActionEmbedding::weight` | none |
//! | ResNet `encoder.stem`, `encoder.layer{l}.{j}.{conv1,conv2,down}` | `ConvBn` | BatchNorm folded ([`crate::fold`]) |
//! | `context.encoder.conv{i}` (`cawm`) | `PooledConvEncoder::conv[i]` of the network that gives `c_task` (teacher or student) | none (no BatchNorm) |
//! | `context.encoder.stem`, `.layer{l}.{j}.*` (`cawm`, `paper`) | its ResNet-18's `ConvBn` | BatchNorm folded, as the encoder's |
//! | `context.encoder.{stem, blocks.{i}.{expand,depthwise,project}, head}` (`cawm`, `context_encoder = "efficientnet-lite0"`) | the frozen `EfficientNet`'s `SameConv` | none (BatchNorm folded at load) |
//! | `context.encoder.adapter` | `PretrainedEncoder::adapter` | transposed |
//! | `context.oracle.w` `[256, d]` (`oracle`) | `OracleEmbedding::table` | none |
//!
//! A missing bias is written as zeros (the file always has one).

use burn::module::Param;
use burn::nn::conv::Conv2d;
use burn::nn::{Embedding, LayerNorm, Linear};
use burn::tensor::Tensor;
use cawm_core::model::{ModelArch, TensorSpec};
use cawm_trainer::context::InferenceContext;
use cawm_trainer::nn::context::{ContextEncoder, PretrainedEncoder};
use cawm_trainer::nn::efficientnet::SameConv;
use cawm_trainer::nn::{ActionEmbedding, Agent, ConvBn, Encoder, FusedLstm, PolicyHeads, ResNet18};
use cawm_trainer::rollout::to_vec;

use crate::ExportError;
use crate::fold::{BatchNormStats, fold_batch_norm};

/// One tensor of a weight file before conversion to a precision: row-major f32 values.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedTensor {
    /// The file name (`wm.lstm.w_ih`).
    pub name: String,
    /// The shape in the file's layout.
    pub shape: Vec<usize>,
    /// Row-major values, `shape.iter().product()` of them.
    pub values: Vec<f32>,
}

/// Every tensor of `arch`'s weight file, in file order, taken from `agent`, for a variant
/// without context tensors (`byol`, `noise`; see [`agent_tensors_with_context`]). Errors name
/// the tensor: a parameter the agent lacks, a shape other than the architecture's (a
/// checkpoint of another preset), a non-finite value.
pub fn agent_tensors(agent: &Agent, arch: &ModelArch) -> Result<Vec<NamedTensor>, ExportError> {
    agent_tensors_with_context(agent, &InferenceContext::None, arch)
}

/// [`agent_tensors`] with the `context.*` tensors taken from the run's context source
/// `context` (`Trained::context`).
pub fn agent_tensors_with_context(
    agent: &Agent,
    context: &InferenceContext,
    arch: &ModelArch,
) -> Result<Vec<NamedTensor>, ExportError> {
    let mut specs: Vec<TensorSpec> = Vec::new();
    arch.for_each_tensor(|s| specs.push(*s));
    specs
        .iter()
        .map(|spec| {
            let name = spec.name.as_str();
            let err = |reason: String| ExportError::Tensor {
                name: name.to_string(),
                reason,
            };
            let (shape, values) = lookup(agent, context, name).ok_or_else(|| {
                err(format!(
                    "the {} agent has no such parameter (a checkpoint of another architecture?)",
                    arch.preset
                ))
            })?;
            if shape != spec.shape() {
                return Err(err(format!(
                    "shape {shape:?} in the checkpoint, the {} / {} architecture has {:?}",
                    arch.preset,
                    arch.variant,
                    spec.shape()
                )));
            }
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(err(format!("value {i} is {} (a diverged run?)", values[i])));
            }
            Ok(NamedTensor {
                name: name.to_string(),
                shape,
                values,
            })
        })
        .collect()
}

/// Where a file tensor's layer lives in the burn agent.
enum Layer<'a> {
    Linear(&'a Linear),
    Conv(&'a Conv2d),
    ConvBn(&'a ConvBn),
    Lstm(&'a FusedLstm),
    Actor(&'a PolicyHeads),
    Embed(&'a ActionEmbedding),
    Norm(&'a LayerNorm),
    Table(&'a Embedding),
    /// A convolution whose BatchNorm was folded at load (the frozen EfficientNet's).
    Folded(&'a SameConv),
}

/// The tensor `name` (`layer.param`) of `agent`, in the file's layout.
fn lookup(agent: &Agent, context: &InferenceContext, name: &str) -> Option<(Vec<usize>, Vec<f32>)> {
    let (path, param) = name.rsplit_once('.')?;
    let layer = match path.strip_prefix("context.") {
        Some(path) => context_layer(context, path)?,
        None => layer(agent, path)?,
    };
    match (layer, param) {
        (Layer::Linear(l), "w") => Some(transposed(l.weight.val())),
        (Layer::Linear(l), "b") => Some(bias(&l.bias, l.weight.val().dims()[1])),
        (Layer::Conv(c), "w") => Some(plain(c.weight.val())),
        (Layer::Conv(c), "b") => Some(bias(&c.bias, c.weight.val().dims()[0])),
        (Layer::ConvBn(c), "w" | "b") => {
            let weight = c.conv.weight.val();
            let dims = weight.dims();
            let conv_bias = c.conv.bias.as_ref().map(|b| to_vec(b.val()));
            let bn = &c.bn;
            let stats = BatchNormStats {
                gamma: to_vec(bn.gamma.val()),
                beta: to_vec(bn.beta.val()),
                mean: to_vec(bn.running_mean.value()),
                var: to_vec(bn.running_var.value()),
                epsilon: bn.epsilon,
            };
            let (w, b) = fold_batch_norm(&to_vec(weight), conv_bias.as_deref(), &stats);
            Some(if param == "w" {
                (dims.to_vec(), w)
            } else {
                (vec![dims[0]], b)
            })
        }
        (Layer::Lstm(l), "w_ih") => Some(transposed(l.w_ih.val())),
        (Layer::Lstm(l), "w_hh") => Some(transposed(l.w_hh.val())),
        (Layer::Lstm(l), "b") => Some(plain(l.b.val())),
        (Layer::Actor(h), "w" | "b") => {
            let (w, b) = h.dense_actor();
            let n = b.len();
            Some(if param == "w" {
                (vec![n, w.len() / n.max(1)], w)
            } else {
                (vec![n], b)
            })
        }
        (Layer::Embed(e), "w") => Some(plain(e.weight.val())),
        (Layer::Norm(n), "w") => Some(plain(n.gamma.val())),
        (Layer::Norm(n), "b") => Some(bias(&n.beta, n.gamma.val().dims()[0])),
        (Layer::Table(t), "w") => Some(plain(t.weight.val())),
        (Layer::Folded(c), "w") => Some(plain(c.weight.val())),
        (Layer::Folded(c), "b") => Some(plain(c.bias.val())),
        _ => None,
    }
}

fn layer<'a>(agent: &'a Agent, path: &str) -> Option<Layer<'a>> {
    let heads = &agent.heads;
    let predictor = &agent.open_loop.predictor;
    Some(match path {
        "wm.action_embed" => Layer::Embed(&agent.action_embed),
        "wm.lstm" => Layer::Lstm(&agent.lstm),
        "wm.open_loop" => Layer::Lstm(&agent.open_loop.lstm),
        "wm.predictor.fc0" => Layer::Linear(&predictor.fc0),
        "wm.predictor.fc1" => Layer::Linear(&predictor.fc1),
        "policy.actor" => Layer::Actor(heads),
        "policy.critic" => Layer::Linear(&heads.critic),
        _ => return encoder_layer(&agent.encoder, path.strip_prefix("encoder.")?),
    })
}

/// `conv{i}`, `fc`, `norm` of the conv encoder; `stem`, `layer{l}.{j}.{conv1,conv2,down}` of
/// ResNet-18 (`l` from 1).
fn encoder_layer<'a>(encoder: &'a Encoder, path: &str) -> Option<Layer<'a>> {
    match encoder {
        Encoder::Conv(e) => match path {
            "fc" => Some(Layer::Linear(&e.fc)),
            "norm" => Some(Layer::Norm(&e.norm)),
            _ => {
                let i: usize = path.strip_prefix("conv")?.parse().ok()?;
                e.conv.get(i).map(Layer::Conv)
            }
        },
        Encoder::ResNet18(r) => resnet_layer(r, path),
    }
}

/// `encoder.conv{i}` of the pooled context encoder or the ResNet-18 layers (`cawm`), `oracle.`
/// of the oracle's table: `path` after `context.`.
fn context_layer<'a>(context: &'a InferenceContext, path: &str) -> Option<Layer<'a>> {
    match context {
        InferenceContext::Dino { student, teacher } => {
            // The network whose pooled feature is c_task in the run's rollouts.
            let net = student.as_ref().unwrap_or(teacher);
            let path = path.strip_prefix("encoder.")?;
            match &net.encoder {
                ContextEncoder::PooledConv(e) => {
                    let i: usize = path.strip_prefix("conv")?.parse().ok()?;
                    e.conv.get(i).map(Layer::Conv)
                }
                ContextEncoder::ResNet18(r) => resnet_layer(r, path),
                ContextEncoder::EfficientNet(e) => pretrained_layer(e, path),
            }
        }
        InferenceContext::Oracle(embed) => (path == "oracle").then_some(Layer::Table(&embed.table)),
        InferenceContext::None | InferenceContext::Noise(_) => None,
    }
}

/// `stem`, `blocks.{i}.{expand,depthwise,project}`, `head` of the frozen EfficientNet, and its
/// `adapter`.
fn pretrained_layer<'a>(e: &'a PretrainedEncoder, path: &str) -> Option<Layer<'a>> {
    let net = &e.backbone;
    match path {
        "adapter" => return Some(Layer::Linear(&e.adapter)),
        "stem" => return Some(Layer::Folded(&net.stem)),
        "head" => return Some(Layer::Folded(&net.head)),
        _ => {}
    }
    let mut parts = path.strip_prefix("blocks.")?.split('.');
    let b = net.blocks.get(parts.next()?.parse::<usize>().ok()?)?;
    let conv = match parts.next()? {
        "expand" => b.expand.as_ref()?,
        "depthwise" => &b.depthwise,
        "project" => &b.project,
        _ => return None,
    };
    parts.next().is_none().then_some(Layer::Folded(conv))
}

/// `stem`, `layer{l}.{j}.{conv1,conv2,down}` of a ResNet-18 (`l` from 1).
fn resnet_layer<'a>(r: &'a ResNet18, path: &str) -> Option<Layer<'a>> {
    if path == "stem" {
        return Some(Layer::ConvBn(&r.stem));
    }
    let mut parts = path.split('.');
    let stage: usize = parts.next()?.strip_prefix("layer")?.parse().ok()?;
    let block: usize = parts.next()?.parse().ok()?;
    let b = r.layers.get(stage.checked_sub(1)?)?.get(block)?;
    let conv = match parts.next()? {
        "conv1" => &b.conv1,
        "conv2" => &b.conv2,
        "down" => b.down.as_ref()?,
        _ => return None,
    };
    parts.next().is_none().then_some(Layer::ConvBn(conv))
}

fn plain<const D: usize>(t: Tensor<D>) -> (Vec<usize>, Vec<f32>) {
    (t.dims().to_vec(), to_vec(t))
}

/// A burn `[in, out]` matrix as the file's `[out, in]`.
fn transposed(t: Tensor<2>) -> (Vec<usize>, Vec<f32>) {
    plain(t.transpose())
}

fn bias(b: &Option<Param<Tensor<1>>>, len: usize) -> (Vec<usize>, Vec<f32>) {
    match b {
        Some(b) => plain(b.val()),
        None => (vec![len], vec![0.0; len]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Device, Distribution};
    use cawm_core::model::{Preset, Variant};
    use cawm_trainer::nn::init_agent;

    fn named<'a>(ts: &'a [NamedTensor], name: &str) -> &'a NamedTensor {
        ts.iter().find(|t| t.name == name).unwrap()
    }

    #[test]
    fn every_tensor_comes_out_in_file_order_with_the_core_shapes() {
        let device = Device::flex();
        let arch = ModelArch::new(Preset::Tiny, Variant::Byol);
        let agent = cawm_trainer::nn::init::module(|| init_agent(&arch, &device));
        let ts = agent_tensors(&agent, &arch).unwrap();
        let mut i = 0;
        arch.for_each_tensor(|s| {
            assert_eq!(ts[i].name, s.name.as_str());
            assert_eq!(ts[i].shape, s.shape());
            assert_eq!(ts[i].values.len(), s.num_elements());
            i += 1;
        });
        assert_eq!(i, ts.len());
    }

    #[test]
    fn linear_and_lstm_weights_are_transposed_to_out_by_in() {
        let device = Device::flex();
        let arch = ModelArch::new(Preset::Tiny, Variant::Byol);
        let agent = cawm_trainer::nn::init::module(|| init_agent(&arch, &device));
        let ts = agent_tensors(&agent, &arch).unwrap();
        // burn's projection is [1296, 32]: file entry (o, i) is burn's (i, o).
        let Encoder::Conv(enc) = &agent.encoder else {
            panic!("tiny has the conv encoder")
        };
        let burn_w = to_vec(enc.fc.weight.val());
        let file_w = &named(&ts, "encoder.fc.w").values;
        let (out, flat) = (arch.feature_dim(), 1296);
        for (o, i) in [(0, 0), (5, 3), (out - 1, flat - 1)] {
            assert_eq!(file_w[o * flat + i], burn_w[i * out + o]);
        }
        // The actor is the dense fold of its three terms.
        assert_eq!(
            named(&ts, "policy.actor.w").values,
            agent.heads.dense_actor().0
        );
        let hidden = arch.lstm.hidden;
        // LSTM: file row g (a gate unit) and column k (an input) is burn's (k, g).
        let burn_ih = to_vec(agent.lstm.w_ih.val());
        let file_ih = &named(&ts, "wm.lstm.w_ih").values;
        let (input, gates) = (arch.lstm.input_dim, arch.lstm.gates());
        for (g, k) in [(0, 0), (gates - 1, 2), (hidden + 1, input - 1)] {
            assert_eq!(file_ih[g * input + k], burn_ih[k * gates + g]);
        }
    }

    #[test]
    fn a_checkpoint_of_another_preset_is_refused_naming_the_tensor() {
        let device = Device::flex();
        let tiny = ModelArch::new(Preset::Tiny, Variant::Byol);
        let small = ModelArch::new(Preset::Small, Variant::Byol);
        let agent = cawm_trainer::nn::init::module(|| init_agent(&tiny, &device));
        let err = agent_tensors(&agent, &small).unwrap_err().to_string();
        assert!(err.contains("encoder.conv0.w"), "{err}");
        assert!(err.contains("small"), "{err}");
    }

    #[test]
    fn non_finite_weights_are_refused_naming_the_tensor() {
        let device = Device::flex();
        let arch = ModelArch::new(Preset::Tiny, Variant::Byol);
        let mut agent = cawm_trainer::nn::init::module(|| init_agent(&arch, &device));
        let b = cawm_trainer::nn::init::drawing(|| {
            Tensor::<1>::random([81], Distribution::Default, &device)
        })
        .div_scalar(0.0);
        agent.heads.actor.bias = Some(Param::from_tensor(b));
        let err = agent_tensors(&agent, &arch).unwrap_err().to_string();
        assert!(err.contains("policy.actor.b"), "{err}");
    }

    #[test]
    fn resnet_tensors_are_folded_with_the_core_shapes() {
        let device = Device::flex();
        let arch = ModelArch::new(Preset::Paper, Variant::Byol);
        let agent = cawm_trainer::nn::init::module(|| init_agent(&arch, &device));
        let ts = agent_tensors(&agent, &arch).unwrap();
        assert_eq!(named(&ts, "encoder.stem.w").shape, [64, 3, 7, 7]);
        assert_eq!(named(&ts, "encoder.layer2.0.down.b").shape, [128]);
        // Fresh BatchNorm (gamma 1, beta 0, mean 0, var 1): the fold only scales by
        // 1 / sqrt(1 + eps).
        let Encoder::ResNet18(r) = &agent.encoder else {
            panic!("paper is ResNet-18")
        };
        let raw = to_vec(r.stem.conv.weight.val());
        let folded = &named(&ts, "encoder.stem.w").values;
        let s = 1.0 / (1.0f64 + 1e-5).sqrt();
        assert!((folded[7] as f64 - raw[7] as f64 * s).abs() < 1e-7);
    }
}
