//! The per-robot key map: which fields of a robot's observation feed
//! which input of a model. Robots keep their own names (openpi's LIBERO
//! client sends `observation/image`, its ALOHA client nests cameras under
//! `images`); models keep the dataset's (`observation.images.top`). A key
//! map is a small JSON file (see `examples/keys/` and docs/serving.md):
//!
//! ```json
//! { "cameras": { "observation.images.top": "observation/image",
//!                "observation.images.wrist": ["images", "cam_left_wrist"] },
//!   "state": "observation/state", "prompt": "prompt", "candidates": "actions" }
//! ```
//!
//! A field is named by its top-level key, or by a list of keys into nested maps.

use crate::codec::{Message, NdArray, WireError, kind};
use rmpv::Value;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Where a field sits in the observation.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Field {
    Key(String),
    Path(Vec<String>),
}

impl Field {
    pub fn key(key: &str) -> Field {
        Field::Key(key.to_string())
    }

    fn segments(&self) -> Vec<&str> {
        match self {
            Field::Key(k) => vec![k.as_str()],
            Field::Path(p) => p.iter().map(String::as_str).collect(),
        }
    }

    /// How error messages name the field.
    pub fn name(&self) -> String {
        self.segments().join("/")
    }

    /// The value at this field of `msg`.
    pub fn find<'a>(&self, msg: &'a Message) -> Option<&'a Value> {
        let segs = self.segments();
        let mut v = msg.get(segs.first()?)?;
        for s in &segs[1..] {
            let Value::Map(m) = v else { return None };
            v = m
                .iter()
                .find(|(k, _)| match k {
                    Value::String(t) => t.as_str() == Some(s),
                    Value::Binary(b) => b == s.as_bytes(),
                    _ => false,
                })
                .map(|(_, v)| v)?;
        }
        Some(v)
    }

    /// The array at this field, or an error naming it.
    pub fn array(&self, msg: &Message) -> Result<NdArray, WireError> {
        let name = self.name();
        let v = self
            .find(msg)
            .ok_or_else(|| WireError::field(&name, "missing"))?;
        match NdArray::from_value(v) {
            Some(a) => a.map_err(|e| WireError::field(&name, e)),
            None => Err(WireError::field(
                &name,
                format!("{} where a numpy array was expected", kind(v)),
            )),
        }
    }

    /// The text at this field, or an error naming it.
    pub fn text(&self, msg: &Message) -> Result<String, WireError> {
        let name = self.name();
        let v = self
            .find(msg)
            .ok_or_else(|| WireError::field(&name, "missing"))?;
        match crate::codec::scalar(v) {
            Value::String(s) => s
                .as_str()
                .map(str::to_string)
                .ok_or_else(|| WireError::field(&name, "not UTF-8")),
            other => Err(WireError::field(
                &name,
                format!("{} where text was expected", kind(other)),
            )),
        }
    }
}

/// A robot's names for a model's inputs (see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyMap {
    /// The model's camera (its dataset key) → the robot's field.
    pub cameras: BTreeMap<String, Field>,
    pub state: Field,
    pub prompt: Field,
    /// Critic requests: the candidate chunks, `[K, H, D]` or one `[H, D]`.
    #[serde(default = "default_candidates")]
    pub candidates: Field,
    /// Critics that read the scene's true state.
    #[serde(default)]
    pub environment: Option<Field>,
}

fn default_candidates() -> Field {
    Field::key("actions")
}

/// A key map file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum KeyMapError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {detail}")]
    Parse { path: String, detail: String },
    #[error("{path}: {detail}")]
    Mismatch { path: String, detail: String },
}

impl KeyMap {
    /// The model's own names: each camera by its dataset key, the state
    /// as `observation.state`, the instruction as `prompt`.
    pub fn standard(cameras: &[String], environment: bool) -> KeyMap {
        KeyMap {
            cameras: cameras.iter().map(|c| (c.clone(), Field::key(c))).collect(),
            state: Field::key("observation.state"),
            prompt: Field::key("prompt"),
            candidates: default_candidates(),
            environment: environment.then(|| Field::key("observation.environment_state")),
        }
    }

    pub fn load(path: &Path) -> Result<KeyMap, KeyMapError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| KeyMapError::Io {
            path: name.clone(),
            source,
        })?;
        serde_json::from_str(&text).map_err(|e| KeyMapError::Parse {
            path: name,
            detail: e.to_string(),
        })
    }

    /// Every camera the model reads has a field, and no field names a
    /// camera the model does not have.
    pub fn check(&self, cameras: &[String], origin: &str) -> Result<(), KeyMapError> {
        let mismatch = |detail: String| KeyMapError::Mismatch {
            path: origin.to_string(),
            detail,
        };
        for c in cameras {
            if !self.cameras.contains_key(c) {
                return Err(mismatch(format!(
                    "no field for the model's camera `{c}` (it reads: {})",
                    cameras.join(", ")
                )));
            }
        }
        if let Some(extra) = self.cameras.keys().find(|k| !cameras.contains(k)) {
            return Err(mismatch(format!(
                "camera `{extra}` is not one of the model's ({})",
                cameras.join(", ")
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_are_found_at_the_top_level_or_inside_nested_maps() {
        let keys: KeyMap = serde_json::from_str(
            r#"{"cameras": {"observation.images.top": ["images", "cam_high"]},
                "state": "state", "prompt": "prompt"}"#,
        )
        .unwrap();
        assert_eq!(keys.candidates, Field::key("actions"));
        let mut msg = Message::default();
        msg.set(
            "images",
            crate::codec::map(vec![(
                "cam_high",
                NdArray::from_u8(vec![1, 1, 3], vec![1, 2, 3]).to_value(),
            )]),
        );
        let top = &keys.cameras["observation.images.top"];
        assert_eq!(top.array(&msg).unwrap().data, vec![1, 2, 3]);
        let e = keys.state.array(&msg).unwrap_err().to_string();
        assert_eq!(e, "`state`: missing");
        let wrong = Field::Path(vec!["images".into(), "cam_low".into()]);
        assert_eq!(
            wrong.array(&msg).unwrap_err().to_string(),
            "`images/cam_low`: missing"
        );
    }

    #[test]
    fn a_key_map_must_cover_the_models_cameras() {
        let cams = vec![
            "observation.images.top".to_string(),
            "observation.images.front".into(),
        ];
        let keys = KeyMap::standard(&cams, false);
        keys.check(&cams, "standard").unwrap();
        let e = keys
            .check(&cams[..1], "robot.json")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("robot.json") && e.contains("observation.images.front"),
            "{e}"
        );
        let mut less = keys.clone();
        less.cameras.remove("observation.images.top");
        let e = less.check(&cams, "robot.json").unwrap_err().to_string();
        assert!(
            e.contains("no field for the model's camera `observation.images.top`"),
            "{e}"
        );
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("robot.json");
        std::fs::write(
            &p,
            r#"{"cameras": {}, "state": "s", "prompt": "p", "typo": 1}"#,
        )
        .unwrap();
        let e = KeyMap::load(&p).unwrap_err().to_string();
        assert!(e.contains("robot.json") && e.contains("typo"), "{e}");
    }

    #[test]
    fn the_example_key_maps_read() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/keys");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let p = entry.unwrap().path();
            let k = KeyMap::load(&p).unwrap_or_else(|e| panic!("{e}"));
            let cams: Vec<String> = k.cameras.keys().cloned().collect();
            k.check(&cams, "example").unwrap();
            assert!(!cams.is_empty(), "{}", p.display());
            n += 1;
        }
        assert!(n >= 3, "libero, aloha and sim examples");
        let aloha = KeyMap::load(&dir.join("aloha.json")).unwrap();
        assert_eq!(
            aloha.cameras["observation.images.cam_high"].name(),
            "images/cam_high"
        );
    }
}
