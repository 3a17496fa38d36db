//! Datasets merged into one, as LeRobot's aggregation does and a batch
//! engine needs after sharded generation: the same features and fps; tasks
//! re-indexed by first appearance; episode, frame and global indices
//! renumbered; statistics recomputed; camera videos copied without
//! re-encoding. The rows go through the same writer a single run uses, so
//! shards of one generation merged in order are that generation, byte for
//! byte (`sidefx sim generate --shard`).
//!
//! sidefx's side files follow their episodes: the candidate table, and
//! every `meta/*.jsonl` file of per-episode lines (`episode_index` shifted).

use crate::candidates::{CandidateTable, CandidateWriter};
use crate::error::{DatasetError, Location, Problem, Result};
use crate::reader::{Columns, Dataset};
use crate::writer::{DatasetWriter, WriteSummary, WriterConfig};
use std::path::Path;

/// v2.1's own JSON-lines meta files, which the writer remakes.
const LEROBOT_JSONL: [&str; 3] = ["episodes.jsonl", "tasks.jsonl", "episodes_stats.jsonl"];

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MergeOptions {
    pub overwrite: bool,
}

/// Merges `inputs`, in order, into a new v3.0 dataset at `out`;
/// `progress(episodes_done, episodes_total)`.
pub fn merge(
    inputs: &[Dataset],
    out: &Path,
    opts: MergeOptions,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<WriteSummary> {
    let first = inputs.first().ok_or_else(|| {
        DatasetError::invalid(Problem::Usage, Location::default(), "nothing to merge")
    })?;
    for ds in &inputs[1..] {
        check_compatible(first, ds)?;
    }
    let info = first.info();
    let mut cfg = WriterConfig {
        fps: first.fps(),
        robot_type: info.robot_type.clone(),
        chunks_size: info.chunks_size,
        overwrite: opts.overwrite,
        ..WriterConfig::default()
    };
    if let Some(mb) = info.data_files_size_in_mb {
        cfg.data_files_size_in_mb = mb;
    }
    if let Some(mb) = info.video_files_size_in_mb {
        cfg.video_files_size_in_mb = mb;
    }
    let mut features = crate::Features::new();
    for (n, f) in first.features().user_features() {
        features.insert(n, f.clone());
    }
    let mut w = DatasetWriter::create(out, &features, cfg)?;
    let total: u64 = inputs.iter().map(|d| d.num_episodes() as u64).sum();
    let videos: Vec<String> = first
        .features()
        .video_keys()
        .iter()
        .map(|k| k.to_string())
        .collect();
    let scratch = w.partial_path().join(".merge");
    std::fs::create_dir_all(&scratch).map_err(|e| DatasetError::io(&scratch, e))?;
    let mut done = 0;
    for ds in inputs {
        for ep in ds.episodes() {
            let frames = ds.episode_frames(ep.index, &Columns::All)?;
            w.begin_episode()?;
            for f in &frames {
                let task = ds.task(f.task_index).ok_or_else(|| {
                    DatasetError::invalid(
                        Problem::OutOfRange,
                        Location::file(ds.root())
                            .with_episode(ep.index)
                            .with_frame(f.frame_index),
                        format!("task_index {} is not a task of the dataset", f.task_index),
                    )
                })?;
                w.push_frame(&f.values, task)?;
            }
            for key in &videos {
                let span = ep.videos.iter().find(|v| &v.key == key).ok_or_else(|| {
                    DatasetError::invalid(
                        Problem::MalformedMeta,
                        Location::file(ds.root())
                            .with_episode(ep.index)
                            .with_field(key),
                        "the episode table gives no video file for this camera",
                    )
                })?;
                let part = scratch.join(format!("{done}-{}.mp4", key.replace('/', "_")));
                crate::video::encode::extract(
                    &ds.root().join(&span.path),
                    span.from_timestamp,
                    ep.length,
                    ds.fps(),
                    &part,
                )
                .map_err(|e| {
                    DatasetError::invalid(
                        Problem::BadImage,
                        Location::file(&e.path)
                            .with_episode(ep.index)
                            .with_field(key),
                        e.detail,
                    )
                })?;
                w.set_episode_video(key, &part, ep.length)?;
            }
            w.end_episode()?;
            done += 1;
            progress(done, total);
        }
    }
    std::fs::remove_dir_all(&scratch).map_err(|e| DatasetError::io(&scratch, e))?;
    merge_candidates(inputs, w.partial_path())?;
    merge_jsonl(inputs, w.partial_path())?;
    w.finish()
}

/// Same fps and the same features (dtype, shape and names) in one order.
fn check_compatible(a: &Dataset, b: &Dataset) -> Result<()> {
    let at = || Location::file(b.root());
    if (a.fps() - b.fps()).abs() > 1e-9 {
        return Err(DatasetError::invalid(
            Problem::SchemaMismatch,
            at(),
            format!(
                "{} fps; {} has {} fps",
                b.fps(),
                a.root().display(),
                a.fps()
            ),
        ));
    }
    let names = |d: &Dataset| {
        d.features()
            .iter()
            .map(|(n, _)| n.to_string())
            .collect::<Vec<_>>()
    };
    if names(a) != names(b) {
        return Err(DatasetError::invalid(
            Problem::SchemaMismatch,
            at(),
            format!(
                "features {:?}; {} has {:?}",
                names(b),
                a.root().display(),
                names(a)
            ),
        ));
    }
    for (name, f) in a.features().iter() {
        let g = b.features().get(name).expect("same names");
        if (&f.dtype, &f.shape, &f.names) != (&g.dtype, &g.shape, &g.names) {
            return Err(DatasetError::invalid(
                Problem::SchemaMismatch,
                at().with_field(name),
                format!(
                    "{} of shape {:?}; {} declares {} of shape {:?} (or other names)",
                    g.dtype,
                    g.shape,
                    a.root().display(),
                    f.dtype,
                    f.shape
                ),
            ));
        }
    }
    Ok(())
}

/// The inputs' candidate tables, episodes renumbered, one row group per
/// episode as generation writes them.
fn merge_candidates(inputs: &[Dataset], root: &Path) -> Result<()> {
    let tables: Vec<Option<CandidateTable>> = inputs
        .iter()
        .map(|d| CandidateTable::read(d.root()))
        .collect::<Result<_>>()?;
    let Some(shape) = tables.iter().flatten().next() else {
        return Ok(());
    };
    let mut w = CandidateWriter::create(root, shape.horizon, shape.action_dim, shape.tool_tip)?;
    let mut offset = 0;
    for (ds, table) in inputs.iter().zip(&tables) {
        if let Some(t) = table {
            if (t.horizon, t.action_dim, t.tool_tip)
                != (shape.horizon, shape.action_dim, shape.tool_tip)
            {
                return Err(DatasetError::invalid(
                    Problem::SchemaMismatch,
                    Location::file(ds.root().join(crate::candidates::CANDIDATES_FILE)),
                    "candidate chunks of another horizon, action size or tool-tip layout",
                ));
            }
            for e in 0..ds.num_episodes() as u64 {
                let rows: Vec<_> = t.rows[t.episode(e)]
                    .iter()
                    .map(|r| crate::candidates::Candidate {
                        episode: r.episode + offset,
                        ..r.clone()
                    })
                    .collect();
                w.write(&rows)?;
            }
        }
        offset += ds.num_episodes() as u64;
    }
    w.finish()?;
    Ok(())
}

/// Every `meta/*.jsonl` side file the first input has, its lines'
/// `episode_index` shifted by the episodes before.
fn merge_jsonl(inputs: &[Dataset], root: &Path) -> Result<()> {
    let meta = inputs[0].root().join("meta");
    let mut names: Vec<String> = std::fs::read_dir(&meta)
        .map_err(|e| DatasetError::io(&meta, e))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".jsonl") && !LEROBOT_JSONL.contains(&n.as_str()))
        .collect();
    names.sort();
    for name in names {
        let mut out = String::new();
        let mut offset = 0u64;
        for ds in inputs {
            let path = ds.root().join("meta").join(&name);
            let text = std::fs::read_to_string(&path).map_err(|e| DatasetError::io(&path, e))?;
            for (n, line) in text
                .lines()
                .enumerate()
                .filter(|(_, l)| !l.trim().is_empty())
            {
                let bad = |d: String| {
                    DatasetError::invalid(
                        Problem::MalformedMeta,
                        Location::file(&path).with_field(format!("line {}", n + 1)),
                        d,
                    )
                };
                let mut v: serde_json::Value =
                    serde_json::from_str(line).map_err(|e| bad(e.to_string()))?;
                let e = v
                    .get("episode_index")
                    .and_then(serde_json::Value::as_u64)
                    .ok_or_else(|| bad("no episode_index".into()))?;
                v["episode_index"] = (e + offset).into();
                out.push_str(&serde_json::to_string(&v).expect("JSON serializes"));
                out.push('\n');
            }
            offset += ds.num_episodes() as u64;
        }
        let path = root.join("meta").join(&name);
        std::fs::write(&path, out).map_err(|e| DatasetError::io(&path, e))?;
    }
    Ok(())
}
