//! ICP with projective association, for a start close to the answer (a tracked object a
//! frame later): the scene crop stays on the camera's pixel grid ([`PixelGrid`]) and each
//! moved model point is paired with the nearest scene point among the pixels around where it
//! projects (KinectFusion's association, widened to a window of [`WINDOW_M`] each side so a
//! point a few millimetres off its surface still finds it), instead of a k-d tree over a
//! prepared crop. A scene point's normal is fitted on the grid the first time it is paired
//! (PCA of the sampled pixels within `normal_radius_m`, oriented to the camera as
//! [`crate::normals`] does), so a crop costs no voxel grid, no tree and no normals of points
//! never paired.
//!
//! The update, the damping and the stopping rule are [`crate::icp`]'s (point-to-plane or
//! point-to-point; coloured ICP is refused). The loop is serial: an object's ~10^3 model
//! points cost less than waking a thread, and the answer depends on no thread count.

use posepipe_cloud::cloud::is_finite;
use posepipe_cloud::rgbd::Intrinsics;
use thiserror::Error;

use crate::icp::{
    converged, result_of, row, solve, IcpMethod, IcpParams, RegistrationResult, Sums,
};
use crate::normals::{covariance, orient, smallest_eigen};
use crate::transform::{apply_f64, Transform};

/// Half the side of the association window, metres at the moved point's depth (1 to
/// [`MAX_WINDOW_PX`] pixels): about two pixels at 1 m on a VGA depth camera.
pub const WINDOW_M: f64 = 0.002;
const MAX_WINDOW_PX: i64 = 4;
/// The most pixels a grid may span (a crop of a 4096 x 4096 image).
pub const MAX_PIXELS: i64 = 1 << 24;
/// A point farther than this from its pixel's centre (pixels) was not seen through the
/// intrinsics given.
const OFF_GRID_PX: f32 = 0.05;
/// Samples each way of a normal's pixel window (7 x 7 around the point).
const NORMAL_SAMPLES: i64 = 3;
/// Fewer samples than this in the normal radius: every pixel of it is taken.
const DENSE_BELOW: usize = 12;
/// A normal's reach in pixels at most (a point closer than the radius allows).
const MAX_REACH_PX: i64 = 32;

/// Why projective ICP could not run.
#[derive(Debug, Error, PartialEq)]
pub enum ProjectiveError {
    #[error("the scene crop has no finite point in front of the camera")]
    EmptyTarget,
    #[error("the model has no finite points")]
    EmptySource,
    #[error("intrinsics {0:?} are not a camera's (fx, fy > 0; all finite)")]
    BadIntrinsics([f32; 4]),
    #[error(
        "{off} of {total} scene points do not lie on the pixel grid of intrinsics {k:?} \
         (a crop taken through another camera?)"
    )]
    OffGrid {
        off: usize,
        total: usize,
        k: [f32; 4],
    },
    #[error("the scene crop spans {width} x {height} pixels (at most {MAX_PIXELS} in all)")]
    TooLarge { width: i64, height: i64 },
    #[error("projective ICP runs point-to-plane or point-to-point, not {0}")]
    Method(&'static str),
    #[error("invalid parameter: {0}")]
    BadParameter(&'static str),
}

/// A scene crop on its pixel grid: a point per pixel of the box the points span (NaN where
/// the camera measured no depth), with normals fitted on first use.
#[derive(Debug, Clone)]
pub struct PixelGrid {
    k: Intrinsics,
    /// The grid's first column and row in the image, and its size in pixels.
    u0: i64,
    v0: i64,
    width: i64,
    height: i64,
    points: Vec<[f32; 3]>,
    /// Cells holding a point.
    held: usize,
    /// NaN: not fitted yet.
    normals: Vec<[f32; 3]>,
    normal_radius_m: f32,
}

impl PixelGrid {
    /// The grid of `points` (camera frame, metres) seen through `k`: each point goes back to
    /// the pixel it was measured at (the first of two at one pixel is kept). Non-finite points
    /// and points behind the camera are left out; more than 1% of the points off the grid is
    /// an error (the crop was not taken through `k`).
    pub fn new(
        points: impl IntoIterator<Item = [f32; 3]>,
        k: Intrinsics,
        normal_radius_m: f32,
    ) -> Result<PixelGrid, ProjectiveError> {
        let ks = [k.fx, k.fy, k.cx, k.cy];
        if !(k.fx > 0.0 && k.fy > 0.0 && ks.iter().all(|v| v.is_finite())) {
            return Err(ProjectiveError::BadIntrinsics(ks));
        }
        if !(normal_radius_m > 0.0 && normal_radius_m.is_finite()) {
            return Err(ProjectiveError::BadParameter(
                "normal_radius_m must be positive",
            ));
        }
        let mut placed = Vec::new();
        let (mut total, mut off) = (0usize, 0usize);
        for p in points {
            if !is_finite(&p) {
                continue;
            }
            total += 1;
            let Some([u, v]) = k.project(p) else {
                off += 1;
                continue;
            };
            let (ur, vr) = (u.round(), v.round());
            if (u - ur).abs() > OFF_GRID_PX || (v - vr).abs() > OFF_GRID_PX {
                off += 1;
                continue;
            }
            placed.push((ur as i64, vr as i64, p));
        }
        if placed.is_empty() {
            return Err(ProjectiveError::EmptyTarget);
        }
        if off * 100 > total {
            return Err(ProjectiveError::OffGrid { off, total, k: ks });
        }
        let (mut u0, mut v0, mut u1, mut v1) = (i64::MAX, i64::MAX, i64::MIN, i64::MIN);
        for &(u, v, _) in &placed {
            (u0, v0, u1, v1) = (u0.min(u), v0.min(v), u1.max(u), v1.max(v));
        }
        let (width, height) = (u1 - u0 + 1, v1 - v0 + 1);
        if width.saturating_mul(height) > MAX_PIXELS {
            return Err(ProjectiveError::TooLarge { width, height });
        }
        let cells = (width * height) as usize;
        let mut grid = vec![[f32::NAN; 3]; cells];
        let mut held = 0;
        for (u, v, p) in placed {
            let cell = &mut grid[((v - v0) * width + (u - u0)) as usize];
            if !is_finite(cell) {
                *cell = p;
                held += 1;
            }
        }
        Ok(PixelGrid {
            k,
            u0,
            v0,
            width,
            height,
            points: grid,
            held,
            normals: vec![[f32::NAN; 3]; cells],
            normal_radius_m,
        })
    }

    /// The cell of image pixel `(u, v)` when it holds a point.
    #[inline]
    fn cell(&self, u: i64, v: i64) -> Option<usize> {
        let (c, r) = (u - self.u0, v - self.v0);
        if c < 0 || r < 0 || c >= self.width || r >= self.height {
            return None;
        }
        let i = (r * self.width + c) as usize;
        is_finite(&self.points[i]).then_some(i)
    }

    /// Points the grid holds.
    pub fn len(&self) -> usize {
        self.held
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The nearest grid point to `q` (camera frame) among the window of pixels around its
    /// projection, and the squared distance.
    fn nearest(&self, q: &[f64; 3]) -> Option<(usize, f64)> {
        if q[2].is_nan() || q[2] <= 1e-6 {
            return None;
        }
        let (fx, fy) = (self.k.fx as f64, self.k.fy as f64);
        let u = fx * q[0] / q[2] + self.k.cx as f64;
        let v = fy * q[1] / q[2] + self.k.cy as f64;
        // Far outside the grid (or not finite): nothing to pair with.
        let margin = MAX_WINDOW_PX as f64;
        let inside =
            |x: f64, lo: i64, n: i64| x >= (lo as f64 - margin) && x <= (lo + n) as f64 + margin;
        if !(inside(u, self.u0, self.width) && inside(v, self.v0, self.height)) {
            return None;
        }
        let (pu, pv) = (u.round() as i64, v.round() as i64);
        let w = ((WINDOW_M * fx / q[2]).ceil() as i64).clamp(1, MAX_WINDOW_PX);
        let mut best: Option<(usize, f64)> = None;
        for r in pv - w..=pv + w {
            for c in pu - w..=pu + w {
                let Some(i) = self.cell(c, r) else {
                    continue;
                };
                let p = &self.points[i];
                let d2 = (q[0] - p[0] as f64).powi(2)
                    + (q[1] - p[1] as f64).powi(2)
                    + (q[2] - p[2] as f64).powi(2);
                if best.is_none_or(|(_, b)| d2 < b) {
                    best = Some((i, d2));
                }
            }
        }
        best
    }

    /// The normal at cell `i`, fitted the first time: PCA of the points within the normal
    /// radius among pixels sampled around it (7 x 7), or among every pixel of the radius where
    /// fewer than [`DENSE_BELOW`] samples are in it (a surface seen at a grazing angle spans a
    /// few pixel rows, and sparse samples of it fall on a line); facing the camera; fewer than
    /// 3 such points give the direction to the camera, as [`crate::normals`] does.
    fn normal(&mut self, i: usize) -> [f32; 3] {
        if is_finite(&self.normals[i]) {
            return self.normals[i];
        }
        let c = self.points[i];
        let reach =
            ((self.normal_radius_m * self.k.fx / c[2]).ceil() as i64).clamp(1, MAX_REACH_PX);
        let step = (reach + NORMAL_SAMPLES - 1) / NORMAL_SAMPLES;
        let mut near =
            Vec::with_capacity(((2 * NORMAL_SAMPLES + 1) * (2 * NORMAL_SAMPLES + 1)) as usize);
        self.within_radius(i, step, reach / step, &mut near);
        if near.len() < DENSE_BELOW && step > 1 {
            near.clear();
            self.within_radius(i, 1, reach, &mut near);
        }
        let normal = if near.len() >= 3 {
            smallest_eigen(&covariance(near.iter())).0
        } else {
            [0.0; 3]
        };
        self.normals[i] = orient(normal, &c, &[0.0; 3]);
        self.normals[i]
    }

    /// The points within the normal radius of cell `i` among the pixels `step` apart, `count`
    /// steps each way.
    fn within_radius(&self, i: usize, step: i64, count: i64, near: &mut Vec<[f32; 3]>) {
        let c = self.points[i];
        let (col, row) = (i as i64 % self.width, i as i64 / self.width);
        let r2 = self.normal_radius_m * self.normal_radius_m;
        for dr in -count..=count {
            let rr = row + dr * step;
            if rr < 0 || rr >= self.height {
                continue;
            }
            for dc in -count..=count {
                let cc = col + dc * step;
                if cc < 0 || cc >= self.width {
                    continue;
                }
                let p = self.points[(rr * self.width + cc) as usize];
                let d2 = (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2);
                // NaN (no depth) compares false.
                if d2 <= r2 {
                    near.push(p);
                }
            }
        }
    }
}

/// The correspondences of `source` moved by `t` and the sums the solver needs.
fn sums(
    grid: &mut PixelGrid,
    source: &[[f64; 3]],
    t: &Transform,
    method: IcpMethod,
    max_d2: f64,
) -> Sums {
    let mut s = Sums::zero();
    for p in source {
        let q = apply_f64(t, p);
        let Some((j, d2)) = grid.nearest(&q) else {
            continue;
        };
        if d2 >= max_d2 {
            continue;
        }
        let tp = grid.points[j].map(f64::from);
        s.count += 1;
        s.err2 += d2;
        match method {
            IcpMethod::PointToPoint => s.add_point_pair(&q, &tp),
            _ => {
                let n = grid.normal(j).map(f64::from);
                let d = [q[0] - tp[0], q[1] - tp[1], q[2] - tp[2]];
                s.add_row(&row(&q, &n), d[0] * n[0] + d[1] * n[1] + d[2] * n[2]);
            }
        }
    }
    s
}

/// ICP of `source` (model frame) against the scene `grid` from `init` (`camera_from_model`),
/// with projective association; `params` as for [`crate::icp::icp`] (its method
/// point-to-plane or point-to-point). Fitness counts the finite source points.
pub fn projective_icp(
    source: &[[f32; 3]],
    grid: &mut PixelGrid,
    init: &Transform,
    params: &IcpParams,
) -> Result<RegistrationResult, ProjectiveError> {
    if params.method == IcpMethod::Colored {
        return Err(ProjectiveError::Method(params.method.name()));
    }
    if !(params.max_correspondence_m > 0.0 && params.max_correspondence_m.is_finite()) {
        return Err(ProjectiveError::BadParameter(
            "max_correspondence_m must be positive",
        ));
    }
    let src: Vec<[f64; 3]> = source
        .iter()
        .filter(|p| is_finite(p))
        .map(|p| p.map(f64::from))
        .collect();
    if src.is_empty() {
        return Err(ProjectiveError::EmptySource);
    }
    if grid.is_empty() {
        return Err(ProjectiveError::EmptyTarget);
    }
    let max_d2 = params.max_correspondence_m.powi(2);
    let mut t = *init;
    let mut s = sums(grid, &src, &t, params.method, max_d2);
    let mut result = result_of(&s, src.len(), t, 0);
    for it in 1..=params.max_iterations {
        let Some(update) = solve(&s, params.method, params.damping) else {
            break;
        };
        t = update * t;
        s = sums(grid, &src, &t, params.method, max_d2);
        let prev = result;
        result = result_of(&s, src.len(), t, it);
        if converged(&prev, &result, &update, params) {
            break;
        }
    }
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::icp::icp;
    use crate::neighbors::NeighborIndex;
    use crate::normals::estimate_normals;
    use crate::transform::{from_axis_angle, pose_error};

    const K: Intrinsics = Intrinsics::UW_KINECT;

    /// What a depth camera at the origin sees of a box (model frame: centred at the origin)
    /// at `camera_from_model`: the nearest surface point along each pixel's ray, found by
    /// ray-casting the six faces, in the pixels of `[u0, u1) x [v0, v1)`.
    fn render_box(half: [f64; 3], camera_from_model: &Transform, px: [i64; 4]) -> Vec<[f32; 3]> {
        let model_from_camera = camera_from_model.try_inverse().unwrap();
        let origin = apply_f64(&model_from_camera, &[0.0; 3]);
        let mut out = Vec::new();
        for v in px[2]..px[3] {
            for u in px[0]..px[1] {
                let ray_c = K.unproject(u as f32, v as f32, 1.0).map(f64::from);
                let far = apply_f64(&model_from_camera, &ray_c);
                let dir = [far[0] - origin[0], far[1] - origin[1], far[2] - origin[2]];
                let mut best = f64::INFINITY;
                for a in 0..3 {
                    for sign in [-1.0, 1.0] {
                        if dir[a].abs() < 1e-12 {
                            continue;
                        }
                        let s = (sign * half[a] - origin[a]) / dir[a];
                        let hit = [0, 1, 2].map(|k| origin[k] + s * dir[k]);
                        let inside = (0..3).all(|k| k == a || hit[k].abs() <= half[k]);
                        if s > 0.0 && inside && s < best {
                            best = s;
                        }
                    }
                }
                // `dir` is the ray of depth 1 in the camera frame: `best` is the depth.
                if best.is_finite() {
                    out.push(K.unproject(u as f32, v as f32, best as f32));
                }
            }
        }
        out
    }

    fn truth() -> Transform {
        from_axis_angle([0.3, 1.0, 0.2], 0.6, [0.02, 0.0, 0.8])
    }

    /// The model as a stored view: the box seen from the camera at the true pose, in the
    /// model frame, thinned to every third pixel.
    fn model_view(half: [f64; 3]) -> Vec<[f32; 3]> {
        let t = truth();
        let inv = t.try_inverse().unwrap();
        render_box(half, &t, [250, 390, 170, 310])
            .iter()
            .step_by(3)
            .map(|p| apply_f64(&inv, &p.map(f64::from)).map(|v| v as f32))
            .collect()
    }

    #[test]
    fn from_a_start_a_frame_off_it_reaches_the_pose_nearest_point_icp_reaches() {
        let half = [0.06, 0.04, 0.03];
        let scene = render_box(half, &truth(), [250, 390, 170, 310]);
        let model = model_view(half);
        let mut start = truth() * from_axis_angle([1.0, 0.0, 0.0], 0.03, [0.0; 3]);
        start[(0, 3)] += 0.004;
        start[(2, 3)] -= 0.003;
        let params = IcpParams::default();
        let mut grid = PixelGrid::new(scene.iter().copied(), K, 0.012).unwrap();
        assert_eq!(grid.len(), scene.len());
        let r = projective_icp(&model, &mut grid, &start, &params).unwrap();
        let (deg, m) = pose_error(&r.target_from_source, &truth());
        assert!(deg < 0.2 && m < 5e-4, "{deg} deg, {m} m");
        assert!(r.fitness > 0.95, "fitness {}", r.fitness);
        // Nearest-point ICP on the same crop with Open3D's normals lands on the same pose.
        let idx = NeighborIndex::new(&scene);
        let normals = estimate_normals(&scene, &idx, &scene, &Default::default()).normals;
        let nn = icp(&model, &scene, Some(&normals), &idx, &start, &params).unwrap();
        let (deg, m) = pose_error(&r.target_from_source, &nn.target_from_source);
        assert!(
            deg < 0.2 && m < 5e-4,
            "{deg} deg, {m} m from nearest-point ICP"
        );
    }

    #[test]
    fn a_start_off_by_more_than_the_correspondence_distance_finds_nothing() {
        let half = [0.06, 0.04, 0.03];
        let scene = render_box(half, &truth(), [250, 390, 170, 310]);
        let mut grid = PixelGrid::new(scene, K, 0.012).unwrap();
        let mut start = truth();
        start[(2, 3)] += 0.05;
        let r =
            projective_icp(&model_view(half), &mut grid, &start, &IcpParams::default()).unwrap();
        assert_eq!((r.correspondences, r.iterations), (0, 0));
        assert_eq!(r.fitness, 0.0);
    }

    #[test]
    fn points_from_another_camera_and_bad_inputs_are_named() {
        let scene = render_box([0.06, 0.04, 0.03], &truth(), [250, 390, 170, 310]);
        let other = Intrinsics { fx: 525.0, ..K };
        assert!(matches!(
            PixelGrid::new(scene.iter().copied(), other, 0.012),
            Err(ProjectiveError::OffGrid { .. })
        ));
        let zero = Intrinsics {
            fx: 0.0,
            fy: 0.0,
            cx: 0.0,
            cy: 0.0,
        };
        assert_eq!(
            PixelGrid::new(scene.iter().copied(), zero, 0.012).unwrap_err(),
            ProjectiveError::BadIntrinsics([0.0; 4])
        );
        assert_eq!(
            PixelGrid::new([[f32::NAN; 3]], K, 0.012).unwrap_err(),
            ProjectiveError::EmptyTarget
        );
        // Two points a few kilometres apart on the grid span too many pixels to hold.
        let far = [K.unproject(0.0, 0.0, 1.0), K.unproject(1e7, 1e7, 1.0)];
        assert!(matches!(
            PixelGrid::new(far, K, 0.012),
            Err(ProjectiveError::TooLarge { .. })
        ));
        let mut grid = PixelGrid::new(scene, K, 0.012).unwrap();
        let colored = IcpParams {
            method: IcpMethod::Colored,
            ..Default::default()
        };
        assert_eq!(
            projective_icp(&[[0.0; 3]], &mut grid, &truth(), &colored).unwrap_err(),
            ProjectiveError::Method("colored")
        );
        assert_eq!(
            projective_icp(&[[f32::NAN; 3]], &mut grid, &truth(), &Default::default()).unwrap_err(),
            ProjectiveError::EmptySource
        );
    }

    #[test]
    fn normals_on_the_grid_match_the_radius_normals() {
        let scene = render_box([0.06, 0.04, 0.03], &truth(), [250, 390, 170, 310]);
        let mut grid = PixelGrid::new(scene.iter().copied(), K, 0.012).unwrap();
        let idx = NeighborIndex::new(&scene);
        let params = crate::normals::NormalParams {
            search: crate::Search::Hybrid {
                radius_m: 0.012,
                max_nn: 100_000,
            },
            ..Default::default()
        };
        let reference = estimate_normals(&scene, &idx, &scene, &params);
        // Where the radius neighbourhood is one face (flat), both fit that face's plane.
        let (mut flat, mut close) = (0, 0);
        for ((p, n), curvature) in scene
            .iter()
            .zip(&reference.normals)
            .zip(&reference.curvature)
        {
            if *curvature > 1e-6 {
                continue;
            }
            flat += 1;
            let [u, v] = K.project(*p).unwrap();
            let i = grid.cell(u.round() as i64, v.round() as i64).unwrap();
            let g = grid.normal(i);
            let dot = g[0] * n[0] + g[1] * n[1] + g[2] * n[2];
            close += usize::from(dot > 0.9999);
        }
        assert!(flat * 2 > scene.len(), "{flat} of {} flat", scene.len());
        assert_eq!(close, flat);
    }
}
