//! The trained policy acting on raw observations: camera images at any
//! size, the joint state and the instruction in, an action chunk in the
//! dataset's units out. What closed-loop rollouts call. The observation
//! goes through the policy's processor, exactly as its training data did.

use crate::BaselineError;
use crate::burn;
use crate::policy::Policy;
use crate::policy_train::PolicyMeta;
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sidefx_critic::draws::normals;
use sidefx_critic::processor::{Chunk, Observation, Processor};
use sidefx_dataset::RgbImage;

pub struct PolicyRunner {
    pub policy: Policy,
    pub meta: PolicyMeta,
    processor: Processor,
    device: Device,
    /// Flow noise: one stream per runner, so a rollout is reproducible.
    rng: ChaCha8Rng,
}

impl PolicyRunner {
    pub fn new(meta: PolicyMeta, policy: Policy, device: Device, seed: u64) -> PolicyRunner {
        PolicyRunner {
            policy,
            processor: meta.processor(),
            meta,
            device,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// An action chunk (H actions of the dataset's action size) for the
    /// cameras in the order of the policy's camera keys.
    pub fn act(
        &mut self,
        images: &[RgbImage],
        state: &[f32],
        instruction: &str,
    ) -> Result<Chunk, BaselineError> {
        let obs = self.named(images, state, instruction)?;
        self.act_on(&obs)
    }

    /// An action chunk for a named observation.
    pub fn act_on(&mut self, obs: &Observation) -> Result<Chunk, BaselineError> {
        // The runner's own stream, lent to the stateless sampler.
        let mut rng = std::mem::replace(&mut self.rng, ChaCha8Rng::seed_from_u64(0));
        let chunk = self.sample(obs, &mut rng);
        self.rng = rng;
        chunk
    }

    /// The observation of cameras given in the policy's camera order.
    pub fn named(
        &self,
        images: &[RgbImage],
        state: &[f32],
        instruction: &str,
    ) -> Result<Observation, BaselineError> {
        let p = &self.processor;
        if images.len() != p.cameras.len() {
            return Err(BaselineError::Config(format!(
                "the policy takes {} cameras, got {}",
                p.cameras.len(),
                images.len()
            )));
        }
        Ok(Observation {
            images: p
                .cameras
                .iter()
                .cloned()
                .zip(images.iter().cloned())
                .collect(),
            state: state.to_vec(),
            instruction: instruction.to_string(),
            environment: None,
        })
    }

    /// An action chunk for `obs`, its flow noise drawn from `rng`.
    pub fn sample(&self, obs: &Observation, rng: &mut ChaCha8Rng) -> Result<Chunk, BaselineError> {
        let p = &self.processor;
        let x = p
            .observation(obs, &self.device)
            .map_err(|e| BaselineError::Config(format!("observation: {e}")))?;
        let (h, a) = (p.horizon, p.action_dim);
        let noise = Tensor::from_data(
            TensorData::new(normals(rng, h * a), [1, h, a]),
            &self.device,
        );
        let chunk = self
            .policy
            .sample(&x, noise)
            .into_data()
            .try_to_vec::<f32>()
            .expect("float actions");
        Ok(p.actions_to_dataset(&chunk))
    }
}
