//! ICP (point-to-point and point-to-plane) with Open3D's semantics, and
//! `evaluate_registration`.
//!
//! Each iteration pairs every source point with its nearest target point closer than the maximum
//! correspondence distance, solves for the update (Kabsch for point-to-point; the linearized
//! 6-DoF least squares for point-to-plane) and stops when both fitness and inlier RMSE change by
//! less than their relative thresholds, or after `max_iterations`.
//!
//! Sums run over fixed chunks of 256 points (small enough to balance two threads on an object
//! crop), reduced in chunk order, so results are identical for any rayon thread count.
//!
//! Nearest neighbours are warm-started, exactly: each source point keeps its nearest target
//! point `j`, its distance and a lower bound on the distance to every other target point.
//! When the point then moves by `delta`, `j` is still the strict nearest if
//! `d_j + delta < d_other - delta`, and the search is skipped; the correspondences are the
//! ones a fresh search would find. Converging iterations move points by far less than the
//! gap between nearest and second nearest, so most searches go. A search that also finds the
//! second nearest costs more than a plain one, so a pass is warm-started only from the third on
//! and after a step that moved no point more than 0.5 mm (the measurements behind these
//! choices: scripts/BENCHMARKS.md).
//!
//! Searches that do run go to [`crate::nearest::NearestTree`], bounded by the correspondence
//! distance and started from the leaf that answered the same point in the pass before (or,
//! in a first pass or a single evaluation, the point before it).

use nalgebra::{Matrix6, Rotation3, Vector6};
use posepipe_cloud::cloud::is_finite;
use rayon::prelude::*;
use thiserror::Error;

use crate::nearest::Hint;
use crate::neighbors::NeighborIndex;
use crate::transform::{apply_f64, Transform};

/// Error metric minimized by ICP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum IcpMethod {
    PointToPoint,
    PointToPlane,
    /// Point-to-plane plus the photometric term of coloured ICP (Park et al. 2017), weighted
    /// by `lambda_geometric` (Open3D's `registration_colored_icp`).
    Colored,
}

impl IcpMethod {
    pub fn name(self) -> &'static str {
        match self {
            IcpMethod::PointToPoint => "point-to-point",
            IcpMethod::PointToPlane => "point-to-plane",
            IcpMethod::Colored => "colored",
        }
    }
}

impl std::str::FromStr for IcpMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "point-to-plane" => Ok(IcpMethod::PointToPlane),
            "point-to-point" => Ok(IcpMethod::PointToPoint),
            "colored" => Ok(IcpMethod::Colored),
            other => Err(format!(
                "`{other}` is not an ICP method (point-to-plane, point-to-point or colored)"
            )),
        }
    }
}

/// ICP settings (Open3D's ICPConvergenceCriteria plus the distance).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IcpParams {
    pub method: IcpMethod,
    /// Correspondences farther apart than this (metres) are ignored. Paper: 0.01.
    pub max_correspondence_m: f64,
    /// Stop when fitness changes by less than this...
    pub relative_fitness: f64,
    /// ...and inlier RMSE changes by less than this.
    pub relative_rmse: f64,
    pub max_iterations: usize,
    /// Also stop once an update rotates less than this (radians) and moves less than
    /// `update_translation_m` (small_gicp's criterion); 0 turns it off, as in Open3D.
    pub update_rotation_rad: f64,
    pub update_translation_m: f64,
    /// Coloured ICP: weight of the geometric term (the photometric one gets 1 - this).
    /// Open3D's default 0.968.
    pub lambda_geometric: f64,
    /// Levenberg-Marquardt damping of the point-to-plane / coloured step: the system's
    /// diagonal is scaled by 1 + this. 0 (Open3D) solves it as it is; a rotationally symmetric
    /// object (a can, a flashlight) leaves a direction of that system nearly free, and an
    /// undamped step along it can throw the pose metres off; 1e-3 bounds it and slows a
    /// well-posed solve negligibly.
    #[serde(default)]
    pub damping: f64,
}

impl Default for IcpParams {
    fn default() -> Self {
        IcpParams {
            method: IcpMethod::PointToPlane,
            max_correspondence_m: 0.01,
            relative_fitness: 1e-6,
            relative_rmse: 1e-6,
            max_iterations: 30,
            update_rotation_rad: 0.0,
            update_translation_m: 0.0,
            lambda_geometric: 0.968,
            damping: 0.0,
        }
    }
}

/// The outcome of a registration (ICP, or an evaluation of a given transform).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegistrationResult {
    pub target_from_source: Transform,
    /// Inlier correspondences / source points.
    pub fitness: f64,
    /// RMS distance of the inlier correspondences (metres).
    pub inlier_rmse: f64,
    /// Number of inlier correspondences.
    pub correspondences: usize,
    /// ICP iterations run (0 for an evaluation).
    pub iterations: usize,
}

/// Why ICP could not run.
#[derive(Debug, Error, PartialEq)]
pub enum IcpError {
    /// The source cloud has no finite points.
    #[error("source cloud has no finite points")]
    EmptySource,
    /// The target cloud has no finite points.
    #[error("target cloud has no finite points")]
    EmptyTarget,
    /// Point-to-plane needs target normals, one per target point.
    #[error("point-to-plane ICP needs target normals ({target} points, {normals} normals)")]
    MissingTargetNormals { target: usize, normals: usize },
    /// Coloured ICP needs a colour per source and target point and a gradient per target point.
    #[error("coloured ICP needs colours: {0}")]
    MissingColors(&'static str),
    /// A parameter is out of range.
    #[error("invalid parameter: {0}")]
    BadParameter(&'static str),
}

const CHUNK: usize = 256;

/// Set-up loops split across threads only in pieces this large (an object crop's set-up is
/// cheaper than waking a thread).
const SETUP_MIN_LEN: usize = 8192;

/// Per-chunk sums for one iteration.
#[derive(Clone, Copy)]
pub(crate) struct Sums {
    pub(crate) count: usize,
    pub(crate) err2: f64,
    // Point-to-point: centroids and cross-covariance.
    pub(crate) src: [f64; 3],
    pub(crate) tgt: [f64; 3],
    pub(crate) cross: [[f64; 3]; 3],
    // Point-to-plane: normal equations.
    pub(crate) jtj: [f64; 21],
    pub(crate) jtr: [f64; 6],
}

/// The 6-vector `[q x a, a]`: a residual's Jacobian row for the update `[rotation, translation]`
/// when the residual changes along `a` at the moved point `q`.
#[inline]
pub(crate) fn row(q: &[f64; 3], a: &[f64; 3]) -> [f64; 6] {
    [
        q[1] * a[2] - q[2] * a[1],
        q[2] * a[0] - q[0] * a[2],
        q[0] * a[1] - q[1] * a[0],
        a[0],
        a[1],
        a[2],
    ]
}

impl Sums {
    /// Adds one residual `r` with Jacobian row `j` to the normal equations.
    #[inline]
    pub(crate) fn add_row(&mut self, j: &[f64; 6], r: f64) {
        let mut k = 0;
        for a in 0..6 {
            for b in a..6 {
                self.jtj[k] += j[a] * j[b];
                k += 1;
            }
            self.jtr[a] += j[a] * r;
        }
    }

    /// Point-to-point's moments of one correspondence (moved source `q`, target `tp`).
    #[inline]
    pub(crate) fn add_point_pair(&mut self, q: &[f64; 3], tp: &[f64; 3]) {
        for k in 0..3 {
            self.src[k] += q[k];
            self.tgt[k] += tp[k];
            for l in 0..3 {
                self.cross[k][l] += tp[k] * q[l];
            }
        }
    }

    pub(crate) fn zero() -> Self {
        Sums {
            count: 0,
            err2: 0.0,
            src: [0.0; 3],
            tgt: [0.0; 3],
            cross: [[0.0; 3]; 3],
            jtj: [0.0; 21],
            jtr: [0.0; 6],
        }
    }

    fn add(&mut self, o: &Sums) {
        self.count += o.count;
        self.err2 += o.err2;
        for k in 0..3 {
            self.src[k] += o.src[k];
            self.tgt[k] += o.tgt[k];
            for l in 0..3 {
                self.cross[k][l] += o.cross[k][l];
            }
        }
        for k in 0..21 {
            self.jtj[k] += o.jtj[k];
        }
        for k in 0..6 {
            self.jtr[k] += o.jtr[k];
        }
    }
}

/// What coloured ICP needs besides the geometry: a colour per source and target point, and
/// the target's intensity gradients ([`crate::colored::color_gradients`]).
#[derive(Debug, Clone, Copy)]
pub struct Colors<'a> {
    pub source: &'a [[u8; 3]],
    pub target: &'a [[u8; 3]],
    pub target_gradients: &'a [[f64; 3]],
}

/// Coloured ICP's per-point data, aligned with the finite source points.
struct Photometric<'a> {
    source_intensity: Vec<f64>,
    target: &'a [[u8; 3]],
    gradients: &'a [[f64; 3]],
    sqrt_geometric: f64,
    sqrt_photometric: f64,
}

struct Problem<'a> {
    source: &'a [[f64; 3]],
    target: &'a [[f32; 3]],
    normals: Option<&'a [[f32; 3]]>,
    photometric: Option<Photometric<'a>>,
    index: &'a NeighborIndex,
    max_d2: f64,
    /// The searches' f32 bound: the correspondence distance, a little widened so rounding
    /// never hides a point the f64 test accepts.
    bound2: f32,
}

impl<'a> Problem<'a> {
    fn new(
        source: &'a [[f64; 3]],
        target: &'a [[f32; 3]],
        normals: Option<&'a [[f32; 3]]>,
        index: &'a NeighborIndex,
        max_correspondence_m: f64,
    ) -> Self {
        let max_d2 = max_correspondence_m.powi(2);
        Problem {
            source,
            target,
            normals,
            photometric: None,
            index,
            max_d2,
            bound2: (max_d2 * (1.0 + 1e-4)) as f32,
        }
    }
}

/// A source point's search state: where its last search started (`hint`), and for warm
/// starts the query it was made at, the nearest target point, its distance and a lower bound
/// on the distance to all other target points (metres).
#[derive(Clone, Copy)]
struct Warm {
    hint: Hint,
    query: [f64; 3],
    nearest: u32,
    d_nearest: f64,
    d_other: f64,
}

/// Largest last step (metres) after which the next pass is warm-started.
const WARM_STEP_M: f64 = 5e-4;

/// Slack for the f32 query and the f32 distances of the tree (far above their rounding).
const WARM_SLACK_M: f64 = 1e-6;

impl Warm {
    const NONE: Warm = Warm {
        hint: Hint::ROOT,
        query: [f64::NAN; 3],
        nearest: u32::MAX,
        d_nearest: 0.0,
        d_other: 0.0,
    };
}

impl Problem<'_> {
    /// The nearest target point of `q` (its f32 rounding `qf`) within the search bound: with
    /// `learn`, from `warm` when that proves it, else by a search that refreshes `warm`.
    #[inline]
    fn nearest(&self, q: &[f64; 3], qf: &[f32; 3], warm: &mut Warm, learn: bool) -> Option<u32> {
        if !learn {
            return self
                .index
                .nearest_within(qf, self.bound2, &mut warm.hint)
                .map(|n| n.index);
        }
        if warm.nearest != u32::MAX {
            let delta = ((q[0] - warm.query[0]).powi(2)
                + (q[1] - warm.query[1]).powi(2)
                + (q[2] - warm.query[2]).powi(2))
            .sqrt();
            if warm.d_nearest + delta + WARM_SLACK_M < warm.d_other - delta - WARM_SLACK_M {
                let tp = &self.target[warm.nearest as usize];
                warm.d_nearest = ((q[0] - tp[0] as f64).powi(2)
                    + (q[1] - tp[1] as f64).powi(2)
                    + (q[2] - tp[2] as f64).powi(2))
                .sqrt();
                warm.d_other -= delta;
                warm.query = *q;
                return Some(warm.nearest);
            }
        }
        #[cfg(test)]
        tests::SEARCHES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let Some((nb, second2)) = self
            .index
            .nearest_two_within(qf, self.bound2, &mut warm.hint)
        else {
            warm.nearest = u32::MAX;
            return None;
        };
        *warm = Warm {
            hint: warm.hint,
            query: *q,
            nearest: nb.index,
            d_nearest: (nb.dist2 as f64).sqrt(),
            d_other: (second2 as f64).sqrt(),
        };
        Some(nb.index)
    }

    /// Coloured ICP's two residuals of one correspondence (source point `i` moved to `q`,
    /// target point `j` at `tp`, `d = q - tp`). Out of line: the plain methods' loop stays
    /// small.
    #[inline(never)]
    fn add_colored(
        &self,
        s: &mut Sums,
        i: usize,
        j: usize,
        q: &[f64; 3],
        tp: &[f64; 3],
        d: &[f64; 3],
    ) {
        let ph = self.photometric.as_ref().expect("checked by icp()");
        let n = self.normals.expect("checked by icp()")[j];
        let n = [n[0] as f64, n[1] as f64, n[2] as f64];
        let dn = d[0] * n[0] + d[1] * n[1] + d[2] * n[2];
        let (wg, wp) = (ph.sqrt_geometric, ph.sqrt_photometric);
        s.add_row(&row(q, &n).map(|v| wg * v), wg * dn);
        // The source point projected on the target's tangent plane, and the target intensity
        // extrapolated there along the gradient.
        let g = ph.gradients[j];
        let proj = [q[0] - dn * n[0], q[1] - dn * n[1], q[2] - dn * n[2]];
        let predicted = crate::colored::intensity(&ph.target[j])
            + g[0] * (proj[0] - tp[0])
            + g[1] * (proj[1] - tp[1])
            + g[2] * (proj[2] - tp[2]);
        let gn = g[0] * n[0] + g[1] * n[1] + g[2] * n[2];
        // -g^T (I - n n^T)
        let gm = [0, 1, 2].map(|k| -(g[k] - gn * n[k]));
        let r = ph.source_intensity[i] - predicted;
        s.add_row(&row(q, &gm).map(|v| wp * v), wp * r);
    }

    /// Correspondences of the source moved by `t`, and the sums the solver needs. `state`
    /// (one entry per source point, kept across calls) holds each point's search hint and,
    /// with `learn`, its warm start.
    fn sums(
        &self,
        t: &Transform,
        method: Option<IcpMethod>,
        state: Option<&mut [Warm]>,
        learn: bool,
    ) -> Sums {
        let mut cold;
        let state = match state {
            Some(w) => w,
            None => {
                cold = (0..self.source.len())
                    .into_par_iter()
                    .with_min_len(SETUP_MIN_LEN)
                    .map(|_| Warm::NONE)
                    .collect::<Vec<_>>();
                &mut cold[..]
            }
        };
        let partial: Vec<Sums> = self
            .source
            .par_chunks(CHUNK)
            .zip(state.par_chunks_mut(CHUNK))
            .enumerate()
            .map(|(c, (chunk, warm))| {
                let mut s = Sums::zero();
                let mut last = Hint::ROOT;
                for (o, (p, w)) in chunk.iter().zip(warm).enumerate() {
                    let i = c * CHUNK + o;
                    let q = apply_f64(t, p);
                    let qf = [q[0] as f32, q[1] as f32, q[2] as f32];
                    // A point without a hint of its own (first pass, or a single evaluation)
                    // starts where the point before it was answered.
                    if w.hint == Hint::ROOT {
                        w.hint = last;
                    }
                    let found = self.nearest(&q, &qf, w, learn);
                    last = w.hint;
                    let Some(j) = found else {
                        continue;
                    };
                    let tp = &self.target[j as usize];
                    let tp = [tp[0] as f64, tp[1] as f64, tp[2] as f64];
                    let d = [q[0] - tp[0], q[1] - tp[1], q[2] - tp[2]];
                    let d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                    if d2 >= self.max_d2 {
                        continue;
                    }
                    s.count += 1;
                    s.err2 += d2;
                    match method {
                        Some(IcpMethod::PointToPoint) => s.add_point_pair(&q, &tp),
                        Some(IcpMethod::PointToPlane) => {
                            let n = self.normals.expect("checked by icp()")[j as usize];
                            let n = [n[0] as f64, n[1] as f64, n[2] as f64];
                            let r = d[0] * n[0] + d[1] * n[1] + d[2] * n[2];
                            s.add_row(&row(&q, &n), r);
                        }
                        Some(IcpMethod::Colored) => {
                            self.add_colored(&mut s, i, j as usize, &q, &tp, &d);
                        }
                        None => {}
                    }
                }
                s
            })
            .collect();
        let mut total = Sums::zero();
        for s in &partial {
            total.add(s);
        }
        total
    }
}

pub(crate) fn result_of(
    s: &Sums,
    n_source: usize,
    t: Transform,
    iterations: usize,
) -> RegistrationResult {
    RegistrationResult {
        target_from_source: t,
        fitness: s.count as f64 / n_source as f64,
        inlier_rmse: if s.count > 0 {
            (s.err2 / s.count as f64).sqrt()
        } else {
            0.0
        },
        correspondences: s.count,
        iterations,
    }
}

/// The update that best aligns the current correspondences (applied on the left).
pub(crate) fn solve(s: &Sums, method: IcpMethod, damping: f64) -> Option<Transform> {
    match method {
        IcpMethod::PointToPoint => {
            crate::transform::rigid_from_moments(s.count, s.src, s.tgt, &s.cross)
        }
        IcpMethod::PointToPlane | IcpMethod::Colored => {
            if s.count < 6 {
                return None;
            }
            let mut a = Matrix6::zeros();
            let mut k = 0;
            for r in 0..6 {
                for c in r..6 {
                    a[(r, c)] = s.jtj[k];
                    a[(c, r)] = s.jtj[k];
                    k += 1;
                }
            }
            for i in 0..6 {
                a[(i, i)] *= 1.0 + damping;
            }
            let b = -Vector6::from(s.jtr);
            let x = a.cholesky()?.solve(&b);
            // Open3D's TransformVector6dToMatrix4d: R = Rz(γ) Ry(β) Rx(α).
            let r = Rotation3::from_euler_angles(x[0], x[1], x[2]);
            Some(crate::transform::from_parts(r.matrix(), [x[3], x[4], x[5]]))
        }
    }
}

fn to_f64(points: &[[f32; 3]]) -> Vec<[f64; 3]> {
    points
        .par_iter()
        .with_min_len(SETUP_MIN_LEN)
        .filter(|p| is_finite(p))
        .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
        .collect()
}

/// Runs ICP from `init`. `target_index` must index `target`; `target_normals` is needed for
/// point-to-plane and coloured ICP. Non-finite source points are ignored (and do not count in
/// fitness).
pub fn icp(
    source: &[[f32; 3]],
    target: &[[f32; 3]],
    target_normals: Option<&[[f32; 3]]>,
    target_index: &NeighborIndex,
    init: &Transform,
    params: &IcpParams,
) -> Result<RegistrationResult, IcpError> {
    icp_with_colors(
        source,
        target,
        target_normals,
        target_index,
        None,
        init,
        params,
    )
}

/// [`icp`] with the colours coloured ICP needs (ignored by the other methods).
pub fn icp_with_colors(
    source: &[[f32; 3]],
    target: &[[f32; 3]],
    target_normals: Option<&[[f32; 3]]>,
    target_index: &NeighborIndex,
    colors: Option<Colors>,
    init: &Transform,
    params: &IcpParams,
) -> Result<RegistrationResult, IcpError> {
    if !(params.max_correspondence_m > 0.0 && params.max_correspondence_m.is_finite()) {
        return Err(IcpError::BadParameter(
            "max_correspondence_m must be positive",
        ));
    }
    let src = to_f64(source);
    if src.is_empty() {
        return Err(IcpError::EmptySource);
    }
    if target_index.is_empty() {
        return Err(IcpError::EmptyTarget);
    }
    if params.method != IcpMethod::PointToPoint
        && target_normals.map(<[_]>::len) != Some(target.len())
    {
        return Err(IcpError::MissingTargetNormals {
            target: target.len(),
            normals: target_normals.map_or(0, <[_]>::len),
        });
    }
    let mut problem = Problem::new(
        &src,
        target,
        target_normals,
        target_index,
        params.max_correspondence_m,
    );
    if params.method == IcpMethod::Colored {
        let c = colors.ok_or(IcpError::MissingColors("none given"))?;
        if c.source.len() != source.len() {
            return Err(IcpError::MissingColors("one per source point"));
        }
        if c.target.len() != target.len() || c.target_gradients.len() != target.len() {
            return Err(IcpError::MissingColors(
                "one colour and gradient per target point",
            ));
        }
        if !(0.0..=1.0).contains(&params.lambda_geometric) {
            return Err(IcpError::BadParameter("lambda_geometric must be in [0, 1]"));
        }
        problem.photometric = Some(Photometric {
            // Aligned with `src`: the finite source points.
            source_intensity: source
                .iter()
                .zip(c.source)
                .filter(|(p, _)| is_finite(p))
                .map(|(_, col)| crate::colored::intensity(col))
                .collect(),
            target: c.target,
            gradients: c.target_gradients,
            sqrt_geometric: params.lambda_geometric.sqrt(),
            sqrt_photometric: (1.0 - params.lambda_geometric).sqrt(),
        });
    }
    let mut t = *init;
    // Set-up in parallel too (a frame's state is 13 MB to fault in and fill).
    let mut warm: Vec<Warm> = (0..src.len())
        .into_par_iter()
        .with_min_len(SETUP_MIN_LEN)
        .map(|_| Warm::NONE)
        .collect();
    // Distance of the farthest source point from the origin: bounds a rotation's move.
    let extent = src
        .par_iter()
        .with_min_len(SETUP_MIN_LEN)
        .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
        .reduce(|| 0.0, f64::max);
    let mut sums = problem.sums(&t, Some(params.method), Some(&mut warm), false);
    let mut result = result_of(&sums, src.len(), t, 0);
    for it in 1..=params.max_iterations {
        let Some(update) = solve(&sums, params.method, params.damping) else {
            break;
        };
        t = update * t;
        // Warm starts pay once steps are small (the second-nearest distance they need costs
        // more than a plain search): when the last update moved no point by more than
        // WARM_STEP_M (rotation taken at the source's extent).
        let moved = crate::transform::translation_m(&update)
            + crate::transform::rotation_deg(&update).to_radians() * extent;
        let warm_pass = it >= 2 && moved < WARM_STEP_M;
        sums = problem.sums(&t, Some(params.method), Some(&mut warm), warm_pass);
        let prev = result;
        result = result_of(&sums, src.len(), t, it);
        if converged(&prev, &result, &update, params) {
            break;
        }
    }
    Ok(result)
}

/// ICP's stopping rule after an iteration that applied `update` and moved the result from
/// `prev` to `result`: fitness and inlier RMSE both changed by less than their thresholds
/// (Open3D's), or the update was smaller than `update_rotation_rad` and
/// `update_translation_m` (small_gicp's).
pub(crate) fn converged(
    prev: &RegistrationResult,
    result: &RegistrationResult,
    update: &Transform,
    params: &IcpParams,
) -> bool {
    ((prev.fitness - result.fitness).abs() < params.relative_fitness
        && (prev.inlier_rmse - result.inlier_rmse).abs() < params.relative_rmse)
        || (crate::transform::rotation_deg(update).to_radians() < params.update_rotation_rad
            && crate::transform::translation_m(update) < params.update_translation_m)
}

/// Fitness and inlier RMSE of `source` moved by `target_from_source` against `target`
/// (Open3D's evaluate_registration).
pub fn evaluate_registration(
    source: &[[f32; 3]],
    target: &[[f32; 3]],
    target_index: &NeighborIndex,
    max_correspondence_m: f64,
    target_from_source: &Transform,
) -> RegistrationResult {
    let src = to_f64(source);
    let problem = Problem::new(&src, target, None, target_index, max_correspondence_m);
    let s = problem.sums(target_from_source, None, None, false);
    result_of(&s, src.len().max(1), *target_from_source, 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transform::{from_axis_angle, pose_error};
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// Fresh searches of warm-started passes (all tests of this binary).
    pub(super) static SEARCHES: AtomicUsize = AtomicUsize::new(0);

    #[test]
    fn warm_started_searches_give_the_plain_correspondences() {
        let target =
            posepipe_cloud::synthetic::box_surface([0.0, 0.0, 0.9], [0.1, 0.15, 0.08], 0.003)
                .points;
        let idx = NeighborIndex::new(&target);
        let normals =
            crate::normals::estimate_normals(&target, &idx, &target, &Default::default()).normals;
        // A source sampled off the target's grid, so nearest and second nearest are close.
        let source: Vec<[f64; 3]> = target
            .iter()
            .map(|p| {
                [
                    p[0] as f64 + 0.0011,
                    p[1] as f64 - 0.0007,
                    p[2] as f64 + 0.0004,
                ]
            })
            .collect();
        let problem = Problem::new(&source, &target, Some(&normals), &idx, 0.02);
        let mut warm = vec![Warm::NONE; source.len()];
        let mut searches = Vec::new();
        // Moves shrinking from 2 mm to nothing (with a small turn about the box), then a jump.
        let c = from_axis_angle([1.0, 0.0, 0.0], 0.0, [0.0, 0.0, 0.9]);
        for (k, step) in [2e-3, 1e-3, 3e-4, 1e-4, 1e-5, 0.0, 5e-3].iter().enumerate() {
            let t = c
                * from_axis_angle([0.3, 1.0, 0.2], step * 2.0, [*step, -step, step / 2.0])
                * c.try_inverse().unwrap();
            let plain = problem.sums(&t, Some(IcpMethod::PointToPlane), None, false);
            let before = SEARCHES.load(Ordering::Relaxed);
            let warmed = problem.sums(&t, Some(IcpMethod::PointToPlane), Some(&mut warm), true);
            searches.push(SEARCHES.load(Ordering::Relaxed) - before);
            assert_eq!(plain.count, warmed.count, "step {k}");
            assert_eq!(plain.err2.to_bits(), warmed.err2.to_bits(), "step {k}");
            assert_eq!(
                plain.jtj.map(f64::to_bits),
                warmed.jtj.map(f64::to_bits),
                "step {k}"
            );
        }
        // The first pass searches everything; small steps skip most searches; the jump
        // searches again. (Other tests may search too, so these are upper bounds.)
        let n = source.len();
        assert!(searches[0] >= n, "{searches:?}");
        assert!(
            searches[4..6].iter().all(|s| *s < n / 4),
            "{searches:?} of {n}"
        );
    }

    #[test]
    fn recovers_a_small_move_of_a_box() {
        let target =
            posepipe_cloud::synthetic::box_surface([0.02, -0.01, 0.9], [0.1, 0.15, 0.08], 0.003)
                .points;
        // 3 degrees about the box centre, plus 5 mm.
        let about = |t: Transform| {
            let c = crate::transform::from_axis_angle([1.0, 0.0, 0.0], 0.0, [0.02, -0.01, 0.9]);
            c * t * c.try_inverse().unwrap()
        };
        let idx = NeighborIndex::new(&target);
        let normals =
            crate::normals::estimate_normals(&target, &idx, &target, &Default::default()).normals;
        // Point-to-point on a regular grid has local minima at grid shifts: give it a smaller
        // move than point-to-plane.
        for (method, deg, shift) in [
            (IcpMethod::PointToPlane, 3.0, 0.005),
            (IcpMethod::PointToPoint, 1.0, 0.001),
        ] {
            let truth = about(from_axis_angle(
                [0.2, 1.0, 0.3],
                f64::to_radians(deg),
                [shift, -shift, shift / 2.0],
            ));
            let inv = truth.try_inverse().unwrap();
            let source: Vec<[f32; 3]> = target
                .iter()
                .map(|p| crate::transform::apply(&inv, p))
                .collect();
            let params = IcpParams {
                method,
                max_correspondence_m: 0.02,
                max_iterations: 100,
                ..Default::default()
            };
            let r = icp(
                &source,
                &target,
                Some(&normals),
                &idx,
                &Transform::identity(),
                &params,
            )
            .unwrap();
            let (rot, tr) = pose_error(&truth, &r.target_from_source);
            assert!(
                rot < 0.05 && tr < 2e-4,
                "{method:?}: {rot} deg {tr} m {r:?}"
            );
            assert!(r.fitness > 0.99);
            let e = evaluate_registration(&source, &target, &idx, 0.02, &truth);
            assert!(e.fitness > 0.999 && e.inlier_rmse < 1e-5);
        }
    }

    #[test]
    fn bad_inputs_are_errors() {
        let idx = NeighborIndex::new(&[[0.0, 0.0, 1.0]]);
        let p = IcpParams::default();
        let i = Transform::identity();
        assert_eq!(
            icp(&[], &[[0.0, 0.0, 1.0]], None, &idx, &i, &p),
            Err(IcpError::EmptySource)
        );
        assert!(matches!(
            icp(&[[0.0; 3]], &[[0.0, 0.0, 1.0]], None, &idx, &i, &p),
            Err(IcpError::MissingTargetNormals { .. })
        ));
        let empty = NeighborIndex::new(&[]);
        assert_eq!(
            icp(&[[0.0; 3]], &[], None, &empty, &i, &p),
            Err(IcpError::EmptyTarget)
        );
    }
}
