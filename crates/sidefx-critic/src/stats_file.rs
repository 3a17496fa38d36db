//! Normalisation statistics from published files instead of fitting them:
//! a fine-tuned π0.5 critic can keep the quantiles its backbone was trained
//! with. Three layouts, told apart by their content:
//!
//! - openpi's `norm_stats.json`: `{"norm_stats": {"state": {"q01": …,
//!   "q99": …}, "actions": {…}}}`;
//! - a LeRobot dataset's `meta/stats.json` (≥ 0.4.0 has quantiles):
//!   `{"observation.state": {"q01": …, "q99": …}, "action": {…}}`;
//! - LeRobot's normaliser processor, a safetensors file of tensors
//!   `observation.state.q01`, `action.q99`, ….
//!
//! Statistics wider than the dataset's features are cut to them (openpi
//! pads to 32 dimensions); narrower ones are an error naming the field.

use crate::normalize::QuantileNorm;
use crate::processor::Normalizer;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum StatsError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    #[error(
        "{path}: {field} has {have} {what} values; the dataset's feature has {want} dimensions"
    )]
    Width {
        path: PathBuf,
        field: String,
        what: &'static str,
        have: usize,
        want: usize,
    },
}

/// One field's named quantile (`q01`, `q99`) from the file.
type Lookup<'a> = dyn Fn(&str, &str) -> Result<Vec<f32>, StatsError> + 'a;

/// The state's and the action's quantiles from `path`, for features of
/// `state_dim` and `action_dim` named `state_key` and `action_key` in the
/// dataset (LeRobot's layouts use those names; openpi's its own).
pub fn normalizer(
    path: &Path,
    (state_key, state_dim): (&str, usize),
    (action_key, action_dim): (&str, usize),
) -> Result<Normalizer, StatsError> {
    let bytes = std::fs::read(path).map_err(|source| StatsError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |message: String| StatsError::Format {
        path: path.to_path_buf(),
        message,
    };
    let lookup: Box<Lookup<'_>> = match serde_json::from_slice::<serde_json::Value>(&bytes) {
        Ok(json) => {
            let openpi = json.get("norm_stats").is_some();
            Box::new(move |field: &str, q: &str| {
                let entry = if openpi {
                    let key = if field == state_key {
                        "state"
                    } else {
                        "actions"
                    };
                    json["norm_stats"].get(key)
                } else {
                    json.get(field)
                };
                let values = entry
                    .and_then(|e| e.get(q))
                    .and_then(|v| v.as_array())
                    .ok_or_else(|| bad(format!("no {q} for {field}")))?;
                values
                    .iter()
                    .map(|x| x.as_f64().map(|x| x as f32))
                    .collect::<Option<Vec<f32>>>()
                    .ok_or_else(|| bad(format!("{field}.{q} holds a non-number")))
            })
        }
        Err(_) => {
            let tensors = safetensors::SafeTensors::deserialize(&bytes)
                .map_err(|e| bad(format!("neither JSON nor safetensors: {e}")))?;
            let names: Vec<String> = tensors.names().into_iter().map(String::from).collect();
            let read: Vec<(String, Vec<f32>)> = names
                .into_iter()
                .filter(|n| n.ends_with(".q01") || n.ends_with(".q99"))
                .map(|n| {
                    let t = tensors.tensor(&n).map_err(|e| bad(e.to_string()))?;
                    if t.dtype() != safetensors::Dtype::F32 {
                        return Err(bad(format!("{n} is {:?}, not F32", t.dtype())));
                    }
                    let v = t
                        .data()
                        .chunks_exact(4)
                        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                        .collect();
                    Ok((n, v))
                })
                .collect::<Result<_, StatsError>>()?;
            Box::new(move |field: &str, q: &str| {
                let name = format!("{field}.{q}");
                read.iter()
                    .find(|(n, _)| *n == name)
                    .map(|(_, v)| v.clone())
                    .ok_or_else(|| bad(format!("no tensor {name}")))
            })
        }
    };
    let norm = |field: &str, dim: usize| -> Result<QuantileNorm, StatsError> {
        let cut = |what: &'static str| -> Result<Vec<f32>, StatsError> {
            let mut v = lookup(field, what)?;
            if v.len() < dim {
                return Err(StatsError::Width {
                    path: path.to_path_buf(),
                    field: field.to_string(),
                    what,
                    have: v.len(),
                    want: dim,
                });
            }
            v.truncate(dim);
            Ok(v)
        };
        Ok(QuantileNorm {
            q01: cut("q01")?,
            q99: cut("q99")?,
        })
    };
    Ok(Normalizer {
        state: norm(state_key, state_dim)?,
        action: norm(action_key, action_dim)?,
        environment: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const STATE: (&str, usize) = ("observation.state", 2);
    const ACTION: (&str, usize) = ("action", 3);

    fn check(n: &Normalizer) {
        assert_eq!(n.state.q01, [-1.0, -2.0]);
        assert_eq!(n.state.q99, [1.0, 2.0]);
        assert_eq!(n.action.q01, [0.0, 0.5, 1.0]);
        assert_eq!(n.action.q99, [3.0, 3.5, 4.0]);
    }

    #[test]
    fn openpi_lerobot_json_and_lerobot_safetensors_read_alike() {
        let dir = tempfile::tempdir().unwrap();
        // openpi pads to 32 dimensions; the dataset's are kept.
        let openpi = serde_json::json!({"norm_stats": {
            "state": {"q01": [-1.0, -2.0, 0.0], "q99": [1.0, 2.0, 0.0], "mean": [0.0, 0.0, 0.0]},
            "actions": {"q01": [0.0, 0.5, 1.0, 9.0], "q99": [3.0, 3.5, 4.0, 9.0]},
        }});
        let lerobot = serde_json::json!({
            "observation.state": {"q01": [-1.0, -2.0], "q99": [1.0, 2.0], "min": [-5.0, -5.0]},
            "action": {"q01": [0.0, 0.5, 1.0], "q99": [3.0, 3.5, 4.0]},
        });
        for (name, json) in [("norm_stats.json", openpi), ("stats.json", lerobot)] {
            let p = dir.path().join(name);
            std::fs::write(&p, serde_json::to_vec(&json).unwrap()).unwrap();
            check(&normalizer(&p, STATE, ACTION).unwrap());
        }
        let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let data = [
            ("observation.state.q01", f32s(&[-1.0, -2.0])),
            ("observation.state.q99", f32s(&[1.0, 2.0])),
            ("action.q01", f32s(&[0.0, 0.5, 1.0])),
            ("action.q99", f32s(&[3.0, 3.5, 4.0])),
            ("action.mean", f32s(&[1.0, 1.0, 1.0])),
        ];
        let views: Vec<(String, safetensors::tensor::TensorView)> = data
            .iter()
            .map(|(n, b)| {
                let view = safetensors::tensor::TensorView::new(
                    safetensors::Dtype::F32,
                    vec![b.len() / 4],
                    b,
                )
                .unwrap();
                (n.to_string(), view)
            })
            .collect();
        let bytes = safetensors::serialize(views, None).unwrap();
        let p = dir
            .path()
            .join("policy_preprocessor_step_3_normalizer_processor.safetensors");
        std::fs::write(&p, bytes).unwrap();
        check(&normalizer(&p, STATE, ACTION).unwrap());
    }

    #[test]
    fn missing_or_narrow_statistics_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("stats.json");
        let json = serde_json::json!({
            "observation.state": {"q01": [-1.0], "q99": [1.0]},
            "action": {"q01": [0.0, 0.5, 1.0]},
        });
        std::fs::write(&p, serde_json::to_vec(&json).unwrap()).unwrap();
        let e = normalizer(&p, STATE, ACTION).unwrap_err().to_string();
        assert!(
            e.contains("observation.state has 1 q01 values") && e.contains("2 dimensions"),
            "{e}"
        );
        let e = normalizer(&p, ("observation.state", 1), ACTION)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("stats.json") && e.contains("no q99 for action"),
            "{e}"
        );
        std::fs::write(&p, b"not a statistics file").unwrap();
        let e = normalizer(&p, STATE, ACTION).unwrap_err().to_string();
        assert!(e.contains("neither JSON nor safetensors"), "{e}");
    }
}
