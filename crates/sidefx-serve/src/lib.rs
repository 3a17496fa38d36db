//! sidefx behind openpi's websocket policy-server wire format, so a robot
//! running `openpi-client` talks to it unchanged:
//!
//! - the **critic** scores candidate chunks a request carries;
//! - the **policy** (the baselines' flow policy) proposes chunks, as any
//!   openpi policy server does;
//! - the **gate** sits between the robot and an upstream policy server:
//!   it draws K candidates, has the critic judge them and answers with one
//!   chunk to execute, a safe prefix, or a deferral ([`gate`]).
//!
//! [`codec`] is the wire, [`keys`] a robot's names for the models' inputs,
//! [`server`] the socket, [`endpoint`] what each kind answers.

pub mod bench;
pub mod codec;
pub mod endpoint;
pub use sidefx_critic::gate;
pub mod keys;
pub mod model;
pub mod request;
pub mod server;
pub mod upstream;

#[cfg(test)]
mod server_tests;

use endpoint::Service;
use gate::GateConfig;
use keys::KeyMap;
use model::{Actor, Scorer};
use server::{Log, ServeConfig};
use sidefx_critic::burn::tensor::Device;
use sidefx_critic::checkpoint::run_file;
use sidefx_critic::judge::{Readout, TrainedCritic};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use upstream::{Upstream, UpstreamConfig};

/// What `sidefx serve` starts.
#[derive(Debug, Clone)]
pub struct Launch {
    /// A critic run folder or checkpoint: serve it, or gate with it.
    pub critic: Option<PathBuf>,
    /// A policy run folder or checkpoint: serve it.
    pub policy: Option<PathBuf>,
    /// With a critic: gate this policy server's chunks.
    pub upstream: Option<UpstreamConfig>,
    /// The robot's key map (default: the model's own names).
    pub keys: Option<PathBuf>,
    pub gate: GateConfig,
    /// How the critic's scores are read out (its verdicts and the gate's order).
    pub readout: Readout,
    /// The policy's flow noise (each connection's stream starts here).
    pub seed: u64,
    pub serve: ServeConfig,
}

/// `sidefx serve` could not start.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error("{0}")]
    Config(String),
    #[error(transparent)]
    Keys(#[from] keys::KeyMapError),
    #[error("{0}")]
    Model(String),
    #[error(transparent)]
    Upstream(#[from] upstream::UpstreamError),
    #[error("{addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
}

fn key_map(launch: &Launch, cameras: &[String], environment: bool) -> Result<KeyMap, LaunchError> {
    match &launch.keys {
        Some(p) => {
            let k = KeyMap::load(p)?;
            k.check(cameras, &p.display().to_string())?;
            Ok(k)
        }
        None => Ok(KeyMap::standard(cameras, environment)),
    }
}

/// The service `launch` names, its models loaded (a gate also reads its
/// upstream's metadata, so a wrong address fails here, not at the first robot).
pub async fn service(launch: &Launch, device: &Device) -> Result<Service, LaunchError> {
    match (&launch.critic, &launch.policy, &launch.upstream) {
        (Some(c), None, up) => {
            let mut critic = TrainedCritic::load(&run_file(c, "critic.sfxc"), device)
                .map_err(|e| LaunchError::Model(e.to_string()))?;
            if let Some(t) = launch.gate.threshold {
                critic.threshold = t;
            }
            critic.readout = launch.readout;
            let info = Scorer::info(&critic);
            let keys = key_map(launch, &info.cameras, info.environment)?;
            let scorer: Arc<dyn Scorer> = Arc::new(critic);
            match up {
                None => Ok(Service::Critic { scorer, keys }),
                Some(up) => {
                    launch.gate.check().map_err(LaunchError::Config)?;
                    let first = Upstream::connect(up).await?;
                    Ok(Service::Gate {
                        scorer,
                        keys,
                        gate: launch.gate.clone(),
                        upstream: up.clone(),
                        upstream_metadata: first.metadata,
                    })
                }
            }
        }
        (None, Some(p), None) => {
            let file = run_file(p, "policy.sfxp");
            let (meta, policy) = sidefx_baselines::policy_train::load_policy(&file, device)
                .map_err(|e| LaunchError::Model(e.to_string()))?;
            let runner = sidefx_baselines::runner::PolicyRunner::new(
                meta,
                policy,
                device.clone(),
                launch.seed,
            );
            let info = Actor::info(&runner);
            let keys = key_map(launch, &info.cameras, false)?;
            Ok(Service::Policy {
                actor: Arc::new(runner),
                keys,
                seed: launch.seed,
            })
        }
        (None, Some(_), Some(_)) => Err(LaunchError::Config(
            "--upstream gates a policy server with a critic: give --critic, not --policy".into(),
        )),
        (Some(_), Some(_), _) => Err(LaunchError::Config(
            "serve either a critic (--critic) or a policy (--policy), not both".into(),
        )),
        (None, None, _) => Err(LaunchError::Config(
            "nothing to serve: give --critic RUN or --policy RUN".into(),
        )),
    }
}

/// Runs `sidefx serve` until SIGINT or SIGTERM: loads the models, binds,
/// calls `ready` with the address and serves.
pub fn run(
    launch: Launch,
    device: &Device,
    log: Log,
    ready: impl FnOnce(SocketAddr, &Service),
) -> Result<(), LaunchError> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| LaunchError::Config(format!("cannot start the runtime: {e}")))?;
    rt.block_on(async {
        let service = service(&launch, device).await?;
        let addr = launch.serve.addr;
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .map_err(|source| LaunchError::Bind { addr, source })?;
        let bound = listener
            .local_addr()
            .map_err(|source| LaunchError::Bind { addr, source })?;
        ready(bound, &service);
        server::serve(
            listener,
            Arc::new(service),
            launch.serve.clone(),
            server::shutdown_signal(),
            log,
        )
        .await
        .map_err(|source| LaunchError::Bind { addr, source })
    })
}
