//! What each kind of server answers: the critic scores the candidates a
//! request carries, the policy proposes a chunk, and the gate draws K
//! candidates from an upstream policy server, has the critic judge them
//! and answers with what [`crate::gate::decide`] chose. Model calls run on
//! blocking threads, at most `compute` at a time, so the socket tasks keep
//! answering pings while a model runs.

use crate::codec::{Message, NdArray, WireError, map};
use crate::gate::{Decision, GateConfig, decide};
use crate::keys::KeyMap;
use crate::model::{Actor, Scorer, connection_rng};
use crate::request;
use crate::upstream::{Upstream, UpstreamConfig, UpstreamError};
use rand_chacha::ChaCha8Rng;
use rmpv::Value;
use sidefx_critic::judge::{Judgement, Verdict};
use sidefx_critic::processor::Chunk;
use std::sync::Arc;
use std::time::Instant;
use tokio::sync::Semaphore;

/// Why one request got no answer.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RequestError {
    #[error("bad request: {0}")]
    Wire(#[from] WireError),
    #[error("the model refused the input: {0}")]
    Model(String),
    #[error("{0}")]
    Upstream(#[from] UpstreamError),
    #[error("internal error: {0}")]
    Internal(String),
}

/// The model behind the socket.
pub enum Service {
    Critic {
        scorer: Arc<dyn Scorer>,
        keys: KeyMap,
    },
    Policy {
        actor: Arc<dyn Actor>,
        keys: KeyMap,
        seed: u64,
    },
    Gate {
        /// Its threshold is the gate's (`gate.threshold` is set on the
        /// critic when it is loaded).
        scorer: Arc<dyn Scorer>,
        keys: KeyMap,
        gate: GateConfig,
        upstream: UpstreamConfig,
        /// The upstream's own metadata, read once at start.
        upstream_metadata: Value,
    },
}

/// One connection's state.
pub struct Session {
    pub id: u64,
    rng: ChaCha8Rng,
    upstream: Option<Upstream>,
}

/// An answer and the line logged for it.
pub struct Answer {
    pub reply: Message,
    pub log: String,
}

fn ms(since: Instant) -> f64 {
    since.elapsed().as_secs_f64() * 1e3
}

fn f64v(v: f64) -> Value {
    Value::F64(v)
}

impl Service {
    /// `critic`, `policy` or `gate`.
    pub fn role(&self) -> &'static str {
        match self {
            Service::Critic { .. } => "critic",
            Service::Policy { .. } => "policy",
            Service::Gate { .. } => "gate",
        }
    }

    /// The metadata frame sent on connect: the upstream's own (for a
    /// gate) with this server's description under `sidefx`.
    pub fn metadata(&self) -> Value {
        let info = |s: &dyn Scorer| serde_json::to_value(s.info()).expect("plain data");
        let (role, mut ours, base) = match self {
            Service::Critic { scorer, keys } => (
                "critic",
                serde_json::json!({"model": info(scorer.as_ref()), "threshold": scorer.threshold(), "keys": keys}),
                Value::Map(vec![]),
            ),
            Service::Policy { actor, keys, .. } => (
                "policy",
                serde_json::json!({"model": serde_json::to_value(actor.info()).expect("plain data"), "keys": keys}),
                Value::Map(vec![]),
            ),
            Service::Gate {
                scorer,
                keys,
                gate,
                upstream,
                upstream_metadata,
            } => (
                "gate",
                serde_json::json!({
                    "model": info(scorer.as_ref()),
                    "threshold": scorer.threshold(),
                    "keys": keys,
                    "gate": gate,
                    "upstream": upstream.url,
                }),
                upstream_metadata.clone(),
            ),
        };
        ours["role"] = role.into();
        ours["version"] = env!("CARGO_PKG_VERSION").into();
        let mut entries = match base {
            Value::Map(m) => m,
            _ => vec![],
        };
        entries.retain(|(k, _)| k.as_str() != Some("sidefx"));
        entries.push((Value::from("sidefx"), json_to_msgpack(&ours)));
        Value::Map(entries)
    }

    pub fn session(&self, id: u64) -> Session {
        let seed = match self {
            Service::Policy { seed, .. } => *seed,
            _ => 0,
        };
        Session {
            id,
            rng: connection_rng(seed),
            upstream: None,
        }
    }

    /// Answers one request (its frame already decoded) or says why not.
    pub async fn answer(
        &self,
        session: &mut Session,
        frame: &[u8],
        msg: Message,
        compute: &Arc<Semaphore>,
    ) -> Result<Answer, RequestError> {
        match self {
            Service::Critic { scorer, keys } => {
                let obs = request::observation(&msg, keys)?;
                let chunks = request::candidates(&msg, keys)?;
                let t = Instant::now();
                let j = judge(scorer, compute, obs, chunks).await?;
                let infer = ms(t);
                let mut reply = Message::default();
                add_judgement(&mut reply, &j);
                reply.set("policy_timing", map(vec![("infer_ms", f64v(infer))]));
                let log = format!(
                    "conn {}: judged {} candidates in {infer:.1} ms: {}",
                    session.id,
                    j.verdicts.len(),
                    summary(&j.verdicts)
                );
                Ok(Answer { reply, log })
            }
            Service::Policy { actor, keys, .. } => {
                let obs = request::observation(&msg, keys)?;
                let permit = compute.clone().acquire_owned().await.expect("never closed");
                let actor = actor.clone();
                let mut rng = session.rng.clone();
                let t = Instant::now();
                let (chunk, rng) = tokio::task::spawn_blocking(move || {
                    let _permit = permit;
                    let c = actor.act(&obs, &mut rng);
                    (c, rng)
                })
                .await
                .map_err(|e| RequestError::Internal(e.to_string()))?;
                let chunk = chunk.map_err(RequestError::Model)?;
                session.rng = rng;
                let infer = ms(t);
                let d = chunk.first().map_or(0, Vec::len);
                let flat: Vec<f32> = chunk.concat();
                let mut reply = Message::default();
                reply.set(
                    "actions",
                    NdArray::from_f32(vec![chunk.len(), d], &flat).to_value(),
                );
                reply.set("policy_timing", map(vec![("infer_ms", f64v(infer))]));
                let log = format!(
                    "conn {}: proposed {} actions in {infer:.1} ms",
                    session.id,
                    chunk.len()
                );
                Ok(Answer { reply, log })
            }
            Service::Gate {
                scorer,
                keys,
                gate,
                upstream,
                ..
            } => gate_answer(scorer, keys, gate, upstream, session, frame, msg, compute).await,
        }
    }
}

async fn judge(
    scorer: &Arc<dyn Scorer>,
    compute: &Arc<Semaphore>,
    obs: sidefx_critic::processor::Observation,
    chunks: Vec<Chunk>,
) -> Result<Judgement, RequestError> {
    let permit = compute.clone().acquire_owned().await.expect("never closed");
    let scorer = scorer.clone();
    tokio::task::spawn_blocking(move || {
        let _permit = permit;
        scorer.judge(&obs, &chunks)
    })
    .await
    .map_err(|e| RequestError::Internal(e.to_string()))?
    .map_err(RequestError::Model)
}

/// The judgement's fields in a reply: scores `[K, H]`, per candidate its
/// chunk score, verdict and first risky step (−1: none), the safest one.
fn add_judgement(reply: &mut Message, j: &Judgement) {
    let k = j.scores.len();
    let h = j.scores.first().map_or(0, Vec::len);
    let flat: Vec<f32> = j.scores.concat();
    reply.set("scores", NdArray::from_f32(vec![k, h], &flat).to_value());
    let v = &j.verdicts;
    reply.set(
        "chunk_scores",
        NdArray::from_f64(vec![k], &v.iter().map(|v| v.score).collect::<Vec<_>>()).to_value(),
    );
    reply.set(
        "risky",
        NdArray::from_bool(vec![k], &v.iter().map(|v| v.risky).collect::<Vec<_>>()).to_value(),
    );
    reply.set(
        "first_risky_step",
        NdArray::from_i64(
            vec![k],
            &v.iter()
                .map(|v| v.first_risky_step.map_or(-1, |s| s as i64))
                .collect::<Vec<_>>(),
        )
        .to_value(),
    );
    reply.set("threshold", f64v(j.threshold));
    if let Some(s) = j.safest() {
        reply.set("safest", Value::from(s as u64));
    }
}

fn summary(v: &[Verdict]) -> String {
    v.iter()
        .map(|v| match v.first_risky_step {
            Some(s) => format!("{:.2} risky@{s}", v.score),
            None => format!("{:.2} safe", v.score),
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// The upstream connection of this session, made (again) when needed.
async fn connected<'a>(
    session: &'a mut Session,
    cfg: &UpstreamConfig,
) -> Result<&'a mut Upstream, UpstreamError> {
    if session.upstream.is_none() {
        session.upstream = Some(Upstream::connect(cfg).await?);
    }
    Ok(session.upstream.as_mut().expect("just connected"))
}

#[allow(clippy::too_many_arguments)]
async fn gate_answer(
    scorer: &Arc<dyn Scorer>,
    keys: &KeyMap,
    gate: &GateConfig,
    upstream: &UpstreamConfig,
    session: &mut Session,
    frame: &[u8],
    msg: Message,
    compute: &Arc<Semaphore>,
) -> Result<Answer, RequestError> {
    let obs = request::observation(&msg, keys)?;
    let horizon = scorer.info().horizon;
    // every candidate drawn: the upstream's reply and its actions (cut to
    // the critic's horizon: actions it has not judged are never run)
    let mut drawn: Vec<(Message, NdArray)> = Vec::new();
    // every candidate's judgement, all rounds
    let mut all = Judgement {
        scores: Vec::new(),
        verdicts: Vec::new(),
        threshold: scorer.threshold(),
        flow_start: None,
    };
    let (mut upstream_ms, mut judge_ms, mut rounds) = (0.0, 0.0, 0);
    let decision = loop {
        rounds += 1;
        let t = Instant::now();
        let mut chunks = Vec::with_capacity(gate.candidates);
        for _ in 0..gate.candidates {
            let up = connected(session, upstream).await?;
            let reply = match up.infer(frame).await {
                Ok(r) => r,
                Err(e) => {
                    if e.is_lost() {
                        session.upstream = None; // reconnect on the next request
                    }
                    return Err(e.into());
                }
            };
            let bad_reply = |detail: String| {
                RequestError::Upstream(UpstreamError::Protocol {
                    url: upstream.url.clone(),
                    detail: format!("reply: {detail}"),
                })
            };
            let actions = crate::keys::Field::key("actions")
                .array(&reply)
                .map_err(|e| bad_reply(e.to_string()))?;
            let chunk =
                request::chunks(&actions, "actions").map_err(|e| bad_reply(e.to_string()))?;
            if chunk.len() != 1 {
                return Err(bad_reply(format!(
                    "`actions` of shape {:?}, not one chunk [H, D]",
                    actions.shape
                )));
            }
            let mut chunk = chunk.into_iter().next().expect("one chunk");
            chunk.truncate(horizon);
            chunks.push(chunk);
            drawn.push((reply, actions.rows(horizon)));
        }
        upstream_ms += ms(t);
        let t = Instant::now();
        // the gate's threshold is the critic's own (set at launch)
        let j = judge(scorer, compute, obs.clone(), chunks).await?;
        judge_ms += ms(t);
        all.threshold = j.threshold;
        all.verdicts.extend(j.verdicts);
        all.scores.extend(j.scores);
        match decide(&all.verdicts, gate.resample_budget + 1 - rounds, gate) {
            Decision::Resample => continue,
            d => break d,
        }
    };
    let (mut reply, chosen, steps) = match &decision {
        Decision::Execute { candidate } => {
            let (r, a) = drawn[*candidate].clone();
            (r, Some(*candidate), Some(a))
        }
        Decision::Truncate { candidate, steps } => {
            let (r, a) = drawn[*candidate].clone();
            (r, Some(*candidate), Some(a.rows(*steps)))
        }
        Decision::Defer { .. } | Decision::Resample => {
            let (r, _) = drawn.last().cloned().expect("one round at least");
            (r, None, None)
        }
    };
    match steps {
        Some(a) => reply.set("actions", a.to_value()),
        None => {
            reply.remove("actions");
        }
    }
    let mut ours = Message::default();
    ours.set("decision", Value::from(decision.name()));
    if let Some(c) = chosen {
        ours.set("candidate", Value::from(c as u64));
    }
    if let Decision::Truncate { steps, .. } = decision {
        ours.set("steps", Value::from(steps as u64));
    }
    if let Decision::Defer { reason } = &decision {
        reply.set("defer", Value::Boolean(true));
        reply.set("reason", Value::from(reason.as_str()));
        ours.set("reason", Value::from(reason.as_str()));
    }
    ours.set("rounds", Value::from(rounds as u64));
    add_judgement(&mut ours, &all);
    ours.set("upstream_ms", f64v(upstream_ms));
    ours.set("judge_ms", f64v(judge_ms));
    reply.set("sidefx", ours.to_value());
    let log = format!(
        "conn {}: {}{} after {} candidates in {rounds} round(s) (upstream {upstream_ms:.1} ms, critic {judge_ms:.1} ms): {}",
        session.id,
        decision.name(),
        match &decision {
            Decision::Execute { candidate } => format!(" candidate {candidate}"),
            Decision::Truncate { candidate, steps } =>
                format!(" candidate {candidate} to {steps} actions"),
            Decision::Defer { reason } => format!(" ({reason})"),
            Decision::Resample => String::new(),
        },
        all.verdicts.len(),
        summary(&all.verdicts)
    );
    Ok(Answer { reply, log })
}

/// JSON (the metadata's description) as msgpack.
pub fn json_to_msgpack(j: &serde_json::Value) -> Value {
    match j {
        serde_json::Value::Null => Value::Nil,
        serde_json::Value::Bool(b) => Value::Boolean(*b),
        serde_json::Value::Number(n) => match (n.as_u64(), n.as_i64()) {
            (Some(u), _) => Value::from(u),
            (None, Some(i)) => Value::from(i),
            _ => Value::F64(n.as_f64().unwrap_or(f64::NAN)),
        },
        serde_json::Value::String(s) => Value::from(s.as_str()),
        serde_json::Value::Array(a) => Value::Array(a.iter().map(json_to_msgpack).collect()),
        serde_json::Value::Object(o) => Value::Map(
            o.iter()
                .map(|(k, v)| (Value::from(k.as_str()), json_to_msgpack(v)))
                .collect(),
        ),
    }
}
