//! Feature declarations as `info.json` spells them: name → dtype, shape, names.

use crate::error::{DatasetError, Location, Problem, Result};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use serde_json::{Map, Value as Json};
use std::fmt;

/// Columns every LeRobot dataset has; the writer fills them in.
pub const TIMESTAMP: &str = "timestamp";
pub const FRAME_INDEX: &str = "frame_index";
pub const EPISODE_INDEX: &str = "episode_index";
pub const INDEX: &str = "index";
pub const TASK_INDEX: &str = "task_index";
pub const DEFAULT_FEATURES: [&str; 5] = [TIMESTAMP, FRAME_INDEX, EPISODE_INDEX, INDEX, TASK_INDEX];

/// The conventional keys of robot state and action.
pub const STATE: &str = "observation.state";
pub const ACTION: &str = "action";
/// LeRobot's standard key for the scene's state as numbers (object poses,
/// not images), which some simulated datasets record.
pub const ENVIRONMENT_STATE: &str = "observation.environment_state";
/// The fields of each slot (`object3.x`, `zone1.goal_0`, …) of a
/// sidefx-simulated environment state, in order; each slot's colour
/// one-hot follows them (`object3.red`, …). The simulator writes them and
/// the camera encoder reads them.
pub const ENVIRONMENT_SLOT_FIELDS: [&str; 16] = [
    "is_object",
    "is_zone",
    "x",
    "y",
    "z",
    "sin_yaw",
    "cos_yaw",
    "tilt",
    "held",
    "half_x",
    "half_y",
    "half_z",
    "goal_0",
    "goal_1",
    "distractor",
    "structure",
];
/// Where each action puts the tool tip (x, y, z in m), written by the
/// simulator beside the environment state.
pub const TOOL_TIP: &str = "action.tool_tip";
/// Whether `name` is robot state or action, which must be finite.
pub fn is_state_or_action(name: &str) -> bool {
    [STATE, ACTION].iter().any(|k| {
        name == *k
            || name
                .strip_prefix(k)
                .is_some_and(|rest| rest.starts_with('.'))
    })
}

/// Camera features live under this prefix.
pub const IMAGE_PREFIX: &str = "observation.images.";

/// A feature's element type, as the numpy dtype string or LeRobot's kinds.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum DType {
    Bool,
    UInt8,
    UInt16,
    UInt32,
    UInt64,
    Int8,
    Int16,
    Int32,
    Int64,
    Float32,
    Float64,
    String,
    Image,
    Video,
    /// A dtype sidefx does not interpret (float16, language, ...); the column
    /// is listed but not loaded.
    Other(String),
}

impl DType {
    pub fn as_str(&self) -> &str {
        match self {
            DType::Bool => "bool",
            DType::UInt8 => "uint8",
            DType::UInt16 => "uint16",
            DType::UInt32 => "uint32",
            DType::UInt64 => "uint64",
            DType::Int8 => "int8",
            DType::Int16 => "int16",
            DType::Int32 => "int32",
            DType::Int64 => "int64",
            DType::Float32 => "float32",
            DType::Float64 => "float64",
            DType::String => "string",
            DType::Image => "image",
            DType::Video => "video",
            DType::Other(s) => s,
        }
    }

    pub fn parse(s: &str) -> DType {
        match s {
            "bool" => DType::Bool,
            "uint8" => DType::UInt8,
            "uint16" => DType::UInt16,
            "uint32" => DType::UInt32,
            "uint64" => DType::UInt64,
            "int8" => DType::Int8,
            "int16" => DType::Int16,
            "int32" => DType::Int32,
            "int64" => DType::Int64,
            "float32" => DType::Float32,
            "float64" => DType::Float64,
            "string" => DType::String,
            "image" => DType::Image,
            "video" => DType::Video,
            other => DType::Other(other.to_string()),
        }
    }

    pub fn is_numeric(&self) -> bool {
        matches!(
            self,
            DType::Bool
                | DType::UInt8
                | DType::UInt16
                | DType::UInt32
                | DType::UInt64
                | DType::Int8
                | DType::Int16
                | DType::Int32
                | DType::Int64
                | DType::Float32
                | DType::Float64
        )
    }

    pub fn is_float(&self) -> bool {
        matches!(self, DType::Float32 | DType::Float64)
    }
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Serialize for DType {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl<'de> Deserialize<'de> for DType {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Ok(DType::parse(&String::deserialize(d)?))
    }
}

/// One feature: dtype, shape, per-dimension names and optional extra info.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    pub dtype: DType,
    pub shape: Vec<usize>,
    /// A list of per-dimension names, an object, or null: kept as written.
    #[serde(default)]
    pub names: Json,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<Json>,
    /// Keys this version does not know (e.g. `fps` added by LeRobot's converter).
    #[serde(flatten)]
    pub extra: Map<String, Json>,
}

impl Feature {
    pub fn new(dtype: DType, shape: Vec<usize>) -> Self {
        Feature {
            dtype,
            shape,
            names: Json::Null,
            info: None,
            extra: Map::new(),
        }
    }

    /// A numeric vector of `len` elements.
    pub fn vector(dtype: DType, len: usize) -> Self {
        Feature::new(dtype, vec![len])
    }

    /// A numeric vector with one name per element.
    pub fn named_vector(dtype: DType, names: &[&str]) -> Self {
        let mut f = Feature::vector(dtype, names.len());
        f.names = Json::Array(names.iter().map(|n| Json::String(n.to_string())).collect());
        f
    }

    /// An RGB image of `height` × `width` pixels, stored as PNG.
    pub fn image(height: usize, width: usize) -> Self {
        let mut f = Feature::new(DType::Image, vec![height, width, 3]);
        f.names = serde_json::json!(["height", "width", "channels"]);
        f
    }

    /// Number of elements of one value (product of the shape).
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }

    /// (height, width, channels) of an image or video feature, reading the
    /// axis order from `names` when it is given (some datasets store CHW).
    pub fn image_hwc(&self) -> Option<(usize, usize, usize)> {
        if !matches!(self.dtype, DType::Image | DType::Video) || self.shape.len() != 3 {
            return None;
        }
        let axis = |name: &str| -> Option<usize> {
            self.names
                .as_array()?
                .iter()
                .position(|n| n.as_str() == Some(name))
        };
        match (axis("height"), axis("width"), axis("channels")) {
            (Some(h), Some(w), Some(c)) => Some((self.shape[h], self.shape[w], self.shape[c])),
            _ => Some((self.shape[0], self.shape[1], self.shape[2])),
        }
    }
}

/// The features of a dataset, in declaration order (which is column order).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Features(Vec<(String, Feature)>);

impl Features {
    pub fn new() -> Self {
        Features(Vec::new())
    }

    /// Adds or replaces a feature, keeping the first position of its name.
    pub fn insert(&mut self, name: impl Into<String>, feature: Feature) -> &mut Self {
        let name = name.into();
        match self.0.iter_mut().find(|(n, _)| *n == name) {
            Some((_, f)) => *f = feature,
            None => self.0.push((name, feature)),
        }
        self
    }

    pub fn with(mut self, name: impl Into<String>, feature: Feature) -> Self {
        self.insert(name, feature);
        self
    }

    pub fn get(&self, name: &str) -> Option<&Feature> {
        self.0.iter().find(|(n, _)| n == name).map(|(_, f)| f)
    }

    pub fn get_mut(&mut self, name: &str) -> Option<&mut Feature> {
        self.0.iter_mut().find(|(n, _)| n == name).map(|(_, f)| f)
    }

    pub fn contains(&self, name: &str) -> bool {
        self.get(name).is_some()
    }

    pub fn iter(&self) -> impl Iterator<Item = (&str, &Feature)> {
        self.0.iter().map(|(n, f)| (n.as_str(), f))
    }

    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.0.iter().map(|(n, _)| n.as_str())
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Image features (stored in the data files), in order.
    pub fn image_keys(&self) -> Vec<&str> {
        self.iter()
            .filter(|(_, f)| f.dtype == DType::Image)
            .map(|(n, _)| n)
            .collect()
    }

    /// Video features (stored as mp4 files), in order.
    pub fn video_keys(&self) -> Vec<&str> {
        self.iter()
            .filter(|(_, f)| f.dtype == DType::Video)
            .map(|(n, _)| n)
            .collect()
    }

    /// Cameras, image or video, in order: what a frame read gives as pixels.
    pub fn camera_keys(&self) -> Vec<&str> {
        self.iter()
            .filter(|(_, f)| matches!(f.dtype, DType::Image | DType::Video))
            .map(|(n, _)| n)
            .collect()
    }

    /// LeRobot's declaration of each default column.
    pub fn default_declarations() -> [(&'static str, Feature); 5] {
        let scalar = |d: DType| Feature::new(d, vec![1]);
        [
            (TIMESTAMP, scalar(DType::Float32)),
            (FRAME_INDEX, scalar(DType::Int64)),
            (EPISODE_INDEX, scalar(DType::Int64)),
            (INDEX, scalar(DType::Int64)),
            (TASK_INDEX, scalar(DType::Int64)),
        ]
    }

    /// These features followed by LeRobot's default columns, as a writer
    /// declares them (the defaults are not repeated if already present).
    pub fn with_defaults(&self) -> Features {
        let mut all = self.clone();
        for (name, f) in Self::default_declarations() {
            if !all.contains(name) {
                all.insert(name, f);
            }
        }
        all
    }

    /// Every default column is declared as a numeric scalar (`exact`: with
    /// LeRobot's own dtype, as the writer needs).
    pub fn check_defaults(&self, at: &Location, exact: bool) -> Result<()> {
        for (name, standard) in Self::default_declarations() {
            let here = at.clone().with_field(name);
            let f = self.get(name).ok_or_else(|| {
                DatasetError::invalid(
                    Problem::MalformedMeta,
                    here.clone(),
                    "every LeRobot dataset declares this default feature",
                )
            })?;
            let ok = if exact {
                f.dtype == standard.dtype && f.shape == standard.shape
            } else {
                f.dtype.is_numeric() && f.numel() == 1
            };
            if !ok {
                return Err(DatasetError::invalid(
                    Problem::MalformedMeta,
                    here,
                    format!(
                        "declared as {} of shape {:?}; LeRobot's default column is {} of shape [1]",
                        f.dtype, f.shape, standard.dtype
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The features a caller supplies per frame (all but the default columns).
    pub fn user_features(&self) -> impl Iterator<Item = (&str, &Feature)> {
        self.iter().filter(|(n, _)| !DEFAULT_FEATURES.contains(n))
    }

    /// Checks what any dataset's features must satisfy; `at` names the file.
    pub fn check(&self, at: &Location) -> Result<()> {
        for (name, f) in self.iter() {
            let here = at.clone().with_field(name);
            let bad = |detail: String| {
                Err(DatasetError::invalid(
                    Problem::MalformedMeta,
                    here.clone(),
                    detail,
                ))
            };
            if name.is_empty() {
                return bad("empty feature name".into());
            }
            if name.contains('/') {
                return bad(
                    "feature names must not contain '/' (stats keys are flattened with it)".into(),
                );
            }
            if f.shape.is_empty() || f.shape.contains(&0) {
                return bad(format!("shape {:?} has no elements", f.shape));
            }
            if f.shape
                .iter()
                .try_fold(1usize, |n, &d| n.checked_mul(d))
                .is_none_or(|n| n > u32::MAX as usize)
            {
                return bad(format!("shape {:?} has too many elements", f.shape));
            }
            if matches!(f.dtype, DType::Image | DType::Video) && f.image_hwc().is_none() {
                return bad(format!(
                    "{} shape must be (height, width, channels), got {:?}",
                    f.dtype, f.shape
                ));
            }
        }
        Ok(())
    }
}

impl Serialize for Features {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (n, f) in &self.0 {
            m.serialize_entry(n, f)?;
        }
        m.end()
    }
}

impl<'de> Deserialize<'de> for Features {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        // serde_json's preserve_order keeps the file's order.
        let map = Map::<String, Json>::deserialize(d)?;
        let mut out = Vec::with_capacity(map.len());
        for (name, v) in map {
            let f: Feature = serde_json::from_value(v)
                .map_err(|e| serde::de::Error::custom(format!("feature {name:?}: {e}")))?;
            out.push((name, f));
        }
        Ok(Features(out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_keeps_order_and_unknown_keys() {
        let text = r#"{
            "observation.state": {"dtype": "float32", "shape": [7], "names": null, "fps": 30},
            "observation.images.top": {"dtype": "image", "shape": [64, 48, 3], "names": ["height", "width", "channels"]},
            "action": {"dtype": "float32", "shape": [7], "names": {"motors": ["a"]}},
            "lang": {"dtype": "language", "shape": [1]}
        }"#;
        let f: Features = serde_json::from_str(text).unwrap();
        let names: Vec<_> = f.names().collect();
        assert_eq!(
            names,
            [
                "observation.state",
                "observation.images.top",
                "action",
                "lang"
            ]
        );
        assert_eq!(f.get("observation.state").unwrap().extra["fps"], 30);
        assert_eq!(
            f.get("lang").unwrap().dtype,
            DType::Other("language".into())
        );
        assert_eq!(
            f.get("observation.images.top").unwrap().image_hwc(),
            Some((64, 48, 3))
        );
        let back = serde_json::to_value(&f).unwrap();
        assert_eq!(back["observation.state"]["fps"], 30);
        assert_eq!(back["lang"]["dtype"], "language");
    }

    #[test]
    fn chw_images_are_read_by_names() {
        let mut f = Feature::new(DType::Video, vec![3, 96, 128]);
        f.names = serde_json::json!(["channels", "height", "width"]);
        assert_eq!(f.image_hwc(), Some((96, 128, 3)));
    }

    #[test]
    fn defaults_are_appended_once() {
        let f = Features::new()
            .with(STATE, Feature::vector(DType::Float32, 7))
            .with_defaults();
        assert_eq!(f.len(), 6);
        assert_eq!(f.with_defaults().len(), 6);
        assert_eq!(f.user_features().count(), 1);
    }

    #[test]
    fn check_rejects_bad_names_and_shapes() {
        let at = Location::file("meta/info.json");
        let slash = Features::new().with("a/b", Feature::vector(DType::Float32, 2));
        let e = slash.check(&at).unwrap_err();
        assert_eq!(e.problem(), Some(Problem::MalformedMeta));
        assert!(e.to_string().contains("field \"a/b\""), "{e}");
        let empty = Features::new().with("x", Feature::new(DType::Float32, vec![0]));
        assert!(empty.check(&at).is_err());
        let img = Features::new().with("cam", Feature::new(DType::Image, vec![64, 64]));
        assert!(img.check(&at).is_err());
    }
}
