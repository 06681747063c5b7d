//! Host copies of named tensors and the one-file safetensors writer behind `--dump`
//! (`Detector::dump_intermediates`).
//!
//! The format (huggingface safetensors): an 8-byte little-endian header length, a JSON header
//! `{name: {"dtype", "shape", "data_offsets": [begin, end]}}` padded with spaces to a multiple of 8
//! bytes, then the little-endian data, tensors back to back in the header's (sorted) name order.

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{shape_err, Result};

/// A tensor's values on the host: float32 or int32 (coordinates, labels, masks, keys).
#[derive(Clone, Debug, PartialEq)]
pub enum HostData {
    F32(Vec<f32>),
    I32(Vec<i32>),
}

/// A named host tensor, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct HostTensor {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: HostData,
}

impl HostTensor {
    pub fn f32(name: impl Into<String>, shape: Vec<usize>, values: Vec<f32>) -> HostTensor {
        HostTensor { name: name.into(), shape, data: HostData::F32(values) }
    }
    pub fn i32(name: impl Into<String>, shape: Vec<usize>, values: Vec<i32>) -> HostTensor {
        HostTensor { name: name.into(), shape, data: HostData::I32(values) }
    }
    pub fn len(&self) -> usize {
        match &self.data {
            HostData::F32(v) => v.len(),
            HostData::I32(v) => v.len(),
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The values as f32 (integers below 2^24 exactly).
    pub fn to_f32(&self) -> Vec<f32> {
        match &self.data {
            HostData::F32(v) => v.clone(),
            HostData::I32(v) => v.iter().map(|&x| x as f32).collect(),
        }
    }

    /// The rows (first axis) in `order` (a permutation of the rows).
    pub fn permute_rows(&self, order: &[usize]) -> Result<HostTensor> {
        let rows = self.shape.first().copied().unwrap_or(0);
        if order.len() != rows || order.iter().any(|&i| i >= rows) {
            return shape_err("dump", format!("{}: an order of {} rows for {rows}", self.name, order.len()));
        }
        let width = self.len().checked_div(rows).unwrap_or(0);
        fn pick<T: Copy>(v: &[T], order: &[usize], width: usize) -> Vec<T> {
            order.iter().flat_map(|&i| v[i * width..(i + 1) * width].iter().copied()).collect()
        }
        let data = match &self.data {
            HostData::F32(v) => HostData::F32(pick(v, order, width)),
            HostData::I32(v) => HostData::I32(pick(v, order, width)),
        };
        Ok(HostTensor { name: self.name.clone(), shape: self.shape.clone(), data })
    }
}

/// The row order sorting `coords [N, 4]` lexicographically by `(b, z, y, x)` (stable).
pub fn coords_order(coords: &HostTensor) -> Result<Vec<usize>> {
    let HostData::I32(c) = &coords.data else {
        return shape_err("dump", format!("{} must be int32 coordinates", coords.name));
    };
    if coords.shape.len() != 2 || coords.shape[1] != 4 {
        return shape_err("dump", format!("{} must be [N, 4], got {:?}", coords.name, coords.shape));
    }
    let mut order: Vec<usize> = (0..coords.shape[0]).collect();
    order.sort_by_key(|&i| [c[4 * i], c[4 * i + 1], c[4 * i + 2], c[4 * i + 3]]);
    Ok(order)
}

/// Writes `tensors` (distinct names) to one safetensors file at `path`; an error names the file.
/// The file is written whole or not at all ([`crate::files::write_atomic`]).
pub fn write_safetensors(path: &Path, tensors: &[HostTensor]) -> Result<()> {
    let mut by_name = BTreeMap::new();
    for t in tensors {
        if t.shape.iter().product::<usize>() != t.len() {
            return shape_err("dump", format!("{}: shape {:?} holds {} values", t.name, t.shape, t.len()));
        }
        if by_name.insert(t.name.as_str(), t).is_some() {
            return shape_err("dump", format!("tensor name {} given twice", t.name));
        }
    }
    let mut header = serde_json::Map::new();
    let mut data = Vec::new();
    for (name, t) in &by_name {
        let begin = data.len();
        let dtype = match &t.data {
            HostData::F32(v) => {
                data.extend(v.iter().flat_map(|x| x.to_le_bytes()));
                "F32"
            }
            HostData::I32(v) => {
                data.extend(v.iter().flat_map(|x| x.to_le_bytes()));
                "I32"
            }
        };
        header.insert(
            name.to_string(),
            serde_json::json!({"dtype": dtype, "shape": t.shape, "data_offsets": [begin, data.len()]}),
        );
    }
    let mut json = serde_json::Value::Object(header).to_string().into_bytes();
    json.resize(json.len().next_multiple_of(8), b' ');
    crate::files::write_atomic(path, |f| {
        f.write_all(&(json.len() as u64).to_le_bytes())?;
        f.write_all(&json)?;
        f.write_all(&data)
    })?;
    Ok(())
}
