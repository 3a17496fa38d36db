//! `sidefx serve`: a critic, a policy or a gate behind openpi's websocket
//! policy-server wire format.

use crate::args::DeviceArg;
use anyhow::Result;
use clap::Args;
use sidefx_serve::gate::GateConfig;
use sidefx_serve::server::ServeConfig;
use sidefx_serve::upstream::UpstreamConfig;
use sidefx_serve::{Launch, run};
use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

#[derive(Args)]
pub struct ServeArgs {
    /// A critic run (folder or critic.sfxc): score the candidates each
    /// request carries, or, with --upstream, gate a policy server's chunks.
    #[arg(long, conflicts_with = "policy")]
    pub critic: Option<PathBuf>,
    /// A policy run (folder or policy.sfxp): propose chunks, as an openpi policy server does.
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// The openpi-compatible policy server to gate (ws://HOST:PORT).
    #[arg(long, requires = "critic")]
    pub upstream: Option<String>,
    /// API key the upstream expects (sent as `Authorization: Api-Key …`).
    #[arg(long, env = "SIDEFX_UPSTREAM_API_KEY", requires = "upstream")]
    pub upstream_api_key: Option<String>,
    /// Seconds to wait for one upstream reply.
    #[arg(long, default_value_t = UpstreamConfig::new("").timeout.as_secs())]
    pub upstream_timeout: u64,
    /// The robot's key map (JSON; see docs/serving.md). Default: the model's own names.
    #[arg(long)]
    pub keys: Option<PathBuf>,
    /// Address to listen on; loopback unless you choose otherwise.
    #[arg(long, default_value_t = ServeConfig::default().addr.ip())]
    pub host: IpAddr,
    #[arg(long, default_value_t = ServeConfig::default().addr.port())]
    pub port: u16,
    /// Clients must send `Authorization: Api-Key <key>`.
    #[arg(long, env = "SIDEFX_API_KEY")]
    pub api_key: Option<String>,
    /// Largest request frame in MiB (0: no limit).
    #[arg(long, default_value_t = ServeConfig::default().max_message_bytes.unwrap_or(0) >> 20)]
    pub max_frame_mib: usize,
    /// Connections served at once; more are answered 503.
    #[arg(long, default_value_t = ServeConfig::default().max_connections)]
    pub max_connections: usize,
    /// Gate: candidates drawn from the upstream per round.
    #[arg(long, default_value_t = GateConfig::default().candidates)]
    pub candidates: usize,
    /// Score at or above which an action is risky (default: the critic's).
    #[arg(long)]
    pub threshold: Option<f64>,
    /// Gate: the shortest safe prefix worth executing, in actions.
    #[arg(long, default_value_t = GateConfig::default().min_prefix)]
    pub min_prefix: usize,
    /// Gate: rounds of more candidates when nothing can be executed.
    #[arg(long, default_value_t = GateConfig::default().resample_budget)]
    pub resample_budget: usize,
    #[command(flatten)]
    pub pick: crate::args::PickArg,
    /// How the critic's scores are read: expected (the flow's expected
    /// score, one Euler step), median (one flow sample from its start),
    /// raw or mean:N (see gate-bench).
    #[arg(long, default_value_t = sidefx_critic::judge::Readout::GATE)]
    pub readout: sidefx_critic::judge::Readout,
    /// Policy: the seed of each connection's flow noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub device: DeviceArg,
}

pub fn run_serve(a: ServeArgs) -> Result<ExitCode> {
    let launch = Launch {
        critic: a.critic,
        policy: a.policy,
        upstream: a.upstream.map(|url| UpstreamConfig {
            url,
            api_key: a.upstream_api_key,
            timeout: Duration::from_secs(a.upstream_timeout),
        }),
        keys: a.keys,
        gate: GateConfig {
            candidates: a.candidates,
            threshold: a.threshold,
            min_prefix: a.min_prefix,
            resample_budget: a.resample_budget,
            pick: a.pick.pick,
            pick_margin: a.pick.pick_margin,
        },
        readout: a.readout,
        seed: a.seed,
        serve: ServeConfig {
            addr: SocketAddr::new(a.host, a.port),
            api_key: a.api_key,
            max_message_bytes: (a.max_frame_mib > 0).then_some(a.max_frame_mib << 20),
            max_connections: a.max_connections,
            ..ServeConfig::default()
        },
    };
    let log = Arc::new(|line: &str| eprintln!("{line}"));
    run(launch, &a.device.open()?, log, |addr, service| {
        // the line scripts wait for: the port is open
        println!(
            "serving {} on ws://{addr} (health: http://{addr}/healthz)",
            service.role()
        );
    })?;
    Ok(ExitCode::SUCCESS)
}
