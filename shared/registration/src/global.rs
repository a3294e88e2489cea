//! Global (coarse) registration on feature correspondences: RANSAC with Open3D's semantics and
//! Fast Global Registration (Zhou, Park, Koltun 2016). Both return a [`GlobalResult`] whose
//! `found` is false, with a reason, when the evidence is too weak: a pose is never reported as
//! found on fewer than `min_inliers` consistent correspondences.
//!
//! Determinism: RANSAC draws hypothesis `k` from its own SplitMix64 stream, seeded by a hash of
//! (seed, k), and evaluates hypotheses in fixed batches reduced in index order, so the result
//! depends on the seed and parameters but not on the thread count. (A ChaCha stream a
//! hypothesis cost its set-up and a 256-byte block for three draws: 28% of a worker's time.) FGR is deterministic given its seed (tuple test).

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_xoshiro::SplitMix64;
use rayon::prelude::*;
use thiserror::Error;

use crate::matching::Pair;
use crate::transform::{apply_f64, rigid_from_pairs, Transform};

/// The outcome of a coarse registration.
#[derive(Debug, Clone, PartialEq)]
pub struct GlobalResult {
    pub target_from_source: Transform,
    /// True when at least `min_inliers` correspondences agree with the pose.
    pub found: bool,
    /// Why not found (empty when found).
    pub reason: String,
    /// Correspondences within the inlier distance after the transform.
    pub inliers: usize,
    /// Correspondences considered.
    pub correspondences: usize,
    /// RMS distance of the inlier correspondences (metres).
    pub inlier_rmse: f64,
    /// RANSAC hypotheses drawn, or FGR iterations run.
    pub iterations: usize,
    /// Distinct refined poses, best first (the first is `target_from_source`): RANSAC keeps its
    /// `candidates` best hypotheses so a later geometric check (ICP fitness) can choose among
    /// poses the correspondences alone cannot tell apart.
    pub candidates: Vec<Transform>,
}

impl GlobalResult {
    /// The poses stage 3 starts from: the candidates, or the pose alone when there are none.
    pub fn starts(&self) -> Vec<Transform> {
        if self.candidates.is_empty() {
            vec![self.target_from_source]
        } else {
            self.candidates.clone()
        }
    }
}

/// Why a coarse registration could not run at all.
#[derive(Debug, Error, PartialEq)]
pub enum GlobalError {
    /// A correspondence refers to a point that does not exist.
    #[error("correspondence {index} refers to point {point} of a cloud with {len} points")]
    BadCorrespondence {
        index: usize,
        point: u32,
        len: usize,
    },
    /// A parameter is out of range.
    #[error("invalid parameter: {0}")]
    BadParameter(&'static str),
}

fn check(src: &[[f64; 3]], tgt: &[[f64; 3]], corr: &[Pair]) -> Result<(), GlobalError> {
    for (index, c) in corr.iter().enumerate() {
        if c[0] as usize >= src.len() {
            return Err(GlobalError::BadCorrespondence {
                index,
                point: c[0],
                len: src.len(),
            });
        }
        if c[1] as usize >= tgt.len() {
            return Err(GlobalError::BadCorrespondence {
                index,
                point: c[1],
                len: tgt.len(),
            });
        }
    }
    Ok(())
}

#[inline]
fn dist2(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

/// Inlier count and squared-error sum of `t` over the correspondences.
fn score(
    src: &[[f64; 3]],
    tgt: &[[f64; 3]],
    corr: &[Pair],
    t: &Transform,
    max_d2: f64,
) -> (usize, f64) {
    let mut n = 0;
    let mut e = 0.0;
    for c in corr {
        let d = dist2(apply_f64(t, &src[c[0] as usize]), tgt[c[1] as usize]);
        if d < max_d2 {
            n += 1;
            e += d;
        }
    }
    (n, e)
}

/// Re-estimates `t` from its inliers a few times (each round re-collects the inliers).
fn refine(
    src: &[[f64; 3]],
    tgt: &[[f64; 3]],
    corr: &[Pair],
    mut t: Transform,
    max_d2: f64,
) -> Transform {
    for _ in 0..3 {
        let inl = corr
            .iter()
            .filter(|c| dist2(apply_f64(&t, &src[c[0] as usize]), tgt[c[1] as usize]) < max_d2);
        match rigid_from_pairs(inl.map(|c| (src[c[0] as usize], tgt[c[1] as usize]))) {
            Some(n) => t = n,
            None => break,
        }
    }
    t
}

/// The poses of `best_first` that are not within 1 cm and 2 degrees of a better one, at most
/// `keep`.
fn distinct(best_first: impl IntoIterator<Item = Transform>, keep: usize) -> Vec<Transform> {
    let mut out: Vec<Transform> = Vec::new();
    for t in best_first {
        let near = out.iter().any(|c| {
            let (deg, m) = crate::transform::pose_error(c, &t);
            deg < 2.0 && m < 0.01
        });
        if !near && out.len() < keep.max(1) {
            out.push(t);
        }
    }
    out
}

fn finish(
    src: &[[f64; 3]],
    tgt: &[[f64; 3]],
    corr: &[Pair],
    t: Transform,
    max_d2: f64,
    min_inliers: usize,
    iterations: usize,
) -> GlobalResult {
    let (inliers, e) = score(src, tgt, corr, &t, max_d2);
    let found = inliers >= min_inliers.max(3);
    GlobalResult {
        target_from_source: t,
        found,
        reason: if found {
            String::new()
        } else {
            format!(
                "{inliers} consistent correspondences of {} (need {})",
                corr.len(),
                min_inliers.max(3)
            )
        },
        inliers,
        correspondences: corr.len(),
        inlier_rmse: if inliers > 0 {
            (e / inliers as f64).sqrt()
        } else {
            0.0
        },
        iterations,
        candidates: vec![t],
    }
}

fn not_found(corr: usize, reason: String) -> GlobalResult {
    GlobalResult {
        target_from_source: Transform::identity(),
        found: false,
        reason,
        inliers: 0,
        correspondences: corr,
        inlier_rmse: 0.0,
        iterations: 0,
        candidates: Vec::new(),
    }
}

/// RANSAC settings. `Default` is the practical setting; [`RansacParams::paper`] is the paper's.
/// (As config, the seed is not read: a launch config sets one seed for every coarse method.)
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RansacParams {
    /// Inlier distance (metres). Paper: 0.01.
    pub max_correspondence_m: f64,
    /// Edge-length checker: each edge of a sampled triangle in the source must be within this
    /// ratio of its edge in the target (Open3D: 0.9).
    pub edge_length_ratio: f64,
    /// Most hypotheses drawn.
    pub max_iterations: usize,
    /// Stop early once `(1 - w³)^k < 1 - confidence` for the best inlier ratio `w`.
    pub confidence: f64,
    /// Stop after this many hypotheses passed the checkers and were scored (the paper's
    /// "validation steps"); `None`: no such limit.
    pub max_validation: Option<usize>,
    /// Fewest consistent correspondences for `found`.
    pub min_inliers: usize,
    /// Best hypotheses kept as candidates (see [`GlobalResult::candidates`]).
    pub candidates: usize,
    #[serde(skip)]
    pub seed: u64,
}

impl Default for RansacParams {
    /// Practical default: 100k hypotheses with 0.999 confidence early exit.
    fn default() -> Self {
        RansacParams {
            max_correspondence_m: 0.01,
            edge_length_ratio: 0.9,
            max_iterations: 100_000,
            confidence: 0.999,
            max_validation: None,
            min_inliers: 3,
            candidates: 5,
            seed: 0,
        }
    }
}

impl RansacParams {
    /// The paper's setting (old Open3D RANSACConvergenceCriteria(4000000, 500)): up to 4,000,000
    /// hypotheses, stopping after 500 have passed the checkers; no confidence exit.
    pub fn paper() -> Self {
        RansacParams {
            max_iterations: 4_000_000,
            confidence: 1.0,
            max_validation: Some(500),
            ..Default::default()
        }
    }
}

const BATCH: usize = 512;

/// RANSAC over correspondences (ransac_n = 3, Kabsch per hypothesis, edge-length and distance
/// checkers, scored by inlier count then RMSE), then the best pose re-fitted to its inliers.
pub fn ransac(
    src: &[[f64; 3]],
    tgt: &[[f64; 3]],
    corr: &[Pair],
    params: &RansacParams,
) -> Result<GlobalResult, GlobalError> {
    check(src, tgt, corr)?;
    // Written so that NaN fails too.
    if params.max_correspondence_m.is_nan() || params.max_correspondence_m <= 0.0 {
        return Err(GlobalError::BadParameter(
            "max_correspondence_m must be positive",
        ));
    }
    if corr.len() < 3 {
        return Ok(not_found(
            corr.len(),
            format!("{} correspondences (need 3)", corr.len()),
        ));
    }
    let max_d2 = params.max_correspondence_m.powi(2);
    let ratio = params.edge_length_ratio;
    let n = corr.len();
    // (inliers, -error) compares best-first; ties keep the earlier hypothesis, so the order is
    // total and independent of threads. `top` holds the best hypotheses, best first.
    let keep = params.candidates.max(1);
    let mut top: Vec<(usize, f64, usize, Transform)> = Vec::with_capacity(keep + 1);
    let mut drawn = 0;
    let mut validated = 0;
    let mut needed = params.max_iterations;
    while drawn < needed.min(params.max_iterations) {
        let count = BATCH.min(params.max_iterations - drawn);
        let batch: Vec<Option<(usize, f64, usize, Transform)>> = (drawn..drawn + count)
            .into_par_iter()
            .map(|k| {
                let mut rng = hypothesis_rng(params.seed, k);
                let a = rng.random_range(0..n);
                let mut b = rng.random_range(0..n - 1);
                if b >= a {
                    b += 1;
                }
                let mut c = rng.random_range(0..n - 2);
                for x in [a.min(b), a.max(b)] {
                    if c >= x {
                        c += 1;
                    }
                }
                let ids = [corr[a], corr[b], corr[c]];
                // Edge-length checker.
                for (i, j) in [(0, 1), (0, 2), (1, 2)] {
                    let ls = dist2(src[ids[i][0] as usize], src[ids[j][0] as usize]).sqrt();
                    let lt = dist2(tgt[ids[i][1] as usize], tgt[ids[j][1] as usize]).sqrt();
                    if ls < lt * ratio || lt < ls * ratio {
                        return None;
                    }
                }
                let t =
                    rigid_from_pairs(ids.iter().map(|p| (src[p[0] as usize], tgt[p[1] as usize])))?;
                // Distance checker on the sample itself.
                if ids.iter().any(|p| {
                    dist2(apply_f64(&t, &src[p[0] as usize]), tgt[p[1] as usize]) >= max_d2
                }) {
                    return None;
                }
                let (inl, e) = score(src, tgt, corr, &t, max_d2);
                Some((inl, -e, k, t))
            })
            .collect();
        drawn += count;
        for h in batch.into_iter().flatten() {
            validated += 1;
            let at = top
                .iter()
                .position(|b| (h.0, h.1) > (b.0, b.1))
                .unwrap_or(top.len());
            if at < keep {
                top.insert(at, h);
                top.truncate(keep);
            }
            if params.max_validation.is_some_and(|m| validated >= m) {
                break;
            }
        }
        if params.max_validation.is_some_and(|m| validated >= m) {
            break;
        }
        if let Some(b) = top.first() {
            let w = b.0 as f64 / n as f64;
            if params.confidence < 1.0 && w > 0.0 {
                let k = (1.0 - params.confidence).ln() / (1.0 - w.powi(3)).ln();
                if k.is_finite() {
                    needed = (k.ceil() as usize).max(1);
                }
            }
        }
    }
    if top.is_empty() {
        return Ok(not_found(
            n,
            format!("no hypothesis of {drawn} passed the checkers"),
        ));
    }
    // Refine each kept hypothesis on its inliers; rank by refined inliers; drop near-duplicates
    // (within 1 cm and 2 degrees of a better one).
    let mut refined: Vec<(usize, f64, Transform)> = top
        .into_iter()
        .map(|(_, _, _, t)| {
            let r = refine(src, tgt, corr, t, max_d2);
            let (inl, e) = score(src, tgt, corr, &r, max_d2);
            (inl, -e, r)
        })
        .collect();
    refined.sort_by(|a, b| {
        (b.0, b.1)
            .partial_cmp(&(a.0, a.1))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let candidates = distinct(refined.into_iter().map(|(_, _, t)| t), keep);
    let mut result = finish(
        src,
        tgt,
        corr,
        candidates[0],
        max_d2,
        params.min_inliers,
        drawn,
    );
    result.candidates = candidates;
    Ok(result)
}

/// The random stream of RANSAC hypothesis `k`: cheap to start (one `u64` of state), and
/// at a hashed place in SplitMix64's sequence so hypotheses' draws do not overlap.
fn hypothesis_rng(seed: u64, k: usize) -> SplitMix64 {
    let mut hash = SplitMix64::seed_from_u64(seed ^ (k as u64).wrapping_mul(0xD1B5_4A32_D192_ED03));
    SplitMix64::seed_from_u64(hash.next_u64())
}

/// FGR settings (Open3D's FastGlobalRegistrationOption names). (As config, the seed is not
/// read: a launch config sets one seed for every coarse method.)
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FgrParams {
    /// Final Geman-McClure scale and inlier distance (metres). Paper: 0.01.
    pub max_correspondence_m: f64,
    /// Graduated non-convexity: the scale shrinks by this factor every 4 iterations.
    pub division_factor: f64,
    pub iterations: usize,
    /// Tuple test: edge ratio bound.
    pub tuple_scale: f64,
    pub max_tuples: usize,
    pub tuple_test: bool,
    pub min_inliers: usize,
    /// A result with fewer consistent correspondences than `confident_inliers` is run again
    /// from another tuple sample (the graduated non-convexity can settle in a wrong basin when
    /// few matches are right, as on noisy partial views), up to `runs` runs in all; the run
    /// with the most inliers wins.
    pub runs: usize,
    pub confident_inliers: usize,
    /// Distinct poses of the runs kept as candidates for stage 3 (see
    /// [`GlobalResult::candidates`]).
    pub candidates: usize,
    #[serde(skip)]
    pub seed: u64,
}

impl Default for FgrParams {
    fn default() -> Self {
        FgrParams {
            max_correspondence_m: 0.01,
            division_factor: 1.4,
            iterations: 64,
            tuple_scale: 0.95,
            max_tuples: 1000,
            tuple_test: true,
            min_inliers: 3,
            runs: 8,
            confident_inliers: 12,
            candidates: 5,
            seed: 0,
        }
    }
}

impl FgrParams {
    /// The paper's setting: 100 iterations, one run (no restarts), one candidate.
    pub fn paper() -> Self {
        FgrParams {
            iterations: 100,
            runs: 1,
            candidates: 1,
            ..Default::default()
        }
    }
}

/// Correspondences kept by FGR's tuple test: random triples whose three edge lengths agree
/// between source and target within `tuple_scale`, until `max_tuples` triples pass or
/// 100 x |corr| triples were tried.
pub fn tuple_test(
    src: &[[f64; 3]],
    tgt: &[[f64; 3]],
    corr: &[Pair],
    params: &FgrParams,
) -> Vec<Pair> {
    let n = corr.len();
    if n < 3 {
        return Vec::new();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    let mut out = Vec::new();
    let mut tuples = 0;
    let s = params.tuple_scale;
    for _ in 0..n * 100 {
        let ids = [
            rng.random_range(0..n),
            rng.random_range(0..n),
            rng.random_range(0..n),
        ];
        if ids[0] == ids[1] || ids[0] == ids[2] || ids[1] == ids[2] {
            continue;
        }
        let ok = [(0, 1), (0, 2), (1, 2)].iter().all(|&(i, j)| {
            let (ci, cj) = (corr[ids[i]], corr[ids[j]]);
            let ls = dist2(src[ci[0] as usize], src[cj[0] as usize]).sqrt();
            let lt = dist2(tgt[ci[1] as usize], tgt[cj[1] as usize]).sqrt();
            ls * s < lt && lt < ls / s
        });
        if ok {
            out.extend(ids.iter().map(|&i| corr[i]));
            tuples += 1;
            if tuples >= params.max_tuples {
                break;
            }
        }
    }
    out
}

/// Fast Global Registration: Geman-McClure robust alignment of the correspondences (after the
/// tuple test) with graduated non-convexity, in coordinates centred and scaled to unit size
/// for conditioning; inliers are then counted on all given correspondences. A run short of
/// `confident_inliers` is repeated from another tuple sample (up to `runs`), the most inliers
/// winning and the runs' distinct poses kept as candidates.
pub fn fgr(
    src: &[[f64; 3]],
    tgt: &[[f64; 3]],
    corr: &[Pair],
    params: &FgrParams,
) -> Result<GlobalResult, GlobalError> {
    let mut runs: Vec<GlobalResult> = Vec::new();
    for k in 0..params.runs.max(1) {
        // Each run's own tuple sample, the same whatever the thread count.
        let p = FgrParams {
            seed: params.seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            ..params.clone()
        };
        let r = fgr_once(src, tgt, corr, &p)?;
        let confident = r.inliers >= params.confident_inliers;
        runs.push(r);
        if confident {
            break;
        }
    }
    // Most inliers first (the earlier run on ties).
    runs.sort_by_key(|r| std::cmp::Reverse(r.inliers));
    let found: Vec<Transform> = runs
        .iter()
        .filter(|r| r.found)
        .map(|r| r.target_from_source)
        .collect();
    let mut best = runs.swap_remove(0);
    if !found.is_empty() {
        best.candidates = distinct(found, params.candidates);
    }
    best.iterations += runs.iter().map(|r| r.iterations).sum::<usize>();
    Ok(best)
}

/// One FGR run (Zhou, Park and Koltun 2016) from one tuple sample.
fn fgr_once(
    src: &[[f64; 3]],
    tgt: &[[f64; 3]],
    corr: &[Pair],
    params: &FgrParams,
) -> Result<GlobalResult, GlobalError> {
    check(src, tgt, corr)?;
    if params.max_correspondence_m.is_nan()
        || params.max_correspondence_m <= 0.0
        || params.division_factor.is_nan()
        || params.division_factor <= 1.0
    {
        return Err(GlobalError::BadParameter(
            "max_correspondence_m must be positive and division_factor above 1",
        ));
    }
    let used = if params.tuple_test {
        tuple_test(src, tgt, corr, params)
    } else {
        corr.to_vec()
    };
    if used.len() < 3 {
        return Ok(not_found(
            corr.len(),
            format!(
                "{} correspondences passed the tuple test (need 3)",
                used.len()
            ),
        ));
    }
    // Normalize: centre each cloud's used points, scale both by the largest radius.
    let mean = |pts: &mut dyn Iterator<Item = [f64; 3]>| {
        let (mut m, mut k) = ([0.0; 3], 0.0);
        for p in pts {
            for i in 0..3 {
                m[i] += p[i];
            }
            k += 1.0;
        }
        m.map(|v| v / k)
    };
    let ms = mean(&mut used.iter().map(|c| src[c[0] as usize]));
    let mt = mean(&mut used.iter().map(|c| tgt[c[1] as usize]));
    let centred: Vec<([f64; 3], [f64; 3])> = used
        .iter()
        .map(|c| {
            let (s, t) = (src[c[0] as usize], tgt[c[1] as usize]);
            (
                [s[0] - ms[0], s[1] - ms[1], s[2] - ms[2]],
                [t[0] - mt[0], t[1] - mt[1], t[2] - mt[2]],
            )
        })
        .collect();
    let scale = centred
        .iter()
        .map(|(s, t)| dist2(*s, [0.0; 3]).max(dist2(*t, [0.0; 3])))
        .fold(0.0, f64::max)
        .sqrt();
    if scale == 0.0 {
        return Ok(not_found(corr.len(), "all correspondences coincide".into()));
    }
    let pairs: Vec<([f64; 3], [f64; 3])> = centred
        .iter()
        .map(|(s, t)| (s.map(|v| v / scale), t.map(|v| v / scale)))
        .collect();
    let mu_end = (params.max_correspondence_m / scale).powi(2);
    let mut mu = 1.0f64;
    let mut t = Transform::identity();
    let mut iterations = 0;
    for it in 0..params.iterations {
        if it % 4 == 0 && mu > mu_end {
            mu = (mu / params.division_factor).max(mu_end);
        }
        let mut jtj = nalgebra::Matrix6::<f64>::zeros();
        let mut jtr = nalgebra::Vector6::<f64>::zeros();
        for (s, q) in &pairs {
            let p = apply_f64(&t, s);
            let r = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
            let w = (mu / (mu + r[0] * r[0] + r[1] * r[1] + r[2] * r[2])).powi(2);
            // Rows of the Jacobian of R(ω)p + τ at ω = 0 for each coordinate.
            let jac = [
                [0.0, p[2], -p[1], 1.0, 0.0, 0.0],
                [-p[2], 0.0, p[0], 0.0, 1.0, 0.0],
                [p[1], -p[0], 0.0, 0.0, 0.0, 1.0],
            ];
            for (row, rk) in jac.iter().zip(r) {
                let j = nalgebra::Vector6::from_row_slice(row);
                jtj += w * j * j.transpose();
                jtr += w * j * rk;
            }
        }
        let Some(chol) = jtj.cholesky() else { break };
        let x = chol.solve(&(-jtr));
        let r = nalgebra::Rotation3::from_scaled_axis(nalgebra::Vector3::new(x[0], x[1], x[2]));
        t = crate::transform::from_parts(r.matrix(), [x[3], x[4], x[5]]) * t;
        iterations = it + 1;
    }
    // Back to metres: p_t = mt + scale * T((p_s - ms) / scale).
    let r = t.fixed_view::<3, 3>(0, 0).into_owned();
    let tr = nalgebra::Vector3::new(t[(0, 3)], t[(1, 3)], t[(2, 3)]) * scale
        + nalgebra::Vector3::from(mt)
        - r * nalgebra::Vector3::from(ms);
    let metric = crate::transform::from_parts(&r, [tr[0], tr[1], tr[2]]);
    Ok(finish(
        src,
        tgt,
        corr,
        metric,
        params.max_correspondence_m.powi(2),
        params.min_inliers,
        iterations,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transform::{from_axis_angle, pose_error};

    /// 200 random points, a known move, 60% correct correspondences and 40% random ones.
    /// Source points, target points, correspondences, the true move.
    type Problem = (Vec<[f64; 3]>, Vec<[f64; 3]>, Vec<Pair>, Transform);

    fn problem(seed: u64) -> Problem {
        problem_with(seed, 0.6)
    }

    /// [`problem`] with a share `right` of the correspondences correct.
    fn problem_with(seed: u64, right: f64) -> Problem {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let src: Vec<[f64; 3]> = (0..200)
            .map(|_| {
                [
                    rng.random_range(-0.1..0.1),
                    rng.random_range(-0.1..0.1),
                    rng.random_range(-0.1..0.1),
                ]
            })
            .collect();
        let truth = from_axis_angle([0.3, -1.0, 0.5], 2.0, [0.2, -0.1, 0.8]);
        let tgt: Vec<[f64; 3]> = src.iter().map(|p| apply_f64(&truth, p)).collect();
        let corr = (0..200u32)
            .map(|i| {
                if rng.random_bool(right) {
                    [i, i]
                } else {
                    [i, rng.random_range(0..200)]
                }
            })
            .collect();
        (src, tgt, corr, truth)
    }

    #[test]
    fn ransac_and_fgr_recover_a_large_move() {
        let (src, tgt, corr, truth) = problem(1);
        let r = ransac(&src, &tgt, &corr, &RansacParams::default()).unwrap();
        let (deg, m) = pose_error(&truth, &r.target_from_source);
        assert!(r.found && deg < 0.01 && m < 1e-4, "ransac {deg} {m}");
        assert!(r.iterations < 1000, "confidence exit: {}", r.iterations);
        let f = fgr(&src, &tgt, &corr, &FgrParams::default()).unwrap();
        let (deg, m) = pose_error(&truth, &f.target_from_source);
        assert!(f.found && deg < 0.01 && m < 1e-4, "fgr {deg} {m}");
    }

    #[test]
    fn hypotheses_draw_from_distinct_streams() {
        // Neighbouring hypotheses and seeds must not share draws (SplitMix64 streams a
        // constant apart would).
        let mut first = std::collections::HashSet::new();
        for seed in 0..4 {
            for k in 0..5000 {
                assert!(
                    first.insert(hypothesis_rng(seed, k).next_u64()),
                    "seed {seed} k {k}"
                );
            }
        }
        let mut a = hypothesis_rng(0, 1);
        let mut b = hypothesis_rng(0, 2);
        let (a, b): (Vec<u64>, Vec<u64>) = (0..3).map(|_| (a.next_u64(), b.next_u64())).unzip();
        assert!(a.iter().all(|x| !b.contains(x)));
    }

    #[test]
    fn ransac_is_independent_of_thread_count() {
        let (src, tgt, corr, _) = problem(2);
        let p = RansacParams {
            seed: 9,
            ..Default::default()
        };
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| ransac(&src, &tgt, &corr, &p).unwrap());
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap()
            .install(|| ransac(&src, &tgt, &corr, &p).unwrap());
        assert_eq!(one, two);
    }

    #[test]
    fn weak_evidence_is_not_found() {
        let (src, tgt, _, _) = problem(3);
        let random: Vec<Pair> = (0..200u32).map(|i| [i, (i * 7 + 3) % 200]).collect();
        let r = ransac(
            &src,
            &tgt,
            &random,
            &RansacParams {
                min_inliers: 10,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(!r.found && !r.reason.is_empty());
        assert!(
            !ransac(&src, &tgt, &[[0, 0]], &RansacParams::default())
                .unwrap()
                .found
        );
        assert!(matches!(
            ransac(
                &src,
                &tgt,
                &[[0, 999], [1, 1], [2, 2]],
                &RansacParams::default()
            ),
            Err(GlobalError::BadCorrespondence { .. })
        ));
        assert!(!fgr(&src, &tgt, &[], &FgrParams::default()).unwrap().found);
    }

    #[test]
    fn fgr_runs_again_when_unsure_and_keeps_the_runs_poses_as_candidates() {
        let solved = |runs: usize| {
            (0..30u64)
                .filter(|&seed| {
                    let (src, tgt, corr, truth) = problem_with(seed, 0.06);
                    let params = FgrParams {
                        runs,
                        seed,
                        ..Default::default()
                    };
                    let r = fgr(&src, &tgt, &corr, &params).unwrap();
                    assert!(r.candidates.len() <= params.candidates);
                    let (deg, m) = pose_error(&truth, &r.target_from_source);
                    r.found && deg < 2.0 && m < 0.01
                })
                .count()
        };
        let (once, eight) = (solved(1), solved(8));
        assert!(
            eight > once,
            "one run solved {once} of 30, eight runs {eight}"
        );
        // A confident first run is not repeated: the same result as a single run.
        let (src, tgt, corr, _) = problem(3);
        let one = fgr(
            &src,
            &tgt,
            &corr,
            &FgrParams {
                runs: 1,
                ..Default::default()
            },
        )
        .unwrap();
        let many = fgr(&src, &tgt, &corr, &FgrParams::default()).unwrap();
        assert!(one.inliers >= FgrParams::default().confident_inliers);
        assert_eq!(one.target_from_source, many.target_from_source);
        assert_eq!(one.iterations, many.iterations);
    }
}
