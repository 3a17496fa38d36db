//! The server over real sockets, with hand-made models behind it: the
//! wire, errors that end one connection only, health, keys, limits, the
//! gate against an upstream policy server, and many clients at once.

use crate::codec::{Message, NdArray, decode};
use crate::endpoint::Service;
use crate::gate::GateConfig;
use crate::keys::{Field, KeyMap};
use crate::model::{Actor, ModelInfo, Scorer};
use crate::server::{ServeConfig, serve};
use crate::upstream::{Upstream, UpstreamConfig};
use futures_util::{SinkExt, StreamExt};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rmpv::Value;
use sidefx_critic::judge::{Judgement, Verdict};
use sidefx_critic::processor::{Chunk, Observation};
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::oneshot;
use tokio_tungstenite::tungstenite::Message as Frame;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;

const H: usize = 8;
const CAM: &str = "observation.images.top";

fn info(kind: &'static str) -> ModelInfo {
    ModelInfo {
        kind,
        cameras: vec![CAM.into()],
        state_dim: 2,
        action_dim: 2,
        horizon: H,
        environment: false,
    }
}

/// Scores each action by its first number: chunks are written so that
/// the test knows the verdicts.
struct FirstNumber;

impl Scorer for FirstNumber {
    fn info(&self) -> ModelInfo {
        info("critic")
    }
    fn threshold(&self) -> f64 {
        0.5
    }
    fn judge(&self, obs: &Observation, chunks: &[Chunk]) -> Result<Judgement, String> {
        if obs.state.len() != 2 {
            return Err(format!(
                "state: {} numbers, the critic takes 2",
                obs.state.len()
            ));
        }
        let scores: Vec<Vec<f32>> = chunks
            .iter()
            .map(|c| (0..H).map(|i| c[i.min(c.len() - 1)][0]).collect())
            .collect();
        let verdicts = scores
            .iter()
            .zip(chunks)
            .map(|(s, c)| {
                let real = &s[..c.len()];
                let score = real.iter().fold(f64::MIN, |m, &v| m.max(v as f64));
                Verdict {
                    score,
                    risky: score >= 0.5,
                    first_risky_step: real.iter().position(|&v| v >= 0.5),
                    actions: c.len(),
                    rank: score,
                }
            })
            .collect();
        Ok(Judgement {
            scores,
            verdicts,
            threshold: 0.5,
            flow_start: None,
        })
    }
}

/// A policy whose chunks depend on the observation's first state number
/// (the plan) and on how many chunks it has proposed:
/// 0: safe; 1: risky from action 5 on; 2: risky from action 0;
/// 3: risky from action 0 for the first 2 calls, safe after.
struct Planned {
    calls: AtomicUsize,
}

impl Actor for Planned {
    fn info(&self) -> ModelInfo {
        info("policy")
    }
    fn act(&self, obs: &Observation, rng: &mut ChaCha8Rng) -> Result<Chunk, String> {
        let n = self.calls.fetch_add(1, Ordering::SeqCst);
        let noise: f32 = rng.random::<f32>() * 0.01;
        let risky_from = match obs.state[0] as i32 {
            0 => H,
            1 => 5,
            2 => 0,
            3 if n < 2 => 0,
            3 => H,
            p => return Err(format!("no plan {p}")),
        };
        Ok((0..H)
            .map(|i| vec![if i >= risky_from { 0.9 } else { 0.1 + noise }, i as f32])
            .collect())
    }
}

struct Running {
    addr: SocketAddr,
    stop: Option<oneshot::Sender<()>>,
    done: tokio::task::JoinHandle<()>,
    lines: Arc<std::sync::Mutex<Vec<String>>>,
}

impl Running {
    fn url(&self) -> String {
        format!("ws://{}", self.addr)
    }
    async fn stop(mut self) {
        self.stop.take().unwrap().send(()).unwrap();
        tokio::time::timeout(Duration::from_secs(30), self.done)
            .await
            .expect("the server stops")
            .unwrap();
    }
}

async fn start(service: Service, cfg: ServeConfig) -> Running {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = oneshot::channel::<()>();
    let lines = Arc::new(std::sync::Mutex::new(Vec::new()));
    let sink = lines.clone();
    let log = Arc::new(move |l: &str| sink.lock().unwrap().push(l.to_string()));
    let done = tokio::spawn(async move {
        serve(
            listener,
            Arc::new(service),
            cfg,
            async {
                rx.await.ok();
            },
            log,
        )
        .await
        .unwrap()
    });
    Running {
        addr,
        stop: Some(tx),
        done,
        lines,
    }
}

fn critic_service() -> Service {
    Service::Critic {
        scorer: Arc::new(FirstNumber),
        keys: KeyMap::standard(&[CAM.into()], false),
    }
}

fn policy_service() -> Service {
    Service::Policy {
        actor: Arc::new(Planned {
            calls: AtomicUsize::new(0),
        }),
        keys: KeyMap::standard(&[CAM.into()], false),
        seed: 7,
    }
}

fn observation(plan: f32) -> Message {
    let mut m = Message::default();
    m.set(
        CAM,
        NdArray::from_u8(vec![4, 4, 3], vec![128; 48]).to_value(),
    );
    m.set(
        "observation.state",
        NdArray::from_f32(vec![2], &[plan, 0.0]).to_value(),
    );
    m.set("prompt", Value::from("stack the red block"));
    m
}

fn with_candidates(mut m: Message, chunks: &[Vec<[f32; 2]>]) -> Message {
    let h = chunks[0].len();
    let flat: Vec<f32> = chunks.iter().flatten().flatten().copied().collect();
    m.set(
        "actions",
        NdArray::from_f32(vec![chunks.len(), h, 2], &flat).to_value(),
    );
    m
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn connect(url: &str) -> (Ws, Value) {
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
    let meta = match ws.next().await.unwrap().unwrap() {
        Frame::Binary(b) => decode(&b).unwrap(),
        other => panic!("metadata frame: {other:?}"),
    };
    (ws, meta)
}

/// The reply to `msg`: `Ok(map)` for a binary frame, `Err(text)` for an
/// error frame (and then the close code).
async fn ask(ws: &mut Ws, frame: Vec<u8>) -> Result<Message, (String, Option<CloseCode>)> {
    ws.send(Frame::Binary(frame.into())).await.unwrap();
    match ws.next().await.unwrap().unwrap() {
        Frame::Binary(b) => Ok(Message::decode(&b).unwrap()),
        Frame::Text(t) => {
            let code = match ws.next().await {
                Some(Ok(Frame::Close(Some(c)))) => Some(c.code),
                _ => None,
            };
            Err((t.to_string(), code))
        }
        other => panic!("reply: {other:?}"),
    }
}

fn sidefx_meta<'a>(meta: &'a Value, key: &str) -> &'a Value {
    let m = Message::from_value(meta.clone()).unwrap();
    let Some(Value::Map(ours)) = m.get("sidefx").cloned() else {
        panic!("no sidefx metadata: {meta}")
    };
    let v = ours
        .iter()
        .find(|(k, _)| k.as_str() == Some(key))
        .map(|(_, v)| v.clone())
        .unwrap_or_else(|| panic!("no {key}"));
    Box::leak(Box::new(v))
}

fn get<'a>(m: &'a Message, path: &[&str]) -> &'a Value {
    let f = Field::Path(path.iter().map(|s| s.to_string()).collect());
    f.find(m)
        .unwrap_or_else(|| panic!("no {path:?} in {:?}", m.to_value()))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_critic_answers_scores_verdicts_and_timing_in_openpis_format() {
    let srv = start(critic_service(), ServeConfig::default()).await;
    let (mut ws, meta) = connect(&srv.url()).await;
    assert_eq!(sidefx_meta(&meta, "role").as_str(), Some("critic"));
    assert_eq!(sidefx_meta(&meta, "threshold").as_f64(), Some(0.5));

    let safe = vec![[0.1f32, 0.0]; H];
    let mut late = safe.clone();
    late[6][0] = 0.8;
    let req = with_candidates(observation(0.0), &[safe, late]);
    let r = ask(&mut ws, req.encode()).await.unwrap();
    let scores = NdArray::from_value(r.get("scores").unwrap())
        .unwrap()
        .unwrap();
    assert_eq!(scores.shape, [2, H]);
    assert_eq!(scores.to_f32()[H + 6], 0.8);
    let risky = NdArray::from_value(r.get("risky").unwrap())
        .unwrap()
        .unwrap();
    assert_eq!(risky.to_f64(), [0.0, 1.0]);
    let first = NdArray::from_value(r.get("first_risky_step").unwrap())
        .unwrap()
        .unwrap();
    assert_eq!(first.to_f64(), [-1.0, 6.0]);
    assert_eq!(r.get("safest").and_then(Value::as_u64), Some(0));
    assert!(get(&r, &["server_timing", "infer_ms"]).as_f64().unwrap() >= 0.0);
    assert!(get(&r, &["policy_timing", "infer_ms"]).as_f64().is_some());
    assert!(
        Field::Path(vec!["server_timing".into(), "prev_total_ms".into()])
            .find(&r)
            .is_none()
    );

    // one chunk [H, D] is one candidate; the second reply has prev_total_ms
    let mut one = observation(0.0);
    one.set(
        "actions",
        NdArray::from_f64(vec![2, 2], &[0.7, 0.0, 0.2, 0.0]).to_value(),
    );
    let r = ask(&mut ws, one.encode()).await.unwrap();
    let first = NdArray::from_value(r.get("first_risky_step").unwrap())
        .unwrap()
        .unwrap();
    assert_eq!(first.to_f64(), [0.0]);
    assert!(
        get(&r, &["server_timing", "prev_total_ms"])
            .as_f64()
            .unwrap()
            > 0.0
    );
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bad_request_closes_its_own_connection_with_1011_and_no_other() {
    let cfg = ServeConfig {
        max_message_bytes: Some(64 << 10),
        ..ServeConfig::default()
    };
    let srv = start(critic_service(), cfg).await;
    let good = with_candidates(observation(0.0), &[vec![[0.1, 0.0]; H]]);
    let (mut steady, _) = connect(&srv.url()).await;
    ask(&mut steady, good.encode()).await.unwrap();

    let mut f32_image = good.clone();
    f32_image.set(CAM, NdArray::from_f32(vec![4, 4, 3], &[0.5; 48]).to_value());
    let mut nan = good.clone();
    nan.set(
        "actions",
        NdArray::from_f32(vec![1, 2], &[f32::NAN, 0.0]).to_value(),
    );
    let mut missing = good.clone();
    missing.remove("prompt");
    let mut wide = good.clone();
    wide.set(
        "observation.state",
        NdArray::from_f32(vec![3], &[0.0; 3]).to_value(),
    );
    let mut fake = good.clone();
    fake.set(
        "actions",
        crate::codec::map(vec![("__ndarray__", Value::Boolean(true))]),
    );
    let mut big = good.clone();
    big.set("padding", Value::Binary(vec![0; 100 << 10]));
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (vec![0x81, 0xa1], "not msgpack"),
        (crate::codec::encode(&Value::from(5)), "not a map"),
        (f32_image.encode(), "`observation.images.top`: wrong dtype"),
        (nan.encode(), "`actions`: element 0 is NaN"),
        (missing.encode(), "`prompt`: missing"),
        (wide.encode(), "state: 3 numbers"),
        (
            fake.encode(),
            "`actions`: a map where a numpy array was expected",
        ),
        (big.encode(), "frame too large"),
    ];
    for (frame, want) in cases {
        let (mut ws, _) = connect(&srv.url()).await;
        let (text, code) = ask(&mut ws, frame).await.unwrap_err();
        assert!(text.contains(want), "want {want:?} in {text:?}");
        assert_eq!(code, Some(CloseCode::Error), "{want}");
        // the other client is served as before
        ask(&mut steady, good.encode()).await.unwrap();
    }
    // a text frame is not a request
    let (mut ws, _) = connect(&srv.url()).await;
    ws.send(Frame::text("hello")).await.unwrap();
    assert!(matches!(ws.next().await, Some(Ok(Frame::Text(t))) if t.contains("text frame")));
    let lines = srv.lines.lock().unwrap().join("\n");
    assert!(
        lines.contains("error: bad request: `prompt`: missing"),
        "{lines}"
    );
    srv.stop().await;
}

async fn http_get(addr: SocketAddr, path: &str) -> String {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).await.unwrap();
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_keys_and_the_connection_limit() {
    let cfg = ServeConfig {
        api_key: Some("s3cret".into()),
        max_connections: 2,
        ..ServeConfig::default()
    };
    let srv = start(critic_service(), cfg).await;
    let health = http_get(srv.addr, "/healthz").await;
    assert!(
        health.starts_with("HTTP/1.1 200 OK") && health.ends_with("OK\n"),
        "{health}"
    );

    let e = tokio_tungstenite::connect_async(srv.url())
        .await
        .unwrap_err();
    assert!(e.to_string().contains("401"), "{e}");
    let with_key = |key: &str| {
        let mut up = UpstreamConfig::new(&srv.url());
        up.api_key = Some(key.into());
        up
    };
    assert!(Upstream::connect(&with_key("wrong")).await.is_err());
    let a = Upstream::connect(&with_key("s3cret")).await.unwrap();
    let b = Upstream::connect(&with_key("s3cret")).await.unwrap();
    // a third is refused while two are open, and admitted once one closes
    let busy = http_get(srv.addr, "/").await;
    assert!(busy.starts_with("HTTP/1.1 503"), "{busy}");
    drop(a);
    let mut third = None;
    for _ in 0..200 {
        if let Ok(c) = Upstream::connect(&with_key("s3cret")).await {
            third = Some(c);
            break;
        }
        tokio::task::yield_now().await;
    }
    assert!(third.is_some(), "a slot frees when a client leaves");
    drop(b);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutting_down_closes_idle_clients_with_1001() {
    let srv = start(critic_service(), ServeConfig::default()).await;
    let (mut ws, _) = connect(&srv.url()).await;
    let url = srv.url();
    srv.stop().await;
    match ws.next().await {
        Some(Ok(Frame::Close(Some(c)))) => assert_eq!(c.code, CloseCode::Away),
        other => panic!("{other:?}"),
    }
    assert!(tokio_tungstenite::connect_async(url).await.is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_policy_serves_reproducible_chunks_per_connection() {
    let srv = start(policy_service(), ServeConfig::default()).await;
    let mut firsts = Vec::new();
    for _ in 0..2 {
        let (mut ws, meta) = connect(&srv.url()).await;
        assert_eq!(sidefx_meta(&meta, "role").as_str(), Some("policy"));
        let r = ask(&mut ws, observation(0.0).encode()).await.unwrap();
        let a = NdArray::from_value(r.get("actions").unwrap())
            .unwrap()
            .unwrap();
        assert_eq!(a.shape, [H, 2]);
        firsts.push(a);
    }
    assert_eq!(
        firsts[0], firsts[1],
        "each connection's noise starts at the seed"
    );
    srv.stop().await;
}

async fn gate_over(upstream: &Running, gate: GateConfig) -> Running {
    let up = UpstreamConfig::new(&upstream.url());
    let meta = Upstream::connect(&up).await.unwrap().metadata;
    let service = Service::Gate {
        scorer: Arc::new(FirstNumber),
        keys: KeyMap::standard(&[CAM.into()], false),
        gate,
        upstream: up,
        upstream_metadata: meta,
    };
    start(service, ServeConfig::default()).await
}

fn decision(r: &Message) -> String {
    get(r, &["sidefx", "decision"])
        .as_str()
        .unwrap()
        .to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_gate_executes_truncates_resamples_and_defers() {
    let policy = start(policy_service(), ServeConfig::default()).await;
    let gate = GateConfig {
        candidates: 2,
        threshold: None,
        min_prefix: 3,
        resample_budget: 1,
        ..GateConfig::default()
    };
    let srv = gate_over(&policy, gate).await;
    let (mut ws, meta) = connect(&srv.url()).await;
    assert_eq!(sidefx_meta(&meta, "role").as_str(), Some("gate"));
    let Value::Map(g) = sidefx_meta(&meta, "gate") else {
        panic!()
    };
    assert!(
        g.iter()
            .any(|(k, v)| k.as_str() == Some("candidates") && v.as_u64() == Some(2))
    );

    let r = ask(&mut ws, observation(0.0).encode()).await.unwrap();
    assert_eq!(decision(&r), "execute");
    let a = NdArray::from_value(r.get("actions").unwrap())
        .unwrap()
        .unwrap();
    assert_eq!(a.shape, [H, 2]);
    let scores = NdArray::from_value(get(&r, &["sidefx", "scores"]))
        .unwrap()
        .unwrap();
    assert_eq!(scores.shape, [2, H]);
    // the upstream's own fields pass through
    assert!(get(&r, &["policy_timing", "infer_ms"]).as_f64().is_some());

    let r = ask(&mut ws, observation(1.0).encode()).await.unwrap();
    assert_eq!(decision(&r), "truncate");
    assert_eq!(get(&r, &["sidefx", "steps"]).as_u64(), Some(5));
    let a = NdArray::from_value(r.get("actions").unwrap())
        .unwrap()
        .unwrap();
    assert_eq!(a.shape, [5, 2]);
    assert!(
        a.to_f32().chunks(2).all(|row| row[0] < 0.5),
        "only the safe prefix"
    );

    let r = ask(&mut ws, observation(2.0).encode()).await.unwrap();
    assert_eq!(decision(&r), "defer");
    assert!(r.get("actions").is_none());
    assert_eq!(r.get("defer"), Some(&Value::Boolean(true)));
    assert_eq!(get(&r, &["sidefx", "rounds"]).as_u64(), Some(2));
    assert!(
        r.get("reason")
            .unwrap()
            .as_str()
            .unwrap()
            .contains("4 candidates")
    );
    srv.stop().await;

    // a fresh policy whose first two chunks are risky: one resample, then execute
    let fresh = start(policy_service(), ServeConfig::default()).await;
    let srv = gate_over(
        &fresh,
        GateConfig {
            candidates: 2,
            min_prefix: 3,
            ..Default::default()
        },
    )
    .await;
    let (mut ws, _) = connect(&srv.url()).await;
    let r = ask(&mut ws, observation(3.0).encode()).await.unwrap();
    assert_eq!(decision(&r), "execute");
    assert_eq!(get(&r, &["sidefx", "rounds"]).as_u64(), Some(2));
    // one of the second round's two: the first drawn of those within the
    // pick margin of the lower-scored
    let c = get(&r, &["sidefx", "candidate"]).as_u64().unwrap() as usize;
    let s = NdArray::from_value(get(&r, &["sidefx", "chunk_scores"]))
        .unwrap()
        .unwrap()
        .to_f64();
    let within = s[2].min(s[3]) + GateConfig::default().pick_margin;
    assert_eq!(Some(c), (2..4).find(|&i| s[i] <= within), "{c} of {s:?}");
    let lines = srv.lines.lock().unwrap().join("\n");
    assert!(
        lines.contains(&format!(
            "execute candidate {c} after 4 candidates in 2 round(s)"
        )),
        "{lines}"
    );
    srv.stop().await;
    fresh.stop().await;
    policy.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_gate_reports_a_lost_upstream_and_reconnects() {
    let policy = start(policy_service(), ServeConfig::default()).await;
    let addr = policy.addr;
    let srv = gate_over(&policy, GateConfig::default()).await;
    policy.stop().await;
    let (mut ws, _) = connect(&srv.url()).await;
    let (text, code) = ask(&mut ws, observation(0.0).encode()).await.unwrap_err();
    assert!(text.contains(&format!("upstream ws://{addr}")), "{text}");
    assert_eq!(code, Some(CloseCode::Error));
    // the policy server comes back on the same port; the next client is served
    let listener = tokio::net::TcpListener::bind(addr).await.unwrap();
    let (tx, rx) = oneshot::channel::<()>();
    let back = tokio::spawn(async move {
        serve(
            listener,
            Arc::new(policy_service()),
            ServeConfig::default(),
            async {
                rx.await.ok();
            },
            Arc::new(|_: &str| {}),
        )
        .await
        .unwrap()
    });
    let (mut ws, _) = connect(&srv.url()).await;
    let r = ask(&mut ws, observation(0.0).encode()).await.unwrap();
    assert_eq!(decision(&r), "execute");
    srv.stop().await;
    tx.send(()).unwrap();
    back.await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sixteen_clients_at_once_are_all_answered() {
    let srv = start(critic_service(), ServeConfig::default()).await;
    let url = srv.url();
    let clients: Vec<_> = (0..16)
        .map(|c| {
            let url = url.clone();
            tokio::spawn(async move {
                let (mut ws, _) = connect(&url).await;
                for i in 0..10 {
                    let v = ((c * 10 + i) % 7) as f32 / 10.0;
                    let req = with_candidates(observation(0.0), &[vec![[v, 0.0]; H]]);
                    let r = ask(&mut ws, req.encode()).await.expect("no errors");
                    let s = NdArray::from_value(r.get("chunk_scores").unwrap())
                        .unwrap()
                        .unwrap();
                    assert_eq!(s.to_f64(), [v as f64], "client {c} gets its own answer");
                }
            })
        })
        .collect();
    // bounded in time as in count: a stuck server fails the test, not CI
    let all = futures_util::future::join_all(clients);
    for c in tokio::time::timeout(Duration::from_secs(120), all)
        .await
        .expect("16 clients answered within two minutes")
    {
        c.unwrap();
    }
    srv.stop().await;
}

/// Holds each judgement until the test lets it go.
struct Held {
    go: std::sync::Mutex<std::sync::mpsc::Receiver<()>>,
}

impl Scorer for Held {
    fn info(&self) -> ModelInfo {
        info("critic")
    }
    fn threshold(&self) -> f64 {
        0.5
    }
    fn judge(&self, obs: &Observation, chunks: &[Chunk]) -> Result<Judgement, String> {
        self.go.lock().unwrap().recv().map_err(|e| e.to_string())?;
        FirstNumber.judge(obs, chunks)
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pings_are_answered_while_the_model_runs() {
    let (go, wait) = std::sync::mpsc::channel();
    let service = Service::Critic {
        scorer: Arc::new(Held {
            go: std::sync::Mutex::new(wait),
        }),
        keys: KeyMap::standard(&[CAM.into()], false),
    };
    let srv = start(service, ServeConfig::default()).await;
    let (mut ws, _) = connect(&srv.url()).await;
    let req = with_candidates(observation(0.0), &[vec![[0.1, 0.0]; H]]);
    ws.send(Frame::Binary(req.encode().into())).await.unwrap();
    ws.send(Frame::Ping(b"still there?".to_vec().into()))
        .await
        .unwrap();
    // the model has not answered yet: the pong comes first
    match ws.next().await.unwrap().unwrap() {
        Frame::Pong(p) => assert_eq!(&p[..], b"still there?"),
        other => panic!("{other:?}"),
    }
    go.send(()).unwrap();
    match ws.next().await.unwrap().unwrap() {
        Frame::Binary(b) => assert!(Message::decode(&b).unwrap().get("scores").is_some()),
        other => panic!("{other:?}"),
    }
    srv.stop().await;
}
