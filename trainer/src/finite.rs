//! Every float a network holds is finite: checked on every set of weights the trainer loads (a
//! checkpoint, a `context_weights` file) and before every checkpoint it writes, so a NaN or an
//! infinity is an error naming the file and the tensor, never a run that trains on NaN.

use burn::module::{Module, ModuleVisitor, Param};
use burn::store::RecordError;
use burn::tensor::Tensor;

/// The dotted path of the first float tensor of `module` holding a NaN or an infinity (e.g.
/// `encoder.conv0.conv.weight`), or `None` when every value is finite.
pub fn first_non_finite<M: Module>(module: &M) -> Option<String> {
    let mut v = Finder::default();
    module.visit(&mut v);
    v.found
}

#[derive(Default)]
struct Finder {
    path: Vec<String>,
    found: Option<String>,
}

impl ModuleVisitor for Finder {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if self.found.is_some() {
            return;
        }
        let data = param.val().into_data();
        if data.iter::<f32>().any(|x| !x.is_finite()) {
            self.found = Some(self.path.join("."));
        }
    }
}

/// A burn record error in the project's words: what was being loaded, and burn's reason cut to
/// one short line (a shape mismatch lists every tensor otherwise).
pub fn record_error(what: &str, e: &RecordError) -> String {
    match e {
        RecordError::Io(m) => format!(
            "{what}: not a readable record ({})",
            cawm_core::excerpt::one_line(m)
        ),
        RecordError::Validation(m) => format!(
            "{what}: does not fit this run's network ({})",
            cawm_core::excerpt::one_line(m)
        ),
    }
}
