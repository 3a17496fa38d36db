//! π0.5's inputs as its processor makes them: the robot state normalised
//! by quantiles and discretised into 256 bins inside the prompt
//! `Task: …, State: …;\nAction: `, tokenised by PaliGemma's tokenizer (a
//! user's `tokenizer.json`, read offline) with BOS, right-padded with id 0
//! or cut to the prompt length; state and actions zero-padded to 32 dims.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum PromptError {
    #[error("{path}: {message}")]
    Tokenizer { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Stats { path: PathBuf, message: String },
}

/// π0.5's state bin of a normalised value: the number of the 256 edges
/// `linspace(-1, 1, 257)[..256]` at or below it, minus one. Values below
/// -1 give -1 and the top bin holds everything from 1 − 2/256 up, as
/// `np.digitize` gives them (no clipping).
pub fn state_bin(x: f32) -> i32 {
    let x = x as f64;
    if x.is_nan() {
        // np.digitize sorts NaN after every edge.
        return 255;
    }
    // The edges are -1 + i/128, exact in binary, so the count is exact.
    let above = ((x + 1.0) * 128.0).floor();
    (above.clamp(-1.0, 255.0)) as i32
}

/// The prompt π0.5 is trained on: the instruction cleaned as its processor
/// cleans it (trimmed, `_` and newlines to spaces), the discretised state.
pub fn prompt(instruction: &str, normalised_state: &[f32]) -> String {
    let text: String = instruction
        .trim()
        .chars()
        .map(|c| if c == '_' || c == '\n' { ' ' } else { c })
        .collect();
    let bins: Vec<String> = normalised_state
        .iter()
        .map(|&x| state_bin(x).to_string())
        .collect();
    format!("Task: {text}, State: {};\nAction: ", bins.join(" "))
}

/// Quantile normalisation: `(x − q01)/(q99 − q01 + 1e-6)·2 − 1`, and back.
#[derive(Debug, Clone, PartialEq)]
pub struct Quantiles {
    pub q01: Vec<f32>,
    pub q99: Vec<f32>,
}

impl Quantiles {
    /// Dimensions beyond the statistics pass through unchanged.
    pub fn normalise(&self, x: &[f32]) -> Vec<f32> {
        x.iter()
            .enumerate()
            .map(|(i, &v)| match (self.q01.get(i), self.q99.get(i)) {
                (Some(&lo), Some(&hi)) => (v - lo) / (hi - lo + 1e-6) * 2.0 - 1.0,
                _ => v,
            })
            .collect()
    }

    pub fn unnormalise(&self, x: &[f32]) -> Vec<f32> {
        x.iter()
            .enumerate()
            .map(|(i, &v)| match (self.q01.get(i), self.q99.get(i)) {
                (Some(&lo), Some(&hi)) => (v + 1.0) / 2.0 * (hi - lo + 1e-6) + lo,
                _ => v,
            })
            .collect()
    }

    /// `state` or `actions` from openpi's `norm_stats.json`
    /// (`{"norm_stats": {"state": {"q01": […], "q99": […], …}, …}}`).
    pub fn from_norm_stats(path: &Path, key: &str) -> Result<Quantiles, PromptError> {
        let err = |message: String| PromptError::Stats {
            path: path.to_path_buf(),
            message,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err(e.to_string()))?;
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| err(e.to_string()))?;
        let entry = &v["norm_stats"][key];
        let list = |q: &str| -> Result<Vec<f32>, PromptError> {
            entry[q]
                .as_array()
                .ok_or_else(|| err(format!("no norm_stats.{key}.{q}")))?
                .iter()
                .map(|x| x.as_f64().map(|x| x as f32))
                .collect::<Option<Vec<f32>>>()
                .ok_or_else(|| err(format!("norm_stats.{key}.{q} holds a non-number")))
        };
        let q = Quantiles {
            q01: list("q01")?,
            q99: list("q99")?,
        };
        if q.q01.len() != q.q99.len() {
            return Err(err(format!(
                "norm_stats.{key}: {} q01 values but {} q99",
                q.q01.len(),
                q.q99.len()
            )));
        }
        Ok(q)
    }
}

/// Zero-padded (or cut) to `dim` values, as π0 pads state and actions.
pub fn pad(x: &[f32], dim: usize) -> Vec<f32> {
    let mut v: Vec<f32> = x.iter().copied().take(dim).collect();
    v.resize(dim, 0.0);
    v
}

/// PaliGemma's tokenizer, from a `tokenizer.json` on disk.
pub struct PromptTokenizer {
    inner: tokenizers::Tokenizer,
    /// Prompt length in tokens (π0.5: 200).
    pub max_len: usize,
}

/// Ids and which of them are real (not padding).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tokens {
    pub ids: Vec<i64>,
    pub valid: Vec<bool>,
}

impl PromptTokenizer {
    /// From the text of a `tokenizer.json`; `origin` names it in errors.
    pub fn from_json(
        json: &str,
        max_len: usize,
        origin: &Path,
    ) -> Result<PromptTokenizer, PromptError> {
        let inner: tokenizers::Tokenizer =
            json.parse()
                .map_err(|e: tokenizers::Error| PromptError::Tokenizer {
                    path: origin.to_path_buf(),
                    message: e.to_string(),
                })?;
        Ok(PromptTokenizer { inner, max_len })
    }

    pub fn from_file(path: &Path, max_len: usize) -> Result<PromptTokenizer, PromptError> {
        let inner = tokenizers::Tokenizer::from_file(path).map_err(|e| PromptError::Tokenizer {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Ok(PromptTokenizer { inner, max_len })
    }

    /// Tokens the tokenizer knows (its added ones included): the rows a
    /// token table needs for every id it can give.
    pub fn vocab_size(&self) -> usize {
        self.inner.get_vocab_size(true)
    }

    /// The ids of `text` after BOS (the tokenizer's own special tokens
    /// are left out, so a file with or without a BOS template agrees),
    /// right-padded with 0 or cut to `max_len`.
    pub fn encode(&self, text: &str) -> Tokens {
        let bos = self.inner.token_to_id("<bos>").unwrap_or(2) as i64;
        let enc = self
            .inner
            .encode(text, false)
            .expect("encoding a string with a loaded tokenizer");
        let mut ids: Vec<i64> = std::iter::once(bos)
            .chain(enc.get_ids().iter().map(|&i| i as i64))
            .take(self.max_len)
            .collect();
        let n = ids.len();
        ids.resize(self.max_len, 0);
        let valid = (0..self.max_len).map(|i| i < n).collect();
        Tokens { ids, valid }
    }
}

/// π0's prompt: the cleaned instruction and a newline; the state goes to
/// the suffix instead.
pub fn prompt_pi0(instruction: &str) -> String {
    let text: String = instruction
        .trim()
        .chars()
        .map(|c| if c == '_' || c == '\n' { ' ' } else { c })
        .collect();
    format!("{text}\n")
}

/// The prompt a π critic's processor writes: π0.5's (with the state) or
/// π0's, tokenised. Cheap to clone; equal when built from the same
/// tokenizer text and form.
#[derive(Clone)]
pub struct Prompter {
    tokenizer: std::sync::Arc<PromptTokenizer>,
    json: std::sync::Arc<str>,
    state_in_prompt: bool,
}

impl std::fmt::Debug for Prompter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Prompter")
            .field("tokenizer_bytes", &self.json.len())
            .field("max_len", &self.tokenizer.max_len)
            .field("state_in_prompt", &self.state_in_prompt)
            .finish()
    }
}

impl PartialEq for Prompter {
    fn eq(&self, o: &Prompter) -> bool {
        self.state_in_prompt == o.state_in_prompt
            && self.tokenizer.max_len == o.tokenizer.max_len
            && self.json == o.json
    }
}

impl Prompter {
    pub fn new(
        json: &str,
        max_len: usize,
        state_in_prompt: bool,
        origin: &Path,
    ) -> Result<Prompter, PromptError> {
        Ok(Prompter {
            tokenizer: std::sync::Arc::new(PromptTokenizer::from_json(json, max_len, origin)?),
            json: json.into(),
            state_in_prompt,
        })
    }

    /// The prompt's ids, `max_len` of them, 0 = padding.
    pub fn ids(&self, instruction: &str, normalised_state: &[f32]) -> Vec<i64> {
        let text = if self.state_in_prompt {
            prompt(instruction, normalised_state)
        } else {
            prompt_pi0(instruction)
        };
        self.tokenizer.encode(&text).ids
    }
}
