//! Checkpoints: one file holding everything needed to score with or resume
//! a critic — the format version, the config, the normalisation, the data
//! spec and split (as JSON), the weights (burn's burnpack, which keeps
//! parameter ids so optimizer state can be matched on resume) and, for
//! resuming, the optimizer state.
//!
//! Layout: `SFXCRIT\0`, format version (u32 LE), the byte lengths of the
//! JSON, weights and optimizer sections (u64 LE each), then the sections.
//! One file, written to a temporary name and renamed, so a crash never
//! leaves a half-written checkpoint behind. A latest checkpoint of a run
//! that averages its weights begins its optimizer section with the
//! average ([`AVERAGE`]), so the two are never out of step.

use crate::data::{DataSpec, Normalizer};
use crate::fit::RunState;
use crate::model::{Critic, CriticConfig};
use crate::split::Split;
use burn::module::Module;
use burn::store::{BurnpackStore, ModuleSnapshot};
use burn::tensor::{Bytes, Device};
use serde::{Deserialize, Serialize};
use sidefx_core::WindowConfig;
use std::path::{Path, PathBuf};

pub const MAGIC: &[u8; 8] = b"SFXCRIT\0";
/// Bumped whenever the layout or a field changes (2: `flow_predicts_score`
/// joined the config; 3: the action expert and per-token suffix actions).
pub const FORMAT_VERSION: u32 = 3;
const HEADER: usize = 8 + 4 + 3 * 8;

/// Which dataset a run was trained on, to catch evaluating a different one
/// against the run's held-out episode list.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DatasetFingerprint {
    pub root: String,
    pub episodes: usize,
    pub frames: u64,
}

impl DatasetFingerprint {
    pub fn of(ds: &sidefx_dataset::Dataset) -> DatasetFingerprint {
        DatasetFingerprint {
            root: ds.root().display().to_string(),
            episodes: ds.num_episodes(),
            frames: ds.num_frames(),
        }
    }

    /// `Err` describing both datasets when `ds` is not the one fingerprinted
    /// (episode and frame counts differ; the path may move).
    pub fn check(&self, ds: &sidefx_dataset::Dataset) -> Result<(), String> {
        let now = DatasetFingerprint::of(ds);
        if now.episodes == self.episodes && now.frames == self.frames {
            return Ok(());
        }
        Err(format!(
            "{}: {} episodes / {} frames, but the run was trained on {} ({} episodes / {} frames)",
            now.root, now.episodes, now.frames, self.root, self.episodes, self.frames
        ))
    }
}

/// The JSON section of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CheckpointMeta {
    pub format_version: u32,
    pub config: CriticConfig,
    pub norm: Normalizer,
    pub spec: DataSpec,
    pub window: WindowConfig,
    pub split: Split,
    pub dataset: DatasetFingerprint,
    /// The training settings, as given.
    pub train: crate::train_config::TrainConfig,
    /// Where training stands, for `--resume`.
    pub progress: RunState,
}

impl CheckpointMeta {
    /// How the run turns raw observations and chunks into model input.
    pub fn processor(&self) -> crate::processor::Processor {
        crate::processor::Processor::new(&self.config, &self.spec, self.norm.clone())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a sidefx {kind} checkpoint")]
    NotACheckpoint { path: PathBuf, kind: &'static str },
    #[error(
        "{path}: checkpoint format version {found}; this sidefx reads version {supported} (retrain, or use the sidefx that wrote it)"
    )]
    Version {
        path: PathBuf,
        found: u32,
        supported: u32,
    },
    #[error("{path}: {detail}")]
    Corrupt { path: PathBuf, detail: String },
}

/// A model file given as itself or as the run folder holding it under
/// the name `file` (`critic.sfxc`, `policy.sfxp`, `fail_detect.sfxf`).
pub fn run_file(path: &Path, file: &str) -> PathBuf {
    if path.is_dir() {
        path.join(file)
    } else {
        path.to_path_buf()
    }
}

/// A loaded checkpoint.
pub struct Loaded {
    pub meta: CheckpointMeta,
    pub critic: Critic,
    /// Burnpack bytes of the optimizer state, when the file has them.
    pub optimizer: Option<Bytes>,
    /// The weights' moving average (in validation mode), when the file
    /// is the latest checkpoint of a run that keeps one.
    pub average: Option<Critic>,
}

/// Marks an optimizer section that begins with the weights' moving
/// average: the marker, the average's burnpack length (u64 LE), its bytes,
/// then the optimizer's burnpack (which never begins with the marker).
pub const AVERAGE: &[u8; 8] = b"SFXAVG\0\0";

/// The optimizer section holding `average`'s burnpack (when given) and
/// the optimizer state.
pub fn join_average(average: Option<&[u8]>, optimizer: &[u8]) -> Vec<u8> {
    match average {
        None => optimizer.to_vec(),
        Some(a) => {
            let mut out = Vec::with_capacity(16 + a.len() + optimizer.len());
            out.extend_from_slice(AVERAGE);
            out.extend_from_slice(&(a.len() as u64).to_le_bytes());
            out.extend_from_slice(a);
            out.extend_from_slice(optimizer);
            out
        }
    }
}

/// The average's burnpack (if any) and the optimizer state of an
/// optimizer section (see [`join_average`]).
pub fn split_average<'a>(
    path: &Path,
    section: &'a [u8],
) -> Result<(Option<&'a [u8]>, &'a [u8]), CheckpointError> {
    if !section.starts_with(AVERAGE) {
        return Ok((None, section));
    }
    let corrupt = || CheckpointError::Corrupt {
        path: path.to_path_buf(),
        detail: "the weights' average in the optimizer section is truncated".into(),
    };
    let len = section
        .get(8..16)
        .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize)
        .ok_or_else(corrupt)?;
    let end = 16usize.checked_add(len).filter(|&e| e <= section.len());
    let end = end.ok_or_else(corrupt)?;
    Ok((Some(&section[16..end]), &section[end..]))
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// What kind of file a checkpoint is: its magic, the version this build
/// reads and writes, and a name for errors. The critic's is [`CRITIC`]; the
/// baselines' models use the same container with their own.
#[derive(Debug, Clone, Copy)]
pub struct Kind {
    pub magic: &'static [u8; 8],
    pub version: u32,
    pub name: &'static str,
}

pub const CRITIC: Kind = Kind {
    magic: MAGIC,
    version: FORMAT_VERSION,
    name: "critic",
};

/// A module's weights as burnpack bytes.
pub fn weights_of<M: Module>(path: &Path, module: &M) -> Result<Vec<u8>, CheckpointError> {
    let corrupt = |e: String| CheckpointError::Corrupt {
        path: path.to_path_buf(),
        detail: format!("serialising weights: {e}"),
    };
    let mut store = BurnpackStore::from_bytes(None);
    module
        .save_into(&mut store)
        .map_err(|e| corrupt(e.to_string()))?;
    Ok(store
        .get_bytes()
        .map_err(|e| corrupt(e.to_string()))?
        .to_vec())
}

/// Numbers a module's parameters 0, 1, 2, … in traversal order. Burn draws
/// parameter ids at random and burnpack stores them, so without this the
/// same seed would give checkpoints that differ in their id bytes.
pub fn number_params<M: Module>(module: M) -> M {
    struct Numbering(u64);
    impl Numbering {
        fn next(&mut self) -> burn::module::ParamId {
            self.0 += 1;
            burn::module::ParamId::from(self.0 - 1)
        }
    }
    impl burn::module::ModuleMapper for Numbering {
        fn map_float<const D: usize>(
            &mut self,
            mut p: burn::module::Param<burn::tensor::Tensor<D>>,
        ) -> burn::module::Param<burn::tensor::Tensor<D>> {
            p.id = self.next();
            p
        }
        fn map_int<const D: usize>(
            &mut self,
            mut p: burn::module::Param<burn::tensor::Tensor<D, burn::tensor::Int>>,
        ) -> burn::module::Param<burn::tensor::Tensor<D, burn::tensor::Int>> {
            p.id = self.next();
            p
        }
        fn map_bool<const D: usize>(
            &mut self,
            mut p: burn::module::Param<burn::tensor::Tensor<D, burn::tensor::Bool>>,
        ) -> burn::module::Param<burn::tensor::Tensor<D, burn::tensor::Bool>> {
            p.id = self.next();
            p
        }
    }
    module.map(&mut Numbering(0))
}

/// Loads burnpack `weights` into `module`, refusing partial matches.
pub fn load_weights<M: Module>(
    path: &Path,
    module: M,
    weights: &[u8],
) -> Result<M, CheckpointError> {
    let corrupt = |detail: String| CheckpointError::Corrupt {
        path: path.to_path_buf(),
        detail,
    };
    // Numbered like a fresh training run's module, so optimizer state saved
    // with it finds its parameters again.
    let mut module = number_params(module);
    let mut store = BurnpackStore::from_bytes(Some(Bytes::from_bytes_vec(weights.to_vec())));
    let applied = module
        .load_from(&mut store)
        .map_err(|e| corrupt(format!("weights section: {e}")))?;
    if let Some(e) = applied.errors.first() {
        return Err(corrupt(format!("weights section: {e:?}")));
    }
    if !applied.missing.is_empty() {
        return Err(corrupt(format!(
            "weights section lacks {} tensors of the model (first: {})",
            applied.missing.len(),
            applied.missing[0].0
        )));
    }
    Ok(module)
}

/// Writes a container (magic, version, JSON, weights, optimizer) to `path`
/// atomically: a temporary name, synced, then renamed.
pub fn write_container(
    path: &Path,
    kind: Kind,
    json: &[u8],
    weights: &[u8],
    optimizer: &[u8],
) -> Result<(), CheckpointError> {
    sidefx_core::atomic::write_atomic_with(path, |f| {
        f.write_all(kind.magic)?;
        f.write_all(&kind.version.to_le_bytes())?;
        for len in [json.len(), weights.len(), optimizer.len()] {
            f.write_all(&(len as u64).to_le_bytes())?;
        }
        f.write_all(json)?;
        f.write_all(weights)?;
        f.write_all(optimizer)
    })
    .map_err(|(path, source)| CheckpointError::Io { path, source })
}

/// Writes a checkpoint to `path` atomically.
pub fn save(
    path: &Path,
    meta: &CheckpointMeta,
    critic: &Critic,
    optimizer: Option<&[u8]>,
) -> Result<(), CheckpointError> {
    let json = serde_json::to_vec(meta).map_err(|e| CheckpointError::Corrupt {
        path: path.to_path_buf(),
        detail: e.to_string(),
    })?;
    let weights = weights_of(path, critic)?;
    write_container(path, CRITIC, &json, &weights, optimizer.unwrap_or(&[]))
}

/// Writes a latest checkpoint: the raw weights, their moving average
/// (when the run keeps one) and the optimizer state.
pub fn save_last(
    path: &Path,
    meta: &CheckpointMeta,
    critic: &Critic,
    average: Option<&Critic>,
    optimizer: &[u8],
) -> Result<(), CheckpointError> {
    let average = average.map(|a| weights_of(path, a)).transpose()?;
    let section = join_average(average.as_deref(), optimizer);
    save(path, meta, critic, Some(&section))
}

/// Reads the JSON section only (cheap: no weights are parsed).
pub fn read_meta(path: &Path) -> Result<CheckpointMeta, CheckpointError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    let (meta, _, _) = sections(path, &bytes)?;
    Ok(meta)
}

fn sections<'a>(
    path: &Path,
    bytes: &'a [u8],
) -> Result<(CheckpointMeta, &'a [u8], &'a [u8]), CheckpointError> {
    let Sections {
        json,
        weights,
        optimizer,
    } = read_container(path, CRITIC, bytes)?;
    let meta = meta_from_json(path, json, "/config")?;
    Ok((meta, weights, optimizer))
}

/// The fields of [`CriticConfig`] every file has: the ones
/// `CriticConfig::new` takes.
const REQUIRED: [&str; 9] = [
    "backbone",
    "cameras",
    "image_size",
    "patch",
    "text_len",
    "state_dim",
    "action_dim",
    "horizon",
    "head",
];

/// A meta section whose [`CriticConfig`] sits at the JSON pointer
/// `config_at`. A file written before a defaulted field joined the config
/// (within one format version) reads with that field's default, which is
/// how the model it holds was built; burn's config deserialiser would
/// refuse it as missing a field.
pub fn meta_from_json<T: serde::de::DeserializeOwned>(
    path: &Path,
    json: &[u8],
    config_at: &str,
) -> Result<T, CheckpointError> {
    let corrupt = |e: serde_json::Error| CheckpointError::Corrupt {
        path: path.to_path_buf(),
        detail: format!("meta section: {e}"),
    };
    let mut value: serde_json::Value = serde_json::from_slice(json).map_err(corrupt)?;
    if let Some(serde_json::Value::Object(config)) = value.pointer_mut(config_at) {
        let t = CriticConfig::tiny(crate::model::HeadKind::Flow);
        let fresh = CriticConfig::new(
            t.backbone,
            t.cameras,
            t.image_size,
            t.patch,
            t.text_len,
            t.state_dim,
            t.action_dim,
            t.horizon,
            t.head,
        );
        if let Ok(serde_json::Value::Object(defaults)) = serde_json::to_value(&fresh) {
            for (key, v) in defaults {
                if !REQUIRED.contains(&key.as_str()) {
                    config.entry(key).or_insert(v);
                }
            }
        }
    }
    serde_json::from_value(value).map_err(corrupt)
}

/// The sections of a container.
pub struct Sections<'a> {
    pub json: &'a [u8],
    pub weights: &'a [u8],
    /// Empty when the file holds no optimizer state.
    pub optimizer: &'a [u8],
}

/// The JSON, weights and optimizer sections of a container of `kind`.
pub fn read_container<'a>(
    path: &Path,
    kind: Kind,
    bytes: &'a [u8],
) -> Result<Sections<'a>, CheckpointError> {
    if bytes.len() < 12 || &bytes[..8] != kind.magic {
        return Err(CheckpointError::NotACheckpoint {
            path: path.to_path_buf(),
            kind: kind.name,
        });
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes"));
    if version != kind.version {
        return Err(CheckpointError::Version {
            path: path.to_path_buf(),
            found: version,
            supported: kind.version,
        });
    }
    let corrupt = |detail: &str| CheckpointError::Corrupt {
        path: path.to_path_buf(),
        detail: detail.to_string(),
    };
    if bytes.len() < HEADER {
        return Err(corrupt("truncated header"));
    }
    let len = |i: usize| {
        let at = 12 + 8 * i;
        u64::from_le_bytes(bytes[at..at + 8].try_into().expect("8 bytes")) as usize
    };
    let (j, w, o) = (len(0), len(1), len(2));
    let total = HEADER
        .checked_add(j)
        .and_then(|x| x.checked_add(w))
        .and_then(|x| x.checked_add(o));
    if total != Some(bytes.len()) {
        return Err(corrupt(
            "section lengths do not match the file size (truncated?)",
        ));
    }
    Ok(Sections {
        json: &bytes[HEADER..HEADER + j],
        weights: &bytes[HEADER + j..HEADER + j + w],
        optimizer: &bytes[HEADER + j + w..],
    })
}

/// Loads a checkpoint onto `device`.
pub fn load(path: &Path, device: &Device) -> Result<Loaded, CheckpointError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    let (meta, weights, optimizer) = sections(path, &bytes)?;
    if let Some(pi) = &meta.config.pi {
        crate::pi::prompt::PromptTokenizer::from_json(&pi.tokenizer, meta.config.text_len, path)
            .map_err(|e| CheckpointError::Corrupt {
                path: path.to_path_buf(),
                detail: format!("the π critic's tokenizer: {e}"),
            })?;
    }
    let critic = load_weights(path, meta.config.init(device), weights)?;
    let (average, optimizer) = split_average(path, optimizer)?;
    let average = match average {
        Some(a) => Some(load_weights(path, meta.config.init(device), a)?.valid()),
        None => None,
    };
    Ok(Loaded {
        meta,
        critic,
        optimizer: (!optimizer.is_empty()).then(|| Bytes::from_bytes_vec(optimizer.to_vec())),
        average,
    })
}
