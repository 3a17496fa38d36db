//! One episode's frames, held until the episode ends, then turned into a
//! record batch and statistics.

use crate::error::{DatasetError, Location, Problem, Result};
use crate::features::{DType, Feature, Features, is_state_or_action};
use crate::image::{ChannelHistogram, ImageValue};
use crate::schema::image_struct_fields;
use crate::stats::{FeatureStats, image_stats, numeric_stats};
use crate::value::{NumericVec, Value, Values};
use arrow_array::builder::{BinaryBuilder, StringBuilder};
use arrow_array::*;
use arrow_schema::{DataType, Field};
use std::sync::Arc;

/// The values of one feature across the episode's frames.
pub(crate) enum ColumnBuffer {
    Numeric(NumericVec),
    Strings(Vec<String>),
    Images {
        png: Vec<Vec<u8>>,
        hist: ChannelHistogram,
    },
    /// A video camera's frames, kept as pixels until the episode is encoded.
    Frames {
        frames: Vec<crate::image::RgbImage>,
        hist: ChannelHistogram,
    },
}

impl ColumnBuffer {
    pub fn for_feature(f: &Feature) -> Self {
        match &f.dtype {
            DType::Image => ColumnBuffer::Images {
                png: Vec::new(),
                hist: ChannelHistogram::default(),
            },
            DType::String => ColumnBuffer::Strings(Vec::new()),
            DType::Video => ColumnBuffer::Frames {
                frames: Vec::new(),
                hist: ChannelHistogram::default(),
            },
            DType::Other(_) => {
                unreachable!("the writer refuses features without a column")
            }
            d => ColumnBuffer::Numeric(NumericVec::empty(d).expect("numeric dtype")),
        }
    }

    /// The episode's statistics of this feature, if it has any.
    pub fn stats(&self, f: &Feature) -> Option<FeatureStats> {
        match self {
            ColumnBuffer::Numeric(v) => Some(numeric_stats(v, f.numel())),
            ColumnBuffer::Images { hist, .. } | ColumnBuffer::Frames { hist, .. } => {
                Some(image_stats(hist))
            }
            _ => None,
        }
    }

    /// The Arrow column; `field` is its schema field.
    pub fn to_array(&self, field: &Field) -> ArrayRef {
        match self {
            ColumnBuffer::Numeric(v) => numeric_column(v, field),
            ColumnBuffer::Strings(s) => {
                let mut b = StringBuilder::with_capacity(s.len(), s.iter().map(String::len).sum());
                s.iter().for_each(|x| b.append_value(x));
                Arc::new(b.finish())
            }
            ColumnBuffer::Images { png, .. } => {
                let mut bytes =
                    BinaryBuilder::with_capacity(png.len(), png.iter().map(Vec::len).sum());
                let mut paths = StringBuilder::with_capacity(png.len(), png.len() * 16);
                for (i, p) in png.iter().enumerate() {
                    bytes.append_value(p);
                    paths.append_value(format!("frame-{i:06}.png"));
                }
                let cols: Vec<ArrayRef> = vec![Arc::new(bytes.finish()), Arc::new(paths.finish())];
                Arc::new(StructArray::new(image_struct_fields(), cols, None))
            }
            ColumnBuffer::Frames { .. } => unreachable!("video frames have no data column"),
        }
    }
}

/// The Arrow column of numeric values `v`; `field` is its schema field
/// (a fixed-size list for a vector feature).
pub(crate) fn numeric_column(v: &NumericVec, field: &Field) -> ArrayRef {
    let flat = numeric_array(v);
    match field.data_type() {
        DataType::FixedSizeList(item, n) => {
            Arc::new(FixedSizeListArray::new(item.clone(), *n, flat, None))
        }
        _ => flat,
    }
}

fn numeric_array(v: &NumericVec) -> ArrayRef {
    match v {
        NumericVec::Bool(x) => Arc::new(BooleanArray::from(x.clone())),
        NumericVec::UInt8(x) => Arc::new(UInt8Array::from(x.clone())),
        NumericVec::UInt16(x) => Arc::new(UInt16Array::from(x.clone())),
        NumericVec::UInt32(x) => Arc::new(UInt32Array::from(x.clone())),
        NumericVec::UInt64(x) => Arc::new(UInt64Array::from(x.clone())),
        NumericVec::Int8(x) => Arc::new(Int8Array::from(x.clone())),
        NumericVec::Int16(x) => Arc::new(Int16Array::from(x.clone())),
        NumericVec::Int32(x) => Arc::new(Int32Array::from(x.clone())),
        NumericVec::Int64(x) => Arc::new(Int64Array::from(x.clone())),
        NumericVec::Float32(x) => Arc::new(Float32Array::from(x.clone())),
        NumericVec::Float64(x) => Arc::new(Float64Array::from(x.clone())),
    }
}

/// An image ready to append: its PNG bytes (image features; video frames
/// are encoded later) and its pixels.
struct PreparedImage {
    png: Vec<u8>,
    pixels: crate::image::RgbImage,
}

fn prepare_image(img: &ImageValue, f: &Feature, at: &Location) -> Result<PreparedImage> {
    let (h, w, c) = f.image_hwc().expect("checked image feature");
    let bad = |detail: String| DatasetError::invalid(Problem::BadImage, at.clone(), detail);
    if c != 3 {
        return Err(DatasetError::invalid(
            Problem::Unsupported,
            at.clone(),
            format!("{c}-channel images: sidefx writes RGB"),
        ));
    }
    let video = f.dtype == DType::Video;
    let (png, pixels) = match img {
        ImageValue::Raw(raw) if video => (Vec::new(), raw.clone()),
        ImageValue::Raw(raw) => (raw.encode_png(), raw.clone()),
        ImageValue::Encoded(enc) if video => (Vec::new(), enc.decode().map_err(bad)?),
        ImageValue::Encoded(enc) => (enc.bytes.clone(), enc.decode().map_err(bad)?),
    };
    if pixels.pixels.len() != pixels.width as usize * pixels.height as usize * 3 {
        return Err(bad(format!(
            "{} bytes of pixels for {}x{} RGB",
            pixels.pixels.len(),
            pixels.width,
            pixels.height
        )));
    }
    if (pixels.height as usize, pixels.width as usize) != (h, w) {
        return Err(DatasetError::invalid(
            Problem::ShapeMismatch,
            at.clone(),
            format!(
                "image is {}x{} (h x w), feature declares {h}x{w}",
                pixels.height, pixels.width
            ),
        ));
    }
    Ok(PreparedImage { png, pixels })
}

/// The frames of the episode being written.
pub(crate) struct EpisodeBuffer {
    /// One per user feature, in feature order.
    pub columns: Vec<(String, ColumnBuffer)>,
    pub task_indices: Vec<i64>,
    pub frames: usize,
    /// Video cameras whose episode is already encoded: (key, file, frames).
    pub encoded: Vec<(String, std::path::PathBuf, u64)>,
}

impl EpisodeBuffer {
    pub fn new(features: &Features) -> Self {
        EpisodeBuffer {
            columns: features
                .user_features()
                .map(|(n, f)| (n.to_string(), ColumnBuffer::for_feature(f)))
                .collect(),
            task_indices: Vec::new(),
            frames: 0,
            encoded: Vec::new(),
        }
    }

    /// Checks a frame completely, then appends it: a rejected frame leaves
    /// the buffer as it was.
    pub fn push(
        &mut self,
        features: &Features,
        values: &Values,
        task_index: i64,
        at: &Location,
    ) -> Result<()> {
        for key in values.keys() {
            if !features.contains(key) {
                return Err(DatasetError::invalid(
                    Problem::UnknownFeature,
                    at.clone().with_field(key),
                    "not a feature of this dataset",
                ));
            }
            if crate::features::DEFAULT_FEATURES.contains(&key.as_str()) {
                return Err(DatasetError::invalid(
                    Problem::Usage,
                    at.clone().with_field(key),
                    "filled in by the writer; do not pass it",
                ));
            }
        }
        let mut images = Vec::new();
        for (name, _) in &self.columns {
            let f = features.get(name).expect("buffer built from features");
            let here = at.clone().with_field(name);
            let v = values.get(name).ok_or_else(|| {
                DatasetError::invalid(
                    Problem::MissingValue,
                    here.clone(),
                    "frame has no value for this feature",
                )
            })?;
            check_value(v, f, &here)?;
            if let Value::Image(img) = v {
                images.push(prepare_image(img, f, &here)?);
            }
        }
        let mut images = images.into_iter();
        for (name, col) in &mut self.columns {
            match col {
                ColumnBuffer::Numeric(buf) => {
                    let Some(Value::Numeric(n)) = values.get(name) else {
                        unreachable!("checked")
                    };
                    buf.extend_from(n);
                }
                ColumnBuffer::Strings(buf) => {
                    let Some(Value::String(s)) = values.get(name) else {
                        unreachable!("checked")
                    };
                    buf.push(s.clone());
                }
                ColumnBuffer::Images { png, hist } => {
                    let img = images.next().expect("one prepared image per image feature");
                    hist.add(&img.pixels);
                    png.push(img.png);
                }
                ColumnBuffer::Frames { frames, hist } => {
                    let img = images.next().expect("one prepared image per video feature");
                    hist.add(&img.pixels);
                    frames.push(img.pixels);
                }
            }
        }
        self.task_indices.push(task_index);
        self.frames += 1;
        Ok(())
    }
}

/// Checks that a value matches its feature's dtype and shape, and that
/// state and action are finite.
pub(crate) fn check_value(v: &Value, f: &Feature, at: &Location) -> Result<()> {
    let dtype = v.dtype();
    // A video camera takes images, frame by frame, like an image camera.
    if dtype != f.dtype && !(f.dtype == DType::Video && dtype == DType::Image) {
        return Err(DatasetError::invalid(
            Problem::DtypeMismatch,
            at.clone(),
            format!("value is {dtype}, feature declares {}", f.dtype),
        ));
    }
    if let Value::Numeric(n) = v {
        if n.len() != f.numel() {
            return Err(DatasetError::invalid(
                Problem::ShapeMismatch,
                at.clone(),
                format!(
                    "{} elements, shape {:?} needs {}",
                    n.len(),
                    f.shape,
                    f.numel()
                ),
            ));
        }
        if is_state_or_action(at.field.as_deref().unwrap_or_default())
            && let Some((i, x)) = n.first_non_finite()
        {
            return Err(DatasetError::invalid(
                Problem::NonFinite,
                at.clone(),
                format!("element {i} is {x}"),
            ));
        }
    }
    Ok(())
}
