//! Which parameters a backward pass reached. A parameter no loss reaches
//! is a wiring bug (an embedding never added, a layer skipped); every
//! model's tests check this.

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Gradients, Tensor};

/// Parameters of a module and those without a non-zero gradient.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GradientCoverage {
    pub total: usize,
    /// Id and shape of each parameter whose gradient is missing or all zero.
    pub missing: Vec<String>,
}

struct Visitor<'a> {
    grads: &'a Gradients,
    cov: GradientCoverage,
}

impl ModuleVisitor for Visitor<'_> {
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
        self.cov.total += 1;
        let reached = p.val().grad(self.grads).is_some_and(|g| {
            g.into_data()
                .try_to_vec::<f32>()
                .is_ok_and(|v| v.iter().any(|x| *x != 0.0))
        });
        if !reached {
            self.cov
                .missing
                .push(format!("{:?} {:?}", p.id, p.val().dims()));
        }
    }
}

pub fn coverage<M: Module>(module: &M, grads: &Gradients) -> GradientCoverage {
    let mut v = Visitor {
        grads,
        cov: GradientCoverage {
            total: 0,
            missing: Vec::new(),
        },
    };
    module.visit(&mut v);
    v.cov
}
