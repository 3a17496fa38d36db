//! Arguments shared by several commands, and the compute device.

use clap::ValueEnum;
use sidefx_critic::burn::tensor::Device;
use sidefx_critic::device::DeviceSpec;
use sidefx_critic::model::{CriticConfig, HeadKind};

#[derive(Clone, Copy, ValueEnum)]
pub enum Preset {
    /// 16-pixel cameras, width 32, 2 layers: `train`'s default (with the
    /// conv stem) and the demo's; seconds to train in tests.
    Tiny,
    /// 64-pixel cameras, width 64, 4 layers: the speed benchmarks' preset.
    Small,
    /// For GPUs (≈8 M parameters, 128-pixel cameras).
    Wide,
}

impl Preset {
    pub fn config(self, head: HeadKind) -> CriticConfig {
        match self {
            Preset::Tiny => CriticConfig::tiny(head),
            Preset::Small => CriticConfig::small(head),
            Preset::Wide => CriticConfig::wide(head),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Preset::Tiny => "tiny",
            Preset::Small => "small",
            Preset::Wide => "wide",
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

/// `--device`: where the command's models run.
#[derive(clap::Args, Clone, Copy)]
pub struct DeviceArg {
    /// Where models run: cpu, cuda[:N] or vulkan[:N]. The GPU backends need
    /// a build with `--features cuda` (after scripts/setup-cuda) or
    /// `--features vulkan`.
    #[arg(long = "device", env = "SIDEFX_DEVICE", default_value = "cpu")]
    pub spec: DeviceSpec,
}

impl DeviceArg {
    pub fn open(self) -> anyhow::Result<Device> {
        Ok(self.spec.open()?)
    }
}

/// `--pick` and `--pick-margin`: which safe candidate a critic's gate runs.
#[derive(clap::Args, Clone, Copy)]
pub struct PickArg {
    /// Which safe candidate runs: safest (the lowest score) or first (the
    /// first drawn: the policy's own choice among the safe ones).
    #[arg(long, default_value_t = sidefx_critic::gate::GateConfig::default().pick)]
    pub pick: sidefx_critic::gate::Pick,
    /// With the safest pick: safe candidates ranked within this of the
    /// lowest are tied, and the first drawn of them runs (0: the lowest;
    /// the first pick ignores it).
    #[arg(long, default_value_t = sidefx_critic::gate::GateConfig::default().pick_margin)]
    pub pick_margin: f64,
}
