//! The networks of the CaWM agent as burn modules, built from `cawm_core::model::ModelArch`.
//!
//! One concept per file, burn-nn style (a `Config` with defaults, `init(&self, device)`,
//! `forward` with a `# Shapes` section). Recurrent modules are stateless:
//! `forward(x, episode_start, Option<State>) -> (y, State)`.
//!
//! burn 0.22 has no backend type parameter: tensors are `Tensor<D>` / `Tensor<D, Int>`, the
//! backend is a cargo feature and a `Device` chosen at run time; `Device::flex().autodiff()`
//! records gradients, a plain `Device` does not.

pub mod action_embed;
pub mod agent;
pub mod context;
pub mod efficientnet;
pub mod ema;
pub mod encoder;
pub mod heads;
pub mod init;
pub mod lstm;
pub mod lstm_cell;
pub mod resnet;
pub mod space_to_depth;
pub mod world_model;

pub use action_embed::{ActionEmbedding, ActionEmbeddingConfig};
pub use agent::{Agent, AgentOutput, encode_with, init_agent};
pub use ema::{ema_copy, ema_update};
pub use encoder::{ConvEncoder, ConvEncoderConfig, Encoder, EncoderConfig};
pub use heads::{PolicyHeads, PolicyHeadsConfig};
pub use lstm::{FusedLstm, FusedLstmConfig, LstmSequence, LstmState};
pub use resnet::{BasicBlock, ConvBn, ResNet18, ResNet18Config};
pub use world_model::{OpenLoop, OpenLoopConfig, Predictor, PredictorConfig, shift_earlier};
