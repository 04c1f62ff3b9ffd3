//! ResNet-18 for the `paper` preset (the layout of `cawm_core::model::arch`).

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{AdaptiveAvgPool2d, AdaptiveAvgPool2dConfig, MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use cawm_core::model::ResNetArch;

/// Configuration of a [`ResNet18`].
#[derive(Config, Debug)]
pub struct ResNet18Config {
    /// Input channels.
    #[config(default = 3)]
    pub in_channels: usize,
    /// Channels of the four stages.
    #[config(default = "[64, 128, 256, 512]")]
    pub widths: [usize; 4],
    /// BasicBlocks per stage.
    #[config(default = "[2, 2, 2, 2]")]
    pub blocks: [usize; 4],
}

fn conv(
    inp: usize,
    out: usize,
    kernel: usize,
    stride: usize,
    pad: usize,
    device: &Device,
) -> Conv2d {
    Conv2dConfig::new([inp, out], [kernel, kernel])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
        .with_bias(false)
        .init(device)
}

/// A convolution without bias and its BatchNorm (folded into one biased conv at export).
#[derive(Module, Debug)]
pub struct ConvBn {
    /// The convolution.
    pub conv: Conv2d,
    /// Its BatchNorm.
    pub bn: BatchNorm,
}

impl ConvBn {
    fn new(
        inp: usize,
        out: usize,
        kernel: usize,
        stride: usize,
        pad: usize,
        device: &Device,
    ) -> Self {
        ConvBn {
            conv: conv(inp, out, kernel, stride, pad, device),
            bn: BatchNormConfig::new(out).init(device),
        }
    }

    /// Convolution then BatchNorm.
    ///
    /// # Shapes
    ///
    /// - `x`: `[batch, in, height, width]`
    /// - output: `[batch, out, height / stride, width / stride]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.bn.forward(self.conv.forward(x))
    }
}

/// A ResNet BasicBlock: two 3x3 conv-BN, a shortcut (1x1 conv-BN when the shape changes), ReLU.
#[derive(Module, Debug)]
pub struct BasicBlock {
    /// First 3x3 conv (carries the stride).
    pub conv1: ConvBn,
    /// Second 3x3 conv.
    pub conv2: ConvBn,
    /// 1x1 projection shortcut, where the shape changes.
    pub down: Option<ConvBn>,
}

impl BasicBlock {
    /// `relu(bn2(conv2(relu(bn1(conv1(x))))) + shortcut(x))`.
    ///
    /// # Shapes
    ///
    /// - `x`: `[batch, in, height, width]`
    /// - output: `[batch, out, height / stride, width / stride]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let shortcut = match &self.down {
            Some(down) => down.forward(x.clone()),
            None => x.clone(),
        };
        let y = relu(self.conv1.forward(x));
        relu(self.conv2.forward(y) + shortcut)
    }
}

/// ResNet-18 trunk with global average pooling (no classifier).
#[derive(Module, Debug)]
pub struct ResNet18 {
    /// 7x7/2 stem conv-BN.
    pub stem: ConvBn,
    /// 3x3/2 max-pool after the stem.
    pub pool: MaxPool2d,
    /// The four stages, blocks in order (`encoder.layer{l}.{j}`).
    pub layers: Vec<Vec<BasicBlock>>,
    /// Global average pooling.
    pub avg: AdaptiveAvgPool2d,
}

impl ResNet18Config {
    /// The configuration of the core's description.
    pub fn from_arch(arch: &ResNetArch) -> Self {
        ResNet18Config::new()
            .with_in_channels(arch.stem.in_channels)
            .with_widths(arch.widths)
            .with_blocks(arch.blocks)
    }

    /// Size of the pooled output.
    pub fn feature_dim(&self) -> usize {
        self.widths[3]
    }

    /// A new ResNet-18 (burn's default initialization; BatchNorm scale 1, shift 0).
    pub fn init(&self, device: &Device) -> ResNet18 {
        let stem = ConvBn::new(self.in_channels, self.widths[0], 7, 2, 3, device);
        let pool = MaxPool2dConfig::new([3, 3])
            .with_strides([2, 2])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init();
        let mut in_ch = self.widths[0];
        let mut layers = Vec::new();
        for stage in 0..4 {
            let width = self.widths[stage];
            let mut blocks = Vec::new();
            for block in 0..self.blocks[stage] {
                let stride = if stage > 0 && block == 0 { 2 } else { 1 };
                let down = (stride != 1 || in_ch != width)
                    .then(|| ConvBn::new(in_ch, width, 1, stride, 0, device));
                blocks.push(BasicBlock {
                    conv1: ConvBn::new(in_ch, width, 3, stride, 1, device),
                    conv2: ConvBn::new(width, width, 3, 1, 1, device),
                    down,
                });
                in_ch = width;
            }
            layers.push(blocks);
        }
        let avg = AdaptiveAvgPool2dConfig::new([1, 1]).init();
        ResNet18 {
            stem,
            pool,
            layers,
            avg,
        }
    }
}

impl ResNet18 {
    /// Encodes a batch of observations into pooled features.
    ///
    /// # Shapes
    ///
    /// - `obs`: `[batch, 3, 84, 84]` (any side works)
    /// - output: `[batch, 512]`
    pub fn forward(&self, obs: Tensor<4>) -> Tensor<2> {
        let mut x = self.pool.forward(relu(self.stem.forward(obs))); // [batch, 64, 21, 21]
        for stage in &self.layers {
            for block in stage {
                x = block.forward(x);
            }
        }
        self.avg.forward(x).flatten(1, 3) // [batch, 512]
    }
}
