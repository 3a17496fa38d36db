//! Arguments shared by several commands, and the compute device.

use clap::ValueEnum;
use sidefx_critic::burn::tensor::Device;
use sidefx_critic::model::{CriticConfig, HeadKind};

#[derive(Clone, Copy, ValueEnum)]
pub enum Preset {
    /// Seconds to train; for tests, smoke runs and the demo.
    Tiny,
    /// The CPU default.
    Small,
}

impl Preset {
    pub fn config(self, head: HeadKind) -> CriticConfig {
        match self {
            Preset::Tiny => CriticConfig::tiny(head),
            Preset::Small => CriticConfig::small(head),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Preset::Tiny => "tiny",
            Preset::Small => "small",
        }
    }
}

/// `sweep`, `sort`, `stack` or `all`.
pub fn tasks(name: &str) -> anyhow::Result<Vec<sidefx_sim::tasks::TaskKind>> {
    use sidefx_sim::tasks::TaskKind;
    if name == "all" {
        return Ok(TaskKind::ALL.to_vec());
    }
    match TaskKind::parse(name) {
        Some(t) => Ok(vec![t]),
        None => anyhow::bail!("unknown task {name:?} (sweep, sort, stack or all)"),
    }
}

/// The compute device: the GPU when built with `--features cuda`.
pub fn device() -> Device {
    #[cfg(feature = "cuda")]
    {
        Device::cuda(0)
    }
    #[cfg(not(feature = "cuda"))]
    {
        Device::flex()
    }
}
