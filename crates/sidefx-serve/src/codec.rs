//! openpi's wire encoding: msgpack, with numpy arrays as maps whose keys
//! are msgpack **binary** strings (`__ndarray__`, `data`, `dtype`,
//! `shape`) and numpy scalars as `__npgeneric__` maps, as
//! `openpi_client.msgpack_numpy` writes them. A map keyed by the *text*
//! `"__ndarray__"` is an ordinary map, not an array. Hand-written over
//! `rmpv` because the array convention is openpi's own, not a crate's.

use rmpv::Value;

/// Nesting deeper than this is refused: a frame of nested arrays would
/// otherwise recurse until the stack ends.
const MAX_DEPTH: usize = 64;

/// A frame or value the wire encoding does not allow.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("not msgpack: {0}")]
    Msgpack(String),
    #[error("{trailing} bytes after the msgpack value")]
    Trailing { trailing: usize },
    #[error("`{key}`: {detail}")]
    Field { key: String, detail: String },
    #[error("{0}")]
    Frame(String),
}

impl WireError {
    pub fn field(key: &str, detail: impl Into<String>) -> WireError {
        WireError::Field {
            key: key.to_string(),
            detail: detail.into(),
        }
    }
}

/// numpy's element types that robots send (`dtype.str` without its byte order).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dtype {
    Bool,
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    U64,
    I64,
    F16,
    F32,
    F64,
}

impl Dtype {
    pub fn size(self) -> usize {
        match self {
            Dtype::Bool | Dtype::U8 | Dtype::I8 => 1,
            Dtype::U16 | Dtype::I16 | Dtype::F16 => 2,
            Dtype::U32 | Dtype::I32 | Dtype::F32 => 4,
            Dtype::U64 | Dtype::I64 | Dtype::F64 => 8,
        }
    }

    /// numpy's `dtype.str` for this type, little-endian.
    pub fn numpy(self) -> &'static str {
        match self {
            Dtype::Bool => "|b1",
            Dtype::U8 => "|u1",
            Dtype::I8 => "|i1",
            Dtype::U16 => "<u2",
            Dtype::I16 => "<i2",
            Dtype::U32 => "<u4",
            Dtype::I32 => "<i4",
            Dtype::U64 => "<u8",
            Dtype::I64 => "<i8",
            Dtype::F16 => "<f2",
            Dtype::F32 => "<f4",
            Dtype::F64 => "<f8",
        }
    }

    /// Parses numpy's `dtype.str` (`<f4`, `|u1`, `>i8`, `=f8`, …): the
    /// type and whether its bytes are big-endian.
    pub fn parse(s: &str) -> Result<(Dtype, bool), String> {
        let (order, code) = match s.as_bytes().first() {
            Some(b'<' | b'>' | b'|' | b'=') => (s.as_bytes()[0], &s[1..]),
            _ => (b'=', s),
        };
        let t = match code {
            "b1" | "?" => Dtype::Bool,
            "u1" => Dtype::U8,
            "i1" => Dtype::I8,
            "u2" => Dtype::U16,
            "i2" => Dtype::I16,
            "u4" => Dtype::U32,
            "i4" => Dtype::I32,
            "u8" => Dtype::U64,
            "i8" => Dtype::I64,
            "f2" => Dtype::F16,
            "f4" => Dtype::F32,
            "f8" => Dtype::F64,
            _ => {
                return Err(format!(
                    "dtype `{s}` is not a boolean, integer or float type"
                ));
            }
        };
        // `=` is the sender's native order; every platform robots run on is little-endian.
        Ok((t, order == b'>' && t.size() > 1))
    }
}

/// A numpy array as it travels: C-order little-endian bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    pub dtype: Dtype,
    pub shape: Vec<usize>,
    pub data: Vec<u8>,
}

fn bin_key<'a>(map: &'a [(Value, Value)], key: &[u8]) -> Option<&'a Value> {
    map.iter()
        .find(|(k, _)| matches!(k, Value::Binary(b) if b == key))
        .map(|(_, v)| v)
}

fn bin(key: &str) -> Value {
    Value::Binary(key.as_bytes().to_vec())
}

impl NdArray {
    pub fn new(dtype: Dtype, shape: Vec<usize>, data: Vec<u8>) -> NdArray {
        assert_eq!(
            data.len(),
            shape.iter().product::<usize>() * dtype.size(),
            "bytes for the shape"
        );
        NdArray { dtype, shape, data }
    }

    pub fn from_f32(shape: Vec<usize>, values: &[f32]) -> NdArray {
        NdArray::new(
            Dtype::F32,
            shape,
            values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        )
    }

    pub fn from_f64(shape: Vec<usize>, values: &[f64]) -> NdArray {
        NdArray::new(
            Dtype::F64,
            shape,
            values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        )
    }

    pub fn from_i64(shape: Vec<usize>, values: &[i64]) -> NdArray {
        NdArray::new(
            Dtype::I64,
            shape,
            values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        )
    }

    pub fn from_bool(shape: Vec<usize>, values: &[bool]) -> NdArray {
        NdArray::new(
            Dtype::Bool,
            shape,
            values.iter().map(|&b| b as u8).collect(),
        )
    }

    pub fn from_u8(shape: Vec<usize>, values: Vec<u8>) -> NdArray {
        NdArray::new(Dtype::U8, shape, values)
    }

    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The array `value` holds, if it is one: `None` for any other value,
    /// an error for an `__ndarray__` map that is malformed.
    pub fn from_value(value: &Value) -> Option<Result<NdArray, String>> {
        let Value::Map(map) = value else { return None };
        bin_key(map, b"__ndarray__")?;
        Some(NdArray::parse_map(map))
    }

    fn parse_map(map: &[(Value, Value)]) -> Result<NdArray, String> {
        let dtype = match bin_key(map, b"dtype") {
            Some(Value::String(s)) => s.as_str().ok_or("dtype is not UTF-8")?.to_string(),
            Some(Value::Binary(b)) => String::from_utf8_lossy(b).into_owned(),
            Some(other) => return Err(format!("dtype is {other}, not a string")),
            None => return Err("array without `dtype`".into()),
        };
        let (dtype, big) = Dtype::parse(&dtype)?;
        let shape = match bin_key(map, b"shape") {
            Some(Value::Array(dims)) => dims
                .iter()
                .map(|d| {
                    d.as_u64()
                        .and_then(|n| usize::try_from(n).ok())
                        .ok_or_else(|| format!("shape entry {d} is not a size"))
                })
                .collect::<Result<Vec<usize>, String>>()?,
            Some(other) => return Err(format!("shape is {other}, not a list")),
            None => return Err("array without `shape`".into()),
        };
        let mut data = match bin_key(map, b"data") {
            Some(Value::Binary(b)) => b.clone(),
            Some(_) => return Err("data is not binary".into()),
            None => return Err("array without `data`".into()),
        };
        let want = shape
            .iter()
            .try_fold(dtype.size(), |n, &d| n.checked_mul(d))
            .ok_or("shape overflows")?;
        if data.len() != want {
            return Err(format!(
                "{} bytes of data for shape {shape:?} of {}",
                data.len(),
                dtype.numpy()
            ));
        }
        if big {
            data.chunks_exact_mut(dtype.size())
                .for_each(<[u8]>::reverse);
        }
        Ok(NdArray { dtype, shape, data })
    }

    /// The map `openpi_client.msgpack_numpy` writes for this array.
    pub fn to_value(&self) -> Value {
        Value::Map(vec![
            (bin("__ndarray__"), Value::Boolean(true)),
            (bin("data"), Value::Binary(self.data.clone())),
            (bin("dtype"), Value::from(self.dtype.numpy())),
            (
                bin("shape"),
                Value::Array(self.shape.iter().map(|&d| Value::from(d as u64)).collect()),
            ),
        ])
    }

    /// Every element as `f64`, whatever the numeric type (booleans 0 or 1).
    pub fn to_f64(&self) -> Vec<f64> {
        let d = &self.data;
        macro_rules! each {
            ($t:ty) => {
                d.chunks_exact(std::mem::size_of::<$t>())
                    .map(|c| <$t>::from_le_bytes(c.try_into().unwrap()) as f64)
                    .collect()
            };
        }
        match self.dtype {
            Dtype::Bool | Dtype::U8 => d.iter().map(|&b| b as f64).collect(),
            Dtype::I8 => d.iter().map(|&b| b as i8 as f64).collect(),
            Dtype::U16 => each!(u16),
            Dtype::I16 => each!(i16),
            Dtype::U32 => each!(u32),
            Dtype::I32 => each!(i32),
            Dtype::U64 => each!(u64),
            Dtype::I64 => each!(i64),
            Dtype::F16 => d
                .chunks_exact(2)
                .map(|c| half_to_f64(u16::from_le_bytes([c[0], c[1]])))
                .collect(),
            Dtype::F32 => each!(f32),
            Dtype::F64 => each!(f64),
        }
    }

    pub fn to_f32(&self) -> Vec<f32> {
        match self.dtype {
            Dtype::F32 => self
                .data
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect(),
            _ => self.to_f64().into_iter().map(|v| v as f32).collect(),
        }
    }

    /// The first `rows` rows (along the first axis), in the same type.
    pub fn rows(&self, rows: usize) -> NdArray {
        let per: usize = self.shape[1..].iter().product::<usize>() * self.dtype.size();
        let rows = rows.min(self.shape.first().copied().unwrap_or(0));
        let mut shape = self.shape.clone();
        shape[0] = rows;
        NdArray::new(self.dtype, shape, self.data[..rows * per].to_vec())
    }
}

/// IEEE half precision, which numpy calls `float16`.
fn half_to_f64(h: u16) -> f64 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exp = ((h >> 10) & 0x1f) as i32;
    let frac = (h & 0x3ff) as f64;
    sign * match exp {
        0 => frac * 2f64.powi(-24),
        31 if frac == 0.0 => f64::INFINITY,
        31 => f64::NAN,
        e => (1.0 + frac / 1024.0) * 2f64.powi(e - 15),
    }
}

/// A numpy scalar (`__npgeneric__`) as its plain value; any other value as itself.
pub fn scalar(value: &Value) -> &Value {
    if let Value::Map(map) = value
        && bin_key(map, b"__npgeneric__").is_some()
        && let Some(v) = bin_key(map, b"data")
    {
        return v;
    }
    value
}

/// Decodes one frame: exactly one msgpack value.
pub fn decode(frame: &[u8]) -> Result<Value, WireError> {
    let mut rest = frame;
    let value = rmpv::decode::read_value_with_max_depth(&mut rest, MAX_DEPTH)
        .map_err(|e| WireError::Msgpack(e.to_string()))?;
    if !rest.is_empty() {
        return Err(WireError::Trailing {
            trailing: rest.len(),
        });
    }
    Ok(value)
}

pub fn encode(value: &Value) -> Vec<u8> {
    let mut out = Vec::new();
    rmpv::encode::write_value(&mut out, value).expect("writing to memory");
    out
}

/// A request's top-level map: text keys only, as Python's dicts of the
/// client send them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Message {
    pub entries: Vec<(String, Value)>,
}

impl Message {
    pub fn from_value(value: Value) -> Result<Message, WireError> {
        let Value::Map(map) = value else {
            return Err(WireError::Frame(format!(
                "the frame is {}, not a map of named fields",
                kind(&value)
            )));
        };
        let entries = map
            .into_iter()
            .map(|(k, v)| match k {
                Value::String(s) => s
                    .into_str()
                    .map(|s| (s, v))
                    .ok_or_else(|| WireError::Frame("a key is not UTF-8".into())),
                Value::Binary(b) => String::from_utf8(b)
                    .map(|s| (s, v))
                    .map_err(|_| WireError::Frame("a key is not UTF-8".into())),
                other => Err(WireError::Frame(format!(
                    "key {other} is not a string (the top level is a map of named fields)"
                ))),
            })
            .collect::<Result<_, _>>()?;
        Ok(Message { entries })
    }

    pub fn decode(frame: &[u8]) -> Result<Message, WireError> {
        Message::from_value(decode(frame)?)
    }

    pub fn get(&self, key: &str) -> Option<&Value> {
        self.entries.iter().find(|(k, _)| k == key).map(|(_, v)| v)
    }

    /// Sets `key`, replacing an earlier value in place.
    pub fn set(&mut self, key: &str, value: Value) {
        match self.entries.iter_mut().find(|(k, _)| k == key) {
            Some(slot) => slot.1 = value,
            None => self.entries.push((key.to_string(), value)),
        }
    }

    pub fn remove(&mut self, key: &str) -> Option<Value> {
        let i = self.entries.iter().position(|(k, _)| k == key)?;
        Some(self.entries.remove(i).1)
    }

    pub fn to_value(&self) -> Value {
        Value::Map(
            self.entries
                .iter()
                .map(|(k, v)| (Value::from(k.as_str()), v.clone()))
                .collect(),
        )
    }

    pub fn encode(&self) -> Vec<u8> {
        encode(&self.to_value())
    }
}

/// What a value is, for error messages.
pub fn kind(value: &Value) -> String {
    if let Some(a) = NdArray::from_value(value) {
        return match a {
            Ok(a) => format!("a {} array of shape {:?}", a.dtype.numpy(), a.shape),
            Err(_) => "a malformed array".into(),
        };
    }
    match value {
        Value::Nil => "nil".into(),
        Value::Boolean(_) => "a boolean".into(),
        Value::Integer(_) => "an integer".into(),
        Value::F32(_) | Value::F64(_) => "a float".into(),
        Value::String(_) => "text".into(),
        Value::Binary(_) => "bytes".into(),
        Value::Array(_) => "a list".into(),
        Value::Map(_) => "a map".into(),
        Value::Ext(..) => "an extension value".into(),
    }
}

/// A map of text keys, for replies.
pub fn map(entries: Vec<(&str, Value)>) -> Value {
    Value::Map(
        entries
            .into_iter()
            .map(|(k, v)| (Value::from(k), v))
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::keys::Field;

    impl Message {
        fn array(&self, key: &str) -> Result<NdArray, WireError> {
            Field::key(key).array(self)
        }
        fn text(&self, key: &str) -> Result<String, WireError> {
            Field::key(key).text(self)
        }
    }

    #[test]
    fn an_array_is_written_byte_for_byte_as_openpi_client_writes_it() {
        // msgpack_numpy.packb({"actions": np.zeros((2, 1), np.float32)})
        let want: Vec<u8> = [
            &[0x81, 0xa7][..],
            b"actions",
            &[0x84, 0xc4, 0x0b],
            b"__ndarray__",
            &[0xc3, 0xc4, 0x04],
            b"data",
            &[0xc4, 0x08],
            &[0; 8],
            &[0xc4, 0x05],
            b"dtype",
            &[0xa3],
            b"<f4",
            &[0xc4, 0x05],
            b"shape",
            &[0x92, 0x02, 0x01],
        ]
        .concat();
        let mut m = Message::default();
        m.set(
            "actions",
            NdArray::from_f32(vec![2, 1], &[0.0, 0.0]).to_value(),
        );
        assert_eq!(m.encode(), want);
        let back = Message::decode(&want).unwrap();
        assert_eq!(
            back.array("actions").unwrap(),
            NdArray::from_f32(vec![2, 1], &[0.0, 0.0])
        );
    }

    #[test]
    fn every_dtype_survives_a_round_trip() {
        let arrays = [
            NdArray::from_u8(vec![2, 2, 3], (0..12).collect()),
            NdArray::from_f32(vec![3], &[1.5, -2.25, 1e-3]),
            NdArray::from_f64(vec![1, 2], &[0.1, -7.0]),
            NdArray::from_bool(vec![4], &[true, false, false, true]),
            NdArray::from_i64(vec![2], &[-1, 1 << 40]),
            NdArray::from_f32(vec![0, 7], &[]),
        ];
        for a in arrays {
            let mut m = Message::default();
            m.set("x", a.to_value());
            m.set("prompt", Value::from("stack the blocks"));
            let back = Message::decode(&m.encode()).unwrap();
            assert_eq!(back.array("x").unwrap(), a);
            assert_eq!(back.text("prompt").unwrap(), "stack the blocks");
        }
        let f = NdArray::from_f64(vec![2], &[0.5, -3.0]);
        assert_eq!(f.to_f32(), vec![0.5, -3.0]);
        assert_eq!(
            NdArray::from_bool(vec![2], &[true, false]).to_f64(),
            vec![1.0, 0.0]
        );
    }

    #[test]
    fn big_endian_and_half_precision_arrays_read_as_their_values() {
        let value = |dtype: &str, data: Vec<u8>, n: u64| {
            Value::Map(vec![
                (bin("__ndarray__"), Value::Boolean(true)),
                (bin("data"), Value::Binary(data)),
                (bin("dtype"), Value::from(dtype)),
                (bin("shape"), Value::Array(vec![Value::from(n)])),
            ])
        };
        let be = value(">f4", 1.5f32.to_be_bytes().to_vec(), 1);
        assert_eq!(NdArray::from_value(&be).unwrap().unwrap().to_f32(), [1.5]);
        // 0x3c00 = 1.0, 0xc000 = -2.0 in IEEE half precision
        let half = value("<f2", vec![0x00, 0x3c, 0x00, 0xc0], 2);
        assert_eq!(
            NdArray::from_value(&half).unwrap().unwrap().to_f64(),
            [1.0, -2.0]
        );
    }

    #[test]
    fn numpy_scalars_read_as_their_values() {
        let s = Value::Map(vec![
            (bin("__npgeneric__"), Value::Boolean(true)),
            (bin("data"), Value::from("pick the red block")),
            (bin("dtype"), Value::from("<U18")),
        ]);
        let mut m = Message::default();
        m.set("prompt", s);
        assert_eq!(m.text("prompt").unwrap(), "pick the red block");
    }

    #[test]
    fn a_map_keyed_by_the_text_ndarray_is_not_an_array() {
        let fake = Value::Map(vec![
            (Value::from("__ndarray__"), Value::Boolean(true)),
            (Value::from("data"), Value::Binary(vec![0; 4])),
            (Value::from("dtype"), Value::from("<f4")),
            (Value::from("shape"), Value::Array(vec![Value::from(1)])),
        ]);
        assert!(NdArray::from_value(&fake).is_none());
        let mut m = Message::default();
        m.set("observation/state", fake);
        let e = m.array("observation/state").unwrap_err().to_string();
        assert!(
            e.contains("observation/state") && e.contains("a map where a numpy array"),
            "{e}"
        );
    }

    #[test]
    fn bad_frames_say_what_is_wrong() {
        // a list of two with one element: the frame ends early
        assert!(matches!(
            Message::decode(&[0x92, 0x01]),
            Err(WireError::Msgpack(_))
        ));
        let mut two = encode(&Value::from(1));
        two.extend(encode(&Value::from(2)));
        assert_eq!(
            Message::decode(&two),
            Err(WireError::Trailing { trailing: 1 })
        );
        let e = Message::decode(&encode(&Value::from(3))).unwrap_err();
        assert!(e.to_string().contains("an integer, not a map"), "{e}");
        // nesting beyond the limit is refused, not recursed into
        let deep = [vec![0x91; 1000], vec![0xc0]].concat();
        assert!(matches!(decode(&deep), Err(WireError::Msgpack(_))));
        // the bytes must fill the shape
        let short = Value::Map(vec![
            (bin("__ndarray__"), Value::Boolean(true)),
            (bin("data"), Value::Binary(vec![0; 7])),
            (bin("dtype"), Value::from("<f4")),
            (bin("shape"), Value::Array(vec![Value::from(2)])),
        ]);
        let mut m = Message::default();
        m.set("actions", short);
        let e = m.array("actions").unwrap_err().to_string();
        assert!(
            e.contains("`actions`: 7 bytes of data for shape [2]"),
            "{e}"
        );
        let mut m = Message::default();
        m.set(
            "actions",
            NdArray::new(Dtype::F32, vec![1], vec![0; 4]).to_value(),
        );
        let Value::Map(ref mut entries) = m.entries[0].1 else {
            unreachable!()
        };
        entries[2].1 = Value::from("<c8");
        let e = m.array("actions").unwrap_err().to_string();
        assert!(e.contains("dtype `<c8`"), "{e}");
        assert!(
            m.text("prompt")
                .unwrap_err()
                .to_string()
                .contains("`prompt`: missing")
        );
    }
}
