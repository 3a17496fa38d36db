//! The trained policy acting on raw observations: camera images at any
//! size, the joint state and the instruction in, an action chunk in the
//! dataset's units out. What closed-loop rollouts call.

use crate::burn;
use crate::policy::Policy;
use crate::policy_train::{BaselineError, PolicyMeta};
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sidefx_critic::data::resize;
use sidefx_critic::model::{CriticInput, text_ids};
use sidefx_critic::optim::normals;
use sidefx_dataset::RgbImage;

pub struct PolicyRunner {
    pub policy: Policy,
    pub meta: PolicyMeta,
    device: Device,
    /// Flow noise: one stream per runner, so a rollout is reproducible.
    rng: ChaCha8Rng,
}

impl PolicyRunner {
    pub fn new(meta: PolicyMeta, policy: Policy, device: Device, seed: u64) -> PolicyRunner {
        PolicyRunner {
            policy,
            meta,
            device,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// An action chunk (H actions of the dataset's action size).
    pub fn act(
        &mut self,
        images: &[RgbImage],
        state: &[f32],
        instruction: &str,
    ) -> Result<Vec<Vec<f32>>, BaselineError> {
        let b = &self.meta.config.base;
        let (s, h, a) = (b.image_size, b.horizon, b.action_dim);
        if images.len() != b.cameras {
            return Err(BaselineError::Config(format!(
                "the policy takes {} cameras, got {}",
                b.cameras,
                images.len()
            )));
        }
        if state.len() != b.state_dim || state.iter().any(|v| !v.is_finite()) {
            return Err(BaselineError::Config(format!(
                "state: {} finite values expected, got {:?}",
                b.state_dim, state
            )));
        }
        let mut pixels = Vec::with_capacity(b.cameras * 3 * s * s);
        for img in images {
            let bytes = resize(img.clone(), s);
            for c in 0..3 {
                pixels.extend(bytes.iter().skip(c).step_by(3).map(|&v| v as f32 / 255.0));
            }
        }
        let mut st = state.to_vec();
        self.meta.norm.state.apply(&mut st);
        let d = &self.device;
        let x = CriticInput {
            images: Tensor::from_data(TensorData::new(pixels, [1, b.cameras, 3, s, s]), d),
            text: Tensor::<2, Int>::from_data(
                TensorData::new(text_ids(instruction, b.text_len), [1, b.text_len]),
                d,
            ),
            state: Tensor::from_data(TensorData::new(st, [1, b.state_dim]), d),
            actions: Tensor::zeros([1, h, a], d),
        };
        let noise = Tensor::from_data(TensorData::new(normals(&mut self.rng, h * a), [1, h, a]), d);
        let chunk = self
            .policy
            .sample(&x, noise)
            .into_data()
            .try_to_vec::<f32>()
            .expect("float actions");
        Ok(chunk
            .chunks_exact(a)
            .map(|row| {
                let mut v = row.to_vec();
                self.meta.norm.action.invert(&mut v);
                v
            })
            .collect())
    }
}
