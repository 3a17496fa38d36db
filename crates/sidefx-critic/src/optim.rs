//! One optimisation step of the critic: AdamW with decoupled weight decay,
//! gradient clipping, and a linear warm-up followed by a cosine decay of
//! the learning rate. Clipping bounds either each parameter's gradient on
//! its own (burn's `GradientClipping::Norm`) or the norm of all of them
//! together, as PyTorch's `clip_grad_norm_` does (`ClipScope`): burn has
//! only the first, so the second is written here, over the module's own
//! parameters in their traversal order so that it is the same at any
//! thread count.

use crate::model::{Critic, ModelInput};
use burn::config::Config;
use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

/// What one clipping norm bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClipScope {
    /// Each parameter's gradient to the norm on its own.
    #[default]
    PerParameter,
    /// The norm of all parameters' gradients together; all are scaled by
    /// the same factor, so the step keeps its direction.
    Global,
}

#[derive(Config, Debug)]
pub struct OptimConfig {
    #[config(default = 1e-3)]
    pub lr: f64,
    /// Steps of linear warm-up from 0.
    #[config(default = 100)]
    pub warmup_steps: usize,
    /// Step at which the cosine reaches `min_lr_ratio × lr`.
    #[config(default = 10_000)]
    pub total_steps: usize,
    #[config(default = 0.1)]
    pub min_lr_ratio: f64,
    #[config(default = 1e-4)]
    pub weight_decay: f32,
    /// Gradient norm clipping (0 = none), over `clip_scope`.
    #[config(default = 1.0)]
    pub clip_norm: f32,
    /// `None` (and every run written before the field): per parameter.
    pub clip_scope: Option<ClipScope>,
}

impl OptimConfig {
    pub fn clip(&self) -> ClipScope {
        self.clip_scope.unwrap_or_default()
    }
}

impl OptimConfig {
    /// The learning rate at `step` (0-based).
    pub fn lr_at(&self, step: usize) -> f64 {
        if step < self.warmup_steps {
            return self.lr * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = self.total_steps.saturating_sub(self.warmup_steps).max(1);
        let p = ((step - self.warmup_steps) as f64 / span as f64).min(1.0);
        let floor = self.lr * self.min_lr_ratio;
        floor + (self.lr - floor) * 0.5 * (1.0 + (std::f64::consts::PI * p).cos())
    }
}

/// What one step trains on: inputs, labels `[b, H]`, the mask of real
/// (not padded) actions, and the flow noise and times drawn by the caller.
#[derive(Debug, Clone)]
pub struct TrainBatch {
    pub input: ModelInput,
    pub labels: Tensor<2>,
    pub mask: Tensor<2>,
    pub noise: Tensor<2>,
    pub t: Tensor<1>,
    pub pos_weight: f64,
}

pub struct Trainer {
    pub config: OptimConfig,
    optim: ModuleOptimizer,
    step: usize,
}

impl Trainer {
    pub fn new(config: OptimConfig) -> Trainer {
        let per_parameter = config.clip_norm > 0.0 && config.clip() == ClipScope::PerParameter;
        let optim = AdamWConfig::new()
            .with_weight_decay(config.weight_decay)
            .with_grad_clipping(
                per_parameter.then_some(GradientClippingConfig::Norm(config.clip_norm)),
            )
            .init();
        Trainer {
            config,
            optim,
            step: 0,
        }
    }

    pub fn steps(&self) -> usize {
        self.step
    }

    /// One step; returns the updated critic and the batch loss.
    pub fn step(&mut self, critic: Critic, batch: &TrainBatch) -> (Critic, f32) {
        let loss = critic.loss(
            &batch.input,
            batch.labels.clone(),
            batch.mask.clone(),
            batch.noise.clone(),
            batch.t.clone(),
            batch.pos_weight,
        );
        self.step_module(critic, loss)
    }

    /// One step of any module on its loss (computed on the autodiff
    /// device); returns the updated module and the loss value.
    pub fn step_module<M: Module>(&mut self, module: M, loss: Tensor<1>) -> (M, f32) {
        let value = loss.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(loss.backward(), &module);
        (self.apply(module, grads), value)
    }

    /// One optimizer step of `module` on gradients computed elsewhere (the
    /// training loop's parts, summed).
    pub fn apply<M: Module>(&mut self, module: M, mut grads: GradientsParams) -> M {
        if self.config.clip_norm > 0.0 && self.config.clip() == ClipScope::Global {
            clip_global(&module, &mut grads, self.config.clip_norm);
        }
        let lr = self.config.lr_at(self.step);
        self.step += 1;
        self.optim.step(lr, module, grads)
    }
}

/// The same burnpack with its tensors in name order: a burnpack's reader
/// lists them by name (its index is a `BTreeMap`), as it does scalars and
/// metadata, so writing back what it read is canonical.
fn canonical_burnpack(
    bytes: burn::tensor::Bytes,
) -> Result<Vec<u8>, burn::store::burn_pack::Error> {
    use burn::store::burn_pack::{Reader, Writer};
    let reader = Reader::from_bytes(bytes)?;
    let (scalars, metadata) = (reader.scalars().clone(), reader.metadata().clone());
    let mut writer = Writer::new(reader.into_tensors()?);
    for (key, value) in &scalars {
        writer = writer.with_scalar(key, *value);
    }
    for (key, value) in &metadata {
        writer = writer.with_metadata(key, value);
    }
    Ok(writer.into_bytes()?.to_vec())
}

/// The norm of all of `module`'s parameter gradients together (those the
/// backward pass reached), summed in traversal order.
pub fn global_grad_norm<M: Module>(module: &M, grads: &GradientsParams) -> f32 {
    struct SumSquares<'a> {
        grads: &'a GradientsParams,
        sum: Option<Tensor<1>>,
    }
    impl ModuleVisitor for SumSquares<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.get::<D>(p.id) {
                let s = g.powi_scalar(2).sum();
                self.sum = Some(match self.sum.take() {
                    Some(acc) => acc + s,
                    None => s,
                });
            }
        }
    }
    let mut v = SumSquares { grads, sum: None };
    module.visit(&mut v);
    // One read back for the whole module, not one per parameter.
    v.sum.map_or(0.0, |s| s.into_scalar::<f32>().sqrt())
}

/// Scales every gradient by `max / norm` when their global norm exceeds
/// `max` (with PyTorch's 1e-6 beside the norm); returns the norm.
pub fn clip_global<M: Module>(module: &M, grads: &mut GradientsParams, max: f32) -> f32 {
    struct Scale<'a> {
        grads: &'a mut GradientsParams,
        factor: f32,
    }
    impl ModuleVisitor for Scale<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.remove::<D>(p.id) {
                self.grads.register(p.id, g.mul_scalar(self.factor));
            }
        }
    }
    let norm = global_grad_norm(module, grads);
    let factor = max / (norm + 1e-6);
    if factor < 1.0 {
        module.visit(&mut Scale { grads, factor });
    }
    norm
}

impl Trainer {
    /// Continues from a checkpoint: the optimizer state as saved and the
    /// step count, so the learning-rate schedule picks up where it stopped.
    pub fn resume(
        config: OptimConfig,
        step: usize,
        state: burn::tensor::Bytes,
    ) -> Result<Trainer, String> {
        let mut t = Trainer::new(config);
        t.optim = t.optim.from_bytes(state).map_err(|e| e.to_string())?;
        t.step = step;
        Ok(t)
    }

    /// The optimizer state as burnpack bytes, its tensors in name order:
    /// burn lists them in the order of a `HashMap` over parameter ids,
    /// which differs between processes, and with it every tensor's offset
    /// — the same state must give the same bytes.
    pub fn state_bytes(&self) -> Result<Vec<u8>, String> {
        let bytes = self.optim.into_bytes().map_err(|e| e.to_string())?;
        canonical_burnpack(bytes).map_err(|e| e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{Linear, LinearConfig};
    use burn::tensor::{Device, TensorData};

    /// A linear layer's gradients of `scale · Σ layer(x)`: the weight's row
    /// i is `scale · Σ_b x[b][i]` in both outputs, the bias `2 · scale`.
    fn linear_grads(scale: f32) -> (Linear, GradientsParams) {
        let device = Device::flex().autodiff();
        let layer = crate::seeding::seeded(&device, 1, || LinearConfig::new(3, 2).init(&device));
        let x = vec![1.0f32, -2.0, 3.0, 0.5, 0.0, -1.0];
        let x = Tensor::<2>::from_data(TensorData::new(x, [2, 3]), &device);
        let loss = layer.forward(x).sum().mul_scalar(scale);
        let grads = GradientsParams::from_grads(loss.backward(), &layer);
        (layer, grads)
    }

    fn values<const D: usize>(g: Option<Tensor<D>>) -> Vec<f32> {
        g.unwrap().into_data().try_to_vec::<f32>().unwrap()
    }

    #[test]
    fn the_global_norm_is_over_every_parameter_together() {
        let (layer, grads) = linear_grads(2.0);
        // Column sums of x: 1.5, −2, 2, each twice in the weight; bias 2, 2.
        let want = 2.0 * (2.0 * (1.5f32 * 1.5 + 4.0 + 4.0) + 2.0 * 4.0).sqrt();
        let norm = global_grad_norm(&layer, &grads);
        assert!((norm - want).abs() < 1e-5 * want, "{norm} vs {want}");
    }

    #[test]
    fn global_clipping_scales_all_gradients_by_one_factor_and_only_when_over() {
        let (layer, grads) = linear_grads(1.0);
        let weight = values(grads.get::<2>(layer.weight.id));
        let bias = values(grads.get::<1>(layer.bias.as_ref().unwrap().id));
        let norm = global_grad_norm(&layer, &grads);
        assert!(norm > 1.0);

        let mut under = grads;
        assert_eq!(clip_global(&layer, &mut under, 2.0 * norm), norm);
        assert_eq!(
            values(under.get::<2>(layer.weight.id)),
            weight,
            "left as it was"
        );

        let mut clipped = under;
        clip_global(&layer, &mut clipped, 1.0);
        let after = global_grad_norm(&layer, &clipped);
        assert!((after - 1.0).abs() < 1e-5, "{after}");
        // The same factor everywhere, so each parameter keeps its share;
        // per-parameter clipping would have brought the bias (norm 2.8)
        // and the weight (norm 4.5) each to 1.
        let factor = 1.0 / (norm + 1e-6);
        let w2 = values(clipped.get::<2>(layer.weight.id));
        let b2 = values(clipped.get::<1>(layer.bias.as_ref().unwrap().id));
        for (a, b) in weight.iter().chain(&bias).zip(w2.iter().chain(&b2)) {
            assert!((a * factor - b).abs() < 1e-6, "{a} · {factor} vs {b}");
        }
    }

    #[test]
    fn the_clip_scope_reads_as_written_and_defaults_to_per_parameter() {
        let global = OptimConfig::new().with_clip_scope(Some(ClipScope::Global));
        let json = serde_json::to_string(&global).unwrap();
        assert!(json.contains(r#""clip_scope":"global""#), "{json}");
        let back: OptimConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back.clip(), ClipScope::Global);
        // A run trained before the field existed: per-parameter, as it was.
        let mut old: serde_json::Value = serde_json::from_str(&json).unwrap();
        old.as_object_mut().unwrap().remove("clip_scope").unwrap();
        let old: OptimConfig = serde_json::from_value(old).unwrap();
        assert_eq!(old.clip(), ClipScope::PerParameter);
        assert_eq!(OptimConfig::new().clip(), ClipScope::PerParameter);
    }

    /// burn lists an optimizer's states in the order of a `HashMap` whose
    /// seed differs per process (the same in one, so a test cannot get two
    /// orders from two optimizers): written in either order, the same
    /// tensors give the same bytes once made canonical.
    #[test]
    fn an_optimizer_state_in_any_order_gives_the_same_bytes() {
        use burn::store::burn_pack::{DType, Reader, Tensor as PackTensor, Writer};
        let tensor = |id: u64, values: [f32; 3]| {
            let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
            let name = format!("{id}.moment_1");
            PackTensor::new(
                name,
                DType::F32,
                [3],
                Some(id),
                burn::tensor::Bytes::from_bytes_vec(bytes),
            )
        };
        let pack = |order: [u64; 3]| {
            let tensors = order
                .iter()
                .map(|&id| tensor(id, [id as f32, 0.5, -1.0]))
                .collect();
            Writer::new(tensors)
                .with_scalar("0.__rank", 1u64.into())
                .with_metadata("0", "layer.weight")
                .into_bytes()
                .unwrap()
        };
        let (a, b) = (pack([2, 0, 1]), pack([1, 2, 0]));
        assert_ne!(a.to_vec(), b.to_vec(), "the order shows in the bytes");
        let (ca, cb) = (
            canonical_burnpack(a).unwrap(),
            canonical_burnpack(b).unwrap(),
        );
        assert_eq!(ca, cb);
        let read = Reader::from_bytes(burn::tensor::Bytes::from_bytes_vec(ca)).unwrap();
        assert_eq!(
            read.tensor_names(),
            ["0.moment_1", "1.moment_1", "2.moment_1"]
        );
        assert_eq!(
            read.metadata().get("0").map(String::as_str),
            Some("layer.weight")
        );
        assert_eq!(read.scalars().len(), 1);
    }

    /// The canonical bytes load back into the optimizer and write again
    /// the same.
    #[test]
    fn a_canonical_optimizer_state_loads_back() {
        let config = OptimConfig::new().with_lr(1e-2).with_warmup_steps(0);
        let device = Device::flex().autodiff();
        // Parameters numbered in traversal order, as training does.
        let layer = crate::checkpoint::number_params(crate::seeding::seeded(&device, 1, || {
            LinearConfig::new(3, 2).init(&device)
        }));
        let x = vec![1.0f32, -2.0, 3.0, 0.5, 0.0, -1.0];
        let x = Tensor::<2>::from_data(TensorData::new(x, [2, 3]), &device);
        let mut trainer = Trainer::new(config.clone());
        let loss = layer.forward(x).sum();
        let _ = trainer.step_module(layer, loss);
        let first = trainer.state_bytes().unwrap();
        let state = burn::tensor::Bytes::from_bytes_vec(first.clone());
        let resumed = Trainer::resume(config, 1, state).unwrap();
        assert_eq!(resumed.state_bytes().unwrap(), first);
        assert_eq!(resumed.steps(), 1);
    }
}
