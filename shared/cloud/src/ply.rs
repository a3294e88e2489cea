//! PLY reader and writer: `ascii`, `binary_little_endian` (and `binary_big_endian` for reading).
//!
//! Vertex properties mapped: `x y z`, `nx ny nz`, `red green blue` (colour); a `face` element's
//! `vertex_indices` (or `vertex_index`) list. Other elements and properties are read past.

use std::io::Write as _;
use std::path::Path;

use thiserror::Error;

use crate::cloud::PointCloud;
use crate::file_error::{read_with, write_with, FileError};

/// A polygon mesh: vertices (with their channels) and faces as vertex-index lists.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Mesh {
    pub vertices: PointCloud,
    pub faces: Vec<Vec<u32>>,
}

impl Mesh {
    /// Faces split into triangles (fans for polygons with more than three corners).
    pub fn triangles(&self) -> impl Iterator<Item = [u32; 3]> + '_ {
        self.faces
            .iter()
            .flat_map(|f| (2..f.len()).map(move |k| [f[0], f[k - 1], f[k]]))
    }
}

/// PLY body encodings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

impl std::fmt::Display for PlyEncoding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            PlyEncoding::Ascii => "ascii",
            PlyEncoding::BinaryLittleEndian => "binary_little_endian",
            PlyEncoding::BinaryBigEndian => "binary_big_endian",
        })
    }
}

/// Scalar types of PLY properties.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl PlyType {
    fn parse(s: &str) -> Option<PlyType> {
        Some(match s {
            "char" | "int8" => PlyType::I8,
            "uchar" | "uint8" => PlyType::U8,
            "short" | "int16" => PlyType::I16,
            "ushort" | "uint16" => PlyType::U16,
            "int" | "int32" => PlyType::I32,
            "uint" | "uint32" => PlyType::U32,
            "float" | "float32" => PlyType::F32,
            "double" | "float64" => PlyType::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            PlyType::I8 | PlyType::U8 => 1,
            PlyType::I16 | PlyType::U16 => 2,
            PlyType::I32 | PlyType::U32 | PlyType::F32 => 4,
            PlyType::F64 => 8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, PlyType::F32 | PlyType::F64)
    }
}

/// A property: a scalar, or a list with its count type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlyProperty {
    pub name: String,
    pub ty: PlyType,
    /// `Some(count type)` for list properties.
    pub list_count: Option<PlyType>,
}

/// An element declaration (`element vertex 100` and its properties).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlyElement {
    pub name: String,
    pub count: usize,
    pub properties: Vec<PlyProperty>,
}

/// A parsed PLY header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlyHeader {
    pub encoding: PlyEncoding,
    pub elements: Vec<PlyElement>,
}

/// What is wrong with PLY bytes.
#[derive(Debug, Error, PartialEq)]
pub enum PlyFormatError {
    /// The input holds no bytes.
    #[error("empty file")]
    Empty,
    /// The first line is not `ply`.
    #[error("not a PLY file (first line is not `ply`)")]
    NotPly,
    /// A header line could not be parsed, or `end_header` is missing.
    #[error("header line {line}: {reason}")]
    BadHeader { line: usize, reason: String },
    /// The vertex element lacks x, y or z.
    #[error("vertex element has no x, y and z properties")]
    MissingXyz,
    /// The body ends before every declared element is read.
    #[error("data truncated while reading {element} {index} of {count}")]
    Truncated {
        element: String,
        index: usize,
        count: usize,
    },
    /// A value in the body is not a number of its declared type.
    #[error("{element} {index}: {reason}")]
    BadValue {
        element: String,
        index: usize,
        reason: String,
    },
    /// A face refers to a vertex that does not exist.
    #[error("face {face} refers to vertex {vertex} but there are {vertices}")]
    BadIndex {
        face: usize,
        vertex: i64,
        vertices: usize,
    },
}

/// A PLY read or write that failed, naming the file.
pub type PlyError = FileError<PlyFormatError>;

/// Reads a PLY file.
pub fn read_ply(path: impl AsRef<Path>) -> Result<(Mesh, PlyHeader), PlyError> {
    read_with(path.as_ref(), parse_ply)
}

/// Parses the header; returns it with the offset of the body.
pub fn parse_ply_header(bytes: &[u8]) -> Result<(PlyHeader, usize), PlyFormatError> {
    if bytes.is_empty() {
        return Err(PlyFormatError::Empty);
    }
    let mut pos = 0;
    let mut line_no = 0;
    let mut encoding = None;
    let mut elements: Vec<PlyElement> = Vec::new();
    loop {
        let bad = |line, reason: String| PlyFormatError::BadHeader { line, reason };
        if pos >= bytes.len() {
            return Err(bad(line_no, "no end_header line".into()));
        }
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |e| pos + e);
        line_no += 1;
        let raw = &bytes[pos..end];
        pos = (end + 1).min(bytes.len());
        let text = std::str::from_utf8(raw)
            .map_err(|_| bad(line_no, "not text".into()))?
            .trim();
        let words: Vec<&str> = text.split_whitespace().collect();
        if line_no == 1 {
            if text != "ply" {
                return Err(PlyFormatError::NotPly);
            }
            continue;
        }
        match words.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, _version] => {
                encoding = Some(match *f {
                    "ascii" => PlyEncoding::Ascii,
                    "binary_little_endian" => PlyEncoding::BinaryLittleEndian,
                    "binary_big_endian" => PlyEncoding::BinaryBigEndian,
                    other => return Err(bad(line_no, format!("unknown format `{other}`"))),
                })
            }
            ["element", name, count] => elements.push(PlyElement {
                name: name.to_string(),
                count: count.parse().map_err(|_| {
                    bad(line_no, format!("element count `{count}` is not a number"))
                })?,
                properties: Vec::new(),
            }),
            ["property", rest @ ..] => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| bad(line_no, "property before any element".into()))?;
                let ty = |s: &str| {
                    PlyType::parse(s).ok_or_else(|| bad(line_no, format!("unknown type `{s}`")))
                };
                let prop = match rest {
                    ["list", ct, it, name] => {
                        let ct = ty(ct)?;
                        if !ct.is_integer() {
                            return Err(bad(line_no, "list count type must be an integer".into()));
                        }
                        PlyProperty {
                            name: name.to_string(),
                            ty: ty(it)?,
                            list_count: Some(ct),
                        }
                    }
                    [t, name] => PlyProperty {
                        name: name.to_string(),
                        ty: ty(t)?,
                        list_count: None,
                    },
                    _ => return Err(bad(line_no, format!("malformed property `{text}`"))),
                };
                el.properties.push(prop);
            }
            ["end_header"] => break,
            _ => return Err(bad(line_no, format!("unknown header line `{text}`"))),
        }
    }
    let encoding = encoding.ok_or(PlyFormatError::BadHeader {
        line: line_no,
        reason: "no format line".into(),
    })?;
    Ok((PlyHeader { encoding, elements }, pos))
}

/// A source of property values: whitespace tokens or binary words.
enum Body<'a> {
    Ascii(std::str::SplitAsciiWhitespace<'a>),
    Binary {
        data: &'a [u8],
        pos: usize,
        big: bool,
    },
}

impl Body<'_> {
    fn remaining_bytes(&self) -> usize {
        match self {
            // Tokens do not tell how much text is left: the whole body bounds it.
            Body::Ascii(_) => usize::MAX,
            Body::Binary { data, pos, .. } => data.len() - pos,
        }
    }

    /// Next value; `Ok(None)` when the data ended.
    fn next(&mut self, ty: PlyType) -> Result<Option<f64>, String> {
        match self {
            Body::Ascii(tokens) => {
                let Some(tok) = tokens.next() else {
                    return Ok(None);
                };
                let v: f64 = tok
                    .parse()
                    .map_err(|_| format!("`{tok}` is not a number"))?;
                if ty.is_integer() && v.fract() != 0.0 {
                    return Err(format!("`{tok}` is not an integer"));
                }
                Ok(Some(v))
            }
            Body::Binary { data, pos, big } => {
                let n = ty.size();
                if *pos + n > data.len() {
                    return Ok(None);
                }
                let mut b = [0u8; 8];
                b[..n].copy_from_slice(&data[*pos..*pos + n]);
                if *big {
                    b[..n].reverse();
                }
                *pos += n;
                Ok(Some(match ty {
                    PlyType::I8 => b[0] as i8 as f64,
                    PlyType::U8 => b[0] as f64,
                    PlyType::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
                    PlyType::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
                    PlyType::I32 => i32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
                    PlyType::U32 => u32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
                    PlyType::F32 => f32::from_le_bytes(b[..4].try_into().unwrap()) as f64,
                    PlyType::F64 => f64::from_le_bytes(b),
                }))
            }
        }
    }
}

/// Parses a whole PLY file held in memory.
pub fn parse_ply(bytes: &[u8]) -> Result<(Mesh, PlyHeader), PlyFormatError> {
    let (header, start) = parse_ply_header(bytes)?;
    let data = &bytes[start..];
    let mut body = match header.encoding {
        PlyEncoding::Ascii => Body::Ascii(
            std::str::from_utf8(data)
                .map_err(|_| PlyFormatError::BadValue {
                    element: "body".into(),
                    index: 0,
                    reason: "ascii body is not text".into(),
                })?
                .split_ascii_whitespace(),
        ),
        enc => Body::Binary {
            data,
            pos: 0,
            big: enc == PlyEncoding::BinaryBigEndian,
        },
    };
    let mut mesh = Mesh::default();
    let mut saw_vertex = false;
    for el in &header.elements {
        let prop_index = |name: &str| el.properties.iter().position(|p| p.name == name);
        let is_vertex = el.name == "vertex" && !saw_vertex;
        let is_face = el.name == "face";
        let (xyz, nrm, rgb) = if is_vertex {
            saw_vertex = true;
            let xyz = match (prop_index("x"), prop_index("y"), prop_index("z")) {
                (Some(a), Some(b), Some(c)) => [a, b, c],
                _ => return Err(PlyFormatError::MissingXyz),
            };
            let nrm = match (prop_index("nx"), prop_index("ny"), prop_index("nz")) {
                (Some(a), Some(b), Some(c)) => Some([a, b, c]),
                _ => None,
            };
            let rgb = match (prop_index("red"), prop_index("green"), prop_index("blue")) {
                (Some(a), Some(b), Some(c)) => Some([a, b, c]),
                _ => None,
            };
            (Some(xyz), nrm, rgb)
        } else {
            (None, None, None)
        };
        // Each element instance takes at least one byte per property (ascii: two): a count beyond
        // what the body can hold is rejected before anything is allocated for it.
        let min_bytes: usize = el
            .properties
            .iter()
            .map(|p| match header.encoding {
                PlyEncoding::Ascii => 2,
                _ => p.list_count.unwrap_or(p.ty).size(),
            })
            .sum::<usize>()
            .max(1);
        if el.count.saturating_mul(min_bytes) > body.remaining_bytes().min(data.len()) + 1 {
            return Err(PlyFormatError::Truncated {
                element: el.name.clone(),
                index: 0,
                count: el.count,
            });
        }
        if is_vertex {
            mesh.vertices.points.reserve(el.count);
        }
        let face_prop = if is_face {
            prop_index("vertex_indices").or_else(|| prop_index("vertex_index"))
        } else {
            None
        };
        let mut normals = Vec::new();
        let mut colors = Vec::new();
        let mut row = vec![0f64; el.properties.len()];
        for index in 0..el.count {
            let truncated = || PlyFormatError::Truncated {
                element: el.name.clone(),
                index,
                count: el.count,
            };
            let bad_value = |reason| PlyFormatError::BadValue {
                element: el.name.clone(),
                index,
                reason,
            };
            for (pi, p) in el.properties.iter().enumerate() {
                match p.list_count {
                    None => row[pi] = body.next(p.ty).map_err(bad_value)?.ok_or_else(truncated)?,
                    Some(ct) => {
                        let len = body.next(ct).map_err(bad_value)?.ok_or_else(truncated)?;
                        if len < 0.0 {
                            return Err(bad_value(format!("negative list length {len}")));
                        }
                        let len = len as usize;
                        let mut face = Vec::with_capacity(len.min(64));
                        for _ in 0..len {
                            let v = body.next(p.ty).map_err(bad_value)?.ok_or_else(truncated)?;
                            if Some(pi) == face_prop {
                                face.push(v);
                            }
                        }
                        if Some(pi) == face_prop {
                            let nv = mesh.vertices.points.len();
                            let face = face
                                .into_iter()
                                .map(|v| {
                                    if v < 0.0 || v as usize >= nv {
                                        Err(PlyFormatError::BadIndex {
                                            face: index,
                                            vertex: v as i64,
                                            vertices: nv,
                                        })
                                    } else {
                                        Ok(v as u32)
                                    }
                                })
                                .collect::<Result<Vec<_>, _>>()?;
                            mesh.faces.push(face);
                        }
                    }
                }
            }
            if let Some([a, b, c]) = xyz {
                mesh.vertices
                    .points
                    .push([row[a] as f32, row[b] as f32, row[c] as f32]);
                if let Some([a, b, c]) = nrm {
                    normals.push([row[a] as f32, row[b] as f32, row[c] as f32]);
                }
                if let Some(ids) = rgb {
                    colors.push(ids.map(|k| {
                        let v = row[k];
                        let v = if el.properties[k].ty.is_integer() {
                            v
                        } else {
                            v * 255.0
                        };
                        v.round().clamp(0.0, 255.0) as u8
                    }));
                }
            }
        }
        if is_vertex {
            let n = mesh.vertices.points.len();
            mesh.vertices.width = n as u32;
            mesh.vertices.height = 1;
            mesh.vertices.normals = nrm.map(|_| normals);
            mesh.vertices.colors = rgb.map(|_| colors);
        }
    }
    if !saw_vertex {
        return Err(PlyFormatError::MissingXyz);
    }
    Ok((mesh, header))
}

/// Encodes a mesh (or a bare cloud with no faces) as PLY bytes.
pub fn encode_ply(mesh: &Mesh, encoding: PlyEncoding) -> Result<Vec<u8>, String> {
    let c = &mesh.vertices;
    c.check_consistent()?;
    if encoding == PlyEncoding::BinaryBigEndian {
        return Err("writing binary_big_endian is not supported".into());
    }
    let n = c.len();
    if let Some(bad) = mesh.faces.iter().flatten().find(|&&v| v as usize >= n) {
        return Err(format!("face index {bad} but {n} vertices"));
    }
    if let Some(f) = mesh.faces.iter().find(|f| f.len() > 255) {
        return Err(format!("a face has {} corners (at most 255)", f.len()));
    }
    let mut out = Vec::new();
    let w = &mut out;
    let ok = "writing to a Vec cannot fail";
    write!(w, "ply\nformat {encoding} 1.0\ncomment written by posepipe\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n").expect(ok);
    if c.normals.is_some() {
        write!(
            w,
            "property float nx\nproperty float ny\nproperty float nz\n"
        )
        .expect(ok);
    }
    if c.colors.is_some() {
        write!(
            w,
            "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        )
        .expect(ok);
    }
    if !mesh.faces.is_empty() {
        write!(
            w,
            "element face {}\nproperty list uchar int vertex_indices\n",
            mesh.faces.len()
        )
        .expect(ok);
    }
    writeln!(w, "end_header").expect(ok);
    let ascii = encoding == PlyEncoding::Ascii;
    for i in 0..n {
        let mut floats: Vec<f32> = c.points[i].to_vec();
        if let Some(nr) = &c.normals {
            floats.extend(nr[i]);
        }
        if ascii {
            let text: Vec<String> = floats.iter().map(|v| v.to_string()).collect();
            write!(w, "{}", text.join(" ")).expect(ok);
            if let Some(col) = &c.colors {
                let [r, g, b] = col[i];
                write!(w, " {r} {g} {b}").expect(ok);
            }
            w.push(b'\n');
        } else {
            for v in floats {
                w.extend(v.to_le_bytes());
            }
            if let Some(col) = &c.colors {
                w.extend(col[i]);
            }
        }
    }
    for f in &mesh.faces {
        if ascii {
            let text: Vec<String> = f.iter().map(|v| v.to_string()).collect();
            writeln!(w, "{} {}", f.len(), text.join(" ")).expect(ok);
        } else {
            w.push(f.len() as u8);
            for &v in f {
                w.extend((v as i32).to_le_bytes());
            }
        }
    }
    Ok(out)
}

/// Writes a mesh as a PLY file.
pub fn write_ply(
    path: impl AsRef<Path>,
    mesh: &Mesh,
    encoding: PlyEncoding,
) -> Result<(), PlyError> {
    write_with(path.as_ref(), encode_ply(mesh, encoding))
}

#[cfg(test)]
mod tests {
    use super::*;

    const CUBE_CORNER: &str = "ply\nformat ascii 1.0\ncomment test\nelement vertex 3\nproperty double x\nproperty double y\nproperty double z\nproperty float s\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nelement face 1\nproperty list uchar uint vertex_index\nend_header\n0 0 0 9 255 0 0\n1 0 0 9 0 255 0\n0 1 0 9 0 0 255\n3 0 1 2\n";

    #[test]
    fn reads_ascii_with_extra_properties() {
        let (m, h) = parse_ply(CUBE_CORNER.as_bytes()).unwrap();
        assert_eq!(h.encoding, PlyEncoding::Ascii);
        assert_eq!(m.vertices.points[1], [1.0, 0.0, 0.0]);
        assert_eq!(m.vertices.colors.as_ref().unwrap()[2], [0, 0, 255]);
        assert_eq!(m.faces, vec![vec![0, 1, 2]]);
        assert_eq!(m.triangles().collect::<Vec<_>>(), vec![[0, 1, 2]]);
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert_eq!(parse_ply(b"").unwrap_err(), PlyFormatError::Empty);
        assert_eq!(parse_ply(b"plx\n").unwrap_err(), PlyFormatError::NotPly);
        let bad_index = CUBE_CORNER.replace("3 0 1 2", "3 0 1 7");
        assert!(matches!(
            parse_ply(bad_index.as_bytes()).unwrap_err(),
            PlyFormatError::BadIndex { vertex: 7, .. }
        ));
        let truncated = CUBE_CORNER.replace("3 0 1 2\n", "");
        assert!(matches!(
            parse_ply(truncated.as_bytes()).unwrap_err(),
            PlyFormatError::Truncated { .. }
        ));
        let huge = CUBE_CORNER.replace("element vertex 3", "element vertex 99999999999");
        assert!(parse_ply(huge.as_bytes()).is_err());
        let no_end = CUBE_CORNER.replace("end_header\n", "");
        assert!(matches!(
            parse_ply(no_end.as_bytes()).unwrap_err(),
            PlyFormatError::BadHeader { .. }
        ));
    }

    #[test]
    fn quads_triangulate_as_fans() {
        let m = Mesh {
            vertices: PointCloud::from_points(vec![[0.0; 3]; 4]),
            faces: vec![vec![0, 1, 2, 3]],
        };
        assert_eq!(
            m.triangles().collect::<Vec<_>>(),
            vec![[0, 1, 2], [0, 2, 3]]
        );
    }
}
