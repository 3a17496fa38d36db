//! A π backbone as a person asks for it: which model (π0.5, π0, or π0.5's
//! architecture on a PaliGemma), the file that initialises it, the
//! tokenizer, which parts train. Checked here, before a run starts.

use super::critic::{PiBackboneConfig, PiInit};
use super::model::PiConfig;
use super::prompt::PromptTokenizer;
use std::path::{Path, PathBuf};

/// Which backbone to fine-tune.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PiKind {
    Pi05,
    Pi0,
    /// π0.5's architecture initialised from a PaliGemma checkpoint.
    PaliGemma,
}

/// The published sizes, or `transformers`' test sizes (for smoke runs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PiSize {
    Full,
    Test,
}

/// Which parts of the backbone train.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Freeze {
    pub vision: bool,
    pub language: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Tokenizer(#[from] super::prompt::PromptError),
    #[error("{path}: not a safetensors file: {message}")]
    Weights { path: PathBuf, message: String },
    #[error("{0}")]
    Settings(String),
}

/// The model of `kind` at `size`.
pub fn model(kind: PiKind, size: PiSize) -> PiConfig {
    use super::model::PiVariant;
    let mut model = match (kind, size) {
        (PiKind::Pi0, PiSize::Full) => PiConfig::pi0(),
        (_, PiSize::Full) => PiConfig::pi05(),
        (PiKind::Pi0, PiSize::Test) => PiConfig::test_sizes(PiVariant::Pi0),
        (_, PiSize::Test) => PiConfig::test_sizes(PiVariant::Pi05),
    };
    if size == PiSize::Test {
        // Room for a real tokenizer's ids at the test width.
        model.paligemma.language.vocab = model.paligemma.language.vocab.max(512);
    }
    model
}

/// A backbone of random weights and no tokenizer, for timing: what reads
/// it takes token ids directly, never a prompt.
pub fn random(kind: PiKind, size: PiSize) -> PiBackboneConfig {
    PiBackboneConfig::new(model(kind, size), PiInit::Random, String::new())
}

/// The backbone's configuration: `tokenizer` read whole and checked (it
/// must parse, and its ids must fit the token table), `init` (when given)
/// checked to be a safetensors file or a folder of them (shards); without
/// one the weights are random.
pub fn backbone(
    kind: PiKind,
    size: PiSize,
    init: Option<&Path>,
    tokenizer: &Path,
    prompt_len: usize,
    freeze: Freeze,
) -> Result<PiBackboneConfig, SetupError> {
    let json = std::fs::read_to_string(tokenizer).map_err(|source| SetupError::Io {
        path: tokenizer.to_path_buf(),
        source,
    })?;
    if prompt_len == 0 {
        return Err(SetupError::Settings(
            "the prompt needs at least one token (--prompt-len)".into(),
        ));
    }
    let vocab = PromptTokenizer::from_json(&json, prompt_len, tokenizer)?.vocab_size();
    if let Some(path) = init {
        let bad = |e: super::load::LoadError| SetupError::Weights {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        for file in super::load::weight_files(path).map_err(bad)? {
            super::load::read_header(&file).map_err(bad)?;
        }
    }
    let mut model = model(kind, size);
    let rows = &mut model.paligemma.language.vocab;
    match size {
        // The test width takes any tokenizer: its table grows to fit.
        PiSize::Test => *rows = (*rows).max(vocab),
        PiSize::Full if vocab > *rows => {
            return Err(SetupError::Settings(format!(
                "{}: the tokenizer has {vocab} tokens, PaliGemma's table {rows}; is it PaliGemma's tokenizer.json?",
                tokenizer.display()
            )));
        }
        PiSize::Full => {}
    }
    let label = match (kind, init) {
        (_, None) => PiInit::Random,
        (PiKind::Pi05, Some(_)) => PiInit::Pi05,
        (PiKind::Pi0, Some(_)) => PiInit::Pi0,
        (PiKind::PaliGemma, Some(_)) => PiInit::PaliGemma,
    };
    Ok(PiBackboneConfig::new(model, label, json)
        .with_init_file(init.map(|p| p.display().to_string()))
        .with_prompt_len(prompt_len)
        .with_freeze_vision(freeze.vision)
        .with_freeze_language(freeze.language))
}
