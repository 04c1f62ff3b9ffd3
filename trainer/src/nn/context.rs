//! The context module of the `cawm` variant (DINO, Caron et al. 2021), built from the core's
//! `cawm_core::model::ContextArch`, and the oracle variant's task embedding.
//!
//! ```text
//! o_0 [B, 3, 84, 84] -> ContextEncoder -> pooled p [B, D] --(context_of)--> c_task [B, D]
//!                                      -> Projector (Linear, BatchNorm, ReLU, Linear) [B, P]
//!                                      -> PrototypeHead (cosine to K unit rows)    [B, K]
//! ```
//!
//! The student ([`DinoNet`]) is trained by the DINO loss (`crate::dino`); the teacher is an EMA
//! copy built from a freshly initialized `DinoNet` with `crate::nn::ema_copy` (BatchNorm running
//! statistics are shared between clones, so never a clone), with gradients disabled.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Embedding, EmbeddingConfig, Linear, LinearConfig};
use burn::nn::{Initializer, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor};
use cawm_core::model::{ContextArch, ContextEncoderArch, LAYER_NORM_EPS};

use super::efficientnet::EfficientNet;
use super::resnet::{ResNet18, ResNet18Config};

fn relu_init() -> Initializer {
    Initializer::KaimingNormal {
        gain: core::f64::consts::SQRT_2,
        fan_out_only: false,
    }
}

/// Configuration of a [`PooledConvEncoder`].
#[derive(Config, Debug)]
pub struct PooledConvEncoderConfig {
    /// Convolutions as `[in_channels, out_channels, kernel, stride, padding]`, applied in order.
    pub layers: Vec<[usize; 5]>,
}

/// Conv + ReLU layers, then the mean over all spatial positions (`context.encoder.conv{i}`).
#[derive(Module, Debug)]
pub struct PooledConvEncoder {
    /// The convolutions.
    pub conv: Vec<Conv2d>,
}

impl PooledConvEncoderConfig {
    /// A new encoder (He initialization, as the observation encoder).
    pub fn init(&self, device: &Device) -> PooledConvEncoder {
        let conv = self
            .layers
            .iter()
            .map(|&[inp, out, kernel, stride, padding]| {
                Conv2dConfig::new([inp, out], [kernel, kernel])
                    .with_stride([stride, stride])
                    .with_padding(PaddingConfig2d::Explicit(
                        padding, padding, padding, padding,
                    ))
                    .with_initializer(relu_init())
                    .init(device)
            })
            .collect();
        PooledConvEncoder { conv }
    }
}

impl PooledConvEncoder {
    /// # Shapes
    ///
    /// - `obs`: `[batch, channels, height, width]`
    /// - output: `[batch, out_channels]`
    pub fn forward(&self, obs: Tensor<4>) -> Tensor<2> {
        let x = super::space_to_depth::conv_relu_stack(&self.conv, obs);
        let [b, c, h, w] = x.dims();
        x.reshape([b, c, h * w]).mean_dim(2).reshape([b, c]) // [batch, channels]
    }
}

/// The context encoder of any preset.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum ContextEncoder {
    /// Pooled conv encoder (`tiny`, `small`).
    PooledConv(PooledConvEncoder),
    /// ResNet-18 (`paper`).
    ResNet18(ResNet18),
    /// Frozen ImageNet-pretrained EfficientNet-Lite0 and a trainable adapter
    /// (`context_encoder = "efficientnet-lite0"`).
    EfficientNet(PretrainedEncoder),
}

/// The frozen EfficientNet-Lite0 backbone (no gradient: BatchNorm folded, `.no_grad()`) and the
/// linear adapter `1280 -> context_dim` that DINO trains (`context.encoder.adapter`). The
/// backbone starts as zeros and takes the converted checkpoint's weights in
/// [`ContextEncoder::load_pretrained`] (the run's `context_weights`), or a checkpoint's record.
#[derive(Module, Debug)]
pub struct PretrainedEncoder {
    /// The backbone (`context.encoder.{stem, blocks, head}`).
    pub backbone: EfficientNet,
    /// The adapter (`context.encoder.adapter`).
    pub adapter: Linear,
}

impl PretrainedEncoder {
    /// The adapter on backbone features (a DINO step's cached ones).
    ///
    /// # Shapes
    ///
    /// - `features`: `[batch, 1280]`
    /// - output: `[batch, context_dim]`
    pub fn adapt(&self, features: Tensor<2>) -> Tensor<2> {
        self.adapter.forward(features)
    }
}

impl ContextEncoder {
    /// A new context encoder for the core's description.
    pub fn init(arch: &ContextEncoderArch, device: &Device) -> ContextEncoder {
        match arch {
            ContextEncoderArch::PooledConv { convs } => {
                let layers = convs
                    .layers()
                    .iter()
                    .map(|l| [l.in_channels, l.out_channels, l.kernel, l.stride, l.padding])
                    .collect();
                ContextEncoder::PooledConv(PooledConvEncoderConfig::new(layers).init(device))
            }
            ContextEncoderArch::ResNet18(r) => {
                ContextEncoder::ResNet18(ResNet18Config::from_arch(r).init(device))
            }
            ContextEncoderArch::EfficientNet { net, side, dim } => {
                let mut zeros = |_: &str, dims: &[usize]| -> Result<Vec<f32>, String> {
                    // All zero: the fold gives zero weights (gamma 0), finite.
                    Ok(vec![0.0; dims.iter().product()])
                };
                let backbone = EfficientNet::from_source(net, *side, false, &mut zeros, device)
                    .expect("a zero source fits its own description");
                ContextEncoder::EfficientNet(PretrainedEncoder {
                    backbone,
                    adapter: LinearConfig::new(net.feature_dim(), *dim).init(device),
                })
            }
        }
    }

    /// Load the ImageNet-pretrained backbone of an EfficientNet encoder from the converted
    /// checkpoint at `path` (the adapter keeps its values); an error for the other encoders.
    pub fn load_pretrained(self, path: &std::path::Path) -> Result<ContextEncoder, String> {
        match self {
            ContextEncoder::EfficientNet(e) => {
                let device = e.adapter.weight.val().device();
                let side = e.backbone.side;
                let backbone = EfficientNet::load(path, side, false, &device)?;
                Ok(ContextEncoder::EfficientNet(PretrainedEncoder {
                    backbone,
                    adapter: e.adapter,
                }))
            }
            _ => Err(format!(
                "{}: only an EfficientNet context_encoder loads a pretrained backbone",
                path.display()
            )),
        }
    }

    /// The frozen part again frozen (a record loaded into a module keeps its values, and this
    /// makes sure no gradient reaches them whatever the record said).
    pub fn freeze_pretrained(self) -> ContextEncoder {
        match self {
            ContextEncoder::EfficientNet(e) => ContextEncoder::EfficientNet(PretrainedEncoder {
                backbone: e.backbone.no_grad(),
                adapter: e.adapter,
            }),
            other => other,
        }
    }

    /// The same encoder with the frozen backbone of `from` (the teacher's after an EMA step:
    /// `m x + (1 - m) x` is not `x` in floating point, and a frozen backbone must stay bit for
    /// bit the checkpoint's). The others as they are.
    pub fn with_backbone_of(self, from: &ContextEncoder) -> ContextEncoder {
        match (self, from) {
            (ContextEncoder::EfficientNet(e), ContextEncoder::EfficientNet(f)) => {
                ContextEncoder::EfficientNet(PretrainedEncoder {
                    backbone: f.backbone.clone().no_grad(),
                    adapter: e.adapter,
                })
            }
            (other, _) => other,
        }
    }

    /// The frozen backbone of an EfficientNet encoder (`None` for the others).
    pub fn pretrained(&self) -> Option<&PretrainedEncoder> {
        match self {
            ContextEncoder::EfficientNet(e) => Some(e),
            _ => None,
        }
    }

    /// The pooled feature.
    ///
    /// # Shapes
    ///
    /// - `obs`: `[batch, 3, 84, 84]`
    /// - output: `[batch, context_dim]`
    pub fn forward(&self, obs: Tensor<4>) -> Tensor<2> {
        match self {
            ContextEncoder::PooledConv(e) => e.forward(obs),
            ContextEncoder::ResNet18(e) => e.forward(obs),
            ContextEncoder::EfficientNet(e) => e.adapt(e.backbone.forward(obs)),
        }
    }
}

/// The DINO projector: `Linear -> BatchNorm -> ReLU -> Linear`.
#[derive(Module, Debug)]
pub struct Projector {
    /// First layer, `context_dim -> projector_hidden`.
    pub fc0: Linear,
    /// BatchNorm of the hidden layer (batch statistics when training, running ones otherwise).
    pub bn0: BatchNorm,
    /// Output layer, `projector_hidden -> projector_out`.
    pub fc1: Linear,
}

impl Projector {
    /// # Shapes
    ///
    /// - `x`: `[batch, context_dim]`
    /// - output: `[batch, projector_out]`
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let h = relu(self.bn0.forward(self.fc0.forward(x))); // [batch, hidden]
        self.fc1.forward(h)
    }
}

/// Prototype head: cosine similarity of the L2-normalized input to `K` L2-normalized prototype
/// rows (DINO's weight-normalized last layer with its norm fixed to 1), no bias.
#[derive(Module, Debug)]
pub struct PrototypeHead {
    /// Prototypes, `[projector_out, K]` (one column per prototype).
    pub weight: Param<Tensor<2>>,
}

impl PrototypeHead {
    /// A head of `k` prototypes over `dim` inputs (standard normal directions).
    pub fn init(dim: usize, k: usize, device: &Device) -> PrototypeHead {
        PrototypeHead {
            weight: Initializer::Normal {
                mean: 0.0,
                std: 1.0,
            }
            .init([dim, k], device),
        }
    }

    /// Cosine logits in `[-1, 1]` (the DINO loss divides them by its temperatures).
    ///
    /// # Shapes
    ///
    /// - `x`: `[batch, dim]`
    /// - output: `[batch, K]`
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let x = l2_normalize(x, 1);
        let w = l2_normalize(self.weight.val(), 0);
        x.matmul(w)
    }
}

/// `x / max(||x||, 1e-6)` along `dim`.
pub fn l2_normalize<const D: usize>(x: Tensor<D>, dim: usize) -> Tensor<D> {
    let norm = x.clone().square().sum_dim(dim).sqrt().clamp_min(1e-6);
    x / norm
}

/// Configuration of a [`DinoNet`].
#[derive(Config, Debug)]
pub struct DinoNetConfig {
    /// Number of prototypes `K`.
    #[config(default = 64)]
    pub num_prototypes: usize,
}

/// Student (or teacher) network of the context module: encoder, projector, prototypes.
#[derive(Module, Debug)]
pub struct DinoNet {
    /// The context encoder (`context.encoder.*` in weight files).
    pub encoder: ContextEncoder,
    /// Training only.
    pub projector: Projector,
    /// Training only.
    pub prototypes: PrototypeHead,
}

impl DinoNetConfig {
    /// A new network for the core's context description.
    pub fn init(&self, arch: &ContextArch, device: &Device) -> DinoNet {
        let d = arch.context_dim();
        DinoNet {
            encoder: ContextEncoder::init(&arch.encoder, device),
            projector: Projector {
                fc0: LinearConfig::new(d, arch.projector_hidden)
                    .with_initializer(relu_init())
                    .init(device),
                bn0: BatchNormConfig::new(arch.projector_hidden).init(device),
                fc1: LinearConfig::new(arch.projector_hidden, arch.projector_out).init(device),
            },
            prototypes: PrototypeHead::init(arch.projector_out, self.num_prototypes, device),
        }
    }
}

impl DinoNet {
    /// Pooled features and prototype logits.
    ///
    /// # Shapes
    ///
    /// - `obs`: `[batch, 3, 84, 84]`
    /// - output: pooled `[batch, context_dim]`, logits `[batch, K]`
    pub fn forward(&self, obs: Tensor<4>) -> (Tensor<2>, Tensor<2>) {
        self.heads(self.encoder.forward(obs))
    }

    /// The pooled feature with its prototype logits (from a pooled feature computed elsewhere,
    /// e.g. the adapter on cached backbone features).
    ///
    /// # Shapes
    ///
    /// - `pooled`: `[batch, context_dim]`
    /// - output: pooled `[batch, context_dim]`, logits `[batch, K]`
    pub fn heads(&self, pooled: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let logits = self
            .prototypes
            .forward(self.projector.forward(pooled.clone()));
        (pooled, logits)
    }
}

/// `c_task` from the pooled feature: a layer norm without scale or shift (the core's docs).
///
/// # Shapes
///
/// - `pooled`: `[batch, context_dim]`
/// - output: `[batch, context_dim]`
pub fn context_of(pooled: Tensor<2>) -> Tensor<2> {
    let (var, mean) = pooled.clone().var_mean_bias(1);
    (pooled - mean) / (var + LAYER_NORM_EPS as f64).sqrt()
}

/// The oracle's learned embedding of the true task id (standard normal initialization, the
/// unit scale of `c_task`).
#[derive(Module, Debug)]
pub struct OracleEmbedding {
    /// `[num_tasks, context_dim]`.
    pub table: Embedding,
}

impl OracleEmbedding {
    /// A table of `num_tasks` rows of `dim`.
    pub fn init(num_tasks: usize, dim: usize, device: &Device) -> OracleEmbedding {
        OracleEmbedding {
            table: EmbeddingConfig::new(num_tasks, dim).init(device),
        }
    }

    /// # Shapes
    ///
    /// - `tasks`: `[batch]`
    /// - output: `[batch, dim]`
    pub fn forward(&self, tasks: Tensor<1, Int>) -> Tensor<2> {
        let [b] = tasks.dims();
        let e = self.table.forward(tasks.reshape([b, 1])); // [batch, 1, dim]
        let [_, _, d] = e.dims();
        e.reshape([b, d])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, TensorData};
    use cawm_core::model::Preset;

    #[test]
    fn tiny_and_small_nets_have_the_documented_shapes() {
        let device = Device::flex();
        for preset in [Preset::Tiny, Preset::Small] {
            let arch = ContextArch::new(preset);
            let net = crate::nn::init::module(|| {
                DinoNetConfig::new()
                    .with_num_prototypes(10)
                    .init(&arch, &device)
            });
            let x = crate::nn::init::drawing(|| {
                Tensor::<4>::random([3, 3, 84, 84], Distribution::Uniform(0.0, 1.0), &device)
            });
            let (p, l) = net.forward(x);
            assert_eq!(p.dims(), [3, arch.context_dim()]);
            assert_eq!(l.dims(), [3, 10]);
            let l = crate::rollout::to_vec(l);
            assert!(l.iter().all(|v| v.abs() <= 1.0 + 1e-5), "cosine logits");
        }
    }

    #[test]
    fn the_paper_net_pools_resnet18_to_512_and_projects_512_1024_1024() {
        let device = Device::flex();
        let arch = ContextArch::new(Preset::Paper);
        let net = crate::nn::init::module(|| DinoNetConfig::new().init(&arch, &device));
        assert_eq!(net.projector.fc0.weight.val().dims(), [512, 1024]);
        assert_eq!(net.projector.fc1.weight.val().dims(), [1024, 1024]);
        let x = crate::nn::init::drawing(|| {
            Tensor::<4>::random([2, 3, 84, 84], Distribution::Uniform(0.0, 1.0), &device)
        });
        let (p, l) = net.forward(x);
        assert_eq!((p.dims(), l.dims()), ([2, 512], [2, 64]));
    }

    #[test]
    fn context_of_is_a_parameter_free_layer_norm() {
        let device = Device::flex();
        let x = Tensor::<2>::from_data(
            TensorData::new(vec![1.0f32, 2.0, 3.0, 4.0], [1, 4]),
            &device,
        );
        let c = crate::rollout::to_vec(context_of(x));
        // mean 2.5, biased variance 1.25: (x - 2.5) / sqrt(1.25 + 1e-5).
        let s = (1.25f32 + 1e-5).sqrt();
        for (a, b) in c.iter().zip([-1.5 / s, -0.5 / s, 0.5 / s, 1.5 / s]) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }
}
