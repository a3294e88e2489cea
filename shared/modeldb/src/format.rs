//! The database file. Little-endian; a 32-byte header then the payload:
//!
//! ```text
//! magic "PPMODELS" | version u32 | reserved u32 | payload length u64 | CRC-32 of payload u32 | u32 0
//! payload: preparation: voxel_m f64, normal_radius_m f32, fpfh_radius_m f32,
//!   objects u32, then per object: id u32, name length u32, name bytes padded to 4,
//!   views u32, then per view: camera_from_model 16 x f64 (row-major, metres),
//!   points u32, keypoints u32, feature dim u32, has_colors u32,
//!   positions 3n x f32, normals 3n x f32, colours 3n x u8 padded to 4 (if any),
//!   keypoint indices k x u32, features k*dim x f32
//! ```
//! Every count is checked against the bytes left before anything is allocated.

use std::path::{Path, PathBuf};

use nalgebra::Matrix4;
use posepipe_cloud::{Descriptors, PointCloud};
use posepipe_registration::pipeline::PrepareParams;
use thiserror::Error;

use crate::{ModelDb, Object, View};

const MAGIC: &[u8; 8] = b"PPMODELS";
/// Bumped whenever the layout changes; older files are refused with a clear message.
pub const VERSION: u32 = 2;

/// Why a database file could not be read or written.
#[derive(Debug, Error)]
pub enum DbError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Not a posepipe model database.
    #[error("{path}: not a posepipe model database (bad magic)")]
    NotDb { path: PathBuf },
    /// Written by another format version.
    #[error("{path}: database format version {found}, this build reads version {VERSION}; rebuild it with `posepipe build-db`")]
    Version { path: PathBuf, found: u32 },
    /// The payload does not match its checksum or length.
    #[error("{path}: corrupt: {reason}")]
    Corrupt { path: PathBuf, reason: String },
}

fn put_u32(b: &mut Vec<u8>, v: u32) {
    b.extend(v.to_le_bytes());
}

fn pad4(b: &mut Vec<u8>) {
    while b.len() % 4 != 0 {
        b.push(0);
    }
}

/// Serializes the database.
pub fn encode(db: &ModelDb) -> Vec<u8> {
    let mut p = Vec::new();
    p.extend(db.prepare.voxel_m.to_le_bytes());
    p.extend(db.prepare.normal_radius_m.to_le_bytes());
    p.extend(db.prepare.fpfh_radius_m.to_le_bytes());
    put_u32(&mut p, db.objects.len() as u32);
    for o in &db.objects {
        put_u32(&mut p, o.id);
        put_u32(&mut p, o.name.len() as u32);
        p.extend(o.name.as_bytes());
        pad4(&mut p);
        put_u32(&mut p, o.views.len() as u32);
        for v in &o.views {
            for r in 0..4 {
                for c in 0..4 {
                    p.extend(v.camera_from_model[(r, c)].to_le_bytes());
                }
            }
            let n = v.fine.len();
            put_u32(&mut p, n as u32);
            put_u32(&mut p, v.keypoints.len() as u32);
            put_u32(&mut p, v.features.dim as u32);
            put_u32(&mut p, v.fine.colors.is_some() as u32);
            p.extend(v.fine.points.iter().flatten().flat_map(|x| x.to_le_bytes()));
            let zero = vec![[0f32; 3]; n];
            p.extend(
                v.fine
                    .normals
                    .as_ref()
                    .unwrap_or(&zero)
                    .iter()
                    .flatten()
                    .flat_map(|x| x.to_le_bytes()),
            );
            if let Some(c) = &v.fine.colors {
                p.extend(c.iter().flatten());
                pad4(&mut p);
            }
            p.extend(v.keypoints.iter().flat_map(|k| k.to_le_bytes()));
            p.extend(v.features.values.iter().flat_map(|x| x.to_le_bytes()));
        }
    }
    let mut out = Vec::with_capacity(32 + p.len());
    out.extend(MAGIC);
    put_u32(&mut out, VERSION);
    put_u32(&mut out, 0);
    out.extend((p.len() as u64).to_le_bytes());
    put_u32(&mut out, crc32fast::hash(&p));
    put_u32(&mut out, 0);
    out.extend(p);
    out
}

/// Writes the database file.
pub fn save(path: impl AsRef<Path>, db: &ModelDb) -> Result<(), DbError> {
    let path = path.as_ref();
    std::fs::write(path, encode(db)).map_err(|source| DbError::Io {
        path: path.to_owned(),
        source,
    })
}

struct Cursor<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], String> {
        if n > self.b.len() - self.pos {
            return Err(format!(
                "{what} needs {n} bytes at offset {} but {} remain",
                self.pos,
                self.b.len() - self.pos
            ));
        }
        let s = &self.b[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u32(&mut self, what: &str) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4, what)?.try_into().unwrap()))
    }
    fn f32s(&mut self, n: usize, what: &str) -> Result<Vec<f32>, String> {
        let bytes = n
            .checked_mul(4)
            .ok_or_else(|| format!("{what}: count overflows"))?;
        Ok(self
            .take(bytes, what)?
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect())
    }
    fn triples(&mut self, n: usize, what: &str) -> Result<Vec<[f32; 3]>, String> {
        Ok(self
            .f32s(n.checked_mul(3).ok_or("count overflows")?, what)?
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect())
    }
    fn align4(&mut self) {
        self.pos = self.pos.div_ceil(4) * 4;
        self.pos = self.pos.min(self.b.len());
    }
}

/// The largest voxel or radius a database may declare: past any object it could describe.
const MAX_PREPARE_SIZE_M: f64 = 1.0;

fn decode_payload(p: &[u8]) -> Result<ModelDb, String> {
    let mut c = Cursor { b: p, pos: 0 };
    let voxel_m = f64::from_le_bytes(c.take(8, "preparation")?.try_into().unwrap());
    let sizes = c.f32s(2, "preparation")?;
    let prepare = PrepareParams {
        voxel_m,
        normal_radius_m: sizes[0],
        fpfh_radius_m: sizes[1],
        viewpoint: [0.0; 3],
    };
    // A CRC only says the bytes are the ones written: the values are checked as well.
    let size_ok = |v: f64| v > 0.0 && v <= MAX_PREPARE_SIZE_M;
    if !(size_ok(voxel_m) && sizes.iter().all(|&v| size_ok(v as f64))) {
        return Err(format!(
            "preparation sizes must be in (0, {MAX_PREPARE_SIZE_M}] m: voxel {voxel_m} m, radii {sizes:?} m"
        ));
    }
    let n_obj = c.u32("object count")?;
    let mut objects = Vec::new();
    for oi in 0..n_obj {
        let id = c.u32("object id")?;
        let len = c.u32("name length")? as usize;
        let name = String::from_utf8(c.take(len, "name")?.to_vec())
            .map_err(|_| format!("object {oi}: name is not UTF-8"))?;
        c.align4();
        let n_views = c.u32("view count")?;
        let mut views = Vec::new();
        for vi in 0..n_views {
            let what = |s: &str| format!("object {id} view {vi}: {s}");
            let m: Vec<f64> = c
                .take(128, &what("pose"))?
                .chunks_exact(8)
                .map(|x| f64::from_le_bytes(x.try_into().unwrap()))
                .collect();
            let camera_from_model = Matrix4::from_row_slice(&m);
            let bottom = [m[12], m[13], m[14], m[15]];
            if m.iter().any(|x| !x.is_finite()) || bottom != [0.0, 0.0, 0.0, 1.0] {
                return Err(what("pose is not a finite rigid transform"));
            }
            let n = c.u32(&what("point count"))? as usize;
            let k = c.u32(&what("keypoint count"))? as usize;
            let dim = c.u32(&what("feature dim"))? as usize;
            let has_colors = c.u32(&what("colour flag"))? == 1;
            let points = c.triples(n, &what("positions"))?;
            let normals = c.triples(n, &what("normals"))?;
            if let Some(i) = points.iter().position(|p| p.iter().any(|x| !x.is_finite())) {
                return Err(what(&format!("point {i} is not finite")));
            }
            if let Some(i) = normals
                .iter()
                .position(|p| p.iter().any(|x| !x.is_finite()))
            {
                return Err(what(&format!("normal {i} is not finite")));
            }
            let colors = if has_colors {
                let raw = c.take(n.checked_mul(3).ok_or("count overflows")?, &what("colours"))?;
                c.align4();
                Some(raw.chunks_exact(3).map(|x| [x[0], x[1], x[2]]).collect())
            } else {
                None
            };
            let keypoints: Vec<u32> = c
                .take(
                    k.checked_mul(4).ok_or("count overflows")?,
                    &what("keypoints"),
                )?
                .chunks_exact(4)
                .map(|x| u32::from_le_bytes(x.try_into().unwrap()))
                .collect();
            if let Some(bad) = keypoints.iter().find(|&&i| i as usize >= n) {
                return Err(what(&format!("keypoint {bad} but {n} points")));
            }
            let values = c.f32s(
                k.checked_mul(dim).ok_or("count overflows")?,
                &what("features"),
            )?;
            if values.iter().any(|x| !x.is_finite()) {
                return Err(what("a feature value is not finite"));
            }
            let mut fine = PointCloud::from_points(points);
            fine.normals = Some(normals);
            fine.colors = colors;
            views.push(View {
                camera_from_model,
                fine,
                keypoints,
                features: Descriptors {
                    name: "fpfh".into(),
                    dim,
                    values,
                },
            });
        }
        objects.push(Object { id, name, views });
    }
    if c.pos != p.len() {
        return Err(format!(
            "{} bytes left after the last object",
            p.len() - c.pos
        ));
    }
    Ok(ModelDb { prepare, objects })
}

/// Why bytes are not a valid database (what [`load`] reports with the file name).
#[derive(Debug, PartialEq, Eq)]
pub enum DecodeError {
    NotDb,
    Version(u32),
    Corrupt(String),
}

/// Decodes database bytes: checks magic, version, length and CRC before decoding the payload.
pub fn decode(bytes: &[u8]) -> Result<ModelDb, DecodeError> {
    if bytes.len() < 32 || &bytes[..8] != MAGIC {
        return Err(DecodeError::NotDb);
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
    if version != VERSION {
        return Err(DecodeError::Version(version));
    }
    let len = u64::from_le_bytes(bytes[16..24].try_into().unwrap());
    let crc = u32::from_le_bytes(bytes[24..28].try_into().unwrap());
    let payload = &bytes[32..];
    if payload.len() as u64 != len {
        return Err(DecodeError::Corrupt(format!(
            "header says {len} payload bytes, file has {}",
            payload.len()
        )));
    }
    if crc32fast::hash(payload) != crc {
        return Err(DecodeError::Corrupt("checksum mismatch".into()));
    }
    decode_payload(payload).map_err(DecodeError::Corrupt)
}

/// Reads a database file.
pub fn load(path: impl AsRef<Path>) -> Result<ModelDb, DbError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|source| DbError::Io {
        path: path.to_owned(),
        source,
    })?;
    decode(&bytes).map_err(|e| match e {
        DecodeError::NotDb => DbError::NotDb {
            path: path.to_owned(),
        },
        DecodeError::Version(found) => DbError::Version {
            path: path.to_owned(),
            found,
        },
        DecodeError::Corrupt(reason) => DbError::Corrupt {
            path: path.to_owned(),
            reason,
        },
    })
}
