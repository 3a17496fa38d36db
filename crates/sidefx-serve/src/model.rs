//! The models a server can put behind its socket: something that judges
//! candidate chunks ([`Scorer`], the critic) and something that proposes
//! them ([`Actor`], a policy). The server knows them only through these
//! traits, so its tests can put hand-made scores and chunks behind it.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use sidefx_baselines::runner::PolicyRunner;
use sidefx_critic::judge::{Judgement, TrainedCritic};
use sidefx_critic::processor::{Chunk, Observation, Processor};

/// What a model reads and writes, announced in the metadata frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelInfo {
    /// `critic` or `policy`.
    pub kind: &'static str,
    /// The model's cameras, by dataset key.
    pub cameras: Vec<String>,
    pub state_dim: usize,
    pub action_dim: usize,
    /// Actions per chunk.
    pub horizon: usize,
    /// Reads the scene's true state (privileged critics).
    pub environment: bool,
}

impl ModelInfo {
    pub fn of(kind: &'static str, p: &Processor) -> ModelInfo {
        ModelInfo {
            kind,
            cameras: p.cameras.clone(),
            state_dim: p.state_dim,
            action_dim: p.action_dim,
            horizon: p.horizon,
            environment: p.environment_dim > 0,
        }
    }
}

/// Judges candidate chunks for one observation.
pub trait Scorer: Send + Sync + 'static {
    fn info(&self) -> ModelInfo;
    /// The score at or above which an action is risky.
    fn threshold(&self) -> f64;
    fn judge(&self, obs: &Observation, chunks: &[Chunk]) -> Result<Judgement, String>;
}

impl Scorer for TrainedCritic {
    fn info(&self) -> ModelInfo {
        ModelInfo::of("critic", &self.processor)
    }

    fn threshold(&self) -> f64 {
        self.threshold
    }

    fn judge(&self, obs: &Observation, chunks: &[Chunk]) -> Result<Judgement, String> {
        TrainedCritic::judge(self, obs, chunks).map_err(|e| e.to_string())
    }
}

/// Proposes a chunk for one observation, its randomness drawn from the
/// connection's own stream (so one client's session is reproducible).
pub trait Actor: Send + Sync + 'static {
    fn info(&self) -> ModelInfo;
    fn act(&self, obs: &Observation, rng: &mut ChaCha8Rng) -> Result<Chunk, String>;
}

impl Actor for PolicyRunner {
    fn info(&self) -> ModelInfo {
        ModelInfo::of("policy", &self.meta.processor())
    }

    fn act(&self, obs: &Observation, rng: &mut ChaCha8Rng) -> Result<Chunk, String> {
        self.sample(obs, rng).map_err(|e| e.to_string())
    }
}

/// Each connection's random stream: the server's seed, whichever
/// connection it is, so a client sees the same chunks on every run.
pub fn connection_rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}
