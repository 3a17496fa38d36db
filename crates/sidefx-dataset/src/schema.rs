//! Arrow schema of the data files, and the `huggingface` schema metadata that
//! lets Hugging Face `datasets` (3.x and 4.x) decode the columns.

use crate::error::{DatasetError, Location, Problem, Result};
use crate::features::{DType, Feature, Features};
use arrow_schema::{DataType, Field, Fields, Schema};
use serde_json::{Map, Value as Json, json};
use std::collections::HashMap;
use std::sync::Arc;

/// The Arrow element type of a numeric dtype.
pub fn arrow_primitive(dtype: &DType) -> Option<DataType> {
    Some(match dtype {
        DType::Bool => DataType::Boolean,
        DType::UInt8 => DataType::UInt8,
        DType::UInt16 => DataType::UInt16,
        DType::UInt32 => DataType::UInt32,
        DType::UInt64 => DataType::UInt64,
        DType::Int8 => DataType::Int8,
        DType::Int16 => DataType::Int16,
        DType::Int32 => DataType::Int32,
        DType::Int64 => DataType::Int64,
        DType::Float32 => DataType::Float32,
        DType::Float64 => DataType::Float64,
        _ => return None,
    })
}

/// The dtype of an Arrow element type.
pub fn dtype_of_arrow(dt: &DataType) -> Option<DType> {
    Some(match dt {
        DataType::Boolean => DType::Bool,
        DataType::UInt8 => DType::UInt8,
        DataType::UInt16 => DType::UInt16,
        DataType::UInt32 => DType::UInt32,
        DataType::UInt64 => DType::UInt64,
        DataType::Int8 => DType::Int8,
        DataType::Int16 => DType::Int16,
        DataType::Int32 => DType::Int32,
        DataType::Int64 => DType::Int64,
        DataType::Float32 => DType::Float32,
        DataType::Float64 => DType::Float64,
        _ => return None,
    })
}

/// The struct of an image column: PNG bytes and a file basename.
pub fn image_struct_fields() -> Fields {
    Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ])
}

/// The column of one feature, or `None` when it has no column (video).
pub fn arrow_field(name: &str, f: &Feature) -> Result<Option<Field>> {
    let at = || Location::default().with_field(name);
    let dt = match &f.dtype {
        DType::Video => return Ok(None),
        DType::Image => DataType::Struct(image_struct_fields()),
        DType::String => DataType::Utf8,
        DType::Other(d) => {
            return Err(DatasetError::invalid(
                Problem::Unsupported,
                at(),
                format!("sidefx cannot write dtype {d:?}"),
            ));
        }
        numeric => {
            let prim = arrow_primitive(numeric).expect("numeric dtype");
            match f.shape.as_slice() {
                [1] => prim,
                [n] => DataType::FixedSizeList(Arc::new(Field::new("item", prim, true)), *n as i32),
                s => {
                    return Err(DatasetError::invalid(
                        Problem::Unsupported,
                        at(),
                        format!(
                            "shape {s:?}: sidefx writes scalars and vectors only (multi-dimensional arrays need the datasets ArrayND extension)"
                        ),
                    ));
                }
            }
        }
    };
    Ok(Some(Field::new(name, dt, true)))
}

/// The `datasets` feature description of one feature, in the spelling that
/// `datasets` 3.x and 4.x both read ("Sequence" for vectors).
pub fn hf_feature(f: &Feature) -> Option<Json> {
    match &f.dtype {
        DType::Video | DType::Other(_) => None,
        DType::Image => Some(json!({"_type": "Image"})),
        DType::String => Some(json!({"dtype": "string", "_type": "Value"})),
        d => Some(match f.shape.as_slice() {
            [1] => json!({"dtype": d.as_str(), "_type": "Value"}),
            [n] => {
                json!({"feature": {"dtype": d.as_str(), "_type": "Value"}, "length": n, "_type": "Sequence"})
            }
            _ => return None,
        }),
    }
}

/// The schema of a data file for `features` (which include the default columns).
pub fn data_schema(features: &Features) -> Result<Schema> {
    let mut fields = Vec::new();
    let mut hf = Map::new();
    for (name, f) in features.iter() {
        if let Some(field) = arrow_field(name, f)? {
            fields.push(field);
            if let Some(h) = hf_feature(f) {
                hf.insert(name.to_string(), h);
            }
        }
    }
    let meta = json!({"info": {"features": hf}});
    Ok(Schema::new(fields).with_metadata(HashMap::from([(
        "huggingface".to_string(),
        meta.to_string(),
    )])))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schema_types_and_metadata() {
        let f = Features::new()
            .with("observation.state", Feature::vector(DType::Float32, 7))
            .with("observation.images.top", Feature::image(64, 64))
            .with("cam.video", Feature::new(DType::Video, vec![64, 64, 3]))
            .with("side_effect", Feature::new(DType::Bool, vec![1]))
            .with_defaults();
        let s = data_schema(&f).unwrap();
        assert_eq!(s.fields().len(), 8, "video has no column");
        assert!(matches!(
            s.field_with_name("observation.state").unwrap().data_type(),
            DataType::FixedSizeList(_, 7)
        ));
        assert_eq!(
            s.field_with_name("side_effect").unwrap().data_type(),
            &DataType::Boolean
        );
        assert!(matches!(
            s.field_with_name("observation.images.top")
                .unwrap()
                .data_type(),
            DataType::Struct(_)
        ));
        let hf: Json = serde_json::from_str(&s.metadata()["huggingface"]).unwrap();
        let feats = &hf["info"]["features"];
        assert_eq!(feats["observation.state"]["_type"], "Sequence");
        assert_eq!(feats["observation.state"]["length"], 7);
        assert_eq!(feats["observation.images.top"]["_type"], "Image");
        assert_eq!(feats["timestamp"]["dtype"], "float32");
        assert!(feats.get("cam.video").is_none());
    }

    #[test]
    fn multi_dim_shapes_are_refused() {
        let f = Features::new().with("depth", Feature::new(DType::Float32, vec![4, 4]));
        let e = data_schema(&f).unwrap_err();
        assert_eq!(e.problem(), Some(Problem::Unsupported));
    }
}
