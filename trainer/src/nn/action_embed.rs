//! The learned action embedding `e` with a start token.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::tensor::{Device, Distribution, Int, Tensor};
use cawm_core::env::NUM_ACTIONS;
use cawm_core::model::START_TOKEN;

/// Configuration of an [`ActionEmbedding`].
#[derive(Config, Debug)]
pub struct ActionEmbeddingConfig {
    /// Number of actions; the table has one more row, the start token (index `num_actions`).
    #[config(default = "NUM_ACTIONS")]
    pub num_actions: usize,
    /// Embedding size (128 in the paper).
    #[config(default = 128)]
    pub dim: usize,
}

/// A table of `num_actions + 1` learned vectors: `e(a)` is row `a`, the start token is row
/// `num_actions` (`cawm_core::model::START_TOKEN`), used for `e(a_{-1})` at an episode start.
/// A lookup equals the affine map of a one-hot action without bias.
#[derive(Module, Debug)]
pub struct ActionEmbedding {
    /// The table `[num_actions + 1, dim]` (`wm.action_embed.w`).
    pub weight: Param<Tensor<2>>,
}

impl ActionEmbeddingConfig {
    /// A new table, entries drawn from N(0, 1) (PyTorch's `nn.Embedding` init).
    pub fn init(&self, device: &Device) -> ActionEmbedding {
        let weight = Tensor::random(
            [self.num_actions + 1, self.dim],
            Distribution::Normal(0.0, 1.0),
            device,
        );
        ActionEmbedding {
            weight: Param::from_tensor(weight),
        }
    }
}

impl ActionEmbedding {
    /// The start-token index.
    pub const START: usize = START_TOKEN;

    /// Looks up the embeddings of a batch of action sequences.
    ///
    /// # Shapes
    ///
    /// - `actions`: `[batch, seq]`, values in `0..=num_actions`
    /// - output: `[batch, seq, dim]`
    pub fn forward(&self, actions: Tensor<2, Int>) -> Tensor<3> {
        let [batch, seq] = actions.dims();
        let weight = self.weight.val();
        let [_, dim] = weight.dims();
        weight
            .select(0, actions.reshape([batch * seq]))
            .reshape([batch, seq, dim])
    }

    /// Looks up one action per row.
    ///
    /// # Shapes
    ///
    /// - `actions`: `[batch]`
    /// - output: `[batch, dim]`
    pub fn forward_step(&self, actions: Tensor<1, Int>) -> Tensor<2> {
        self.weight.val().select(0, actions)
    }
}
