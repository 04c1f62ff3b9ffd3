//! The observation encoder `f`: the conv encoder of `tiny`/`small`, or ResNet-18 for `paper`.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use cawm_core::model::{ConvLayer, EncoderArch};

use super::resnet::{ResNet18, ResNet18Config};

/// He initialization for layers followed by ReLU (gain sqrt 2 on fan-in, as CleanRL's
/// `layer_init` keeps activations at unit scale). burn's default (PyTorch's Kaiming-uniform
/// with a = sqrt 5) shrinks activations by about 3x per layer: the features `z` started near
/// 0.01 and the encoder then grew them past 10, saturating the LSTM (`localize_probe` example).
fn relu_init() -> burn::nn::Initializer {
    burn::nn::Initializer::KaimingNormal {
        gain: core::f64::consts::SQRT_2,
        fan_out_only: false,
    }
}

/// Configuration of a [`ConvEncoder`], built from the core's description.
#[derive(Config, Debug)]
pub struct ConvEncoderConfig {
    /// Convolutions as `[in_channels, out_channels, kernel, stride, padding]`, applied in order.
    pub layers: Vec<[usize; 5]>,
    /// Input side in pixels (square input).
    #[config(default = 84)]
    pub input_size: usize,
    /// Output size of the final linear layer.
    pub feature_dim: usize,
}

/// Conv + ReLU layers, flatten (`[channels, height, width]` order), linear, ReLU, layer norm.
#[derive(Module, Debug)]
pub struct ConvEncoder {
    /// The convolutions (`encoder.conv{i}` in weight files).
    pub conv: Vec<Conv2d>,
    /// The projection to the feature size (`encoder.fc`).
    pub fc: Linear,
    /// Layer norm of the features (`encoder.norm`, epsilon `cawm_core::model::LAYER_NORM_EPS`).
    pub norm: burn::nn::LayerNorm,
}

impl ConvEncoderConfig {
    /// The configuration for a conv stack of the core's architecture description.
    pub fn from_layers(layers: &[ConvLayer], input_size: usize, feature_dim: usize) -> Self {
        let layers = layers
            .iter()
            .map(|l| [l.in_channels, l.out_channels, l.kernel, l.stride, l.padding])
            .collect();
        ConvEncoderConfig::new(layers, feature_dim).with_input_size(input_size)
    }

    /// Size of the flattened conv output.
    pub fn flat_dim(&self) -> usize {
        let mut side = self.input_size;
        let mut channels = 0;
        for &[_, out, kernel, stride, padding] in &self.layers {
            side = (side + 2 * padding - kernel) / stride + 1;
            channels = out;
        }
        channels * side * side
    }

    /// A new encoder with burn's default (Kaiming-uniform) initialization.
    pub fn init(&self, device: &Device) -> ConvEncoder {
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
        let fc = LinearConfig::new(self.flat_dim(), self.feature_dim)
            .with_initializer(relu_init())
            .init(device);
        let norm = burn::nn::LayerNormConfig::new(self.feature_dim)
            .with_epsilon(cawm_core::model::LAYER_NORM_EPS as f64)
            .init(device);
        ConvEncoder { conv, fc, norm }
    }
}

impl ConvEncoder {
    /// Encodes a batch of observations.
    ///
    /// # Shapes
    ///
    /// - `obs`: `[batch, channels, height, width]`
    /// - output: `[batch, feature_dim]`
    pub fn forward(&self, obs: Tensor<4>) -> Tensor<2> {
        let x = super::space_to_depth::conv_relu_stack(&self.conv, obs);
        let x: Tensor<2> = x.flatten(1, 3); // [batch, channels * height * width]
        self.norm.forward(relu(self.fc.forward(x)))
    }
}

/// Configuration of an [`Encoder`]: one of the core's encoder kinds.
#[derive(Config, Debug)]
pub enum EncoderConfig {
    /// The plain conv encoder.
    Conv(ConvEncoderConfig),
    /// ResNet-18 with global average pooling.
    ResNet18(ResNet18Config),
}

impl EncoderConfig {
    /// The encoder of the core's architecture description, for square inputs of `input_size`.
    pub fn from_arch(arch: &EncoderArch, input_size: usize) -> Self {
        match arch {
            EncoderArch::Conv { convs, feature_dim } => EncoderConfig::Conv(
                ConvEncoderConfig::from_layers(convs.layers(), input_size, *feature_dim),
            ),
            EncoderArch::ResNet18(resnet) => {
                EncoderConfig::ResNet18(ResNet18Config::from_arch(resnet))
            }
        }
    }

    /// Size of the encoder's output.
    pub fn feature_dim(&self) -> usize {
        match self {
            EncoderConfig::Conv(c) => c.feature_dim,
            EncoderConfig::ResNet18(c) => c.feature_dim(),
        }
    }

    /// A new encoder.
    pub fn init(&self, device: &Device) -> Encoder {
        match self {
            EncoderConfig::Conv(c) => Encoder::Conv(c.init(device)),
            EncoderConfig::ResNet18(c) => Encoder::ResNet18(c.init(device)),
        }
    }
}

/// The observation encoder `f` of any preset.
// One encoder per network: the size difference of the variants costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum Encoder {
    /// The plain conv encoder (`tiny`, `small`).
    Conv(ConvEncoder),
    /// ResNet-18 (`paper`).
    ResNet18(ResNet18),
}

impl Encoder {
    /// Encodes a batch of observations.
    ///
    /// # Shapes
    ///
    /// - `obs`: `[batch, channels, height, width]`
    /// - output: `[batch, feature_dim]`
    pub fn forward(&self, obs: Tensor<4>) -> Tensor<2> {
        match self {
            Encoder::Conv(e) => e.forward(obs),
            Encoder::ResNet18(e) => e.forward(obs),
        }
    }
}
