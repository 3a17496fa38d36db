//! One optimisation step of the critic: AdamW with decoupled weight decay,
//! gradient clipping, and a linear warm-up followed by a cosine decay of
//! the learning rate. The clipping is burn's `GradientClipping::Norm`,
//! which clips each parameter's gradient to the norm on its own, not the
//! global norm over all parameters that PyTorch's `clip_grad_norm_` uses.

use crate::model::{Critic, ModelInput};
use burn::config::Config;
use burn::module::Module;
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Tensor;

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
    /// Gradient norm clipping, per parameter (0 = none).
    #[config(default = 1.0)]
    pub clip_norm: f32,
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
        let optim = AdamWConfig::new()
            .with_weight_decay(config.weight_decay)
            .with_grad_clipping(
                (config.clip_norm > 0.0).then_some(GradientClippingConfig::Norm(config.clip_norm)),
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
    pub fn apply<M: Module>(&mut self, module: M, grads: GradientsParams) -> M {
        let lr = self.config.lr_at(self.step);
        self.step += 1;
        self.optim.step(lr, module, grads)
    }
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

    /// The optimizer state as burnpack bytes.
    pub fn state_bytes(&self) -> Result<Vec<u8>, String> {
        self.optim
            .into_bytes()
            .map(|b| b.to_vec())
            .map_err(|e| e.to_string())
    }
}
