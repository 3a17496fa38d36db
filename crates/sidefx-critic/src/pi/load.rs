//! Loading published weights by their hub names: LeRobot's π0/π0.5
//! `model.safetensors` (with or without LeRobot's `model.` prefix) and a
//! plain PaliGemma checkpoint in `transformers`' naming. burn-store reads
//! the memory-mapped file, transposes PyTorch's `[out, in]` Linear weights
//! and keeps each tensor's dtype (a bf16 file loads as bf16, never through
//! an f32 copy); this module maps names, checks the header first (so a bad
//! dtype or shape names its tensor) and reports what was loaded, what was
//! left as initialised and what the file held that the model does not use.

use burn::store::{ApplyError, ModuleSnapshot, PyTorchToBurnAdapter, SafetensorsStore};
use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

/// How a checkpoint's tensor names map to a module's parameter paths.
#[derive(Debug, Clone)]
pub struct Names {
    /// (hub prefix, module path prefix), most specific first.
    rules: Vec<(String, String)>,
    /// The tied output layer that doubles as the token embedding, and the
    /// embedding's hub name (read instead when the file has it).
    tied: (String, String),
    embedding: String,
    /// LeRobot's own saves prefix every name with `model.`.
    strip_model: bool,
    /// Older names read too (never written): the PaliGemma checkpoints on
    /// the hub predate `transformers` 4.52 (`language_model.model.…`,
    /// `vision_tower.…`), and the tied layer and the embedding under them.
    read_rules: Vec<(String, String)>,
    tied_also: Vec<String>,
    embedding_also: Vec<String>,
}

const PI: &str = "paligemma_with_expert.paligemma.";

/// Where a saved critic keeps the layers it adds to its backbone.
const CRITIC: &str = "side_effect_critic.";

impl Names {
    fn paligemma_parts(hub: &str, module: &str, strip_model: bool) -> Names {
        let rules = vec![
            (
                format!("{hub}model.vision_tower.vision_model."),
                format!("{module}vision."),
            ),
            (
                format!("{hub}model.multi_modal_projector.linear."),
                format!("{module}projector."),
            ),
            (
                format!("{hub}model.language_model."),
                format!("{module}language."),
            ),
        ];
        // Only a plain PaliGemma checkpoint comes in the older naming.
        let legacy = hub.is_empty();
        let read_rules = if legacy {
            vec![
                (
                    "vision_tower.vision_model.".into(),
                    format!("{module}vision."),
                ),
                (
                    "multi_modal_projector.linear.".into(),
                    format!("{module}projector."),
                ),
                ("language_model.model.".into(), format!("{module}language.")),
            ]
        } else {
            Vec::new()
        };
        Names {
            rules,
            tied: (
                format!("{hub}lm_head.weight"),
                format!("{module}language.embed_tokens.weight"),
            ),
            embedding: format!("{hub}model.language_model.embed_tokens.weight"),
            strip_model,
            read_rules,
            tied_also: legacy
                .then(|| "language_model.lm_head.weight".to_string())
                .into_iter()
                .collect(),
            embedding_also: legacy
                .then(|| "language_model.model.embed_tokens.weight".to_string())
                .into_iter()
                .collect(),
        }
    }

    /// A [`super::paligemma::PaliGemma`] from the PaliGemma inside a
    /// LeRobot π0/π0.5 file.
    pub fn paligemma_in_pi() -> Names {
        Names::paligemma_parts(PI, "", true)
    }

    /// A [`super::paligemma::PaliGemma`] from a `transformers` PaliGemma
    /// checkpoint (`model.vision_tower.…`, `lm_head.weight`).
    pub fn paligemma() -> Names {
        Names::paligemma_parts("", "", false)
    }

    /// A [`super::model::PiModel`] from a LeRobot π0/π0.5 file: PaliGemma,
    /// the expert and the action and time projections (the expert's unused
    /// `lm_head` is ignored).
    pub fn pi() -> Names {
        let mut n = Names::paligemma_parts(PI, "paligemma.", true);
        n.rules.push((
            "paligemma_with_expert.gemma_expert.model.".into(),
            "expert.".into(),
        ));
        for top in [
            "action_in_proj.",
            "action_out_proj.",
            "time_mlp_in.",
            "time_mlp_out.",
            "state_proj.",
            "action_time_mlp_in.",
            "action_time_mlp_out.",
        ] {
            n.rules.push((top.into(), top.into()));
        }
        n
    }

    /// A [`super::model::PiModel`] whose PaliGemma comes from a
    /// `transformers` PaliGemma checkpoint: the initialisation without robot
    /// pretraining (the expert and projections keep theirs).
    pub fn pi_from_paligemma() -> Names {
        Names::paligemma_parts("", "paligemma.", false)
    }

    /// The same names for a module that holds this one as its field
    /// `field` (module paths gain `field.`).
    pub fn under(mut self, field: &str) -> Names {
        for (_, module) in self.rules.iter_mut().chain(self.read_rules.iter_mut()) {
            *module = format!("{field}.{module}");
        }
        self.tied.1 = format!("{field}.{}", self.tied.1);
        self
    }

    /// A [`super::critic::PiCritic`] from a LeRobot π0/π0.5 file (its new
    /// layers are reported as initialised) or from a critic this project
    /// saved, whose new layers are stored under `side_effect_critic.`.
    pub fn pi_critic() -> Names {
        Names::pi().under("pi").with_critic_layers()
    }

    /// A [`super::critic::PiCritic`] whose PaliGemma comes from a
    /// `transformers` PaliGemma checkpoint.
    pub fn pi_critic_from_paligemma() -> Names {
        Names::pi_from_paligemma().under("pi").with_critic_layers()
    }

    fn with_critic_layers(mut self) -> Names {
        for layer in ["chunk_in.", "score_in.", "score_out."] {
            self.rules
                .push((format!("{CRITIC}{layer}"), layer.to_string()));
        }
        self
    }

    /// Hub name → module path, for a tensor the model reads.
    pub fn module_path(&self, name: &str, has_embedding: bool) -> Option<String> {
        let stripped = name.strip_prefix("model.").filter(|_| self.strip_model);
        [Some(name), stripped].into_iter().flatten().find_map(|n| {
            if n == self.tied.0 || self.tied_also.iter().any(|t| t == n) {
                return (!has_embedding).then(|| self.tied.1.clone());
            }
            self.rules
                .iter()
                .chain(&self.read_rules)
                .find_map(|(hub, path)| {
                    n.strip_prefix(hub.as_str())
                        .map(|rest| format!("{path}{rest}"))
                })
        })
    }

    /// Module path → hub name: the name [`save`] writes.
    pub fn hub_name(&self, path: &str) -> Option<String> {
        if path == self.tied.1 {
            return Some(self.tied.0.clone());
        }
        self.rules.iter().find_map(|(hub, module)| {
            path.strip_prefix(module.as_str())
                .map(|rest| format!("{hub}{rest}"))
        })
    }

    pub(crate) fn has_embedding<'a>(&self, mut names: impl Iterator<Item = &'a String>) -> bool {
        names.any(|k| {
            k == &self.embedding
                || self.embedding_also.contains(k)
                || (self.strip_model && k.strip_prefix("model.") == Some(&self.embedding))
        })
    }
}

/// One tensor's entry in a safetensors header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HeaderEntry {
    pub dtype: String,
    pub shape: Vec<usize>,
    /// Byte range of the data, from the end of the header.
    pub offsets: (usize, usize),
}

/// The dtypes a weight may have.
const FLOAT_DTYPES: [&str; 4] = ["F32", "BF16", "F16", "F64"];

/// An error naming `name` unless its dtype is one a weight may have.
pub(crate) fn check_dtype(path: &Path, name: &str, entry: &HeaderEntry) -> Result<(), LoadError> {
    if FLOAT_DTYPES.contains(&entry.dtype.as_str()) {
        return Ok(());
    }
    Err(LoadError::DType {
        path: path.to_path_buf(),
        tensor: name.to_string(),
        dtype: entry.dtype.clone(),
    })
}

#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a safetensors file: {why}")]
    Header { path: PathBuf, why: String },
    #[error(
        "{path}: lacks {count} tensors of the backbone (first: {first}); is it the checkpoint --backbone names?"
    )]
    Missing {
        path: PathBuf,
        first: String,
        count: usize,
    },
    #[error("{path}: no .safetensors files in this folder")]
    NoFiles { path: PathBuf },
    #[error(
        "{path}: tensor {tensor} has dtype {dtype}; weights must be one of F32, BF16, F16, F64"
    )]
    DType {
        path: PathBuf,
        tensor: String,
        dtype: String,
    },
    #[error("{path}: tensor {tensor} has shape {found:?}, the model expects {expected:?}")]
    Shape {
        path: PathBuf,
        tensor: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error("{path}: tensor {tensor}: {message}")]
    Tensor {
        path: PathBuf,
        tensor: String,
        message: String,
    },
    #[error("{path}: {message}")]
    Store { path: PathBuf, message: String },
}

/// What a load did, by the file's names where the file has them.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LoadReport {
    /// Tensors read from the file.
    pub loaded: Vec<String>,
    /// Model parameters (by module path) the file has nothing for: they
    /// keep their initialisation (the critic's new layers).
    pub initialised: Vec<String>,
    /// Tensors in the file the model does not use (π0's expert `lm_head`).
    pub ignored: Vec<String>,
}

impl LoadReport {
    /// A few lines for a person: counts and the initialised parameters.
    pub fn summary(&self) -> String {
        let mut s = format!(
            "{} tensors loaded, {} parameters newly initialised, {} tensors in the file unused",
            self.loaded.len(),
            self.initialised.len(),
            self.ignored.len()
        );
        for p in &self.initialised {
            s.push_str(&format!("\n  initialised: {p}"));
        }
        for p in &self.ignored {
            s.push_str(&format!("\n  unused: {p}"));
        }
        s
    }
}

/// The header of a safetensors file: its tensors' dtypes and shapes, read
/// without touching the data (a header-only file is enough).
pub fn read_header(path: &Path) -> Result<BTreeMap<String, HeaderEntry>, LoadError> {
    let io = |source| LoadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let bad = |why: String| LoadError::Header {
        path: path.to_path_buf(),
        why,
    };
    let mut f = std::fs::File::open(path).map_err(io)?;
    let mut len = [0u8; 8];
    f.read_exact(&mut len).map_err(io)?;
    let len = u64::from_le_bytes(len);
    // The format caps the header at 100 MB; anything larger is not one.
    if len > 100_000_000 {
        return Err(bad(format!("a header of {len} bytes")));
    }
    let mut json = vec![0u8; len as usize];
    f.read_exact(&mut json).map_err(io)?;
    let map: BTreeMap<String, serde_json::Value> =
        serde_json::from_slice(&json).map_err(|e| bad(e.to_string()))?;
    let mut out = BTreeMap::new();
    for (name, v) in map {
        if name == "__metadata__" {
            continue;
        }
        let dtype = v["dtype"]
            .as_str()
            .ok_or_else(|| bad(format!("tensor {name} has no dtype")))?
            .to_string();
        let shape = v["shape"]
            .as_array()
            .and_then(|a| a.iter().map(|d| d.as_u64().map(|d| d as usize)).collect())
            .ok_or_else(|| bad(format!("tensor {name} has no shape")))?;
        let offsets = v["data_offsets"]
            .as_array()
            .and_then(|a| Some((a.first()?.as_u64()? as usize, a.get(1)?.as_u64()? as usize)))
            .ok_or_else(|| bad(format!("tensor {name} has no data offsets")))?;
        out.insert(
            name,
            HeaderEntry {
                dtype,
                shape,
                offsets,
            },
        );
    }
    Ok(out)
}

/// Loads `module`'s weights from `path`. Parameters the file lacks keep
/// their values (reported as initialised); a tensor whose dtype or shape
/// disagrees is an error naming it.
pub fn load<M: ModuleSnapshot>(
    module: M,
    path: &Path,
    names: &Names,
) -> Result<(M, LoadReport), LoadError> {
    let header = read_header(path)?;
    let has_embedding = names.has_embedding(header.keys());
    // Module path → hub name, for the tensors this model reads.
    let mut hub_of = BTreeMap::new();
    let mut ignored = Vec::new();
    for (name, entry) in &header {
        match names.module_path(name, has_embedding) {
            Some(p) => {
                check_dtype(path, name, entry)?;
                hub_of.insert(p, name.clone());
            }
            None => ignored.push(name.clone()),
        }
    }
    let mut store = SafetensorsStore::from_file(path)
        .with_from_adapter(PyTorchToBurnAdapter)
        .allow_partial(true)
        .validate(false);
    for (path_in_module, name) in &hub_of {
        store = store.with_key_remapping(
            format!("^{}$", name.replace('.', "\\.")),
            path_in_module.clone(),
        );
    }
    let mut module = module;
    let result = module.load_from(&mut store).map_err(|e| LoadError::Store {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let hub = |p: &str| hub_of.get(p).cloned().unwrap_or_else(|| p.to_string());
    if let Some(e) = result.errors.first() {
        return Err(match e {
            ApplyError::ShapeMismatch {
                path: p,
                expected,
                found,
            } => {
                let tensor = hub(p);
                let file = header.get(&tensor).map(|h| h.shape.clone());
                let (mut expected, found) = (expected.to_vec(), found.to_vec());
                // The adapter compares Linear weights in burn's [in, out];
                // a person compares with the file's [out, in].
                if file.as_ref().is_some_and(|f| f.len() == 2 && *f != found) {
                    expected.reverse();
                }
                LoadError::Shape {
                    path: path.to_path_buf(),
                    tensor,
                    expected,
                    found: file.unwrap_or(found),
                }
            }
            ApplyError::DTypeMismatch { path: p, found, .. } => LoadError::DType {
                path: path.to_path_buf(),
                tensor: hub(p),
                dtype: format!("{found:?}"),
            },
            ApplyError::AdapterError { path: p, message }
            | ApplyError::LoadError { path: p, message } => LoadError::Tensor {
                path: path.to_path_buf(),
                tensor: hub(p),
                message: message.clone(),
            },
        });
    }
    ignored.extend(result.unused.iter().map(|p| hub(p)));
    ignored.sort();
    ignored.dedup();
    let report = LoadReport {
        loaded: result.applied.iter().map(|p| hub(p)).collect(),
        initialised: result.missing.iter().map(|(p, _)| p.clone()).collect(),
        ignored,
    };
    Ok((module, report))
}

/// The weight files at `path`: the file itself, or every `.safetensors`
/// file of a folder (a checkpoint in shards), in name order.
pub fn weight_files(path: &Path) -> Result<Vec<PathBuf>, LoadError> {
    if !path.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    let io = |source| LoadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .map_err(io)?
        .map(|e| e.map(|e| e.path()).map_err(io))
        .collect::<Result<Vec<_>, _>>()?
        .into_iter()
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(LoadError::NoFiles {
            path: path.to_path_buf(),
        });
    }
    Ok(files)
}

/// [`load`] from every file of [`weight_files`]`(path)`: what one file
/// lacks another may hold; the report is of them all.
pub fn load_all<M: ModuleSnapshot>(
    module: M,
    path: &Path,
    names: &Names,
) -> Result<(M, LoadReport), LoadError> {
    let mut module = module;
    let mut all = LoadReport::default();
    let mut missing: Option<std::collections::BTreeSet<String>> = None;
    for file in weight_files(path)? {
        let (m, r) = load(module, &file, names)?;
        module = m;
        all.loaded.extend(r.loaded);
        all.ignored.extend(r.ignored);
        let here: std::collections::BTreeSet<String> = r.initialised.into_iter().collect();
        missing = Some(match missing {
            Some(m) => m.intersection(&here).cloned().collect(),
            None => here,
        });
    }
    all.initialised = missing.unwrap_or_default().into_iter().collect();
    Ok((module, all))
}

/// Writes `module`'s weights as a safetensors file under the hub's names and
/// layouts (Linear weights `[out, in]`, the embedding as the tied
/// `lm_head`), as the published files are; through a temporary name, so a
/// failed write leaves nothing half-written.
pub fn save<M: ModuleSnapshot>(module: &M, path: &Path, names: &Names) -> Result<(), LoadError> {
    let mut store = SafetensorsStore::from_file(path.with_extension("partial"))
        .with_to_adapter(burn::store::BurnToPyTorchAdapter);
    // By prefix, as the adapter renames LayerNorm's gamma and beta too;
    // the tied embedding first, before its layer's prefix rule moves it.
    let escape = |s: &str| s.replace('.', "\\.");
    store = store.with_key_remapping(format!("^{}$", escape(&names.tied.1)), names.tied.0.clone());
    for (hub, module) in names.rules.iter().filter(|(_, m)| !m.is_empty()) {
        store = store.with_key_remapping(format!("^{}", escape(module)), hub.clone());
    }
    let store_err = |e: String| LoadError::Store {
        path: path.to_path_buf(),
        message: e,
    };
    module
        .save_into(&mut store)
        .map_err(|e| store_err(e.to_string()))?;
    std::fs::rename(path.with_extension("partial"), path).map_err(|source| LoadError::Io {
        path: path.to_path_buf(),
        source,
    })
}
