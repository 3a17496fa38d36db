//! bf16 weights where the reference runs in bf16: the language model's and
//! the expert's projections, MLPs and token table. The vision tower and
//! projector and every Gemma norm (adaRMS included) stay f32, as LeRobot's
//! current π0.5 keeps them (openpi keeps only SigLIP's embeddings and the
//! norms); so do the action and time projections and the critic's own
//! layers, which are small. Activations cross between the two at the
//! prefix and suffix edges (see `PiModel::embed_prefix` and the critic's
//! suffix).

use burn::module::{Module, ModuleMapper, Param};
use burn::tensor::{DType, Tensor};

/// Casts weights to `dtype`, a Gemma's norms to `norms`.
struct Cast {
    dtype: DType,
    norms: DType,
    path: Vec<String>,
}

impl ModuleMapper for Cast {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let norm = self
            .path
            .iter()
            .any(|p| p.ends_with("layernorm") || p == "norm");
        let dtype = if norm { self.norms } else { self.dtype };
        if param.val().dtype() == dtype {
            return param;
        }
        // A new leaf: the cast must not hang the weight off the f32 one's
        // graph, or training would step the copy through it.
        param.map(|t| {
            let train = t.is_require_grad();
            let t = t.cast(dtype).detach();
            if train { t.require_grad() } else { t }
        })
    }
}

/// `gemma` with every weight in `dtype` but its norms, which are f32.
pub fn cast_gemma<M: Module>(gemma: M, dtype: DType) -> M {
    gemma.map(&mut Cast {
        dtype,
        norms: DType::F32,
        path: Vec::new(),
    })
}

/// Every weight of `module` in `dtype` (a published bf16 file loads as
/// bf16; the model then decides what runs in which).
pub fn cast_all<M: Module>(module: M, dtype: DType) -> M {
    module.map(&mut Cast {
        dtype,
        norms: dtype,
        path: Vec::new(),
    })
}
