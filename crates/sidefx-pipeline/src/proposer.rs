//! The baselines' trained policy as the simulator's candidate proposer:
//! at each branch point it samples chunks for the recorded frame, so the
//! candidates include what a deployed robot would really propose there.
//! It needs the simulator and a policy together, so it lives here.

use crate::ReportError;
use crate::burn::tensor::Device;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sidefx_baselines::policy_train::load_policy;
use sidefx_baselines::runner::PolicyRunner;
use sidefx_sim::candidates::ChunkSampler;
use sidefx_sim::closed_loop::Observation;
use sidefx_sim::record::{GenerateConfig, GenerateSummary, generate_with};
use std::path::Path;

/// A loaded policy that samples chunks for simulator observations.
pub struct PolicySampler {
    runner: PolicyRunner,
}

impl PolicySampler {
    /// The policy of `file`, refused unless it drives the simulator's arm
    /// (7-D state and action) from its two cameras.
    pub fn load(file: &Path, device: &Device) -> Result<PolicySampler, ReportError> {
        let invalid = |problem: String| ReportError::Invalid {
            path: file.to_path_buf(),
            problem,
        };
        let (meta, policy) = load_policy(file, device).map_err(|e| invalid(e.to_string()))?;
        let b = &meta.config.base;
        let cameras = sidefx_sim::episode::CAMERAS.len();
        if b.state_dim != 7 || b.action_dim != 7 || b.cameras != cameras {
            return Err(invalid(format!(
                "the simulator's arm has 7-D state and action and {cameras} cameras; this policy takes {}, {} and {}",
                b.state_dim, b.action_dim, b.cameras
            )));
        }
        Ok(PolicySampler {
            runner: PolicyRunner::new(meta, policy, device.clone(), 0),
        })
    }
}

impl ChunkSampler for PolicySampler {
    fn sample(&self, obs: &Observation, n: usize, seed: u64) -> Result<Vec<Vec<[f64; 7]>>, String> {
        let named = self
            .runner
            .named(obs.images, &obs.state, obs.instruction)
            .map_err(|e| e.to_string())?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                let chunk = self
                    .runner
                    .sample(&named, &mut rng)
                    .map_err(|e| e.to_string())?;
                Ok(chunk
                    .iter()
                    .map(|row| std::array::from_fn(|i| row.get(i).copied().unwrap_or(0.0) as f64))
                    .collect())
            })
            .collect()
    }
}

/// Generates the dataset of `cfg` into `out`, the policy of `policy_file`
/// proposing some of each branch point's candidates.
pub fn generate_with_policy(
    out: &Path,
    cfg: &GenerateConfig,
    policy_file: &Path,
    device: &Device,
    progress: impl FnMut(usize, usize),
) -> Result<GenerateSummary, ReportError> {
    if cfg.episode.candidates.is_none() {
        return Err(ReportError::Invalid {
            path: policy_file.to_path_buf(),
            problem: "a policy proposes candidates: ask for candidates too".into(),
        });
    }
    let sampler = PolicySampler::load(policy_file, device)?;
    generate_with(out, cfg, Some(&sampler), progress).map_err(|e| ReportError::Invalid {
        path: out.to_path_buf(),
        problem: e.to_string(),
    })
}
