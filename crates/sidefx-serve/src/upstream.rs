//! A client of an openpi-compatible policy server, as `openpi-client`
//! speaks to one: connect, read the metadata frame, then one binary
//! request per binary reply. A text reply is the server's error.

use crate::codec::{self, Message};
use futures_util::{SinkExt, StreamExt};
use rmpv::Value;
use std::time::Duration;
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;
use tokio_tungstenite::tungstenite::protocol::WebSocketConfig;
use tokio_tungstenite::tungstenite::{self, Message as Frame};
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

/// Where the policy server is and how to talk to it.
#[derive(Debug, Clone, PartialEq)]
pub struct UpstreamConfig {
    /// `ws://host:port`.
    pub url: String,
    /// Sent as `Authorization: Api-Key …`, as `openpi-client` does.
    pub api_key: Option<String>,
    /// Longest wait for one reply (policies on a GPU answer in well under a second).
    pub timeout: Duration,
}

impl UpstreamConfig {
    pub fn new(url: &str) -> UpstreamConfig {
        UpstreamConfig {
            url: url.to_string(),
            api_key: None,
            timeout: Duration::from_secs(60),
        }
    }
}

/// The policy server did not answer as one should.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum UpstreamError {
    #[error("upstream {url}: cannot connect: {detail}")]
    Connect { url: String, detail: String },
    #[error("upstream {url}: connection lost: {detail}")]
    Lost { url: String, detail: String },
    #[error("upstream {url}: no reply within {seconds} s")]
    Timeout { url: String, seconds: u64 },
    #[error("upstream {url} answered with an error: {message}")]
    Remote { url: String, message: String },
    #[error("upstream {url}: {detail}")]
    Protocol { url: String, detail: String },
}

impl UpstreamError {
    /// The connection is gone and must be made again.
    pub fn is_lost(&self) -> bool {
        !matches!(self, UpstreamError::Protocol { .. })
    }
}

/// One connection to the policy server.
pub struct Upstream {
    ws: WebSocketStream<MaybeTlsStream<TcpStream>>,
    pub metadata: Value,
    cfg: UpstreamConfig,
}

impl Upstream {
    pub async fn connect(cfg: &UpstreamConfig) -> Result<Upstream, UpstreamError> {
        let fail = |detail: String| UpstreamError::Connect {
            url: cfg.url.clone(),
            detail,
        };
        let mut request = cfg
            .url
            .as_str()
            .into_client_request()
            .map_err(|e| fail(e.to_string()))?;
        if let Some(key) = &cfg.api_key {
            let v = HeaderValue::from_str(&format!("Api-Key {key}"))
                .map_err(|e| fail(e.to_string()))?;
            request.headers_mut().insert("Authorization", v);
        }
        // No size limit, as openpi-client: the policy's replies are trusted.
        let ws_cfg = WebSocketConfig::default()
            .max_message_size(None)
            .max_frame_size(None);
        let (ws, _) = tokio::time::timeout(
            cfg.timeout,
            tokio_tungstenite::connect_async_with_config(request, Some(ws_cfg), true),
        )
        .await
        .map_err(|_| fail(format!("no answer within {} s", cfg.timeout.as_secs())))?
        .map_err(|e| fail(e.to_string()))?;
        let mut up = Upstream {
            ws,
            metadata: Value::Nil,
            cfg: cfg.clone(),
        };
        let first = up.receive().await?;
        up.metadata =
            codec::decode(&first).map_err(|e| up.protocol(format!("metadata frame: {e}")))?;
        Ok(up)
    }

    fn protocol(&self, detail: String) -> UpstreamError {
        UpstreamError::Protocol {
            url: self.cfg.url.clone(),
            detail,
        }
    }

    async fn receive(&mut self) -> Result<Vec<u8>, UpstreamError> {
        let url = &self.cfg.url;
        let lost = |detail: String| UpstreamError::Lost {
            url: url.clone(),
            detail,
        };
        let deadline = tokio::time::Instant::now() + self.cfg.timeout;
        loop {
            let next = tokio::time::timeout_at(deadline, self.ws.next())
                .await
                .map_err(|_| UpstreamError::Timeout {
                    url: url.clone(),
                    seconds: self.cfg.timeout.as_secs(),
                })?;
            match next {
                None => return Err(lost("closed".into())),
                Some(Err(e)) => return Err(lost(e.to_string())),
                Some(Ok(Frame::Binary(b))) => return Ok(b.to_vec()),
                Some(Ok(Frame::Text(t))) => {
                    return Err(UpstreamError::Remote {
                        url: url.clone(),
                        message: t.to_string(),
                    });
                }
                Some(Ok(Frame::Close(c))) => {
                    return Err(lost(match c {
                        Some(c) => format!("closed ({} {})", u16::from(c.code), c.reason),
                        None => "closed".into(),
                    }));
                }
                Some(Ok(_)) => continue, // pings are answered by the stream
            }
        }
    }

    /// Sends one observation frame and reads its reply.
    pub async fn infer(&mut self, frame: &[u8]) -> Result<Message, UpstreamError> {
        self.ws
            .send(Frame::Binary(frame.to_vec().into()))
            .await
            .map_err(|e: tungstenite::Error| UpstreamError::Lost {
                url: self.cfg.url.clone(),
                detail: e.to_string(),
            })?;
        let reply = self.receive().await?;
        Message::decode(&reply).map_err(|e| self.protocol(format!("reply: {e}")))
    }
}
