//! EMA target networks: a parameter copy that receives no gradient and follows its online module.
//!
//! `target <- momentum * target + (1 - momentum) * online`, parameter by parameter, matched by
//! their order in the module tree (both modules have the same type and configuration). Works for
//! any burn `Module` through `Module::visit` / `Module::map`. burn visits BatchNorm running
//! statistics (`RunningState`) as float parameters too, so the target's running statistics are
//! the EMA of the online ones. A `RunningState` is shared between clones of a module (one
//! `Arc<Mutex<_>>`), so a target is built from a freshly initialized module, never a clone.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::Tensor;

/// Collects every float parameter of a module, detached and flattened, in tree order.
struct Collect {
    values: Vec<Tensor<1>>,
}

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let value = param.val().detach();
        let n = value.shape().num_elements();
        self.values.push(value.reshape([n]));
    }
}

/// Replaces each float parameter by `momentum * own + (1 - momentum) * online` (or by the online
/// value when `momentum` is 0), with gradients disabled.
struct Blend {
    online: std::vec::IntoIter<Tensor<1>>,
    momentum: f64,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let online = self
            .online
            .next()
            .expect("EMA target and online module differ in structure");
        let (id, own, mapper) = param.consume();
        let dims = own.dims();
        assert_eq!(
            online.dims()[0],
            own.shape().num_elements(),
            "EMA parameter shape mismatch"
        );
        let online = online.reshape(dims);
        let value = if self.momentum == 0.0 {
            online
        } else {
            own.detach().mul_scalar(self.momentum) + online.mul_scalar(1.0 - self.momentum)
        };
        Param::from_mapped_value(id, value.detach(), mapper).set_require_grad(false)
    }
}

fn blend<M: Module>(target: M, online: &M, momentum: f64) -> M {
    let mut collect = Collect { values: Vec::new() };
    online.visit(&mut collect);
    let mut mapper = Blend {
        online: collect.values.into_iter(),
        momentum,
    };
    let target = target.map(&mut mapper);
    assert!(
        mapper.online.next().is_none(),
        "EMA target and online module differ in structure"
    );
    target
}

/// A target copy of `online`: `fresh` (a newly initialized module of the same configuration,
/// which brings its own parameter ids and running-statistics buffers) with `online`'s values
/// and gradients disabled.
pub fn ema_copy<M: Module>(fresh: M, online: &M) -> M {
    blend(fresh, online, 0.0)
}

/// One EMA step: `target <- momentum * target + (1 - momentum) * online` for every parameter.
/// `momentum` is in `[0, 1]`: 1 freezes the target, 0 copies the online values.
pub fn ema_update<M: Module>(target: M, online: &M, momentum: f64) -> M {
    assert!(
        (0.0..=1.0).contains(&momentum),
        "EMA momentum {momentum} outside [0, 1]"
    );
    blend(target, online, momentum)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::{AdamWConfig, GradientsParams};
    use burn::tensor::{Device, Distribution};

    fn weight(l: &Linear) -> Vec<f32> {
        l.weight.val().into_data().try_into_vec::<f32>().unwrap()
    }

    #[test]
    fn target_gets_no_gradient_and_follows_the_ema() {
        let device = Device::flex().autodiff();
        let online = crate::nn::init::module(|| LinearConfig::new(3, 2).init(&device));
        let target =
            crate::nn::init::module(|| ema_copy(LinearConfig::new(3, 2).init(&device), &online));
        assert_eq!(weight(&online), weight(&target));
        assert!(!target.weight.val().is_require_grad());
        assert_ne!(target.weight.id, online.weight.id);

        // A loss through both: only the online module has gradients.
        let x = crate::nn::init::drawing(|| {
            Tensor::<2>::random([4, 3], Distribution::Default, &device)
        });
        let loss = (online.forward(x.clone()) - target.forward(x))
            .powi_scalar(2)
            .sum();
        let mut grads = loss.backward();
        let online_grads = GradientsParams::from_module(&mut grads, &online);
        let target_grads = GradientsParams::from_module(&mut grads, &target);
        assert_eq!(online_grads.len(), 2);
        assert_eq!(target_grads.len(), 0);

        let before_target = weight(&target);
        let mut optim = AdamWConfig::new().init();
        let online = optim.step(1e-2, online, online_grads);
        let target = ema_update(target, &online, 0.9);
        let after_online = weight(&online);
        for ((t, b), o) in weight(&target)
            .iter()
            .zip(&before_target)
            .zip(&after_online)
        {
            let expected = 0.9 * b + 0.1 * o;
            assert!((t - expected).abs() < 1e-6, "{t} vs {expected}");
        }
        assert!(!target.weight.val().is_require_grad());
    }
}
