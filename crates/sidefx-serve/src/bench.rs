//! What the server costs over calling the critic directly: the same
//! observation (two 224×224 cameras, as openpi's clients send) and
//! candidates judged by `TrainedCritic::judge` in-process, then through
//! `sidefx serve` on loopback by one client and by sixteen at once.
//! Latency is from sending the (already packed) request to having its
//! reply frame: the robot's own packing is the robot's.

use crate::codec::{Message, NdArray};
use crate::endpoint::Service;
use crate::keys::KeyMap;
use crate::model::Scorer;
use crate::server::{ServeConfig, serve};
use futures_util::{SinkExt, StreamExt};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rmpv::Value;
use serde::Serialize;
use sidefx_critic::judge::TrainedCritic;
use sidefx_critic::processor::{Chunk, Observation};
use sidefx_dataset::RgbImage;
use std::sync::Arc;
use std::time::Instant;
use tokio_tungstenite::tungstenite::Message as Frame;

#[derive(Debug, Clone, Copy)]
pub struct ServeBenchConfig {
    /// Timed requests per client.
    pub requests: usize,
    /// Clients of the concurrent measurement.
    pub clients: usize,
    pub candidates: usize,
    /// Side of the square camera images sent.
    pub image: usize,
}

impl Default for ServeBenchConfig {
    fn default() -> Self {
        ServeBenchConfig {
            requests: 20,
            clients: 16,
            candidates: 1,
            image: 224,
        }
    }
}

/// Percentiles of one set of latencies, in milliseconds.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Latency {
    pub min: f64,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
    pub requests: usize,
}

impl Latency {
    fn of(mut ms: Vec<f64>) -> Latency {
        ms.sort_by(f64::total_cmp);
        let at = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
        Latency {
            min: ms[0],
            p50: at(0.5),
            p99: at(0.99),
            max: ms[ms.len() - 1],
            requests: ms.len(),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct ServeBench {
    pub image: usize,
    pub candidates: usize,
    /// `judge` called in-process.
    pub direct: Latency,
    /// Through the server, one client.
    pub one_client: Latency,
    /// Through the server, `clients` clients at once.
    pub many_clients: Latency,
    pub clients: usize,
    /// Requests that got an error instead of scores.
    pub errors: usize,
    /// Median through the server minus median direct.
    pub overhead_ms: f64,
    /// Request frame size.
    pub request_bytes: usize,
}

fn request(critic: &TrainedCritic, cfg: &ServeBenchConfig) -> (Observation, Vec<Chunk>, Vec<u8>) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let info = Scorer::info(critic);
    let s = cfg.image;
    let mut msg = Message::default();
    let mut images = std::collections::BTreeMap::new();
    for cam in &info.cameras {
        let px: Vec<u8> = (0..s * s * 3).map(|_| rng.random()).collect();
        msg.set(cam, NdArray::from_u8(vec![s, s, 3], px.clone()).to_value());
        images.insert(
            cam.clone(),
            RgbImage {
                width: s as u32,
                height: s as u32,
                pixels: px,
            },
        );
    }
    let state: Vec<f32> = (0..info.state_dim).map(|_| rng.random::<f32>()).collect();
    msg.set(
        "observation.state",
        NdArray::from_f32(vec![state.len()], &state).to_value(),
    );
    msg.set("prompt", Value::from("put the red block in the green zone"));
    let (h, d, k) = (info.horizon, info.action_dim, cfg.candidates);
    let flat: Vec<f32> = (0..k * h * d).map(|_| rng.random::<f32>()).collect();
    msg.set(
        "actions",
        NdArray::from_f32(vec![k, h, d], &flat).to_value(),
    );
    let chunks = flat
        .chunks_exact(h * d)
        .map(|c| c.chunks_exact(d).map(<[f32]>::to_vec).collect())
        .collect();
    let obs = Observation {
        images,
        state,
        instruction: "put the red block in the green zone".into(),
        environment: None,
    };
    (obs, chunks, msg.encode())
}

/// Runs the measurements (see the module documentation).
pub fn run(critic: TrainedCritic, cfg: &ServeBenchConfig) -> Result<ServeBench, String> {
    let (obs, chunks, frame) = request(&critic, cfg);
    critic.judge(&obs, &chunks).map_err(|e| e.to_string())?; // warm-up
    let direct = Latency::of(
        (0..cfg.requests)
            .map(|_| {
                let t = Instant::now();
                critic.judge(&obs, &chunks).expect("judged once already");
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    );
    let keys = KeyMap::standard(&Scorer::info(&critic).cameras, false);
    let service = Arc::new(Service::Critic {
        scorer: Arc::new(critic),
        keys,
    });
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| e.to_string())?;
    let frame = Arc::new(frame);
    let request_bytes = frame.len();
    let (one, many, errors) = rt.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .map_err(|e| e.to_string())?;
        let url = format!("ws://{}", listener.local_addr().map_err(|e| e.to_string())?);
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(serve(
            listener,
            service,
            ServeConfig::default(),
            async {
                stopped.await.ok();
            },
            Arc::new(|_: &str| {}),
        ));
        let one = client(url.clone(), frame.clone(), cfg.requests).await?;
        let many: Vec<_> = (0..cfg.clients)
            .map(|_| tokio::spawn(client(url.clone(), frame.clone(), cfg.requests)))
            .collect();
        let (mut all, mut errors) = (Vec::new(), 0);
        for c in many {
            // a client that fails loses the requests it had left
            match c.await.map_err(|e| e.to_string())? {
                Ok(ms) => all.extend(ms),
                Err(_) => errors += cfg.requests,
            }
        }
        let _ = stop.send(());
        let _ = server.await;
        Ok::<_, String>((one, all, errors))
    })?;
    let one_client = Latency::of(one);
    Ok(ServeBench {
        image: cfg.image,
        candidates: cfg.candidates,
        overhead_ms: one_client.p50 - direct.p50,
        direct,
        one_client,
        many_clients: Latency::of(many),
        clients: cfg.clients,
        errors,
        request_bytes,
    })
}

/// One client's latencies over `n` timed requests (after one untimed).
async fn client(url: String, frame: Arc<Vec<u8>>, n: usize) -> Result<Vec<f64>, String> {
    let (mut ws, _) = tokio_tungstenite::connect_async(url)
        .await
        .map_err(|e| e.to_string())?;
    ws.next()
        .await
        .ok_or("no metadata")?
        .map_err(|e| e.to_string())?;
    let mut ms = Vec::with_capacity(n);
    for i in 0..=n {
        let t = Instant::now();
        ws.send(Frame::Binary(frame.to_vec().into()))
            .await
            .map_err(|e| e.to_string())?;
        match ws.next().await {
            Some(Ok(Frame::Binary(_))) => {}
            Some(Ok(Frame::Text(e))) => return Err(e.to_string()),
            other => return Err(format!("{other:?}")),
        }
        if i > 0 {
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok(ms)
}
