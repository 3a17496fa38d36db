//! `sidefx label serve`: a local web page for labeling side effects in a
//! recording — the episode list with progress, the cameras in sync, a
//! frame-accurate timeline with the labeled intervals and (with a critic
//! run) the critic's score curve, keyboard shortcuts, and the taxonomy's
//! definitions at hand. Frames reach the page as PNG from the server, so
//! the browser needs no video codec. Every edit is saved at once
//! ([`store`]).

pub mod store;
mod time;

use sidefx_core::SideEffectKind;
use sidefx_critic::episode_scores::EpisodeScorer;
use sidefx_dataset::label_file::EpisodeLabels;
use sidefx_dataset::{Columns, Dataset, ImageValue, Value};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use store::{Edit, Store, StoreError};
use tiny_http::{Header, Method, Request, Response, Server};

const INDEX: &str = include_str!("../assets/index.html");
const APP_JS: &str = include_str!("../assets/app.js");
const APP_CSS: &str = include_str!("../assets/app.css");

/// What to serve.
pub struct LabelConfig {
    pub dataset: PathBuf,
    /// The label file (created from the dataset's own labels if absent).
    pub labels: PathBuf,
    /// A trained critic (folder or file) whose scores the timeline shows.
    pub critic: Option<PathBuf>,
    /// Frames between the critic's chunk starts.
    pub stride: usize,
    /// `127.0.0.1:PORT` by default; port 0 picks a free one.
    pub addr: SocketAddr,
    /// Recorded as `labeled_by` with every edit.
    pub user: Option<String>,
    /// Where the critic runs.
    pub device: sidefx_critic::burn::tensor::Device,
}

#[derive(Debug, thiserror::Error)]
pub enum LabelError {
    #[error(transparent)]
    Dataset(#[from] sidefx_dataset::DatasetError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error(transparent)]
    Critic(#[from] sidefx_critic::eval::EvalError),
    #[error("cannot listen on {addr}: {detail}")]
    Bind { addr: SocketAddr, detail: String },
}

pub struct LabelServer {
    server: Server,
    ds: Dataset,
    store: Store,
    scorer: Option<Mutex<EpisodeScorer>>,
    scores: Mutex<HashMap<u64, Vec<f32>>>,
    cameras: Vec<String>,
    user: Option<String>,
    stopped: std::sync::atomic::AtomicBool,
}

/// A reply: status, content type, body.
struct Reply(u16, &'static str, Vec<u8>);

impl Reply {
    fn json(v: &serde_json::Value) -> Self {
        Reply(200, "application/json", v.to_string().into_bytes())
    }

    fn error(status: u16, detail: impl std::fmt::Display) -> Self {
        let v = serde_json::json!({ "error": detail.to_string() });
        Reply(status, "application/json", v.to_string().into_bytes())
    }
}

impl LabelServer {
    pub fn bind(cfg: &LabelConfig) -> Result<Self, LabelError> {
        let ds = Dataset::open(&cfg.dataset)?;
        let store = Store::open(&ds, &cfg.labels)?;
        let scorer = match &cfg.critic {
            Some(run) => {
                let file = sidefx_critic::checkpoint::run_file(run, sidefx_critic::train::BEST);
                Some(Mutex::new(EpisodeScorer::load(
                    &file,
                    cfg.stride,
                    &cfg.device,
                )?))
            }
            None => None,
        };
        let server = Server::http(cfg.addr).map_err(|e| LabelError::Bind {
            addr: cfg.addr,
            detail: e.to_string(),
        })?;
        let cameras = ds
            .features()
            .camera_keys()
            .iter()
            .map(|k| k.to_string())
            .collect();
        Ok(LabelServer {
            server,
            ds,
            store,
            scorer,
            scores: Mutex::new(HashMap::new()),
            cameras,
            user: cfg.user.clone(),
            stopped: std::sync::atomic::AtomicBool::new(false),
        })
    }

    /// Where the server listens.
    pub fn addr(&self) -> SocketAddr {
        self.server
            .server_addr()
            .to_ip()
            .expect("an HTTP server listens on an IP address")
    }

    pub fn labels_path(&self) -> &Path {
        self.store.path()
    }

    /// Serves until [`LabelServer::stop`], on `threads` threads; a bad
    /// request gets an error reply and the others go on being served.
    pub fn run(&self, threads: usize) {
        use std::sync::atomic::Ordering;
        // Each worker looks at the stop flag at least every 200 ms, so that
        // `stop` ends all of them, not only the one it would wake.
        let tick = std::time::Duration::from_millis(200);
        std::thread::scope(|s| {
            for _ in 0..threads.max(1) {
                s.spawn(|| {
                    while !self.stopped.load(Ordering::SeqCst) {
                        match self.server.recv_timeout(tick) {
                            Ok(Some(req)) => self.answer(req),
                            Ok(None) => {}
                            Err(_) => break,
                        }
                    }
                });
            }
        });
    }

    /// Makes [`LabelServer::run`] return.
    pub fn stop(&self) {
        self.stopped
            .store(true, std::sync::atomic::Ordering::SeqCst);
        self.server.unblock();
    }

    fn answer(&self, mut req: Request) {
        let url = req.url().to_string();
        let path = url.split('?').next().unwrap_or("").to_string();
        let mut body = Vec::new();
        let reply = match req.as_reader().read_to_end(&mut body) {
            Err(e) => Reply::error(400, format!("reading the request: {e}")),
            Ok(_) => self.route(req.method(), &path, &body),
        };
        let Reply(status, ty, bytes) = reply;
        let header = Header::from_bytes("Content-Type", ty).expect("a valid header");
        let nocache = Header::from_bytes("Cache-Control", "no-store").expect("a valid header");
        let resp = Response::from_data(bytes)
            .with_status_code(status)
            .with_header(header)
            .with_header(nocache);
        // The page may be gone (a closed tab): nothing to do about it.
        let _ = req.respond(resp);
    }

    fn route(&self, method: &Method, path: &str, body: &[u8]) -> Reply {
        let parts: Vec<&str> = path.trim_matches('/').split('/').collect();
        match (method, parts.as_slice()) {
            (Method::Get, [""]) => Reply(200, "text/html; charset=utf-8", INDEX.into()),
            (Method::Get, ["app.js"]) => {
                Reply(200, "text/javascript; charset=utf-8", APP_JS.into())
            }
            (Method::Get, ["app.css"]) => Reply(200, "text/css; charset=utf-8", APP_CSS.into()),
            (Method::Get, ["api", "dataset"]) => self.dataset(),
            (Method::Get, ["api", "episode", e]) => self.with_episode(e, |e| self.episode(e)),
            (Method::Get, ["api", "scores", e]) => self.with_episode(e, |e| self.critic_scores(e)),
            (Method::Get, ["api", "frame", e, f, cam]) => {
                self.with_episode(e, |e| self.frame(e, f, cam))
            }
            (Method::Post, ["api", "episode", e, "edit"]) => {
                self.with_episode(e, |e| self.edit(e, body))
            }
            (_, ["api", ..]) => Reply::error(404, format!("no such request: {method} {path}")),
            _ => Reply::error(404, format!("no such page: {path}")),
        }
    }

    fn with_episode(&self, e: &str, f: impl FnOnce(u64) -> Reply) -> Reply {
        match e.parse::<u64>() {
            Ok(e) if (e as usize) < self.ds.num_episodes() => f(e),
            _ => Reply::error(
                404,
                format!(
                    "episode {e:?} does not exist; the dataset has {}",
                    self.ds.num_episodes()
                ),
            ),
        }
    }

    fn dataset(&self) -> Reply {
        let labels = match self.store.read() {
            Ok(l) => l,
            Err(e) => return Reply::error(500, e),
        };
        let episodes: Vec<serde_json::Value> = self
            .ds
            .episodes()
            .iter()
            .zip(&labels.episodes)
            .map(|(ep, l)| {
                serde_json::json!({
                    "index": ep.index,
                    "length": ep.length,
                    "task": ep.tasks.first(),
                    "reviewed": l.reviewed,
                    "intervals": l.intervals.len(),
                })
            })
            .collect();
        let kinds: Vec<serde_json::Value> = SideEffectKind::ALL
            .iter()
            .map(|k| serde_json::json!({"id": k.id(), "name": k.name(), "definition": k.definition()}))
            .collect();
        Reply::json(&serde_json::json!({
            "root": self.ds.root(),
            "labels": self.store.path(),
            "fps": self.ds.fps(),
            "cameras": self.cameras,
            "kinds": kinds,
            "critic": self.scorer.is_some(),
            "episodes": episodes,
        }))
    }

    fn episode(&self, e: u64) -> Reply {
        let labels = match self.store.read() {
            Ok(l) => l.episodes[e as usize].clone(),
            Err(err) => return Reply::error(500, err),
        };
        let ep = &self.ds.episodes()[e as usize];
        Reply::json(&serde_json::json!({
            "index": e,
            "length": ep.length,
            "fps": self.ds.fps(),
            "tasks": ep.tasks,
            "labels": labels,
        }))
    }

    fn critic_scores(&self, e: u64) -> Reply {
        let Some(scorer) = &self.scorer else {
            return Reply::error(404, "no critic: start the server with --critic RUN");
        };
        if let Some(s) = self
            .scores
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .get(&e)
        {
            return Reply::json(&serde_json::json!({ "scores": s }));
        }
        let scored = scorer
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .frame_scores(&self.ds, e);
        match scored {
            Ok(s) => {
                let v = serde_json::json!({ "scores": s });
                self.scores
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .insert(e, s);
                Reply::json(&v)
            }
            Err(err) => Reply::error(500, format!("scoring episode {e}: {err}")),
        }
    }

    fn frame(&self, e: u64, f: &str, cam: &str) -> Reply {
        if !self.cameras.iter().any(|c| c == cam) {
            return Reply::error(404, format!("{cam:?} is not a camera of the dataset"));
        }
        let Ok(f) = f.parse::<u64>() else {
            return Reply::error(400, format!("frame {f:?} is not a number"));
        };
        let frames = match self.ds.frames(e, f..f + 1, &Columns::only([cam])) {
            Ok(fr) => fr,
            Err(err) => return Reply::error(404, err),
        };
        match frames.first().and_then(|fr| fr.get(cam)) {
            Some(Value::Image(ImageValue::Encoded(png))) if png.bytes.starts_with(b"\x89PNG") => {
                Reply(200, "image/png", png.bytes.clone())
            }
            Some(Value::Image(img)) => match img.to_rgb() {
                Ok(rgb) => Reply(200, "image/png", rgb.encode_png()),
                Err(err) => Reply::error(500, err),
            },
            _ => Reply::error(500, format!("episode {e} frame {f}: no image for {cam}")),
        }
    }

    fn edit(&self, e: u64, body: &[u8]) -> Reply {
        let edit: Edit = match serde_json::from_slice(body) {
            Ok(x) => x,
            Err(err) => return Reply::error(400, format!("not an edit: {err}")),
        };
        let now = time::rfc3339_utc(std::time::SystemTime::now());
        match self.store.apply(e, edit, self.user.as_deref(), &now) {
            Ok(labels) => {
                Reply::json(&serde_json::to_value::<&EpisodeLabels>(&labels).expect("serializes"))
            }
            Err(StoreError::Bad(why)) => Reply::error(400, why),
            Err(err) => Reply::error(500, err),
        }
    }
}
