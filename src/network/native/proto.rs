//! Just enough protobuf to read an ONNX model's initializers and metadata (no dependency).
//!
//! ONNX `ModelProto`: field 7 `graph`, field 14 `metadata_props`. `GraphProto`: field 5
//! `initializer` (`TensorProto`). `TensorProto`: 1 `dims`, 2 `data_type`, 4 `float_data`,
//! 8 `name`, 9 `raw_data`. `StringStringEntryProto`: 1 `key`, 2 `value`.

use std::collections::HashMap;

/// A float32 initializer.
#[derive(Clone, Debug)]
pub struct Tensor {
    pub dims: Vec<usize>,
    pub data: Vec<f32>,
}

/// What the native engine reads from a model file.
#[derive(Debug, Default)]
pub struct ModelData {
    pub tensors: HashMap<String, Tensor>,
    pub metadata: HashMap<String, String>,
}

struct Reader<'a> {
    buf: &'a [u8],
    at: usize,
}

enum Value<'a> {
    Varint(u64),
    Bytes(&'a [u8]),
    Fixed32(u32),
    Fixed64,
}

impl<'a> Reader<'a> {
    fn new(buf: &'a [u8]) -> Self {
        Reader { buf, at: 0 }
    }

    fn varint(&mut self) -> Result<u64, String> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = *self.buf.get(self.at).ok_or("truncated varint")?;
            self.at += 1;
            v |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err("varint too long".into())
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self.at.checked_add(n).ok_or("length overflow")?;
        let s = self.buf.get(self.at..end).ok_or("truncated field")?;
        self.at = end;
        Ok(s)
    }

    fn next(&mut self) -> Result<Option<(u64, Value<'a>)>, String> {
        if self.at >= self.buf.len() {
            return Ok(None);
        }
        let key = self.varint()?;
        let v = match key & 7 {
            0 => Value::Varint(self.varint()?),
            1 => {
                self.take(8)?;
                Value::Fixed64
            }
            2 => {
                let n = self.varint()? as usize;
                Value::Bytes(self.take(n)?)
            }
            5 => {
                let b = self.take(4)?;
                Value::Fixed32(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            }
            w => return Err(format!("unsupported wire type {w}")),
        };
        Ok(Some((key >> 3, v)))
    }
}

/// Parses the float32 initializers (other types are skipped) and the metadata of an ONNX model.
pub fn parse_model(bytes: &[u8]) -> Result<ModelData, String> {
    let mut out = ModelData::default();
    let mut r = Reader::new(bytes);
    while let Some((field, v)) = r.next()? {
        match (field, v) {
            (7, Value::Bytes(g)) => parse_graph(g, &mut out)?,
            (14, Value::Bytes(e)) => {
                let (mut k, mut val) = (String::new(), String::new());
                let mut er = Reader::new(e);
                while let Some((f, v)) = er.next()? {
                    if let Value::Bytes(s) = v {
                        let s = String::from_utf8_lossy(s).into_owned();
                        match f {
                            1 => k = s,
                            2 => val = s,
                            _ => {}
                        }
                    }
                }
                out.metadata.insert(k, val);
            }
            _ => {}
        }
    }
    Ok(out)
}

fn parse_graph(g: &[u8], out: &mut ModelData) -> Result<(), String> {
    let mut r = Reader::new(g);
    while let Some((field, v)) = r.next()? {
        if let (5, Value::Bytes(t)) = (field, v) {
            if let Some((name, tensor)) = parse_tensor(t)? {
                out.tensors.insert(name, tensor);
            }
        }
    }
    Ok(())
}

fn parse_tensor(t: &[u8]) -> Result<Option<(String, Tensor)>, String> {
    let mut r = Reader::new(t);
    let (mut dims, mut ty, mut name) = (Vec::new(), 0u64, String::new());
    let (mut raw, mut floats): (Option<&[u8]>, Vec<f32>) = (None, Vec::new());
    while let Some((field, v)) = r.next()? {
        match (field, v) {
            (1, Value::Varint(d)) => dims.push(d as usize),
            (1, Value::Bytes(p)) => {
                let mut pr = Reader::new(p);
                while pr.at < p.len() {
                    dims.push(pr.varint()? as usize);
                }
            }
            (2, Value::Varint(d)) => ty = d,
            (4, Value::Fixed32(f)) => floats.push(f32::from_bits(f)),
            (4, Value::Bytes(p)) => floats.extend(
                p.chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])),
            ),
            (8, Value::Bytes(s)) => name = String::from_utf8_lossy(s).into_owned(),
            (9, Value::Bytes(b)) => raw = Some(b),
            (13, _) => return Err(format!("initializer `{name}` uses external data")),
            _ => {}
        }
    }
    if ty != 1 {
        return Ok(None);
    }
    let data = match raw {
        Some(b) => b
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        None => floats,
    };
    let count: usize = dims.iter().product();
    if data.len() != count {
        return Err(format!(
            "initializer `{name}` has {} values for shape {dims:?}",
            data.len()
        ));
    }
    Ok(Some((name, Tensor { dims, data })))
}
