//! The supporting plane: seeded RANSAC over sampled points, refit by least squares.

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::DetectParams;

/// A plane `n . x + d = 0` (unit `n`, turned so the camera side is positive) and the extent
/// of its inliers in plane coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub normal: [f64; 3],
    pub offset: f64,
    /// Inliers among the sampled points.
    pub inliers: usize,
    centre: [f64; 3],
    u: [f64; 3],
    v: [f64; 3],
    /// (min u, max u, min v, max v) of the inliers about `centre`.
    extent: [f64; 4],
}

fn v3(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

impl Plane {
    /// Signed distance (metres), positive on the camera's side.
    #[inline]
    pub fn distance(&self, q: &[f32; 3]) -> f64 {
        self.normal[0] * q[0] as f64
            + self.normal[1] * q[1] as f64
            + self.normal[2] * q[2] as f64
            + self.offset
    }

    /// True when `q` projects inside the inliers' extent grown by `margin_m`.
    #[inline]
    pub fn over(&self, q: &[f32; 3], margin_m: f64) -> bool {
        let d = [
            q[0] as f64 - self.centre[0],
            q[1] as f64 - self.centre[1],
            q[2] as f64 - self.centre[2],
        ];
        let a = d[0] * self.u[0] + d[1] * self.u[1] + d[2] * self.u[2];
        let b = d[0] * self.v[0] + d[1] * self.v[1] + d[2] * self.v[2];
        let [u0, u1, v0, v1] = self.extent;
        a >= u0 - margin_m && a <= u1 + margin_m && b >= v0 - margin_m && b <= v1 + margin_m
    }

    /// A level table `y_m` below the camera (OpenCV: +y down), for tests.
    #[cfg(test)]
    pub(crate) fn horizontal(y_m: f64) -> Plane {
        Plane {
            normal: [0.0, -1.0, 0.0],
            offset: y_m,
            inliers: 0,
            centre: [0.0, y_m, 1.0],
            u: [1.0, 0.0, 0.0],
            v: [0.0, 0.0, 1.0],
            extent: [-10.0, 10.0, -10.0, 10.0],
        }
    }

    /// Angle (degrees) between the normal and the camera's up axis (-y).
    pub fn tilt_deg(&self) -> f64 {
        (-self.normal[1]).clamp(-1.0, 1.0).acos().to_degrees()
    }
}

/// A normal and offset through `centre`, turned to face the camera at the origin.
fn facing(n: Vector3<f64>, centre: Vector3<f64>) -> Option<(Vector3<f64>, f64)> {
    let n = n.try_normalize(1e-12)?;
    let d = -n.dot(&centre);
    Some(if d < 0.0 { (-n, -d) } else { (n, d) })
}

fn tilt_ok(n: &Vector3<f64>, p: &DetectParams) -> bool {
    (-n[1]).clamp(-1.0, 1.0).acos().to_degrees() <= p.max_tilt_deg
}

/// The least-squares plane of `points` (the direction of least spread through the centroid).
fn refit(points: &[&[f32; 3]]) -> Option<(Vector3<f64>, Vector3<f64>)> {
    if points.len() < 3 {
        return None;
    }
    let c = points.iter().map(|p| v3(p)).sum::<Vector3<f64>>() / points.len() as f64;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = v3(p) - c;
        cov += d * d.transpose();
    }
    let e = SymmetricEigen::new(cov);
    let k = e.eigenvalues.imin();
    Some((e.eigenvectors.column(k).into_owned(), c))
}

/// The dominant plane of the sampled points facing up within the tilt limit (crate docs).
pub fn fit(samples: &[[f32; 3]], p: &DetectParams) -> Option<Plane> {
    let n = samples.len();
    let thr = p.plane_distance_m;
    let count = |normal: &Vector3<f64>, d: f64| {
        samples
            .iter()
            .filter(|q| (normal.dot(&v3(q)) + d).abs() < thr)
            .count()
    };
    // Each hypothesis draws from its own stream: the same planes for any thread count.
    let best = (0..p.plane_iterations)
        .into_par_iter()
        .filter_map(|h| {
            let mut rng = ChaCha8Rng::seed_from_u64(p.seed);
            rng.set_stream(h as u64);
            let (i, j, k) = (
                rng.random_range(0..n),
                rng.random_range(0..n),
                rng.random_range(0..n),
            );
            if i == j || j == k || i == k {
                return None;
            }
            let (a, b, c) = (v3(&samples[i]), v3(&samples[j]), v3(&samples[k]));
            let (normal, d) = facing((b - a).cross(&(c - a)), a)?;
            tilt_ok(&normal, p).then(|| (count(&normal, d), h, normal, d))
        })
        .max_by(|x, y| x.0.cmp(&y.0).then(y.1.cmp(&x.1)))?;
    let (_, _, mut normal, mut d) = best;
    // Least squares on the inliers, twice (the second on the refit's own inliers).
    let mut centre = Vector3::zeros();
    for _ in 0..2 {
        let inliers: Vec<&[f32; 3]> = samples
            .iter()
            .filter(|q| (normal.dot(&v3(q)) + d).abs() < thr)
            .collect();
        let (n2, c) = refit(&inliers)?;
        let (n2, d2) = facing(n2, c)?;
        (normal, d, centre) = (n2, d2, c);
    }
    if !tilt_ok(&normal, p) {
        return None;
    }
    let helper = if normal[0].abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = normal.cross(&helper).normalize();
    let v = normal.cross(&u);
    let mut extent = [f64::MAX, f64::MIN, f64::MAX, f64::MIN];
    let mut inliers = 0;
    for q in samples {
        let x = v3(q);
        if (normal.dot(&x) + d).abs() < thr {
            inliers += 1;
            let (a, b) = ((x - centre).dot(&u), (x - centre).dot(&v));
            extent = [
                extent[0].min(a),
                extent[1].max(a),
                extent[2].min(b),
                extent[3].max(b),
            ];
        }
    }
    Some(Plane {
        normal: [normal[0], normal[1], normal[2]],
        offset: d,
        inliers,
        centre: [centre[0], centre[1], centre[2]],
        u: [u[0], u[1], u[2]],
        v: [v[0], v[1], v[2]],
        extent,
    })
}
