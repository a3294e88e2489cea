//! The subset of MATLAB 5 MAT-files that dataset labels use: little-endian files, zlib-compressed
//! elements (miCOMPRESSED), numeric arrays of any stored type (returned as f64, the class MATLAB
//! reports), char arrays, cell arrays and struct arrays. Written here because no maintained
//! crate reads compressed cells of structs.
//!
//! Every length read from the file is checked against the bytes that remain before anything is
//! allocated for it, and nesting depth is bounded, so a corrupt file is an error, not a crash.

use std::io::Read;

use thiserror::Error;

/// A decoded MATLAB value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// Numeric array, column-major, converted to f64 from the stored type.
    Numeric { dims: Vec<usize>, data: Vec<f64> },
    /// Char array as text.
    Char(String),
    /// Cell array, column-major.
    Cell { dims: Vec<usize>, items: Vec<Value> },
    /// Struct array: per element (column-major), one value per field.
    Struct {
        dims: Vec<usize>,
        fields: Vec<String>,
        items: Vec<Vec<Value>>,
    },
    /// An empty element (`[]`).
    Empty,
}

impl Value {
    /// Field `name` of struct element `i`.
    pub fn field(&self, i: usize, name: &str) -> Option<&Value> {
        match self {
            Value::Struct { fields, items, .. } => {
                let k = fields.iter().position(|f| f == name)?;
                items.get(i)?.get(k)
            }
            _ => None,
        }
    }

    /// The single number of a 1x1 numeric array.
    pub fn scalar(&self) -> Option<f64> {
        match self {
            Value::Numeric { data, .. } if data.len() == 1 => Some(data[0]),
            _ => None,
        }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        match self {
            Value::Numeric { data, .. } => data.len(),
            Value::Char(s) => s.chars().count(),
            Value::Cell { items, .. } => items.len(),
            Value::Struct { items, .. } => items.len(),
            Value::Empty => 0,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// What is wrong with MAT-file bytes.
#[derive(Debug, Error, PartialEq)]
pub enum MatError {
    /// Shorter than the 128-byte header, or not a level-5 MAT-file.
    #[error("not a MATLAB 5 MAT-file: {0}")]
    NotMat5(&'static str),
    /// Big-endian files are not supported.
    #[error("big-endian MAT-files are not supported")]
    BigEndian,
    /// An element runs past the end of its container.
    #[error("element at byte {at} declares {size} bytes but {left} remain")]
    Truncated { at: usize, size: usize, left: usize },
    /// A compressed element does not inflate.
    #[error("compressed element at byte {at}: {reason}")]
    Inflate { at: usize, reason: String },
    /// An element's structure is not what MATLAB writes.
    #[error("element at byte {at}: {reason}")]
    Malformed { at: usize, reason: String },
    /// Decoding would pass [`MAX_DECODED`] bytes (inflated data and f64 values together).
    #[error("element at byte {at} decodes past the {} MiB a MAT-file may decode to", MAX_DECODED >> 20)]
    TooLarge { at: usize },
}

const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;
const MI_UTF8: u32 = 16;

const MX_CELL: u8 = 1;
const MX_STRUCT: u8 = 2;
const MX_CHAR: u8 = 4;

const MAX_DEPTH: usize = 16;
/// What one file may decode to, inflated bytes and f64 values together: a 1 MB file of
/// compressed int8 zeros inflates to 1 GB and converts to 8 GB of f64 otherwise. Dataset
/// label files decode to a few MB.
pub const MAX_DECODED: usize = 256 << 20;
/// Deflate expands a stream at most 1032 bytes per input byte.
const MAX_DEFLATE_RATIO: u64 = 1032;

/// Reads every top-level variable: (name, value).
pub fn parse(bytes: &[u8]) -> Result<Vec<(String, Value)>, MatError> {
    if bytes.len() < 128 {
        return Err(MatError::NotMat5("shorter than the 128-byte header"));
    }
    if !bytes.starts_with(b"MATLAB 5.0 MAT-file") {
        return Err(MatError::NotMat5(
            "header text does not start with `MATLAB 5.0 MAT-file`",
        ));
    }
    match &bytes[126..128] {
        b"IM" => {}
        b"MI" => return Err(MatError::BigEndian),
        _ => return Err(MatError::NotMat5("bad endian indicator")),
    }
    let mut out = Vec::new();
    let mut pos = 128;
    let mut budget = MAX_DECODED;
    while pos + 8 <= bytes.len() {
        let (ty, data, next) = element(bytes, pos)?;
        match ty {
            MI_COMPRESSED => {
                let inflate_err = |e: std::io::Error| MatError::Inflate {
                    at: pos,
                    reason: e.to_string(),
                };
                // The inner element's tag first, then no more than it declares.
                let mut z = flate2::read::ZlibDecoder::new(data);
                let mut inflated = vec![0u8; 8];
                z.read_exact(&mut inflated).map_err(inflate_err)?;
                let declared = u32::from_le_bytes(inflated[4..8].try_into().unwrap()) as u64;
                let cap = (budget as u64).min(data.len() as u64 * MAX_DEFLATE_RATIO + 64);
                if declared > cap {
                    return Err(MatError::TooLarge { at: pos });
                }
                z.take(declared)
                    .read_to_end(&mut inflated)
                    .map_err(inflate_err)?;
                budget -= inflated.len() - 8;
                let (ty, inner, _) = element(&inflated, 0)?;
                if ty == MI_MATRIX {
                    out.push(matrix(inner, 0, 0, &mut budget)?);
                }
            }
            MI_MATRIX => out.push(matrix(data, pos + 8, 0, &mut budget)?),
            _ => {}
        }
        pos = next;
    }
    Ok(out)
}

/// Tag at `pos`: (type, data, offset of the next element). Handles the small-element form
/// (size in the tag's upper half, data in its second word) and 8-byte padding.
fn element(buf: &[u8], pos: usize) -> Result<(u32, &[u8], usize), MatError> {
    let left = buf.len().saturating_sub(pos);
    if left < 8 {
        return Err(MatError::Truncated {
            at: pos,
            size: 8,
            left,
        });
    }
    let w0 = u32::from_le_bytes(buf[pos..pos + 4].try_into().unwrap());
    let w1 = u32::from_le_bytes(buf[pos + 4..pos + 8].try_into().unwrap());
    if w0 >> 16 != 0 {
        let (ty, size) = (w0 & 0xffff, (w0 >> 16) as usize);
        if size > 4 {
            return Err(MatError::Malformed {
                at: pos,
                reason: format!("small element of {size} bytes"),
            });
        }
        return Ok((ty, &buf[pos + 4..pos + 4 + size], pos + 8));
    }
    let size = w1 as usize;
    if size > left - 8 {
        return Err(MatError::Truncated {
            at: pos,
            size,
            left: left - 8,
        });
    }
    let data = &buf[pos + 8..pos + 8 + size];
    // Compressed elements are not padded; all others end on an 8-byte boundary.
    let padded = if w0 == MI_COMPRESSED {
        size
    } else {
        size.div_ceil(8) * 8
    };
    Ok((w0, data, (pos + 8 + padded).min(buf.len())))
}

/// `data` as f64 values, charged to `budget` before anything is allocated.
fn numbers(ty: u32, data: &[u8], at: usize, budget: &mut usize) -> Result<Vec<f64>, MatError> {
    let width = match ty {
        MI_INT8 | MI_UINT8 | MI_UTF8 => 1,
        MI_INT16 | MI_UINT16 => 2,
        MI_INT32 | MI_UINT32 | MI_SINGLE => 4,
        _ => 8,
    };
    let bytes = data.len() / width * std::mem::size_of::<f64>();
    *budget = budget.checked_sub(bytes).ok_or(MatError::TooLarge { at })?;
    macro_rules! conv {
        ($t:ty) => {
            data.chunks_exact(std::mem::size_of::<$t>())
                .map(|c| <$t>::from_le_bytes(c.try_into().unwrap()) as f64)
                .collect()
        };
    }
    Ok(match ty {
        MI_INT8 => conv!(i8),
        MI_UINT8 | MI_UTF8 => conv!(u8),
        MI_INT16 => conv!(i16),
        MI_UINT16 => conv!(u16),
        MI_INT32 => conv!(i32),
        MI_UINT32 => conv!(u32),
        MI_SINGLE => conv!(f32),
        MI_DOUBLE => conv!(f64),
        MI_INT64 => conv!(i64),
        MI_UINT64 => conv!(u64),
        other => {
            return Err(MatError::Malformed {
                at,
                reason: format!("data type {other} is not numeric"),
            })
        }
    })
}

/// A miMATRIX element's contents (`data`, which starts at byte `at` of its buffer):
/// returns (name, value).
fn matrix(
    data: &[u8],
    at: usize,
    depth: usize,
    budget: &mut usize,
) -> Result<(String, Value), MatError> {
    if depth > MAX_DEPTH {
        return Err(MatError::Malformed {
            at,
            reason: "nesting too deep".into(),
        });
    }
    if data.is_empty() {
        return Ok((String::new(), Value::Empty));
    }
    let bad = |reason: &str| MatError::Malformed {
        at,
        reason: reason.into(),
    };
    let (ty, flags, p) = element(data, 0)?;
    if ty != MI_UINT32 || flags.len() < 8 {
        return Err(bad("array flags missing"));
    }
    let class = flags[0];
    let (ty, dims_raw, p) = element(data, p)?;
    if ty != MI_INT32 {
        return Err(bad("dimensions missing"));
    }
    let dims: Vec<usize> = numbers(ty, dims_raw, at, budget)?
        .into_iter()
        .map(|d| d.max(0.0) as usize)
        .collect();
    let count = dims
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| bad("dimensions overflow"))?;
    let (_, name_raw, mut p) = element(data, p)?;
    let name = String::from_utf8_lossy(name_raw).into_owned();
    // Every element takes at least 8 bytes: a count beyond the remaining bytes is corrupt.
    let room = data.len() - p.min(data.len());
    let value = match class {
        MX_CELL => {
            if count > room / 8 {
                return Err(bad("more cells than bytes"));
            }
            let mut items = Vec::with_capacity(count);
            for _ in 0..count {
                let (ty, inner, next) = element(data, p)?;
                if ty != MI_MATRIX {
                    return Err(bad("cell item is not a matrix"));
                }
                items.push(matrix(inner, at + p + 8, depth + 1, budget)?.1);
                p = next;
            }
            Value::Cell { dims, items }
        }
        MX_STRUCT => {
            let (_, len_raw, q) = element(data, p)?;
            let name_len = numbers(MI_INT32, len_raw, at, budget)?
                .first()
                .copied()
                .unwrap_or(0.0) as usize;
            let (_, names_raw, q) = element(data, q)?;
            if name_len == 0 {
                return Err(bad("struct field name length 0"));
            }
            let fields: Vec<String> = names_raw
                .chunks(name_len)
                .map(|c| {
                    String::from_utf8_lossy(c.split(|&b| b == 0).next().unwrap_or(&[])).into_owned()
                })
                .collect();
            p = q;
            let per = fields.len().max(1);
            if count.saturating_mul(per) > (data.len() - p.min(data.len())) / 8 + 1 {
                return Err(bad("more struct fields than bytes"));
            }
            let mut items = Vec::with_capacity(count);
            for _ in 0..count {
                let mut row = Vec::with_capacity(fields.len());
                for _ in 0..fields.len() {
                    let (ty, inner, next) = element(data, p)?;
                    if ty != MI_MATRIX {
                        return Err(bad("struct field is not a matrix"));
                    }
                    row.push(matrix(inner, at + p + 8, depth + 1, budget)?.1);
                    p = next;
                }
                items.push(row);
            }
            Value::Struct {
                dims,
                fields,
                items,
            }
        }
        MX_CHAR => {
            let (ty, raw, _) = element(data, p)?;
            let text = match ty {
                MI_UTF8 => String::from_utf8_lossy(raw).into_owned(),
                _ => numbers(ty, raw, at, budget)?
                    .into_iter()
                    .map(|c| char::from_u32(c as u32).unwrap_or('\u{fffd}'))
                    .collect(),
            };
            Value::Char(text)
        }
        // Numeric classes (double, single, integers): the real part, in its stored type.
        6..=15 => {
            let (ty, raw, _) = element(data, p)?;
            Value::Numeric {
                dims,
                data: numbers(ty, raw, at, budget)?,
            }
        }
        other => return Err(bad(&format!("unsupported array class {other}"))),
    };
    Ok((name, value))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write as _;

    fn tag(ty: u32, data: &[u8]) -> Vec<u8> {
        let mut out = [ty.to_le_bytes(), (data.len() as u32).to_le_bytes()].concat();
        out.extend_from_slice(data);
        out.resize(out.len().div_ceil(8) * 8, 0);
        out
    }

    /// A MAT-file with one compressed int8 matrix `x` of `rows` x 1 holding `values`.
    fn compressed_int8(rows: i32, values: &[u8]) -> Vec<u8> {
        let mut body = tag(MI_UINT32, &[8, 0, 0, 0, 0, 0, 0, 0]); // mxINT8_CLASS
        body.extend(tag(
            MI_INT32,
            &[rows.to_le_bytes(), 1i32.to_le_bytes()].concat(),
        ));
        body.extend(tag(MI_INT8, b"x"));
        body.extend(tag(MI_INT8, values));
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        z.write_all(&tag(MI_MATRIX, &body)).unwrap();
        let zipped = z.finish().unwrap();
        let mut file = b"MATLAB 5.0 MAT-file, test".to_vec();
        file.resize(124, b' ');
        file.extend_from_slice(&[0, 1, b'I', b'M']);
        file.extend_from_slice(&MI_COMPRESSED.to_le_bytes());
        file.extend_from_slice(&(zipped.len() as u32).to_le_bytes());
        file.extend(zipped);
        file
    }

    #[test]
    fn reads_a_compressed_int8_matrix() {
        let vars = parse(&compressed_int8(3, &[1, 2, 255])).unwrap();
        assert_eq!(
            vars,
            vec![(
                "x".to_string(),
                Value::Numeric {
                    dims: vec![3, 1],
                    data: vec![1.0, 2.0, -1.0]
                }
            )]
        );
    }

    #[test]
    fn int8_zeros_that_decode_past_the_bound_are_refused() {
        // 40 MiB of zeros compress to about 40 KB and would convert to 320 MiB of f64.
        let n = 40 << 20;
        let file = compressed_int8(n as i32, &vec![0; n]);
        assert!(file.len() < 100_000, "{}", file.len());
        let err = parse(&file).unwrap_err();
        assert!(matches!(err, MatError::TooLarge { .. }), "{err}");
        assert!(err.to_string().contains("256 MiB"), "{err}");
    }
}
