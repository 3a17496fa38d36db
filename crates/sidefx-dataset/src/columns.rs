//! Arrow columns → per-frame values, checked against the declared features.

use crate::error::{DatasetError, Location, Problem, Result};
use crate::features::{DType, Feature};
use crate::image::{EncodedImage, ImageValue};
use crate::schema::dtype_of_arrow;
use crate::value::{NumericVec, Value};
use arrow_array::cast::AsArray;
use arrow_array::types::*;
use arrow_array::{Array, ArrayRef, OffsetSizeTrait};
use arrow_schema::DataType;

/// A primitive Arrow array as a flat numeric vector (sliced arrays respected).
pub(crate) fn primitive_values(array: &dyn Array) -> Option<NumericVec> {
    Some(match array.data_type() {
        DataType::Boolean => NumericVec::Bool(
            array
                .as_boolean()
                .iter()
                .map(|b| b.unwrap_or(false))
                .collect(),
        ),
        DataType::UInt8 => NumericVec::UInt8(array.as_primitive::<UInt8Type>().values().to_vec()),
        DataType::UInt16 => {
            NumericVec::UInt16(array.as_primitive::<UInt16Type>().values().to_vec())
        }
        DataType::UInt32 => {
            NumericVec::UInt32(array.as_primitive::<UInt32Type>().values().to_vec())
        }
        DataType::UInt64 => {
            NumericVec::UInt64(array.as_primitive::<UInt64Type>().values().to_vec())
        }
        DataType::Int8 => NumericVec::Int8(array.as_primitive::<Int8Type>().values().to_vec()),
        DataType::Int16 => NumericVec::Int16(array.as_primitive::<Int16Type>().values().to_vec()),
        DataType::Int32 => NumericVec::Int32(array.as_primitive::<Int32Type>().values().to_vec()),
        DataType::Int64 => NumericVec::Int64(array.as_primitive::<Int64Type>().values().to_vec()),
        DataType::Float32 => {
            NumericVec::Float32(array.as_primitive::<Float32Type>().values().to_vec())
        }
        DataType::Float64 => {
            NumericVec::Float64(array.as_primitive::<Float64Type>().values().to_vec())
        }
        _ => return None,
    })
}

/// A numeric column flattened: all elements, and each row's element range.
pub(crate) struct FlatColumn {
    pub values: NumericVec,
    pub rows: Vec<std::ops::Range<usize>>,
    /// The first element that is null (its slot reads as 0), if any.
    pub first_null: Option<usize>,
}

impl FlatColumn {
    /// The row holding element `element`.
    pub fn row_of(&self, element: usize) -> usize {
        self.rows
            .iter()
            .position(|r| r.contains(&element))
            .unwrap_or(0)
    }
}

/// A Utf8 or LargeUtf8 array as strings (nulls as empty strings).
pub(crate) fn strings(array: &dyn Array) -> Option<Vec<String>> {
    let own = |s: Option<&str>| s.unwrap_or("").to_string();
    match array.data_type() {
        DataType::Utf8 => Some(array.as_string::<i32>().iter().map(own).collect()),
        DataType::LargeUtf8 => Some(array.as_string::<i64>().iter().map(own).collect()),
        _ => None,
    }
}

fn list_ranges<O: OffsetSizeTrait>(offsets: &[O]) -> Vec<std::ops::Range<usize>> {
    let base = offsets.first().map_or(0, |o| o.as_usize());
    offsets
        .windows(2)
        .map(|w| w[0].as_usize() - base..w[1].as_usize() - base)
        .collect()
}

/// Flattens scalars, fixed-size lists and lists (nested for multi-dimensional
/// features) into one vector; `None` when a leaf is not numeric.
pub(crate) fn flatten(array: &dyn Array) -> Option<FlatColumn> {
    let (child, ranges): (ArrayRef, Vec<std::ops::Range<usize>>) = match array.data_type() {
        DataType::FixedSizeList(_, n) => {
            let fsl = array.as_fixed_size_list();
            let n = *n as usize;
            let start = fsl.value_offset_at(0);
            let child = fsl.values().slice(start, fsl.len() * n);
            (child, (0..fsl.len()).map(|i| i * n..(i + 1) * n).collect())
        }
        DataType::List(_) => {
            let l = array.as_list::<i32>();
            let offs = l.value_offsets();
            let base = offs[0] as usize;
            let child = l.values().slice(base, offs[offs.len() - 1] as usize - base);
            (child, list_ranges(offs))
        }
        DataType::LargeList(_) => {
            let l = array.as_list::<i64>();
            let offs = l.value_offsets();
            let base = offs[0] as usize;
            let child = l.values().slice(base, offs[offs.len() - 1] as usize - base);
            (child, list_ranges(offs))
        }
        _ => {
            let values = primitive_values(array)?;
            let rows = (0..values.len()).map(|i| i..i + 1).collect();
            let first_null = (array.null_count() > 0)
                .then(|| (0..array.len()).find(|&i| array.is_null(i)))
                .flatten();
            return Some(FlatColumn {
                values,
                rows,
                first_null,
            });
        }
    };
    let inner = flatten(child.as_ref())?;
    // Row r covers the inner rows ranges[r]; map them to element ranges.
    let rows = ranges
        .iter()
        .map(|r| {
            if r.is_empty() {
                let at = inner
                    .rows
                    .get(r.start)
                    .map_or(inner.values.len(), |x| x.start);
                at..at
            } else {
                inner.rows[r.start].start..inner.rows[r.end - 1].end
            }
        })
        .collect();
    Some(FlatColumn {
        values: inner.values,
        rows,
        first_null: inner.first_null,
    })
}

/// The leaf element type of a (possibly nested) list type.
fn leaf_type(dt: &DataType) -> &DataType {
    match dt {
        DataType::FixedSizeList(f, _) | DataType::List(f) | DataType::LargeList(f) => {
            leaf_type(f.data_type())
        }
        other => other,
    }
}

/// Converts one column of a record batch into one value per row, checking
/// dtype, element count and nulls. `at` names the file and field; row `r` is
/// reported as frame `first_frame + r` when the frames are known.
pub(crate) fn column_values(
    array: &dyn Array,
    feature: &Feature,
    at: &Location,
    frame_of_row: &dyn Fn(usize) -> Location,
) -> Result<Vec<Value>> {
    if let Some(row) = (0..array.len()).find(|&r| array.is_null(r)) {
        return Err(DatasetError::invalid(
            Problem::MissingValue,
            frame_of_row(row).within(at),
            "value is null",
        ));
    }
    match &feature.dtype {
        DType::Image => image_values(array, at, frame_of_row),
        DType::String => strings(array)
            .map(|v| v.into_iter().map(Value::String).collect())
            .ok_or_else(|| {
                mismatch(
                    at,
                    format!("a string column is stored as {}", array.data_type()),
                )
            }),
        DType::Video | DType::Other(_) => Err(DatasetError::invalid(
            Problem::Unsupported,
            at.clone(),
            format!("dtype {} has no readable column", feature.dtype),
        )),
        declared => {
            let leaf = leaf_type(array.data_type());
            let stored = dtype_of_arrow(leaf).ok_or_else(|| {
                mismatch(
                    at,
                    format!("column of {} cannot hold {declared}", array.data_type()),
                )
            })?;
            if &stored != declared {
                return Err(mismatch(
                    at,
                    format!("column holds {stored}, info.json declares {declared}"),
                ));
            }
            let flat = flatten(array).ok_or_else(|| {
                mismatch(
                    at,
                    format!("column of {} is not numeric", array.data_type()),
                )
            })?;
            if let Some(el) = flat.first_null {
                let r = flat.row_of(el);
                let offset = el - flat.rows[r].start;
                return Err(DatasetError::invalid(
                    Problem::MissingValue,
                    frame_of_row(r).within(at),
                    format!("element {offset} is null"),
                ));
            }
            let want = feature.numel();
            flat.rows
                .iter()
                .enumerate()
                .map(|(r, range)| {
                    if range.len() != want {
                        return Err(DatasetError::invalid(
                            Problem::ShapeMismatch,
                            frame_of_row(r).within(at),
                            format!(
                                "{} elements, shape {:?} needs {want}",
                                range.len(),
                                feature.shape
                            ),
                        ));
                    }
                    Ok(Value::Numeric(flat.values.slice(range.clone())))
                })
                .collect()
        }
    }
}

fn mismatch(at: &Location, detail: String) -> DatasetError {
    DatasetError::invalid(Problem::DtypeMismatch, at.clone(), detail)
}

fn image_values(
    array: &dyn Array,
    at: &Location,
    frame_of_row: &dyn Fn(usize) -> Location,
) -> Result<Vec<Value>> {
    let DataType::Struct(_) = array.data_type() else {
        return Err(mismatch(
            at,
            format!(
                "an image column must be struct<bytes, path>, is {}",
                array.data_type()
            ),
        ));
    };
    let s = array.as_struct();
    let bytes = s
        .column_by_name("bytes")
        .ok_or_else(|| mismatch(at, "image struct has no \"bytes\" field".into()))?;
    let paths = s.column_by_name("path");
    let path_of = |r: usize| -> Option<String> {
        let p = paths?;
        if p.is_null(r) {
            return None;
        }
        match p.data_type() {
            DataType::Utf8 => Some(p.as_string::<i32>().value(r).to_string()),
            DataType::LargeUtf8 => Some(p.as_string::<i64>().value(r).to_string()),
            _ => None,
        }
    };
    if !matches!(
        bytes.data_type(),
        DataType::Binary | DataType::LargeBinary | DataType::BinaryView
    ) {
        return Err(mismatch(
            at,
            format!("image bytes stored as {}", bytes.data_type()),
        ));
    }
    let get = |r: usize| -> &[u8] {
        match bytes.data_type() {
            DataType::Binary => bytes.as_binary::<i32>().value(r),
            DataType::LargeBinary => bytes.as_binary::<i64>().value(r),
            _ => bytes.as_binary_view().value(r),
        }
    };
    (0..array.len())
        .map(|r| {
            if bytes.is_null(r) {
                return Err(DatasetError::invalid(
                    Problem::Unsupported,
                    frame_of_row(r).within(at),
                    format!("image has no embedded bytes (only path {:?}); sidefx reads embedded images", path_of(r)),
                ));
            }
            Ok(Value::Image(ImageValue::Encoded(EncodedImage { bytes: get(r).to_vec(), path: path_of(r) })))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow_array::builder::{Float32Builder, ListBuilder};
    use arrow_array::{FixedSizeListArray, Float32Array, Int64Array};
    use arrow_schema::Field;
    use std::sync::Arc;

    fn loc(r: usize) -> Location {
        Location::default().with_frame(r as u64)
    }

    #[test]
    fn fixed_size_lists_and_lists_flatten() {
        let child = Arc::new(Float32Array::from(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]));
        let fsl = FixedSizeListArray::try_new(
            Arc::new(Field::new("item", DataType::Float32, true)),
            2,
            child,
            None,
        )
        .unwrap();
        let sliced = fsl.slice(1, 2);
        let f = Feature::vector(DType::Float32, 2);
        let vals = column_values(&sliced, &f, &Location::default(), &loc).unwrap();
        assert_eq!(
            vals,
            vec![Value::f32(vec![3.0, 4.0]), Value::f32(vec![5.0, 6.0])]
        );

        let mut lb = ListBuilder::new(Float32Builder::new());
        lb.values().append_slice(&[1.0, 2.0]);
        lb.append(true);
        lb.values().append_slice(&[3.0]);
        lb.append(true);
        let list = lb.finish();
        let e = column_values(&list, &f, &Location::file("x.parquet"), &loc).unwrap_err();
        assert_eq!(e.problem(), Some(Problem::ShapeMismatch));
        assert!(e.to_string().contains("frame 1"), "{e}");
    }

    #[test]
    fn dtype_mismatch_is_reported() {
        let col = Int64Array::from(vec![1, 2]);
        let f = Feature::vector(DType::Float32, 1);
        let e = column_values(&col, &f, &Location::file("x.parquet").with_field("a"), &loc)
            .unwrap_err();
        assert_eq!(e.problem(), Some(Problem::DtypeMismatch));
        assert!(e.to_string().contains("int64"), "{e}");
    }

    #[test]
    fn nulls_inside_vectors_are_missing_values() {
        let child = Arc::new(Float32Array::from(vec![
            Some(1.0),
            Some(2.0),
            Some(3.0),
            None,
        ]));
        let fsl = FixedSizeListArray::try_new(
            Arc::new(Field::new("item", DataType::Float32, true)),
            2,
            child,
            None,
        )
        .unwrap();
        let f = Feature::vector(DType::Float32, 2);
        let e =
            column_values(&fsl, &f, &Location::default().with_field("action"), &loc).unwrap_err();
        assert_eq!(e.problem(), Some(Problem::MissingValue));
        assert!(
            e.to_string().contains("frame 1") && e.to_string().contains("element 1 is null"),
            "{e}"
        );
    }

    #[test]
    fn nulls_are_missing_values() {
        let col = Float32Array::from(vec![Some(1.0), None]);
        let f = Feature::vector(DType::Float32, 1);
        let e = column_values(&col, &f, &Location::default(), &loc).unwrap_err();
        assert_eq!(e.problem(), Some(Problem::MissingValue));
    }
}
