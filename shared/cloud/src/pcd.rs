//! PCD (Point Cloud Library) reader and writer: headers v0.7 and v.5, `DATA ascii`, `binary`
//! and `binary_compressed`, any FIELDS/SIZE/TYPE/COUNT layout.
//!
//! Fields mapped onto [`PointCloud`] channels: `x y z`; `normal_x normal_y normal_z`;
//! `curvature`; packed `rgb`/`rgba` (4 bytes, `0x00RRGGBB` bits, F or U); the first field with
//! COUNT > 1 (for example `fpfh`, 33) as descriptor rows. Other fields are read past and listed in
//! the returned [`PcdHeader`].
//!
//! All three encodings are decoded through one path: ASCII text is first re-encoded into the
//! binary point-major layout its header declares, and each field is then a strided column of
//! that buffer (point-major: stride = point size; `binary_compressed`: field-major blocks).

use std::fmt;
use std::io::Write as _;
use std::path::Path;

use thiserror::Error;

use crate::cloud::{Descriptors, PointCloud};
use crate::file_error::{read_with, write_with, FileError};
use crate::lzf::{self, LzfError};

/// Element type letter of a PCD field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldKind {
    /// Signed integer (`I`).
    Signed,
    /// Unsigned integer (`U`).
    Unsigned,
    /// IEEE float (`F`).
    Float,
}

/// One FIELDS entry with its SIZE, TYPE and COUNT.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PcdField {
    pub name: String,
    pub size: usize,
    pub kind: FieldKind,
    pub count: usize,
}

/// The three PCD data encodings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PcdEncoding {
    Ascii,
    Binary,
    BinaryCompressed,
}

impl fmt::Display for PcdEncoding {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            PcdEncoding::Ascii => "ascii",
            PcdEncoding::Binary => "binary",
            PcdEncoding::BinaryCompressed => "binary_compressed",
        })
    }
}

/// A parsed PCD header.
#[derive(Debug, Clone, PartialEq)]
pub struct PcdHeader {
    /// As written (`0.7`, `.5`).
    pub version: String,
    pub fields: Vec<PcdField>,
    pub width: usize,
    pub height: usize,
    /// tx ty tz qw qx qy qz; absent in v.5 files.
    pub viewpoint: Option<[f64; 7]>,
    pub points: usize,
    pub encoding: PcdEncoding,
}

impl PcdHeader {
    /// Bytes of one point in the binary layout.
    pub fn point_size(&self) -> usize {
        self.fields.iter().map(|f| f.size * f.count).sum()
    }
}

/// What is wrong with PCD bytes.
#[derive(Debug, Error, PartialEq)]
pub enum PcdFormatError {
    /// The input holds no bytes.
    #[error("empty file")]
    Empty,
    /// The header ended (or the input did) before a required line.
    #[error("header has no {0} line")]
    MissingKey(&'static str),
    /// A header line could not be parsed.
    #[error("header line {line}: {reason}")]
    BadHeader { line: usize, reason: String },
    /// A SIZE/TYPE pair that PCD does not define.
    #[error("field `{field}`: unsupported TYPE {kind} with SIZE {size}")]
    UnsupportedType {
        field: String,
        kind: char,
        size: usize,
    },
    /// WIDTH x HEIGHT and POINTS disagree.
    #[error("WIDTH x HEIGHT = {width} x {height} but POINTS = {points}")]
    PointCount {
        width: usize,
        height: usize,
        points: usize,
    },
    /// No x, y and z fields of float type.
    #[error("no float x, y and z fields (fields: {0})")]
    MissingXyz(String),
    /// Fewer data bytes or lines than the header declares.
    #[error("data truncated: header declares {expected} but the file holds {found}")]
    Truncated { expected: String, found: String },
    /// A data line does not fit the header.
    #[error("data line {line}: {reason}")]
    BadValue { line: usize, reason: String },
    /// The compressed block's sizes are inconsistent with the header.
    #[error("binary_compressed: {0}")]
    CompressedSize(String),
    /// The LZF stream is corrupt.
    #[error("binary_compressed: {0}")]
    Lzf(#[from] LzfError),
}

/// A PCD read or write that failed, naming the file.
pub type PcdError = FileError<PcdFormatError>;

/// Reads a PCD file.
pub fn read_pcd(path: impl AsRef<Path>) -> Result<(PointCloud, PcdHeader), PcdError> {
    read_with(path.as_ref(), parse_pcd)
}

/// Parses only the header (for `posepipe info` and tools that inspect without decoding).
pub fn parse_pcd_header(bytes: &[u8]) -> Result<(PcdHeader, usize), PcdFormatError> {
    if bytes.is_empty() {
        return Err(PcdFormatError::Empty);
    }
    let mut version = None;
    let mut names: Option<Vec<String>> = None;
    let mut sizes: Option<Vec<usize>> = None;
    let mut kinds: Option<Vec<char>> = None;
    let mut counts: Option<Vec<usize>> = None;
    let mut width = None;
    let mut height = None;
    let mut viewpoint = None;
    let mut points = None;
    let mut pos = 0;
    let mut line_no = 0;
    let (encoding, data_start) = loop {
        if pos >= bytes.len() {
            return Err(PcdFormatError::MissingKey("DATA"));
        }
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |e| pos + e);
        let next = (end + 1).min(bytes.len());
        line_no += 1;
        let raw = &bytes[pos..end];
        pos = next;
        let text = std::str::from_utf8(raw).map_err(|_| PcdFormatError::BadHeader {
            line: line_no,
            reason: "not text".into(),
        })?;
        let text = text.trim();
        if text.is_empty() || text.starts_with('#') {
            continue;
        }
        let mut words = text.split_whitespace();
        let key = words.next().unwrap_or_default();
        let rest: Vec<&str> = words.collect();
        let bad = |reason: String| PcdFormatError::BadHeader {
            line: line_no,
            reason,
        };
        let nums = |rest: &[&str]| -> Result<Vec<usize>, PcdFormatError> {
            rest.iter()
                .map(|w| {
                    w.parse::<usize>()
                        .map_err(|_| bad(format!("{key}: `{w}` is not a non-negative integer")))
                })
                .collect()
        };
        let one = |rest: &[&str]| -> Result<usize, PcdFormatError> {
            match nums(rest)?.as_slice() {
                [v] => Ok(*v),
                _ => Err(bad(format!("{key} takes one number"))),
            }
        };
        match key {
            "VERSION" => version = Some(rest.join(" ")),
            "FIELDS" | "COLUMNS" => names = Some(rest.iter().map(|s| s.to_string()).collect()),
            "SIZE" => sizes = Some(nums(&rest)?),
            "COUNT" => counts = Some(nums(&rest)?),
            "TYPE" => {
                let mut v = Vec::new();
                for w in &rest {
                    let mut ch = w.chars();
                    match (ch.next(), ch.next()) {
                        (Some(c @ ('I' | 'U' | 'F')), None) => v.push(c),
                        _ => return Err(bad(format!("TYPE `{w}` is not I, U or F"))),
                    }
                }
                kinds = Some(v);
            }
            "WIDTH" => width = Some(one(&rest)?),
            "HEIGHT" => height = Some(one(&rest)?),
            "POINTS" => points = Some(one(&rest)?),
            "VIEWPOINT" => {
                let v: Vec<f64> = rest
                    .iter()
                    .map(|w| w.parse::<f64>())
                    .collect::<Result<_, _>>()
                    .map_err(|_| bad("VIEWPOINT values are not numbers".into()))?;
                let arr: [f64; 7] = v
                    .try_into()
                    .map_err(|_| bad("VIEWPOINT takes seven numbers".into()))?;
                viewpoint = Some(arr);
            }
            "DATA" => {
                let enc = match rest.as_slice() {
                    ["ascii"] => PcdEncoding::Ascii,
                    ["binary"] => PcdEncoding::Binary,
                    ["binary_compressed"] => PcdEncoding::BinaryCompressed,
                    _ => return Err(bad(format!("unknown DATA `{}`", rest.join(" ")))),
                };
                break (enc, next);
            }
            other => return Err(bad(format!("unknown header key `{other}`"))),
        }
    };
    let names = names.ok_or(PcdFormatError::MissingKey("FIELDS"))?;
    let sizes = sizes.ok_or(PcdFormatError::MissingKey("SIZE"))?;
    let kinds = kinds.ok_or(PcdFormatError::MissingKey("TYPE"))?;
    let counts = counts.unwrap_or_else(|| vec![1; names.len()]);
    if sizes.len() != names.len() || kinds.len() != names.len() || counts.len() != names.len() {
        return Err(PcdFormatError::BadHeader {
            line: line_no,
            reason: format!(
                "{} FIELDS but {} SIZE, {} TYPE, {} COUNT entries",
                names.len(),
                sizes.len(),
                kinds.len(),
                counts.len()
            ),
        });
    }
    let mut fields = Vec::with_capacity(names.len());
    for (((name, size), kind), count) in names.into_iter().zip(sizes).zip(kinds).zip(counts) {
        let ok = match kind {
            'F' => size == 4 || size == 8,
            _ => matches!(size, 1 | 2 | 4 | 8),
        };
        if !ok {
            return Err(PcdFormatError::UnsupportedType {
                field: name,
                kind,
                size,
            });
        }
        // A field of no values would make a point of no bytes: any WIDTH would then fit in
        // any file, and the reader would allocate WIDTH points from a header alone.
        if count == 0 {
            return Err(PcdFormatError::BadHeader {
                line: line_no,
                reason: format!("field `{name}` has COUNT 0 (each field holds at least one value)"),
            });
        }
        let kind = match kind {
            'I' => FieldKind::Signed,
            'U' => FieldKind::Unsigned,
            _ => FieldKind::Float,
        };
        fields.push(PcdField {
            name,
            size,
            kind,
            count,
        });
    }
    // One point's bytes (and values) must be countable: SIZE x COUNT summed without
    // overflow, so every later size computation is safe.
    let point_bytes = fields.iter().try_fold(0usize, |acc, f| {
        f.size.checked_mul(f.count)?.checked_add(acc)
    });
    if point_bytes.is_none()
        || fields
            .iter()
            .map(|f| f.count)
            .try_fold(0usize, usize::checked_add)
            .is_none()
    {
        return Err(PcdFormatError::BadHeader {
            line: line_no,
            reason: "SIZE x COUNT of one point overflows".into(),
        });
    }
    let width = width.ok_or(PcdFormatError::MissingKey("WIDTH"))?;
    let height = height.unwrap_or(1);
    let wh = width
        .checked_mul(height)
        .ok_or(PcdFormatError::PointCount {
            width,
            height,
            points: points.unwrap_or(0),
        })?;
    let points = points.unwrap_or(wh);
    if points != wh {
        return Err(PcdFormatError::PointCount {
            width,
            height,
            points,
        });
    }
    let header = PcdHeader {
        version: version.ok_or(PcdFormatError::MissingKey("VERSION"))?,
        fields,
        width,
        height,
        viewpoint,
        points,
        encoding,
    };
    Ok((header, data_start))
}

/// Parses a whole PCD file held in memory.
pub fn parse_pcd(bytes: &[u8]) -> Result<(PointCloud, PcdHeader), PcdFormatError> {
    let (header, start) = parse_pcd_header(bytes)?;
    let data = &bytes[start..];
    let n = header.points;
    let psize = header.point_size();
    let total = n
        .checked_mul(psize)
        .ok_or_else(|| PcdFormatError::Truncated {
            expected: format!("{n} points of {psize} bytes"),
            found: format!("{} bytes", data.len()),
        })?;
    // Column layout (base offset of component 0, stride between points) per field.
    let mut columns = Vec::with_capacity(header.fields.len());
    let owned;
    let buf: &[u8] = match header.encoding {
        PcdEncoding::Binary => {
            if data.len() < total {
                return Err(PcdFormatError::Truncated {
                    expected: format!("{total} bytes ({n} points of {psize})"),
                    found: format!("{} bytes", data.len()),
                });
            }
            let mut off = 0;
            for f in &header.fields {
                columns.push((off, psize));
                off += f.size * f.count;
            }
            &data[..total]
        }
        PcdEncoding::Ascii => {
            owned = ascii_to_binary(&header, data)?;
            let mut off = 0;
            for f in &header.fields {
                columns.push((off, psize));
                off += f.size * f.count;
            }
            &owned
        }
        PcdEncoding::BinaryCompressed => {
            if data.len() < 8 {
                return Err(PcdFormatError::Truncated {
                    expected: "8 bytes of compressed sizes".into(),
                    found: format!("{} bytes", data.len()),
                });
            }
            let csize = u32::from_le_bytes(data[0..4].try_into().unwrap()) as usize;
            let usize_ = u32::from_le_bytes(data[4..8].try_into().unwrap()) as usize;
            let body = &data[8..];
            if csize > body.len() {
                return Err(PcdFormatError::Truncated {
                    expected: format!("{csize} compressed bytes"),
                    found: format!("{} bytes", body.len()),
                });
            }
            if usize_ != total {
                return Err(PcdFormatError::CompressedSize(format!(
                    "uncompressed size {usize_} but {n} points of {psize} bytes need {total}"
                )));
            }
            if usize_ > csize.saturating_mul(lzf::MAX_RATIO) + 64 {
                return Err(PcdFormatError::CompressedSize(format!(
                    "{csize} compressed bytes cannot expand to {usize_}"
                )));
            }
            owned = if total == 0 {
                Vec::new()
            } else {
                lzf::decompress(&body[..csize], total)?
            };
            let mut off = 0;
            for f in &header.fields {
                columns.push((off, f.size * f.count));
                off += n * f.size * f.count;
            }
            &owned
        }
    };
    let cloud = decode_columns(&header, buf, &columns)?;
    Ok((cloud, header))
}

fn find(header: &PcdHeader, name: &str) -> Option<usize> {
    header.fields.iter().position(|f| f.name == name)
}

/// Reads component `comp` of field `fi` for every point as f32.
fn column_f32(
    header: &PcdHeader,
    buf: &[u8],
    columns: &[(usize, usize)],
    fi: usize,
    comp: usize,
    out: &mut dyn FnMut(usize, f32),
) {
    let f = &header.fields[fi];
    let (base, stride) = columns[fi];
    let base = base + comp * f.size;
    let n = header.points;
    macro_rules! col {
        ($t:ty, $sz:expr) => {
            for i in 0..n {
                let o = base + i * stride;
                let v = <$t>::from_le_bytes(buf[o..o + $sz].try_into().unwrap());
                out(i, v as f32);
            }
        };
    }
    match (f.kind, f.size) {
        (FieldKind::Float, 4) => col!(f32, 4),
        (FieldKind::Float, _) => col!(f64, 8),
        (FieldKind::Unsigned, 1) => col!(u8, 1),
        (FieldKind::Unsigned, 2) => col!(u16, 2),
        (FieldKind::Unsigned, 4) => col!(u32, 4),
        (FieldKind::Unsigned, _) => col!(u64, 8),
        (FieldKind::Signed, 1) => col!(i8, 1),
        (FieldKind::Signed, 2) => col!(i16, 2),
        (FieldKind::Signed, 4) => col!(i32, 4),
        (FieldKind::Signed, _) => col!(i64, 8),
    }
}

fn decode_columns(
    header: &PcdHeader,
    buf: &[u8],
    columns: &[(usize, usize)],
) -> Result<PointCloud, PcdFormatError> {
    let n = header.points;
    let field_list = || {
        header
            .fields
            .iter()
            .map(|f| f.name.as_str())
            .collect::<Vec<_>>()
            .join(" ")
    };
    let float_field =
        |name: &str| find(header, name).filter(|&i| header.fields[i].kind == FieldKind::Float);
    let (Some(xi), Some(yi), Some(zi)) = (float_field("x"), float_field("y"), float_field("z"))
    else {
        return Err(PcdFormatError::MissingXyz(field_list()));
    };
    let read3 = |ids: [usize; 3]| {
        let mut v = vec![[0f32; 3]; n];
        for (k, &fi) in ids.iter().enumerate() {
            column_f32(header, buf, columns, fi, 0, &mut |i, x| v[i][k] = x);
        }
        v
    };
    let points = read3([xi, yi, zi]);
    let normals = match (
        find(header, "normal_x"),
        find(header, "normal_y"),
        find(header, "normal_z"),
    ) {
        (Some(a), Some(b), Some(c)) => Some(read3([a, b, c])),
        _ => None,
    };
    let curvature = find(header, "curvature").map(|fi| {
        let mut v = vec![0f32; n];
        column_f32(header, buf, columns, fi, 0, &mut |i, x| v[i] = x);
        v
    });
    let colors = find(header, "rgb")
        .or_else(|| find(header, "rgba"))
        .filter(|&fi| header.fields[fi].size == 4)
        .map(|fi| {
            let (base, stride) = columns[fi];
            (0..n)
                .map(|i| {
                    let o = base + i * stride;
                    let v = u32::from_le_bytes(buf[o..o + 4].try_into().unwrap());
                    [(v >> 16) as u8, (v >> 8) as u8, v as u8]
                })
                .collect()
        });
    let descriptors = header
        .fields
        .iter()
        .position(|f| f.count > 1 && f.name != "_")
        .map(|fi| {
            let f = &header.fields[fi];
            let dim = f.count;
            let mut values = vec![0f32; n * dim];
            for comp in 0..dim {
                column_f32(header, buf, columns, fi, comp, &mut |i, x| {
                    values[i * dim + comp] = x
                });
            }
            Descriptors {
                name: f.name.clone(),
                dim,
                values,
            }
        });
    Ok(PointCloud {
        points,
        normals,
        curvature,
        colors,
        descriptors,
        width: header.width as u32,
        height: header.height as u32,
    })
}

/// Re-encodes ASCII data lines into the binary point-major layout of `header`.
fn ascii_to_binary(header: &PcdHeader, data: &[u8]) -> Result<Vec<u8>, PcdFormatError> {
    let n = header.points;
    let values_per_point: usize = header.fields.iter().map(|f| f.count).sum();
    // Each value needs at least one character: reject impossible counts before allocating.
    if n.saturating_mul(values_per_point) > data.len() {
        return Err(PcdFormatError::Truncated {
            expected: format!("{n} lines of {values_per_point} values"),
            found: format!("{} bytes", data.len()),
        });
    }
    let mut out = Vec::with_capacity(n * header.point_size());
    let text = std::str::from_utf8(data).map_err(|e| PcdFormatError::BadValue {
        line: 1 + data[..e.valid_up_to()]
            .iter()
            .filter(|&&b| b == b'\n')
            .count(),
        reason: "not text".into(),
    })?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    for p in 0..n {
        let Some((li, line)) = lines.next() else {
            return Err(PcdFormatError::Truncated {
                expected: format!("{n} data lines"),
                found: format!("{p}"),
            });
        };
        let line_no = li + 1;
        let mut tokens = line.split_ascii_whitespace();
        for f in &header.fields {
            for _ in 0..f.count {
                let tok = tokens.next().ok_or_else(|| PcdFormatError::BadValue {
                    line: line_no,
                    reason: format!("fewer than the {values_per_point} values the header declares"),
                })?;
                encode_token(f, tok, &mut out).map_err(|reason| PcdFormatError::BadValue {
                    line: line_no,
                    reason,
                })?;
            }
        }
        if tokens.next().is_some() {
            return Err(PcdFormatError::BadValue {
                line: line_no,
                reason: format!("more than the {values_per_point} values the header declares"),
            });
        }
    }
    Ok(out)
}

fn encode_token(f: &PcdField, tok: &str, out: &mut Vec<u8>) -> Result<(), String> {
    let bad = || format!("field `{}`: `{tok}` is not a valid value", f.name);
    match (f.kind, f.size) {
        (FieldKind::Float, 4) => out.extend(tok.parse::<f32>().map_err(|_| bad())?.to_le_bytes()),
        (FieldKind::Float, _) => out.extend(tok.parse::<f64>().map_err(|_| bad())?.to_le_bytes()),
        (FieldKind::Unsigned, size) => {
            let v = tok.parse::<u64>().map_err(|_| bad())?;
            if size < 8 && v >> (size * 8) != 0 {
                return Err(bad());
            }
            out.extend_from_slice(&v.to_le_bytes()[..size]);
        }
        (FieldKind::Signed, size) => {
            let v = tok.parse::<i64>().map_err(|_| bad())?;
            let bits = size as u32 * 8;
            if bits < 64 && (v < -(1i64 << (bits - 1)) || v >= 1i64 << (bits - 1)) {
                return Err(bad());
            }
            out.extend_from_slice(&v.to_le_bytes()[..size]);
        }
    }
    Ok(())
}

/// The fields `write_pcd` emits for a cloud, in order.
fn layout_for(cloud: &PointCloud) -> Vec<PcdField> {
    let f = |name: &str, kind, count| PcdField {
        name: name.into(),
        size: 4,
        kind,
        count,
    };
    let mut fields = vec![
        f("x", FieldKind::Float, 1),
        f("y", FieldKind::Float, 1),
        f("z", FieldKind::Float, 1),
    ];
    if cloud.normals.is_some() {
        for n in ["normal_x", "normal_y", "normal_z"] {
            fields.push(f(n, FieldKind::Float, 1));
        }
    }
    if cloud.curvature.is_some() {
        fields.push(f("curvature", FieldKind::Float, 1));
    }
    if cloud.colors.is_some() {
        fields.push(f("rgb", FieldKind::Unsigned, 1));
    }
    if let Some(d) = &cloud.descriptors {
        fields.push(f(&d.name, FieldKind::Float, d.dim));
    }
    fields
}

/// One point's values as little-endian 4-byte words, in `layout_for` order.
fn point_words(cloud: &PointCloud, i: usize, out: &mut Vec<[u8; 4]>) {
    out.clear();
    out.extend(cloud.points[i].map(f32::to_le_bytes));
    if let Some(n) = &cloud.normals {
        out.extend(n[i].map(f32::to_le_bytes));
    }
    if let Some(c) = &cloud.curvature {
        out.push(c[i].to_le_bytes());
    }
    if let Some(c) = &cloud.colors {
        let [r, g, b] = c[i];
        out.push((((r as u32) << 16) | ((g as u32) << 8) | b as u32).to_le_bytes());
    }
    if let Some(d) = &cloud.descriptors {
        out.extend(d.row(i).iter().map(|v| v.to_le_bytes()));
    }
}

/// Encodes a cloud as PCD v0.7 bytes.
pub fn encode_pcd(cloud: &PointCloud, encoding: PcdEncoding) -> Result<Vec<u8>, String> {
    cloud.check_consistent()?;
    let fields = layout_for(cloud);
    let n = cloud.len();
    let join = |f: &dyn Fn(&PcdField) -> String| fields.iter().map(f).collect::<Vec<_>>().join(" ");
    let mut out = Vec::new();
    let kind_letter = |k: FieldKind| match k {
        FieldKind::Float => "F",
        FieldKind::Unsigned => "U",
        FieldKind::Signed => "I",
    };
    write!(
        out,
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {}\nSIZE {}\nTYPE {}\nCOUNT {}\nWIDTH {}\nHEIGHT {}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {}\nDATA {}\n",
        join(&|f| f.name.clone()),
        join(&|f| f.size.to_string()),
        join(&|f| kind_letter(f.kind).to_string()),
        join(&|f| f.count.to_string()),
        cloud.width,
        cloud.height,
        n,
        encoding
    )
    .expect("writing to a Vec cannot fail");
    let mut words = Vec::new();
    match encoding {
        PcdEncoding::Ascii => {
            // Rust's float Display is the shortest text that parses back to the same bits.
            let kinds: Vec<FieldKind> = fields
                .iter()
                .flat_map(|f| std::iter::repeat_n(f.kind, f.count))
                .collect();
            for i in 0..n {
                point_words(cloud, i, &mut words);
                for (k, (w, kind)) in words.iter().zip(&kinds).enumerate() {
                    if k > 0 {
                        out.push(b' ');
                    }
                    match kind {
                        FieldKind::Float => write!(out, "{}", f32::from_le_bytes(*w)),
                        _ => write!(out, "{}", u32::from_le_bytes(*w)),
                    }
                    .expect("writing to a Vec cannot fail");
                }
                out.push(b'\n');
            }
        }
        PcdEncoding::Binary => {
            for i in 0..n {
                point_words(cloud, i, &mut words);
                out.extend(words.iter().flatten());
            }
        }
        PcdEncoding::BinaryCompressed => {
            let per_point: usize = fields.iter().map(|f| f.count).sum();
            let mut field_major = vec![0u8; n * per_point * 4];
            // Word k of point i goes to the block of its field: offset(field) * n + i * count.
            let mut word_dest = Vec::with_capacity(per_point);
            let mut block = 0;
            for f in &fields {
                for c in 0..f.count {
                    word_dest.push((block, f.count, c));
                }
                block += n * f.count;
            }
            for i in 0..n {
                point_words(cloud, i, &mut words);
                for (w, &(block, count, c)) in words.iter().zip(&word_dest) {
                    let o = (block + i * count + c) * 4;
                    field_major[o..o + 4].copy_from_slice(w);
                }
            }
            let compressed = lzf::compress(&field_major);
            out.extend((compressed.len() as u32).to_le_bytes());
            out.extend((field_major.len() as u32).to_le_bytes());
            out.extend(compressed);
        }
    }
    Ok(out)
}

/// Writes a cloud as a PCD v0.7 file.
pub fn write_pcd(
    path: impl AsRef<Path>,
    cloud: &PointCloud,
    encoding: PcdEncoding,
) -> Result<(), PcdError> {
    write_with(path.as_ref(), encode_pcd(cloud, encoding))
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "VERSION .5\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n";

    #[test]
    fn a_point_size_that_overflows_is_refused_not_a_panic() {
        // 140 bytes found by hand: SIZE 4 4 8 with a COUNT whose bytes overflow usize.
        let text = "VERSION .7\nFIELDS x y z\nSIZE 4 4 8\nTYPE F F F\nCOUNT 1 1 2305843009213693952\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA binary\n0000000000000000";
        for bytes in [text.as_bytes(), text.replace("binary", "ascii").as_bytes()] {
            let err = parse_pcd(bytes).unwrap_err();
            assert!(err.to_string().contains("overflows"), "{err}");
        }
    }

    #[test]
    fn a_field_of_count_zero_is_refused_before_anything_is_allocated() {
        // 145 bytes: points of no bytes, so 10^12 of them "fit" in any file.
        for data in ["ascii", "binary", "binary_compressed"] {
            let text = format!("VERSION .7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 0 0 0 1\nWIDTH 1000000000000\nHEIGHT 1\nPOINTS 1000000000000\nDATA {data}\n");
            let err = parse_pcd(text.as_bytes()).unwrap_err();
            assert!(err.to_string().contains("COUNT 0"), "{data}: {err}");
            // The `rgb` field alone of count 0 (its colour column read 4 bytes a point).
            let text = format!("VERSION .7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 0\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA {data}\n000000000000");
            let err = parse_pcd(text.as_bytes()).unwrap_err();
            assert!(
                err.to_string().contains("`rgb` has COUNT 0"),
                "{data}: {err}"
            );
        }
    }

    #[test]
    fn a_width_the_file_cannot_hold_is_refused_before_allocating() {
        for data in ["ascii", "binary", "binary_compressed"] {
            let text = format!("VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1000000000\nHEIGHT 1\nPOINTS 1000000000\nDATA {data}\n\x10\x00\x00\x00\x00\x5a\x62\x02abcdefghijklmnop");
            let err = parse_pcd(text.as_bytes()).unwrap_err();
            assert!(
                matches!(
                    err,
                    PcdFormatError::Truncated { .. } | PcdFormatError::CompressedSize(_)
                ),
                "{data}: {err}"
            );
        }
    }

    #[test]
    fn reads_v5_ascii_without_viewpoint() {
        let text = format!("{HEADER}1 2 3\nnan nan nan\n");
        let (c, h) = parse_pcd(text.as_bytes()).unwrap();
        assert_eq!(h.version, ".5");
        assert!(h.viewpoint.is_none());
        assert_eq!(c.points[0], [1.0, 2.0, 3.0]);
        assert!(c.points[1][0].is_nan());
        assert_eq!(c.finite_count(), 1);
    }

    #[test]
    fn ascii_errors_name_the_line() {
        let text = format!("{HEADER}1 2 3\n1 2\n");
        let e = parse_pcd(text.as_bytes()).unwrap_err();
        assert!(matches!(e, PcdFormatError::BadValue { line: 2, .. }), "{e}");
        let text = format!("{HEADER}1 2 x\n1 2 3\n");
        assert!(parse_pcd(text.as_bytes()).is_err());
        let text = format!("{HEADER}1 2 3\n");
        assert!(matches!(
            parse_pcd(text.as_bytes()).unwrap_err(),
            PcdFormatError::Truncated { .. }
        ));
    }

    #[test]
    fn header_problems_are_reported() {
        assert_eq!(parse_pcd(b"").unwrap_err(), PcdFormatError::Empty);
        let e = parse_pcd(HEADER.replace("TYPE F F F", "TYPE F F Q").as_bytes()).unwrap_err();
        assert!(matches!(e, PcdFormatError::BadHeader { .. }), "{e}");
        let e = parse_pcd(HEADER.replace("SIZE 4 4 4", "SIZE 4 4 3").as_bytes()).unwrap_err();
        assert!(
            matches!(e, PcdFormatError::UnsupportedType { size: 3, .. }),
            "{e}"
        );
        let e = parse_pcd(HEADER.replace("POINTS 2", "POINTS 3").as_bytes()).unwrap_err();
        assert!(matches!(e, PcdFormatError::PointCount { .. }), "{e}");
        let e = parse_pcd(HEADER.replace("DATA ascii\n", "").as_bytes()).unwrap_err();
        assert_eq!(e, PcdFormatError::MissingKey("DATA"));
    }

    #[test]
    fn huge_declared_sizes_fail_without_allocating() {
        let h = HEADER
            .replace("WIDTH 2", "WIDTH 4000000000")
            .replace("POINTS 2", "POINTS 4000000000");
        for data in ["ascii", "binary", "binary_compressed"] {
            let text = h.replace("DATA ascii", &format!("DATA {data}")) + "1 2 3\n";
            assert!(parse_pcd(text.as_bytes()).is_err(), "{data}");
        }
        let mut bytes = HEADER
            .replace("DATA ascii", "DATA binary_compressed")
            .into_bytes();
        bytes.extend(4u32.to_le_bytes());
        bytes.extend(u32::MAX.to_le_bytes());
        bytes.extend([0, 0, 0, 0]);
        assert!(matches!(
            parse_pcd(&bytes).unwrap_err(),
            PcdFormatError::CompressedSize(_)
        ));
    }

    #[test]
    fn mixed_types_decode() {
        let text = "VERSION 0.7\nFIELDS x y z intensity rgb\nSIZE 8 8 8 2 4\nTYPE F F F I U\nWIDTH 1\nHEIGHT 1\nDATA ascii\n0.5 -1.25 2 -300 16711935\n";
        let (c, h) = parse_pcd(text.as_bytes()).unwrap();
        assert_eq!(c.points[0], [0.5, -1.25, 2.0]);
        assert_eq!(c.colors.unwrap()[0], [255, 0, 255]);
        assert_eq!(h.fields[3].kind, FieldKind::Signed);
    }
}
