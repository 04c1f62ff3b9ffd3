//! The CaWM network, described once for every crate.
//!
//! [`arch`] holds the architecture of each preset ([`ModelArch`]): layer shapes, the LSTM gate
//! order and weight layout, and the stable tensor names of the weight files. The trainer builds
//! its burn modules from it, the export tool writes files that follow it, and the inference core
//! (a later layer) runs exactly what it describes. Plain `Copy` data, no allocation.

pub mod arch;
pub mod efficientnet;

pub use arch::{
    BasicBlockArch, ContextArch, ContextEncoderArch, ContextEncoderKind, ConvLayer, ConvStack,
    EncoderArch, LAYER_NORM_EPS, LstmArch, MAX_CONV_LAYERS, MAX_RESNET_BLOCKS, ModelArch,
    ORACLE_TABLE_ROWS, Preset, ResNetArch, ResNetConv, START_TOKEN, TensorName, TensorSpec,
    Variant, for_each_resnet_conv,
};
pub use efficientnet::{EfficientNetArch, MbConvArch};
