//! The point-cloud type shared by every stage.
//!
//! Layout: struct-of-arrays. Each channel (positions, normals, colours, curvature, descriptor rows)
//! is one contiguous `Vec` of plain `#[repr(C)]`-compatible elements (`[f32; 3]`, `[u8; 3]`, `f32`).
//! Why: a stage that needs only positions (neighbour search, ICP) streams one dense array, and each
//! channel can be copied into (or viewed from) an iceoryx2 shared-memory slice as raw bytes with no
//! per-point re-packing; optional channels cost nothing when absent.
//!
//! Organized clouds keep `width * height` points in row-major pixel order; pixels without a
//! measurement hold NaN positions so `(col, row)` stays addressable.

/// Per-point descriptor rows (for example FPFH, 33 values per point), row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Descriptors {
    /// Field name as stored in files (`fpfh` for PCL's FPFHSignature33).
    pub name: String,
    /// Values per point.
    pub dim: usize,
    /// `len() == dim * point count`.
    pub values: Vec<f32>,
}

impl Descriptors {
    /// Row of point `i`.
    pub fn row(&self, i: usize) -> &[f32] {
        &self.values[i * self.dim..(i + 1) * self.dim]
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.values.len().checked_div(self.dim).unwrap_or(0)
    }
}

/// A point cloud in metres. See the module docs for the memory layout.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointCloud {
    /// Positions in metres; NaN marks an invalid pixel of an organized cloud.
    pub points: Vec<[f32; 3]>,
    /// Unit normals, same length as `points` when present.
    pub normals: Option<Vec<[f32; 3]>>,
    /// Surface variation λ0 / (λ0 + λ1 + λ2) of the normal estimate, same length when present.
    pub curvature: Option<Vec<f32>>,
    /// RGB8 colours, same length when present.
    pub colors: Option<Vec<[u8; 3]>>,
    /// Per-point descriptor rows, same number of rows when present.
    pub descriptors: Option<Descriptors>,
    /// Image width for organized clouds; `points.len()` for unorganized ones.
    pub width: u32,
    /// Image height for organized clouds; 1 for unorganized ones.
    pub height: u32,
}

/// Axis-aligned bounding box in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    pub min: [f32; 3],
    pub max: [f32; 3],
}

impl Aabb {
    /// Edge lengths along x, y and z.
    pub fn extent(&self) -> [f32; 3] {
        [
            self.max[0] - self.min[0],
            self.max[1] - self.min[1],
            self.max[2] - self.min[2],
        ]
    }
}

/// True when all three coordinates are finite.
#[inline]
pub fn is_finite(p: &[f32; 3]) -> bool {
    p[0].is_finite() && p[1].is_finite() && p[2].is_finite()
}

impl PointCloud {
    /// An unorganized cloud of the given positions.
    pub fn from_points(points: Vec<[f32; 3]>) -> Self {
        let width = points.len() as u32;
        PointCloud {
            points,
            width,
            height: 1,
            ..Default::default()
        }
    }

    /// Number of points, invalid ones included.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// True for an image-grid cloud (height > 1).
    pub fn is_organized(&self) -> bool {
        self.height > 1
    }

    /// Number of points with finite coordinates.
    pub fn finite_count(&self) -> usize {
        self.points.iter().filter(|p| is_finite(p)).count()
    }

    /// Bounding box of the finite points, `None` when there are none.
    pub fn bounding_box(&self) -> Option<Aabb> {
        let mut it = self.points.iter().filter(|p| is_finite(p));
        let first = *it.next()?;
        let mut b = Aabb {
            min: first,
            max: first,
        };
        for p in it {
            for k in 0..3 {
                b.min[k] = b.min[k].min(p[k]);
                b.max[k] = b.max[k].max(p[k]);
            }
        }
        Some(b)
    }

    /// Point at pixel `(col, row)` of an organized cloud.
    pub fn at(&self, col: u32, row: u32) -> Option<&[f32; 3]> {
        if col >= self.width || row >= self.height {
            return None;
        }
        self.points
            .get(row as usize * self.width as usize + col as usize)
    }

    /// Checks that every optional channel has one entry per point and that width x height matches.
    pub fn check_consistent(&self) -> Result<(), String> {
        let n = self.points.len();
        if self.width as usize * self.height as usize != n {
            return Err(format!(
                "width x height = {} x {} but {} points",
                self.width, self.height, n
            ));
        }
        let check = |name: &str, len: Option<usize>| match len {
            Some(l) if l != n => Err(format!("{name} has {l} entries for {n} points")),
            _ => Ok(()),
        };
        check("normals", self.normals.as_ref().map(Vec::len))?;
        check("curvature", self.curvature.as_ref().map(Vec::len))?;
        check("colors", self.colors.as_ref().map(Vec::len))?;
        if let Some(d) = &self.descriptors {
            if d.dim == 0 || d.values.len() != d.dim * n {
                return Err(format!(
                    "descriptor `{}` has {} values for {} points of dim {}",
                    d.name,
                    d.values.len(),
                    n,
                    d.dim
                ));
            }
        }
        Ok(())
    }

    /// A new unorganized cloud holding the points at `indices`, every channel carried along.
    pub fn select(&self, indices: &[usize]) -> PointCloud {
        let pick3 = |v: &Vec<[f32; 3]>| indices.iter().map(|&i| v[i]).collect::<Vec<_>>();
        PointCloud {
            points: pick3(&self.points),
            normals: self.normals.as_ref().map(pick3),
            curvature: self
                .curvature
                .as_ref()
                .map(|c| indices.iter().map(|&i| c[i]).collect()),
            colors: self
                .colors
                .as_ref()
                .map(|c| indices.iter().map(|&i| c[i]).collect()),
            descriptors: self.descriptors.as_ref().map(|d| Descriptors {
                name: d.name.clone(),
                dim: d.dim,
                values: indices
                    .iter()
                    .flat_map(|&i| d.row(i).iter().copied())
                    .collect(),
            }),
            width: indices.len() as u32,
            height: 1,
        }
    }

    /// The finite points only, as an unorganized cloud (all channels kept).
    pub fn finite_only(&self) -> PointCloud {
        let idx: Vec<usize> = (0..self.len())
            .filter(|&i| is_finite(&self.points[i]))
            .collect();
        self.select(&idx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bbox_skips_nan_and_select_keeps_channels() {
        let mut c = PointCloud::from_points(vec![
            [0.0, 1.0, 2.0],
            [f32::NAN, 0.0, 0.0],
            [-1.0, 3.0, 0.5],
        ]);
        c.colors = Some(vec![[1, 2, 3], [4, 5, 6], [7, 8, 9]]);
        let b = c.bounding_box().unwrap();
        assert_eq!(b.min, [-1.0, 1.0, 0.5]);
        assert_eq!(b.max, [0.0, 3.0, 2.0]);
        assert_eq!(c.finite_count(), 2);
        let f = c.finite_only();
        assert_eq!(f.colors.unwrap(), vec![[1, 2, 3], [7, 8, 9]]);
        assert!(c.check_consistent().is_ok());
        c.width = 2;
        assert!(c.check_consistent().is_err());
    }

    #[test]
    fn empty_cloud_has_no_box() {
        assert!(PointCloud::default().bounding_box().is_none());
    }
}
