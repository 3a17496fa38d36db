//! Values of one frame's features, typed by dtype.

use crate::features::DType;
use crate::image::ImageValue;
use std::collections::BTreeMap;

/// A flat run of numbers of one dtype (one frame's value, or a column).
#[derive(Debug, Clone, PartialEq)]
pub enum NumericVec {
    Bool(Vec<bool>),
    UInt8(Vec<u8>),
    UInt16(Vec<u16>),
    UInt32(Vec<u32>),
    UInt64(Vec<u64>),
    Int8(Vec<i8>),
    Int16(Vec<i16>),
    Int32(Vec<i32>),
    Int64(Vec<i64>),
    Float32(Vec<f32>),
    Float64(Vec<f64>),
}

/// Applies `$body` to the inner vector of every variant, binding it as `$v`.
macro_rules! each_numeric {
    ($value:expr, $v:ident => $body:expr) => {
        match $value {
            NumericVec::Bool($v) => $body,
            NumericVec::UInt8($v) => $body,
            NumericVec::UInt16($v) => $body,
            NumericVec::UInt32($v) => $body,
            NumericVec::UInt64($v) => $body,
            NumericVec::Int8($v) => $body,
            NumericVec::Int16($v) => $body,
            NumericVec::Int32($v) => $body,
            NumericVec::Int64($v) => $body,
            NumericVec::Float32($v) => $body,
            NumericVec::Float64($v) => $body,
        }
    };
}

/// Conversion of one element to f64, for statistics and normalisation.
pub(crate) trait AsF64: Copy {
    fn as_f64(self) -> f64;
}
macro_rules! as_f64_cast {
    ($($t:ty),*) => { $(impl AsF64 for $t { fn as_f64(self) -> f64 { self as f64 } })* };
}
as_f64_cast!(u8, u16, u32, u64, i8, i16, i32, i64, f32, f64);
impl AsF64 for bool {
    fn as_f64(self) -> f64 {
        if self { 1.0 } else { 0.0 }
    }
}

impl NumericVec {
    /// An empty vector of `dtype`, or `None` for a non-numeric dtype.
    pub fn empty(dtype: &DType) -> Option<Self> {
        Some(match dtype {
            DType::Bool => NumericVec::Bool(Vec::new()),
            DType::UInt8 => NumericVec::UInt8(Vec::new()),
            DType::UInt16 => NumericVec::UInt16(Vec::new()),
            DType::UInt32 => NumericVec::UInt32(Vec::new()),
            DType::UInt64 => NumericVec::UInt64(Vec::new()),
            DType::Int8 => NumericVec::Int8(Vec::new()),
            DType::Int16 => NumericVec::Int16(Vec::new()),
            DType::Int32 => NumericVec::Int32(Vec::new()),
            DType::Int64 => NumericVec::Int64(Vec::new()),
            DType::Float32 => NumericVec::Float32(Vec::new()),
            DType::Float64 => NumericVec::Float64(Vec::new()),
            _ => return None,
        })
    }

    pub fn dtype(&self) -> DType {
        match self {
            NumericVec::Bool(_) => DType::Bool,
            NumericVec::UInt8(_) => DType::UInt8,
            NumericVec::UInt16(_) => DType::UInt16,
            NumericVec::UInt32(_) => DType::UInt32,
            NumericVec::UInt64(_) => DType::UInt64,
            NumericVec::Int8(_) => DType::Int8,
            NumericVec::Int16(_) => DType::Int16,
            NumericVec::Int32(_) => DType::Int32,
            NumericVec::Int64(_) => DType::Int64,
            NumericVec::Float32(_) => DType::Float32,
            NumericVec::Float64(_) => DType::Float64,
        }
    }

    pub fn len(&self) -> usize {
        each_numeric!(self, v => v.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Element `i` as f64 (booleans as 0/1).
    pub fn get_f64(&self, i: usize) -> f64 {
        each_numeric!(self, v => v[i].as_f64())
    }

    /// Every element as f64.
    pub fn to_f64_vec(&self) -> Vec<f64> {
        each_numeric!(self, v => v.iter().map(|x| x.as_f64()).collect())
    }

    /// Every element as f32 (the critic's working type).
    pub fn to_f32_vec(&self) -> Vec<f32> {
        match self {
            NumericVec::Float32(v) => v.clone(),
            other => other.to_f64_vec().into_iter().map(|x| x as f32).collect(),
        }
    }

    /// The index and value of the first NaN or infinity, if any.
    pub fn first_non_finite(&self) -> Option<(usize, f64)> {
        match self {
            NumericVec::Float32(v) => v
                .iter()
                .position(|x| !x.is_finite())
                .map(|i| (i, v[i] as f64)),
            NumericVec::Float64(v) => v.iter().position(|x| !x.is_finite()).map(|i| (i, v[i])),
            _ => None,
        }
    }

    /// Appends `other`, which must have the same dtype.
    pub(crate) fn extend_from(&mut self, other: &NumericVec) -> bool {
        macro_rules! ext {
            ($($var:ident),*) => {
                match (self, other) {
                    $((NumericVec::$var(a), NumericVec::$var(b)) => { a.extend_from_slice(b); true })*
                    _ => false,
                }
            };
        }
        ext!(
            Bool, UInt8, UInt16, UInt32, UInt64, Int8, Int16, Int32, Int64, Float32, Float64
        )
    }

    /// Elements `range` as a new vector.
    pub(crate) fn slice(&self, range: std::ops::Range<usize>) -> NumericVec {
        macro_rules! sl {
            ($($var:ident),*) => {
                match self { $(NumericVec::$var(v) => NumericVec::$var(v[range].to_vec()),)* }
            };
        }
        sl!(
            Bool, UInt8, UInt16, UInt32, UInt64, Int8, Int16, Int32, Int64, Float32, Float64
        )
    }
}

/// The value of one feature in one frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Numeric(NumericVec),
    String(String),
    Image(ImageValue),
}

impl Value {
    pub fn f32(v: impl Into<Vec<f32>>) -> Self {
        Value::Numeric(NumericVec::Float32(v.into()))
    }

    pub fn f64(v: impl Into<Vec<f64>>) -> Self {
        Value::Numeric(NumericVec::Float64(v.into()))
    }

    pub fn i64(v: impl Into<Vec<i64>>) -> Self {
        Value::Numeric(NumericVec::Int64(v.into()))
    }

    pub fn bool(v: impl Into<Vec<bool>>) -> Self {
        Value::Numeric(NumericVec::Bool(v.into()))
    }

    /// The dtype this value would be stored as.
    pub fn dtype(&self) -> DType {
        match self {
            Value::Numeric(n) => n.dtype(),
            Value::String(_) => DType::String,
            Value::Image(_) => DType::Image,
        }
    }

    pub fn as_numeric(&self) -> Option<&NumericVec> {
        match self {
            Value::Numeric(n) => Some(n),
            _ => None,
        }
    }

    pub fn as_f32(&self) -> Option<&[f32]> {
        match self {
            Value::Numeric(NumericVec::Float32(v)) => Some(v),
            _ => None,
        }
    }

    pub fn as_image(&self) -> Option<&ImageValue> {
        match self {
            Value::Image(i) => Some(i),
            _ => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::String(s) => Some(s),
            _ => None,
        }
    }
}

/// One frame's values by feature name.
pub type Values = BTreeMap<String, Value>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numeric_helpers() {
        let v = NumericVec::Float32(vec![1.0, f32::NAN, 3.0]);
        assert_eq!(v.first_non_finite().map(|x| x.0), Some(1));
        assert_eq!(v.dtype(), DType::Float32);
        let b = NumericVec::Bool(vec![true, false]);
        assert_eq!(b.to_f64_vec(), vec![1.0, 0.0]);
        assert_eq!(b.first_non_finite(), None);
        let mut a = NumericVec::Int64(vec![1]);
        assert!(a.extend_from(&NumericVec::Int64(vec![2, 3])));
        assert!(!a.extend_from(&NumericVec::Int32(vec![4])));
        assert_eq!(a.slice(1..3), NumericVec::Int64(vec![2, 3]));
        assert_eq!(NumericVec::empty(&DType::Image), None);
    }
}
