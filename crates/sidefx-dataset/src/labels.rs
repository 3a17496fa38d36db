//! Side-effect labels as ordinary LeRobot features.
//!
//! - `side_effect`: bool, shape [1]: the frame's action causes a side effect.
//! - `side_effect.kind`: int64, shape [1]: the kind id (see
//!   [`sidefx_core::SideEffectKind`]), or -1 when there is none. Its `names`
//!   is an object mapping every stored value to its kind name, so the file
//!   explains itself: `{"-1": "none", "0": "wrong_goal", ...}`.

use crate::error::{DatasetError, Location, Problem, Result};
use crate::features::{DType, Feature, Features};
use serde_json::{Map, Value as Json};
use sidefx_core::SideEffectKind;

pub const SIDE_EFFECT: &str = "side_effect";
pub const SIDE_EFFECT_KIND: &str = "side_effect.kind";

/// The `names` object of `side_effect.kind`.
pub fn kind_names() -> Json {
    let mut m = Map::new();
    m.insert("-1".into(), Json::String("none".into()));
    for k in SideEffectKind::ALL {
        m.insert(k.id().to_string(), Json::String(k.name().into()));
    }
    Json::Object(m)
}

/// Adds the two label features.
pub fn add_label_features(features: &mut Features) {
    features.insert(SIDE_EFFECT, Feature::new(DType::Bool, vec![1]));
    let mut kind = Feature::new(DType::Int64, vec![1]);
    kind.names = kind_names();
    features.insert(SIDE_EFFECT_KIND, kind);
}

/// Whether the dataset carries labels, after checking that the label features
/// are declared as this crate writes them. A dataset with `side_effect` but no
/// kind column is labeled yes/no only.
pub fn label_columns(features: &Features, at: &Location) -> Result<Option<bool>> {
    let Some(flag) = features.get(SIDE_EFFECT) else {
        return Ok(None);
    };
    let scalar = |f: &Feature, dtype: DType, name: &str| -> Result<()> {
        if f.dtype != dtype || f.numel() != 1 {
            return Err(DatasetError::invalid(
                Problem::BadLabel,
                at.clone().with_field(name),
                format!(
                    "must be {dtype} of shape [1], is {} of shape {:?}",
                    f.dtype, f.shape
                ),
            ));
        }
        Ok(())
    };
    scalar(flag, DType::Bool, SIDE_EFFECT)?;
    let Some(kind) = features.get(SIDE_EFFECT_KIND) else {
        return Ok(Some(false));
    };
    scalar(kind, DType::Int64, SIDE_EFFECT_KIND)?;
    // A kind table that maps ids to other names would silently mislabel.
    if let Some(table) = kind.names.as_object() {
        for (id, name) in table {
            let known = match id.parse::<i64>() {
                Ok(-1) => Some("none"),
                Ok(i) => SideEffectKind::from_id(i).map(SideEffectKind::name),
                Err(_) => None,
            };
            if known != name.as_str() {
                return Err(DatasetError::invalid(
                    Problem::BadLabel,
                    at.clone().with_field(SIDE_EFFECT_KIND),
                    format!("names maps {id:?} to {name}, but sidefx's kind {id} is {known:?}"),
                ));
            }
        }
    }
    Ok(Some(true))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn declared_labels_are_recognised() {
        let mut f = Features::new();
        let at = Location::file("meta/info.json");
        assert_eq!(label_columns(&f, &at).unwrap(), None);
        add_label_features(&mut f);
        assert_eq!(label_columns(&f, &at).unwrap(), Some(true));
        assert_eq!(f.get(SIDE_EFFECT_KIND).unwrap().names["4"], "collision");
    }

    #[test]
    fn mismatched_kind_table_is_an_error() {
        let mut f = Features::new();
        add_label_features(&mut f);
        let mut kind = f.get(SIDE_EFFECT_KIND).unwrap().clone();
        kind.names["0"] = Json::String("collision".into());
        f.insert(SIDE_EFFECT_KIND, kind);
        let e = label_columns(&f, &Location::default()).unwrap_err();
        assert_eq!(e.problem(), Some(Problem::BadLabel));
    }

    #[test]
    fn wrong_label_dtype_is_an_error() {
        let f = Features::new().with(SIDE_EFFECT, Feature::new(DType::Float32, vec![1]));
        assert!(label_columns(&f, &Location::default()).is_err());
    }
}
