//! The socket: openpi's websocket policy-server protocol. On connect, one
//! binary frame with the metadata; then strictly one binary reply per
//! binary request, with `server_timing` added. A request that cannot be
//! answered gets a text frame saying why and a close with code 1011, on
//! that connection only. `GET /healthz` answers `200 OK`.
//!
//! Bounded everywhere: at most `max_connections` sockets (more are
//! answered `503`), at most `compute` model calls at once, one request in
//! flight per connection (lockstep), frames up to `max_message_bytes`.

use crate::codec::{Message, map};
use crate::endpoint::{RequestError, Service};
use futures_util::{SinkExt, StreamExt};
use rmpv::Value;
use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Semaphore, watch};
use tokio::task::JoinSet;
use tokio_tungstenite::WebSocketStream;
use tokio_tungstenite::tungstenite::Message as Frame;
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::StatusCode;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::protocol::{CloseFrame, WebSocketConfig};

/// How the server listens and what it allows.
#[derive(Debug, Clone, PartialEq)]
pub struct ServeConfig {
    /// Loopback by default: expose it on purpose (`--host 0.0.0.0`).
    pub addr: SocketAddr,
    /// When set, clients must send `Authorization: Api-Key <key>`.
    pub api_key: Option<String>,
    /// The largest request frame (`None`: no limit, as openpi's server).
    pub max_message_bytes: Option<usize>,
    pub max_connections: usize,
    /// Model calls running at once (each already uses every core).
    pub compute: usize,
    /// Time allowed for a client's handshake.
    pub handshake_timeout: Duration,
}

impl Default for ServeConfig {
    fn default() -> ServeConfig {
        ServeConfig {
            addr: SocketAddr::from(([127, 0, 0, 1], 8000)),
            api_key: None,
            max_message_bytes: Some(64 << 20),
            max_connections: 64,
            compute: 1,
            handshake_timeout: Duration::from_secs(10),
        }
    }
}

/// Where log lines go (one per decision and per refused request).
pub type Log = Arc<dyn Fn(&str) + Send + Sync>;

/// Serves `service` on `listener` until `shutdown` completes; then stops
/// accepting, lets each connection finish the request it is answering,
/// closes it with 1001 and returns.
pub async fn serve(
    listener: TcpListener,
    service: Arc<Service>,
    cfg: ServeConfig,
    shutdown: impl Future<Output = ()>,
    log: Log,
) -> std::io::Result<()> {
    let metadata = Arc::new(crate::codec::encode(&service.metadata()));
    let compute = Arc::new(Semaphore::new(cfg.compute.max(1)));
    let slots = Arc::new(Semaphore::new(cfg.max_connections.max(1)));
    let (stop_tx, stop_rx) = watch::channel(false);
    let ids = AtomicU64::new(0);
    let mut tasks = JoinSet::new();
    tokio::pin!(shutdown);
    loop {
        let (stream, peer) = tokio::select! {
            _ = &mut shutdown => break,
            accepted = listener.accept() => match accepted {
                Ok(a) => a,
                Err(e) => {
                    log(&format!("accept failed: {e}"));
                    continue;
                }
            },
        };
        while tasks.try_join_next().is_some() {}
        let conn = Conn {
            id: ids.fetch_add(1, Ordering::Relaxed),
            peer,
            service: service.clone(),
            cfg: cfg.clone(),
            metadata: metadata.clone(),
            compute: compute.clone(),
            stop: stop_rx.clone(),
            log: log.clone(),
        };
        match slots.clone().try_acquire_owned() {
            Ok(permit) => {
                tasks.spawn(async move {
                    let _permit = permit;
                    conn.run(stream).await;
                });
            }
            Err(_) => {
                tasks.spawn(async move { conn.refuse_busy(stream).await });
            }
        }
    }
    let _ = stop_tx.send(true);
    while tasks.join_next().await.is_some() {}
    Ok(())
}

/// Completes on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let int = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let mut term = signal(SignalKind::terminate()).expect("a SIGTERM handler");
        tokio::select! {
            _ = int => {},
            _ = term.recv() => {},
        }
    }
    #[cfg(not(unix))]
    let _ = int.await;
}

struct Conn {
    id: u64,
    peer: SocketAddr,
    service: Arc<Service>,
    cfg: ServeConfig,
    metadata: Arc<Vec<u8>>,
    compute: Arc<Semaphore>,
    stop: watch::Receiver<bool>,
    log: Log,
}

const HEALTH: &[u8] = b"GET /healthz";

/// Plain HTTP answers (health, busy) before any websocket handshake.
async fn http_reply(mut stream: TcpStream, status: &str, body: &str) {
    // the request's head is read so the client sees an answer, not a reset
    let mut head = Vec::new();
    let mut buf = [0u8; 1024];
    while !head.windows(4).any(|w| w == b"\r\n\r\n") && head.len() < 16 << 10 {
        match tokio::time::timeout(Duration::from_secs(5), stream.read(&mut buf)).await {
            Ok(Ok(n)) if n > 0 => head.extend_from_slice(&buf[..n]),
            _ => break,
        }
    }
    let reply = format!(
        "HTTP/1.1 {status}\r\nContent-Type: text/plain\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    let _ = stream.write_all(reply.as_bytes()).await;
    let _ = stream.shutdown().await;
}

/// Whether the request on `stream` is `GET /healthz`, from its first bytes, unread.
async fn is_health_check(stream: &TcpStream, timeout: Duration) -> bool {
    let deadline = Instant::now() + timeout;
    let mut buf = [0u8; 16];
    loop {
        let n = match tokio::time::timeout(timeout, stream.peek(&mut buf)).await {
            Ok(Ok(n)) => n,
            _ => return false,
        };
        let seen = &buf[..n];
        if n == 0 || !HEALTH.starts_with(&seen[..n.min(HEALTH.len())]) {
            return false;
        }
        if n > HEALTH.len() {
            return matches!(seen[HEALTH.len()], b' ' | b'?');
        }
        if Instant::now() > deadline {
            return false;
        }
        // the request line came in pieces: wait for more of it
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

impl Conn {
    fn log(&self, line: &str) {
        (self.log)(line)
    }

    async fn refuse_busy(self, stream: TcpStream) {
        self.log(&format!(
            "conn {} from {}: refused, {} connections open",
            self.id, self.peer, self.cfg.max_connections
        ));
        http_reply(
            stream,
            "503 Service Unavailable",
            "too many connections; try again later\n",
        )
        .await;
    }

    async fn run(self, stream: TcpStream) {
        if is_health_check(&stream, self.cfg.handshake_timeout).await {
            http_reply(stream, "200 OK", "OK\n").await;
            return;
        }
        let key = self.cfg.api_key.clone();
        let check = move |req: &Request, resp: Response| -> Result<Response, ErrorResponse> {
            let Some(key) = &key else { return Ok(resp) };
            let sent = req
                .headers()
                .get("authorization")
                .and_then(|v| v.to_str().ok());
            if sent == Some(format!("Api-Key {key}").as_str()) {
                Ok(resp)
            } else {
                let mut r = ErrorResponse::new(Some("missing or wrong API key\n".into()));
                *r.status_mut() = StatusCode::UNAUTHORIZED;
                Err(r)
            }
        };
        let ws_cfg = WebSocketConfig::default()
            .max_message_size(self.cfg.max_message_bytes)
            .max_frame_size(self.cfg.max_message_bytes);
        let ws = match tokio::time::timeout(
            self.cfg.handshake_timeout,
            tokio_tungstenite::accept_hdr_async_with_config(stream, check, Some(ws_cfg)),
        )
        .await
        {
            Ok(Ok(ws)) => ws,
            Ok(Err(e)) => {
                self.log(&format!(
                    "conn {} from {}: handshake failed: {e}",
                    self.id, self.peer
                ));
                return;
            }
            Err(_) => {
                self.log(&format!(
                    "conn {} from {}: no handshake in time",
                    self.id, self.peer
                ));
                return;
            }
        };
        self.log(&format!("conn {} from {}: connected", self.id, self.peer));
        let end = self.session(ws).await;
        self.log(&format!("conn {}: {end}", self.id));
    }

    /// The lockstep loop; returns how the connection ended.
    async fn session(&self, mut ws: WebSocketStream<TcpStream>) -> String {
        if let Err(e) = ws.send(Frame::Binary(self.metadata.to_vec().into())).await {
            return format!("closed before the metadata was sent: {e}");
        }
        let mut session = self.service.session(self.id);
        let mut stop = self.stop.clone();
        let mut prev_total: Option<f64> = None;
        let mut pending: Option<Vec<u8>> = None;
        loop {
            let start = Instant::now();
            let frame = match pending.take() {
                Some(f) => f,
                None => {
                    let stopping = async {
                        let _ = stop.wait_for(|s| *s).await;
                    };
                    let next = tokio::select! {
                        _ = stopping => {
                            let _ = ws.close(Some(close(CloseCode::Away, "server shutting down"))).await;
                            return "closed: server shutting down".into();
                        }
                        next = ws.next() => next,
                    };
                    match next {
                        None => return "disconnected".into(),
                        Some(Err(e)) => return self.fail(&mut ws, &read_error(e)).await,
                        Some(Ok(Frame::Binary(b))) => b.to_vec(),
                        Some(Ok(Frame::Text(_))) => {
                            return self
                                .fail(
                                    &mut ws,
                                    "bad request: a text frame; requests are binary msgpack frames",
                                )
                                .await;
                        }
                        Some(Ok(Frame::Close(_))) => return "closed by the client".into(),
                        Some(Ok(_)) => continue, // ping: the stream queues its pong
                    }
                }
            };
            let msg = match Message::decode(&frame) {
                Ok(m) => m,
                Err(e) => {
                    return self.fail(&mut ws, &RequestError::from(e).to_string()).await;
                }
            };
            let t = Instant::now();
            let answer = {
                let fut = self
                    .service
                    .answer(&mut session, &frame, msg, &self.compute);
                tokio::pin!(fut);
                // read while the model runs, so pings are answered
                loop {
                    tokio::select! {
                        a = &mut fut => break a,
                        next = ws.next(), if pending.is_none() => match next {
                            None | Some(Ok(Frame::Close(_))) => return "closed by the client mid-request".into(),
                            Some(Err(e)) => return self.fail(&mut ws, &read_error(e)).await,
                            Some(Ok(Frame::Binary(b))) => pending = Some(b.to_vec()),
                            Some(Ok(_)) => { let _ = ws.flush().await; }
                        },
                    }
                }
            };
            let infer_ms = t.elapsed().as_secs_f64() * 1e3;
            let mut answer = match answer {
                Ok(a) => a,
                Err(e) => return self.fail(&mut ws, &e.to_string()).await,
            };
            let mut timing = vec![("infer_ms", Value::F64(infer_ms))];
            if let Some(p) = prev_total {
                timing.push(("prev_total_ms", Value::F64(p)));
            }
            answer.reply.set("server_timing", map(timing));
            self.log(&answer.log);
            if let Err(e) = ws.send(Frame::Binary(answer.reply.encode().into())).await {
                return format!("lost while replying: {e}");
            }
            prev_total = Some(start.elapsed().as_secs_f64() * 1e3);
        }
    }

    /// openpi's error reply: the message as a text frame, then close 1011.
    async fn fail(&self, ws: &mut WebSocketStream<TcpStream>, why: &str) -> String {
        self.log(&format!("conn {}: error: {why}", self.id));
        let _ = ws.send(Frame::text(why.to_string())).await;
        let _ = ws
            .close(Some(close(
                CloseCode::Error,
                "Internal server error. Traceback included in previous frame.",
            )))
            .await;
        // Read what the client still sends (the rest of an oversized frame,
        // its close reply) before dropping the socket: closing with unread
        // bytes resets the connection, and the client could lose the reason.
        let mut sink = [0u8; 16 << 10];
        let deadline = tokio::time::Instant::now() + Duration::from_secs(2);
        while let Ok(Ok(n)) = tokio::time::timeout_at(deadline, ws.get_mut().read(&mut sink)).await
        {
            if n == 0 {
                break;
            }
        }
        format!("closed after an error: {why}")
    }
}

fn close(code: CloseCode, reason: &str) -> CloseFrame {
    CloseFrame {
        code,
        reason: reason.into(),
    }
}

fn read_error(e: tokio_tungstenite::tungstenite::Error) -> String {
    use tokio_tungstenite::tungstenite::Error;
    match e {
        Error::Capacity(c) => format!("bad request: frame too large ({c})"),
        other => format!("bad request: {other}"),
    }
}
