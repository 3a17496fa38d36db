//! `meta/info.json`: the dataset's header.

use crate::error::{DatasetError, Location, Problem, Result};
use crate::features::Features;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use serde_json::{Map, Value as Json};
use std::path::Path;

pub const INFO_PATH: &str = "meta/info.json";
pub const V30: &str = "v3.0";
pub const V21: &str = "v2.1";

pub const V30_DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
pub const V30_VIDEO_PATH: &str =
    "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
pub const V30_EPISODES_PATH: &str =
    "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
pub const DEFAULT_CHUNKS_SIZE: u64 = 1000;
pub const DEFAULT_DATA_FILE_SIZE_MB: u64 = 100;
pub const DEFAULT_VIDEO_FILE_SIZE_MB: u64 = 200;

/// The format versions sidefx reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Version {
    #[serde(rename = "v2.1")]
    V21,
    #[serde(rename = "v3.0")]
    V30,
}

impl Version {
    pub fn as_str(self) -> &'static str {
        match self {
            Version::V21 => V21,
            Version::V30 => V30,
        }
    }
}

/// The parsed `info.json`. Unknown keys are kept and written back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    pub codebase_version: String,
    #[serde(default)]
    pub robot_type: Option<String>,
    pub total_episodes: u64,
    pub total_frames: u64,
    pub total_tasks: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub total_videos: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub total_chunks: Option<u64>,
    #[serde(default = "default_chunks_size")]
    pub chunks_size: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data_files_size_in_mb: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub video_files_size_in_mb: Option<u64>,
    #[serde(serialize_with = "ser_fps", deserialize_with = "de_fps")]
    pub fps: f64,
    #[serde(default)]
    pub splits: Map<String, Json>,
    pub data_path: String,
    #[serde(default)]
    pub video_path: Option<String>,
    pub features: Features,
    #[serde(flatten)]
    pub extra: Map<String, Json>,
}

fn default_chunks_size() -> u64 {
    DEFAULT_CHUNKS_SIZE
}

// LeRobot writes fps as an integer; keep it one when it is whole.
fn ser_fps<S: Serializer>(fps: &f64, s: S) -> Result<S::Ok, S::Error> {
    if fps.fract() == 0.0 && *fps >= 0.0 && *fps < u32::MAX as f64 {
        s.serialize_u64(*fps as u64)
    } else {
        s.serialize_f64(*fps)
    }
}

fn de_fps<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    f64::deserialize(d)
}

impl Info {
    /// A v3.0 header for a new dataset (totals are filled in by the writer).
    pub fn new_v30(fps: f64, robot_type: Option<String>, features: Features) -> Self {
        Info {
            codebase_version: V30.to_string(),
            robot_type,
            total_episodes: 0,
            total_frames: 0,
            total_tasks: 0,
            total_videos: None,
            total_chunks: None,
            chunks_size: DEFAULT_CHUNKS_SIZE,
            data_files_size_in_mb: Some(DEFAULT_DATA_FILE_SIZE_MB),
            video_files_size_in_mb: Some(DEFAULT_VIDEO_FILE_SIZE_MB),
            fps,
            splits: Map::new(),
            data_path: V30_DATA_PATH.to_string(),
            video_path: None,
            features,
            extra: Map::new(),
        }
    }

    /// Reads and checks `meta/info.json` under `root`.
    pub fn load(root: &Path) -> Result<(Info, Version)> {
        let path = root.join(INFO_PATH);
        let at = Location::file(&path);
        let text = std::fs::read_to_string(&path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                let hint = if root.is_dir() {
                    "no meta/info.json: not a LeRobot dataset, or one whose writing never finished"
                } else {
                    "dataset directory does not exist"
                };
                DatasetError::invalid(Problem::MissingFile, Location::file(&path), hint)
            } else {
                DatasetError::io(&path, e)
            }
        })?;
        let raw: Json = serde_json::from_str(&text).map_err(|e| {
            DatasetError::invalid(
                Problem::MalformedMeta,
                at.clone(),
                format!("not valid JSON: {e}"),
            )
        })?;
        let version = raw
            .get("codebase_version")
            .and_then(Json::as_str)
            .ok_or_else(|| {
                DatasetError::invalid(
                    Problem::MalformedMeta,
                    at.clone().with_field("codebase_version"),
                    "missing or not a string",
                )
            })?;
        let version = match version {
            V30 => Version::V30,
            V21 => Version::V21,
            other => {
                return Err(DatasetError::invalid(
                    Problem::UnsupportedVersion,
                    at.with_field("codebase_version"),
                    format!(
                        "unsupported codebase_version {other:?}; sidefx reads v2.1 and v3.0 (convert older datasets with LeRobot first)"
                    ),
                ));
            }
        };
        let info: Info = serde_json::from_value(raw).map_err(|e| {
            DatasetError::invalid(Problem::MalformedMeta, at.clone(), e.to_string())
        })?;
        if !(info.fps.is_finite() && info.fps > 0.0) {
            return Err(DatasetError::invalid(
                Problem::MalformedMeta,
                at.with_field("fps"),
                format!("fps must be positive, got {}", info.fps),
            ));
        }
        if info.chunks_size == 0 {
            return Err(DatasetError::invalid(
                Problem::MalformedMeta,
                at.with_field("chunks_size"),
                "chunks_size must be at least 1",
            ));
        }
        info.features.check(&at)?;
        Ok((info, version))
    }

    pub fn to_json_pretty(&self) -> String {
        serde_json::to_string_pretty(self).expect("info serializes")
    }
}

/// Expands a Python `str.format` path template such as
/// `data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet`.
///
/// Supports `{name}` and `{name:0Nd}` / `{name:Nd}`; `vars` gives the values.
pub fn format_path(
    template: &str,
    vars: &[(&str, &dyn std::fmt::Display)],
) -> Result<String, String> {
    let mut out = String::with_capacity(template.len() + 16);
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let close = rest[open..]
            .find('}')
            .ok_or_else(|| format!("unclosed '{{' in path template {template:?}"))?
            + open;
        let spec = &rest[open + 1..close];
        let (name, fmt) = spec.split_once(':').unwrap_or((spec, ""));
        let value = vars
            .iter()
            .find(|(n, _)| *n == name)
            .ok_or_else(|| format!("unknown key {name:?} in path template {template:?}"))?
            .1
            .to_string();
        let body = fmt.strip_suffix('d').unwrap_or(fmt);
        let (zero, width) = match body.strip_prefix('0') {
            Some(w) => (true, w),
            None => (false, body),
        };
        let width: usize = if width.is_empty() {
            0
        } else {
            width
                .parse()
                .map_err(|_| format!("unsupported format {spec:?} in path template {template:?}"))?
        };
        let pad = width.saturating_sub(value.len());
        out.extend(std::iter::repeat_n(if zero { '0' } else { ' ' }, pad));
        out.push_str(&value);
        rest = &rest[close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_lerobot_templates() {
        let p = format_path(V30_DATA_PATH, &[("chunk_index", &2), ("file_index", &31)]).unwrap();
        assert_eq!(p, "data/chunk-002/file-031.parquet");
        let p = format_path(
            "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            &[("episode_chunk", &0), ("episode_index", &1234)],
        )
        .unwrap();
        assert_eq!(p, "data/chunk-000/episode_001234.parquet");
        let p = format_path(
            V30_VIDEO_PATH,
            &[
                ("video_key", &"observation.images.top"),
                ("chunk_index", &0),
                ("file_index", &1000),
            ],
        )
        .unwrap();
        assert_eq!(p, "videos/observation.images.top/chunk-000/file-1000.mp4");
        assert!(format_path("a/{nope}.parquet", &[]).is_err());
        assert!(format_path("a/{x", &[("x", &1)]).is_err());
    }

    #[test]
    fn fps_stays_an_integer() {
        let info = Info::new_v30(30.0, None, Features::new());
        let v = serde_json::to_value(&info).unwrap();
        assert!(v["fps"].is_u64());
        assert_eq!(v["codebase_version"], "v3.0");
    }
}
