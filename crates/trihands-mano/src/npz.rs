//! A small reader for NumPy `.npy` arrays and `.npz` archives (stored or deflated), data only.
//!
//! Numeric dtypes (`f4`, `f8`, signed/unsigned 1–8 byte integers, `b1`) of either byte order are
//! read into `f64` (every integer a MANO file holds is exactly representable); unicode (`U`) and byte (`S`)
//! strings are read as text. Object arrays (`O`, which would need pickle) are refused.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::Path;

use crate::error::{ManoError, Result};

/// The values of an n-dimensional array, in C (row-major) order.
#[derive(Debug, Clone, PartialEq)]
pub enum NdData {
    /// Any numeric dtype, widened to `f64`.
    Numeric(Vec<f64>),
    /// Unicode or byte strings.
    Text(Vec<String>),
}

/// An n-dimensional array read from a model file.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    /// The shape (empty for a scalar).
    pub shape: Vec<usize>,
    /// The values, row-major.
    pub data: NdData,
}

impl NdArray {
    /// The number of elements the shape implies.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// Whether the array has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Reads every entry of a `.npz` archive (`name.npy` → array, keyed by `name`).
pub fn read_npz(path: &Path) -> Result<BTreeMap<String, NdArray>> {
    let file = std::fs::File::open(path).map_err(|source| ManoError::Io { path: path.to_path_buf(), source })?;
    let npz_err = |reason: String| ManoError::Npz { path: path.to_path_buf(), reason };
    let mut archive = zip::ZipArchive::new(file).map_err(|e| npz_err(e.to_string()))?;
    let mut out = BTreeMap::new();
    for i in 0..archive.len() {
        let mut entry = archive.by_index(i).map_err(|e| npz_err(e.to_string()))?;
        let name = entry.name().to_string();
        let mut bytes = Vec::with_capacity(usize::try_from(entry.size()).unwrap_or(0).min(1 << 28));
        entry.read_to_end(&mut bytes).map_err(|e| npz_err(format!("entry `{name}`: {e}")))?;
        let array = parse_npy(&bytes).map_err(|reason| ManoError::Npy {
            path: path.to_path_buf(),
            entry: name.clone(),
            reason,
        })?;
        let key = name.strip_suffix(".npy").unwrap_or(&name).to_string();
        out.insert(key, array);
    }
    Ok(out)
}

/// A parsed numpy dtype descriptor such as `<f8`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Dtype {
    pub(crate) kind: char,
    pub(crate) size: usize,
    pub(crate) big_endian: bool,
}

/// Parses a dtype string (`<f8`, `|u1`, `>i4`, `<U7`, `|S5`, `?`).
pub(crate) fn parse_dtype(descr: &str) -> std::result::Result<Dtype, String> {
    let mut chars = descr.chars().peekable();
    let mut big_endian = cfg!(target_endian = "big");
    if let Some(&c) = chars.peek() {
        match c {
            '<' => {
                big_endian = false;
                chars.next();
            }
            '>' | '!' => {
                big_endian = true;
                chars.next();
            }
            '|' | '=' => {
                chars.next();
            }
            _ => {}
        }
    }
    let kind = chars.next().ok_or_else(|| format!("empty dtype `{descr}`"))?;
    let rest: String = chars.collect();
    if kind == '?' && rest.is_empty() {
        return Ok(Dtype { kind: 'b', size: 1, big_endian });
    }
    let size: usize =
        if rest.is_empty() { 0 } else { rest.parse().map_err(|_| format!("unsupported dtype `{descr}`"))? };
    match kind {
        'f' | 'i' | 'u' | 'b' | 'U' | 'S' | 'a' => Ok(Dtype { kind, size, big_endian }),
        'O' => Err("object arrays need pickle; save the array with a numeric dtype".to_string()),
        _ => Err(format!("unsupported dtype `{descr}`")),
    }
}

/// Decodes raw array bytes of a given dtype into [`NdData`].
pub(crate) fn decode_raw(dtype: Dtype, count: usize, raw: &[u8]) -> std::result::Result<NdData, String> {
    let item = match dtype.kind {
        'U' => dtype.size * 4,
        _ => dtype.size,
    };
    let needed = item.checked_mul(count).ok_or("array too large")?;
    if raw.len() < needed {
        return Err(format!("data is truncated: {} bytes for {count} items of {item} bytes", raw.len()));
    }
    if dtype.kind == 'U' || dtype.kind == 'S' || dtype.kind == 'a' {
        let mut texts = Vec::with_capacity(count);
        for chunk in raw[..needed].chunks(item.max(1)).take(count) {
            let s: String = if dtype.kind == 'U' {
                chunk
                    .chunks_exact(4)
                    .map(|c| {
                        let b = [c[0], c[1], c[2], c[3]];
                        if dtype.big_endian { u32::from_be_bytes(b) } else { u32::from_le_bytes(b) }
                    })
                    .take_while(|&u| u != 0)
                    .map(|u| char::from_u32(u).unwrap_or(char::REPLACEMENT_CHARACTER))
                    .collect()
            } else {
                chunk.iter().take_while(|&&b| b != 0).map(|&b| char::from(b)).collect()
            };
            texts.push(s);
        }
        if item == 0 {
            texts = vec![String::new(); count];
        }
        return Ok(NdData::Text(texts));
    }
    let mut values = Vec::with_capacity(count);
    for chunk in raw[..needed].chunks_exact(item.max(1)).take(count) {
        let mut b = [0u8; 8];
        let n = chunk.len();
        if n > 8 {
            return Err(format!("unsupported item size {n}"));
        }
        // Normalise to little-endian bytes in b[..n].
        if dtype.big_endian {
            for (k, &byte) in chunk.iter().rev().enumerate() {
                b[k] = byte;
            }
        } else {
            b[..n].copy_from_slice(chunk);
        }
        let v = match (dtype.kind, n) {
            ('f', 4) => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            ('f', 8) => f64::from_le_bytes(b),
            ('i', 1) => f64::from(b[0] as i8),
            ('i', 2) => f64::from(i16::from_le_bytes([b[0], b[1]])),
            ('i', 4) => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            ('i', 8) => i64::from_le_bytes(b) as f64,
            ('u', 1) | ('b', 1) => f64::from(b[0]),
            ('u', 2) => f64::from(u16::from_le_bytes([b[0], b[1]])),
            ('u', 4) => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            ('u', 8) => u64::from_le_bytes(b) as f64,
            (k, n) => return Err(format!("unsupported dtype kind `{k}` of {n} bytes")),
        };
        values.push(v);
    }
    if item == 0 && count > 0 {
        return Err("zero-sized numeric dtype".to_string());
    }
    Ok(NdData::Numeric(values))
}

/// Re-orders Fortran-ordered data to C order.
pub(crate) fn fortran_to_c<T: Clone>(shape: &[usize], data: &[T]) -> Vec<T> {
    let n = data.len();
    if shape.len() < 2 || n == 0 {
        return data.to_vec();
    }
    let mut out = Vec::with_capacity(n);
    let mut idx = vec![0usize; shape.len()];
    for _ in 0..n {
        // Fortran offset of the C-order multi-index `idx`.
        let mut off = 0usize;
        let mut stride = 1usize;
        for (d, &i) in idx.iter().enumerate() {
            off += i * stride;
            stride *= shape[d];
        }
        out.push(data[off].clone());
        for d in (0..shape.len()).rev() {
            idx[d] += 1;
            if idx[d] < shape[d] {
                break;
            }
            idx[d] = 0;
        }
    }
    out
}

/// Parses one `.npy` file image.
pub fn parse_npy(bytes: &[u8]) -> std::result::Result<NdArray, String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("missing the \\x93NUMPY magic".to_string());
    }
    let major = bytes[6];
    let (header_len, start) = match major {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10usize),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err("truncated header".to_string());
            }
            (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
        }
        v => return Err(format!("unsupported .npy version {v}")),
    };
    let header_end = start.checked_add(header_len).ok_or("bad header length")?;
    let header = bytes.get(start..header_end).ok_or("truncated header")?;
    let header = String::from_utf8_lossy(header);
    let descr = header_field(&header, "descr").ok_or("header has no `descr`")?;
    let descr = descr.trim().trim_matches(|c| c == '\'' || c == '"').to_string();
    let fortran = header_field(&header, "fortran_order").ok_or("header has no `fortran_order`")?;
    let fortran = match fortran.trim() {
        "True" => true,
        "False" => false,
        other => return Err(format!("bad fortran_order `{other}`")),
    };
    let shape_text = header_field(&header, "shape").ok_or("header has no `shape`")?;
    let shape = parse_shape_tuple(&shape_text)?;
    let dtype = parse_dtype(&descr)?;
    let count: usize = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d)).ok_or("shape overflows")?;
    let data = decode_raw(dtype, count, &bytes[header_end..])?;
    let data = if fortran {
        match data {
            NdData::Numeric(v) => NdData::Numeric(fortran_to_c(&shape, &v)),
            NdData::Text(v) => NdData::Text(fortran_to_c(&shape, &v)),
        }
    } else {
        data
    };
    Ok(NdArray { shape, data })
}

/// Extracts the raw text of one field of the header dict literal.
fn header_field(header: &str, key: &str) -> Option<String> {
    let pat_a = format!("'{key}':");
    let pat_b = format!("\"{key}\":");
    let pos = header.find(&pat_a).map(|p| p + pat_a.len()).or_else(|| header.find(&pat_b).map(|p| p + pat_b.len()))?;
    let rest = header[pos..].trim_start();
    if rest.starts_with('(') {
        let end = rest.find(')')?;
        return Some(rest[..=end].to_string());
    }
    let end = rest.find([',', '}']).unwrap_or(rest.len());
    Some(rest[..end].to_string())
}

/// Parses `(778, 3)`, `(45,)` or `()`.
fn parse_shape_tuple(text: &str) -> std::result::Result<Vec<usize>, String> {
    let inner = text.trim().strip_prefix('(').and_then(|t| t.strip_suffix(')')).ok_or("bad shape")?;
    inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.trim_end_matches('L').parse::<usize>().map_err(|_| format!("bad shape `{text}`")))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(descr: &str, fortran: bool, shape: &str, data: &[u8]) -> Vec<u8> {
        let mut header = format!("{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}", {
            if fortran { "True" } else { "False" }
        });
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(data);
        out
    }

    #[test]
    fn reads_c_and_fortran_order_and_big_endian() {
        let vals: Vec<u8> = [1.0f64, 2.0, 3.0, 4.0, 5.0, 6.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let c = parse_npy(&npy("<f8", false, "(2, 3)", &vals)).unwrap();
        assert_eq!(c.shape, vec![2, 3]);
        assert_eq!(c.data, NdData::Numeric(vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]));
        let f = parse_npy(&npy("<f8", true, "(2, 3)", &vals)).unwrap();
        assert_eq!(f.data, NdData::Numeric(vec![1.0, 3.0, 5.0, 2.0, 4.0, 6.0]));
        let be: Vec<u8> = [7i32, -8].iter().flat_map(|v| v.to_be_bytes()).collect();
        let b = parse_npy(&npy(">i4", false, "(2,)", &be)).unwrap();
        assert_eq!(b.data, NdData::Numeric(vec![7.0, -8.0]));
        let u: Vec<u8> = "lbs".chars().flat_map(|c| (c as u32).to_le_bytes()).collect();
        let s = parse_npy(&npy("<U3", false, "()", &u)).unwrap();
        assert_eq!(s.data, NdData::Text(vec!["lbs".to_string()]));
    }

    #[test]
    fn rejects_truncated_and_object_arrays() {
        let vals: Vec<u8> = [1.0f64, 2.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        assert!(parse_npy(&npy("<f8", false, "(3,)", &vals)).unwrap_err().contains("truncated"));
        assert!(parse_npy(&npy("|O", false, "(1,)", &vals)).is_err());
        assert!(parse_npy(b"\x93NUMPY").is_err());
        assert!(parse_npy(b"not an npy file at all").is_err());
    }
}
