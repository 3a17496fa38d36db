//! Safetensors files the tests write: any names, dtypes and shapes, with
//! zero data or, for a full-size layout, the header alone.

use std::path::Path;

/// Writes `tensors` (name, dtype, shape); returns the bytes their data
/// takes, which follow the header only `with_data`.
pub fn write_safetensors(
    path: &Path,
    tensors: &[(String, &str, Vec<usize>)],
    with_data: bool,
) -> usize {
    let mut header = serde_json::Map::new();
    let mut offset = 0usize;
    for (name, dtype, shape) in tensors {
        let size = match *dtype {
            "F64" | "I64" => 8,
            "F32" | "I32" => 4,
            "BF16" | "F16" => 2,
            _ => 1,
        };
        let n = shape.iter().product::<usize>() * size;
        header.insert(
            name.clone(),
            serde_json::json!({"dtype": dtype, "shape": shape, "data_offsets": [offset, offset + n]}),
        );
        offset += n;
    }
    let mut json = serde_json::to_vec(&header).unwrap();
    json.resize(json.len().div_ceil(8) * 8, b' ');
    let mut bytes = (json.len() as u64).to_le_bytes().to_vec();
    bytes.extend(json);
    if with_data {
        bytes.resize(bytes.len() + offset, 0);
    }
    std::fs::write(path, bytes).unwrap();
    offset
}
