//! Global-norm gradient clipping (CleanRL's `max_grad_norm`).
//!
//! burn's `GradientClipping::Norm` clips each parameter tensor by its own norm. This clips by
//! the norm of all gradients together, as `torch.nn.utils.clip_grad_norm_`:
//!
//! ```text
//! norm  = sqrt(sum over every parameter p of sum(grad_p^2))
//! grad <- grad * max_norm / (norm + 1e-6)     for every parameter, when norm > max_norm
//! ```

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::Tensor;

struct SquaredNorm<'a> {
    grads: &'a GradientsParams,
    sum: Option<Tensor<1>>,
}

impl ModuleVisitor for SquaredNorm<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(grad) = self.grads.get::<D>(param.id) {
            let sq = grad.square().sum();
            self.sum = Some(match self.sum.take() {
                Some(s) => s + sq,
                None => sq,
            });
        }
    }
}

struct Scale<'a> {
    grads: &'a mut GradientsParams,
    factor: f32,
}

impl ModuleVisitor for Scale<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if let Some(grad) = self.grads.remove::<D>(param.id) {
            self.grads.register(param.id, grad.mul_scalar(self.factor));
        }
    }
}

/// The global L2 norm of the gradients of `module`'s parameters (0 when there are none).
pub fn global_grad_norm<M: Module>(module: &M, grads: &GradientsParams) -> f32 {
    let mut visitor = SquaredNorm { grads, sum: None };
    module.visit(&mut visitor);
    visitor.sum.map_or(0.0, |s| s.into_scalar::<f32>().sqrt())
}

/// Scales all gradients of `module` so that their global norm is at most `max_norm`; returns
/// the gradients and the norm before clipping.
///
/// # Example (the unit test's hand computation)
///
/// Gradients `[3]` and `[4]` have global norm 5; with `max_norm` 1 they become
/// `[3 / 5.000001, 4 / 5.000001]`, norm ~1 (per-tensor clipping would give `[1]` and `[1]`).
pub fn clip_grad_norm<M: Module>(
    module: &M,
    mut grads: GradientsParams,
    max_norm: f32,
) -> (GradientsParams, f32) {
    let norm = global_grad_norm(module, &grads);
    if norm > max_norm {
        let factor = max_norm / (norm + 1e-6);
        module.visit(&mut Scale {
            grads: &mut grads,
            factor,
        });
    }
    (grads, norm)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Device;

    #[derive(Module, Debug)]
    struct Two {
        a: Param<Tensor<1>>,
        b: Param<Tensor<1>>,
    }

    #[test]
    fn clips_by_the_norm_of_all_gradients_together() {
        let device = Device::flex().autodiff();
        let m = Two {
            a: Param::from_tensor(Tensor::from_floats([0.0], &device)),
            b: Param::from_tensor(Tensor::from_floats([0.0], &device)),
        };
        // d/da (3a + 4b) = 3, d/db = 4.
        let loss = m.a.val().mul_scalar(3.0).sum() + m.b.val().mul_scalar(4.0).sum();
        let grads = GradientsParams::from_grads(loss.backward(), &m);
        let (grads, norm) = clip_grad_norm(&m, grads, 1.0);
        assert!((norm - 5.0).abs() < 1e-6);
        let ga: f32 = grads.get::<1>(m.a.id).unwrap().into_scalar();
        let gb: f32 = grads.get::<1>(m.b.id).unwrap().into_scalar();
        assert!((ga - 3.0 / 5.000001).abs() < 1e-6 && (gb - 4.0 / 5.000001).abs() < 1e-6);
        assert!((global_grad_norm(&m, &grads) - 1.0).abs() < 1e-5);
        // Below the limit nothing changes.
        let (grads, _) = clip_grad_norm(&m, grads, 10.0);
        let ga2: f32 = grads.get::<1>(m.a.id).unwrap().into_scalar();
        assert_eq!(ga, ga2);
    }
}
