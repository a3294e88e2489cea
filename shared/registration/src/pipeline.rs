//! The paper's stages 2 and 3 for one object: prepare clouds (downsample, normals, keypoints,
//! FPFH), register each stored view to the scene crop with RANSAC or FGR, keep the view with the
//! most inliers, refine it with ICP. One call, [`register_views`], runs it; the parts stay
//! public for callers that cache prepared views (the model database) or run stages 2 and 3 in
//! different processes: [`coarse_view`] per view, then [`refine_view`] from explicit starts.
//!
//! Levels: the *fine* cloud (voxel grid of `voxel_m / 2`, with normals) is the FPFH support and
//! the ICP cloud; *keypoints* are real points of it kept by uniform sampling at `voxel_m`
//! (the paper: 1 cm), described by FPFH over the fine neighbourhoods (5 cm radius).

use std::ops::Deref;
use std::sync::OnceLock;
use std::time::Instant;

use posepipe_cloud::{Descriptors, PointCloud};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::colored::color_gradients;
use crate::downsample::{uniform_sampling, voxel_down_sample};
use crate::fpfh::{compute_fpfh, FpfhParams};
use crate::global::{fgr, ransac, FgrParams, GlobalError, GlobalResult, RansacParams};
use crate::grid::RadiusIndex;
use crate::icp::{icp_with_colors, Colors, IcpError, IcpMethod, IcpParams, RegistrationResult};
use crate::matching::match_features;
use crate::neighbors::{NeighborIndex, Search};
use crate::normals::{estimate_normals, NormalParams};
use crate::transform::Transform;
use crate::turns::{search, Surface, TurnParams, Turned};

/// How clouds are prepared. Defaults are the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PrepareParams {
    /// Keypoint spacing (metres); the fine cloud uses half of it. Paper: 0.01.
    pub voxel_m: f64,
    /// Normal neighbourhood radius (metres), with at most 30 neighbours. Default 0.02.
    pub normal_radius_m: f32,
    /// FPFH radius (metres), with at most 100 neighbours. Paper: 0.05.
    pub fpfh_radius_m: f32,
    /// Normals face this point unless the input carries normals, whose orientation then wins.
    /// (A scene crop's camera is at the origin; a stored view's eye is set per view.)
    #[serde(skip)]
    pub viewpoint: [f32; 3],
}

impl Default for PrepareParams {
    fn default() -> Self {
        PrepareParams {
            voxel_m: 0.01,
            normal_radius_m: 0.02,
            fpfh_radius_m: 0.05,
            viewpoint: [0.0; 3],
        }
    }
}

/// A cloud at the fine level (voxel grid at half the keypoint spacing, with normals) and its
/// nearest-point index, built on first use: what ICP registers against.
pub struct Fine {
    pub cloud: PointCloud,
    index: OnceLock<NeighborIndex>,
}

impl Fine {
    pub fn new(cloud: PointCloud) -> Fine {
        Fine {
            cloud,
            index: OnceLock::new(),
        }
    }

    /// The neighbour index of the cloud.
    pub fn index(&self) -> &NeighborIndex {
        self.index
            .get_or_init(|| NeighborIndex::new(&self.cloud.points))
    }

    pub fn into_cloud(self) -> PointCloud {
        self.cloud
    }
}

impl Deref for Fine {
    type Target = PointCloud;
    fn deref(&self) -> &PointCloud {
        &self.cloud
    }
}

/// Milliseconds of each preparation step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PrepareTimings {
    pub downsample_ms: f64,
    pub normals_ms: f64,
    pub fpfh_ms: f64,
}

/// A cloud ready for registration.
pub struct Prepared {
    /// Fine cloud with normals (the FPFH support and the ICP cloud).
    pub fine: Fine,
    /// Indices into `fine`.
    pub keypoints: Vec<usize>,
    /// One FPFH row per keypoint.
    pub features: Descriptors,
    pub timings: PrepareTimings,
}

impl Prepared {
    /// A prepared cloud from stored parts (the model database): `fine` with normals,
    /// `keypoints` into it and one feature row per keypoint.
    pub fn from_parts(fine: PointCloud, keypoints: Vec<usize>, features: Descriptors) -> Prepared {
        Prepared {
            fine: Fine::new(fine),
            keypoints,
            features,
            timings: PrepareTimings::default(),
        }
    }
}

/// Why a cloud could not be prepared.
#[derive(Debug, Error, PartialEq)]
pub enum PrepareError {
    /// Too few finite points for normals and features.
    #[error("{points} finite points after downsampling (need at least {needed})")]
    TooFewPoints { points: usize, needed: usize },
    /// A size parameter is not a positive number.
    #[error("invalid parameter: {0}")]
    BadParameter(&'static str),
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// The fine level alone (voxel grid at half the keypoint spacing, with normals): what ICP
/// needs. Returns the cloud and the times of downsampling and normals (`fpfh_ms` 0).
pub fn prepare_fine(
    cloud: &PointCloud,
    params: &PrepareParams,
) -> Result<(PointCloud, PrepareTimings), PrepareError> {
    if !(params.voxel_m > 0.0 && params.normal_radius_m > 0.0 && params.fpfh_radius_m > 0.0) {
        return Err(PrepareError::BadParameter(
            "voxel, normal radius and FPFH radius must be positive",
        ));
    }
    let t0 = Instant::now();
    let mut fine = voxel_down_sample(cloud, params.voxel_m / 2.0);
    let t_down = ms(t0);
    if fine.len() < 10 {
        return Err(PrepareError::TooFewPoints {
            points: fine.len(),
            needed: 10,
        });
    }
    let t1 = Instant::now();
    // A grid for the normals' fixed-radius neighbourhoods (measured faster than the tree there).
    let normal_index = RadiusIndex::new(&fine.points, params.normal_radius_m);
    let np = NormalParams {
        search: Search::Hybrid {
            radius_m: params.normal_radius_m,
            max_nn: 30,
        },
        viewpoint: params.viewpoint,
    };
    let mut est = estimate_normals(&fine.points, &normal_index, &fine.points, &np);
    if let Some(given) = &fine.normals {
        // Keep the orientation the input carried (as Open3D does when normals exist).
        for (n, g) in est.normals.iter_mut().zip(given) {
            if n[0] * g[0] + n[1] * g[1] + n[2] * g[2] < 0.0 {
                *n = n.map(|v| -v);
            }
        }
    }
    fine.normals = Some(est.normals);
    fine.curvature = Some(est.curvature);
    Ok((
        fine,
        PrepareTimings {
            downsample_ms: t_down,
            normals_ms: ms(t1),
            fpfh_ms: 0.0,
        },
    ))
}

/// Downsample, normals, keypoints and FPFH for one cloud.
pub fn prepare(cloud: &PointCloud, params: &PrepareParams) -> Result<Prepared, PrepareError> {
    let (fine, mut timings) = prepare_fine(cloud, params)?;
    let t2 = Instant::now();
    let keypoints = uniform_sampling(&fine.points, params.voxel_m as f32);
    let fine = Fine::new(fine);
    // FPFH's 100 nearest lie well inside its 5 cm radius on dense clouds, where a grid of 5 cm
    // cells scans far too many points: the k-d tree serves it (and ICP later).
    let features = compute_fpfh(
        &fine.points,
        fine.normals.as_ref().expect("set above"),
        fine.index(),
        Some(&keypoints),
        &FpfhParams {
            search: Search::Hybrid {
                radius_m: params.fpfh_radius_m,
                max_nn: 100,
            },
        },
    );
    timings.fpfh_ms = ms(t2);
    Ok(Prepared {
        fine,
        keypoints,
        features,
        timings,
    })
}

/// Which coarse method stage 2 runs (the name a config or command line gives).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CoarseMethod {
    Ransac,
    Fgr,
}

impl CoarseMethod {
    pub fn name(self) -> &'static str {
        match self {
            CoarseMethod::Ransac => "ransac",
            CoarseMethod::Fgr => "fgr",
        }
    }
}

impl std::str::FromStr for CoarseMethod {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ransac" => Ok(CoarseMethod::Ransac),
            "fgr" => Ok(CoarseMethod::Fgr),
            other => Err(format!("`{other}` is not a coarse method (ransac or fgr)")),
        }
    }
}

/// Coarse method of stage 2 with its settings.
#[derive(Debug, Clone, PartialEq)]
pub enum Coarse {
    Ransac(RansacParams),
    Fgr(FgrParams),
    /// No coarse step: ICP from `init`.
    None {
        init: Transform,
    },
}

/// Registration settings for [`register_views`].
#[derive(Debug, Clone, PartialEq)]
pub struct RegisterParams {
    pub coarse: Coarse,
    /// ICP after the coarse pose; `None` skips it.
    pub icp: Option<IcpParams>,
    /// Mutual filter on feature matches.
    pub mutual: bool,
    /// Turns of the refined pose that only colour tells apart, searched after ICP
    /// ([`crate::turns::search`]; needs `icp`).
    pub turns: TurnParams,
}

impl Default for RegisterParams {
    fn default() -> Self {
        RegisterParams {
            coarse: Coarse::Fgr(FgrParams::default()),
            icp: Some(IcpParams {
                method: IcpMethod::PointToPlane,
                ..Default::default()
            }),
            mutual: true,
            turns: TurnParams::default(),
        }
    }
}

/// Milliseconds of each registration step of one view.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ViewTimings {
    pub matching_ms: f64,
    pub coarse_ms: f64,
    pub icp_ms: f64,
}

/// One view's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewResult {
    /// Coarse result (for `Coarse::None`: the init, counted against the correspondences).
    pub coarse: GlobalResult,
    /// ICP result, for the chosen view only.
    pub refined: Option<RegistrationResult>,
    /// Final pose: refined for the chosen view, else coarse.
    pub target_from_source: Transform,
    pub timings: ViewTimings,
}

/// Stage 3's outcome: the best ICP result over the starts, and which start gave it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refined {
    pub result: RegistrationResult,
    /// Index into the starts.
    pub start: usize,
    /// What chose it among the starts: ICP fitness x the view's colour agreement (1 without
    /// colours).
    pub score: f64,
    pub ms: f64,
}

/// All views' outcomes and the chosen one.
#[derive(Debug, Clone, PartialEq)]
pub struct MultiViewResult {
    pub views: Vec<ViewResult>,
    /// Index of the found view with the most coarse inliers (ties: lowest index, weighted by
    /// colour agreement: [`choose_view`]), or, where the turn search kept a turn, the view
    /// that turn was refined with (its `refined` and pose are the result; its own coarse
    /// result stays as it was).
    pub best_view: Option<usize>,
}

/// Why registration could not run.
#[derive(Debug, Error, PartialEq)]
pub enum RegisterError {
    #[error(transparent)]
    Global(#[from] GlobalError),
    #[error(transparent)]
    Icp(#[from] IcpError),
    /// ICP was asked to refine from no starting pose.
    #[error("refinement needs at least one starting pose")]
    NoStart,
}

fn to_f64(c: &PointCloud, ids: &[usize]) -> Vec<[f64; 3]> {
    ids.iter().map(|&i| c.points[i].map(|v| v as f64)).collect()
}

/// Stage 2 for one prepared view: feature matching and the coarse pose (no ICP).
pub fn coarse_view(
    view: &Prepared,
    scene: &Prepared,
    params: &RegisterParams,
) -> Result<ViewResult, RegisterError> {
    let t0 = Instant::now();
    let corr = match_features(&view.features, &scene.features, params.mutual);
    let src = to_f64(&view.fine, &view.keypoints);
    let tgt = to_f64(&scene.fine, &scene.keypoints);
    let t_match = ms(t0);
    let t1 = Instant::now();
    let coarse = match &params.coarse {
        Coarse::Ransac(p) => ransac(&src, &tgt, &corr, p)?,
        Coarse::Fgr(p) => fgr(&src, &tgt, &corr, p)?,
        Coarse::None { init } => GlobalResult {
            target_from_source: *init,
            found: true,
            reason: String::new(),
            inliers: 0,
            correspondences: corr.len(),
            inlier_rmse: 0.0,
            iterations: 0,
            candidates: vec![*init],
        },
    };
    let t_coarse = ms(t1);
    Ok(ViewResult {
        target_from_source: coarse.target_from_source,
        coarse,
        refined: None,
        timings: ViewTimings {
            matching_ms: t_match,
            coarse_ms: t_coarse,
            icp_ms: 0.0,
        },
    })
}

/// Largest difference of any of R, G, B (8-bit levels) at which a view point's colour agrees
/// with the scene point it lands on. Per channel rather than intensity: a red print on brown
/// wood has about the wood's intensity.
pub const COLOR_AGREEMENT_MAX_DIFF: u8 = 30;

/// Whether two colours agree: each channel within [`COLOR_AGREEMENT_MAX_DIFF`].
pub fn colors_agree(a: &[u8; 3], b: &[u8; 3]) -> bool {
    (0..3).all(|k| a[k].abs_diff(b[k]) <= COLOR_AGREEMENT_MAX_DIFF)
}

/// The fraction of `view`'s points that, moved by `t`, land within `max_d` of a scene point of
/// about the same colour (each channel within [`COLOR_AGREEMENT_MAX_DIFF`]); `None` when either
/// cloud has no colours. A turn that geometry cannot see (a labelled can about its axis) leaves the
/// overlap alone and changes this.
pub fn color_agreement(view: &Prepared, scene: &Fine, t: &Transform, max_d: f64) -> Option<f64> {
    let (vc, sc) = (view.fine.colors.as_ref()?, scene.colors.as_ref()?);
    if view.fine.is_empty() {
        return Some(0.0);
    }
    let max_d2 = (max_d * max_d) as f32;
    let index = scene.index();
    let agree = view
        .fine
        .points
        .par_iter()
        .zip(vc.par_iter())
        .with_min_len(512)
        .filter(|(p, c)| {
            let q = crate::transform::apply(t, p);
            index.nearest(&q).is_some_and(|n| {
                let s = &sc[n.index as usize];
                n.dist2 < max_d2 && colors_agree(c, s)
            })
        })
        .count();
    Some(agree as f64 / view.fine.len() as f64)
}

/// Stage 3: ICP of `view` against the prepared `scene` from each of `starts` (a coarse pose,
/// or the coarse method's candidates). The winner has the most view points that land on the
/// scene with its colour (fitness times [`color_agreement`]; plain fitness where the clouds
/// have no colours), then the lowest RMSE, then the earliest start: overlap and colour settle
/// what correspondence counts could not.
pub fn refine_view(
    view: &Prepared,
    scene: &Fine,
    starts: &[Transform],
    params: &IcpParams,
) -> Result<Refined, RegisterError> {
    let t = Instant::now();
    let gradients;
    let colors = if params.method == IcpMethod::Colored {
        let (Some(source), Some(target), Some(normals)) = (
            view.fine.colors.as_deref(),
            scene.colors.as_deref(),
            scene.normals.as_deref(),
        ) else {
            return Err(IcpError::MissingColors("the view or the scene has none").into());
        };
        // Open3D's neighbourhood for the gradients: twice the correspondence distance, 30.
        gradients = color_gradients(
            &scene.points,
            normals,
            target,
            scene.index(),
            (2.0 * params.max_correspondence_m) as f32,
            30,
        );
        Some(Colors {
            source,
            target,
            target_gradients: &gradients,
        })
    } else {
        None
    };
    let geometric = IcpParams {
        method: IcpMethod::PointToPlane,
        ..*params
    };
    let agreement =
        |t: &Transform| color_agreement(view, scene, t, params.max_correspondence_m).unwrap_or(1.0);
    let mut best: Option<(RegistrationResult, usize, f64)> = None;
    for (i, start) in starts.iter().enumerate() {
        let run = |p: &IcpParams, from: &Transform| {
            icp_with_colors(
                &view.fine.points,
                &scene.points,
                scene.normals.as_deref(),
                scene.index(),
                colors,
                from,
                p,
            )
        };
        let mut r = run(if colors.is_some() { &geometric } else { params }, start)?;
        let mut score = r.fitness * agreement(&r.target_from_source);
        if colors.is_some() {
            // Coloured ICP as a fine adjustment from the geometric optimum: its photometric
            // term is steep (texture edges a voxel wide), so from farther away its first steps
            // overshoot (as Open3D's do). Kept only where it lands more of the view on the
            // scene with its colour.
            let c = run(params, &r.target_from_source)?;
            let c_score = c.fitness * agreement(&c.target_from_source);
            if c_score > score {
                (r, score) = (c, c_score);
            }
        }
        let better = best
            .is_none_or(|(b, _, bs)| score > bs || (score == bs && r.inlier_rmse < b.inlier_rmse));
        if better {
            best = Some((r, i, score));
        }
    }
    let (result, start, score) = best.ok_or(RegisterError::NoStart)?;
    Ok(Refined {
        result,
        start,
        score,
        ms: ms(t),
    })
}

/// The coarse inlier distance of the configured method (1 cm without one).
fn coarse_distance_m(params: &RegisterParams) -> f64 {
    match &params.coarse {
        Coarse::Ransac(p) => p.max_correspondence_m,
        Coarse::Fgr(p) => p.max_correspondence_m,
        Coarse::None { .. } => 0.01,
    }
}

/// Which of the `found` views (index into `views`, its coarse result) stage 3 refines: the most
/// coarse inliers, weighted by the view's [`color_agreement`] at its coarse pose where both
/// clouds have colours (so a box turned end for end, as consistent in shape, loses to the
/// turn whose print matches); ties to the lowest index.
pub fn choose_view(
    views: &[Prepared],
    scene: &Prepared,
    found: &[(usize, &ViewResult)],
    params: &RegisterParams,
) -> Option<usize> {
    let d = coarse_distance_m(params);
    let scores: Vec<(usize, f64)> = found
        .iter()
        .map(|(i, r)| {
            let a = color_agreement(&views[*i], &scene.fine, &r.coarse.target_from_source, d);
            (*i, r.coarse.inliers as f64 * a.unwrap_or(1.0))
        })
        .collect();
    scores
        .iter()
        .max_by(|(i, a), (j, b)| a.total_cmp(b).then(j.cmp(i)))
        .map(|(i, _)| *i)
}

/// The paper's stages 2 and 3 over several views: coarse registration of every view in
/// parallel, the found view with the most inliers kept (at least `min_inliers`; weighted by
/// colour agreement where there are colours: [`choose_view`]), and only that view refined by
/// ICP, then checked against its turns about the views' principal axes ([`search`], judged by
/// the views together: [`Surface`]).
pub fn register_views(
    views: &[Prepared],
    scene: &Prepared,
    params: &RegisterParams,
) -> Result<MultiViewResult, RegisterError> {
    let mut results: Vec<ViewResult> = views
        .par_iter()
        .map(|v| coarse_view(v, scene, params))
        .collect::<Result<_, _>>()?;
    let found: Vec<(usize, &ViewResult)> = results
        .iter()
        .enumerate()
        .filter(|(_, v)| v.coarse.found)
        .collect();
    let mut best_view = choose_view(views, scene, &found, params);
    if let (Some(b), Some(icp)) = (best_view, &params.icp) {
        let refined = refine_view(&views[b], &scene.fine, &results[b].coarse.starts(), icp)?;
        // A turn may bring another side to the camera, and the view of that side refines it.
        let turned = match Surface::of(views) {
            Some(surface) => search(views, b, &scene.fine, refined, &surface, icp, &params.turns)?,
            None => Turned { refined, view: b },
        };
        let r = &mut results[turned.view];
        r.refined = Some(turned.refined.result);
        r.target_from_source = turned.refined.result.target_from_source;
        r.timings.icp_ms = turned.refined.ms;
        best_view = Some(turned.view);
    }
    Ok(MultiViewResult {
        views: results,
        best_view,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use posepipe_cloud::synthetic;

    /// An asymmetric object: a tall box with a small box stuck to one side.
    fn object() -> PointCloud {
        synthetic::concat(&[
            synthetic::box_surface([0.0, 0.0, 0.9], [0.07, 0.2, 0.1], 0.002),
            synthetic::box_surface([0.055, -0.06, 0.9], [0.04, 0.05, 0.06], 0.002),
        ])
    }

    fn scene() -> PointCloud {
        synthetic::concat(&[
            object(),
            synthetic::box_surface([0.2, 0.03, 1.0], [0.12, 0.06, 0.05], 0.002),
            synthetic::floor_patch(0.05, 0.1, 0.95, 0.5, 0.003),
        ])
    }

    #[test]
    fn tiny_or_empty_clouds_are_errors() {
        let p = PrepareParams::default();
        assert!(matches!(
            prepare(&PointCloud::default(), &p),
            Err(PrepareError::TooFewPoints { .. })
        ));
        let nan = PointCloud::from_points(vec![[f32::NAN; 3]; 100]);
        assert!(matches!(
            prepare(&nan, &p),
            Err(PrepareError::TooFewPoints { .. })
        ));
        let bad = PrepareParams {
            voxel_m: 0.0,
            ..Default::default()
        };
        assert!(matches!(
            prepare(&scene(), &bad),
            Err(PrepareError::BadParameter(_))
        ));
    }

    #[test]
    fn nan_points_are_ignored_and_far_apart_clouds_still_register() {
        let mut s = scene();
        s.points.extend([[f32::NAN; 3]; 50]);
        s.normals.as_mut().unwrap().extend([[0.0; 3]; 50]);
        s.colors.as_mut().unwrap().extend([[0; 3]; 50]);
        s.width = s.points.len() as u32;
        let scene = prepare(&s, &PrepareParams::default()).unwrap();
        // The object 3 m away and turned: features do not care where it is.
        let model = object();
        let far = crate::transform::from_axis_angle([0.0, 1.0, 0.2], 1.0, [3.0, -1.0, 2.0]);
        let view = prepare(
            &crate::transform::transform_cloud(&model, &far),
            &PrepareParams::default(),
        )
        .unwrap();
        for coarse in [
            Coarse::Ransac(RansacParams::default()),
            Coarse::Fgr(FgrParams::default()),
        ] {
            let r = register_views(
                std::slice::from_ref(&view),
                &scene,
                &RegisterParams {
                    coarse,
                    ..Default::default()
                },
            )
            .unwrap();
            assert_eq!(r.best_view, Some(0));
            let (deg, m) = crate::transform::pose_error(
                &far.try_inverse().unwrap(),
                &r.views[0].target_from_source,
            );
            assert!(deg < 1.0 && m < 0.005, "{deg} deg {m} m");
        }
    }

    #[test]
    fn unrelated_clouds_are_not_found() {
        // A plane has no distinctive features against a box: too few consistent matches.
        let plane = prepare(
            &synthetic::floor_patch(0.0, 0.0, 1.0, 0.3, 0.003),
            &PrepareParams::default(),
        )
        .unwrap();
        let boxes = prepare(
            &synthetic::box_surface([0.0, 0.0, 0.9], [0.07, 0.2, 0.1], 0.002),
            &PrepareParams::default(),
        )
        .unwrap();
        let strict = RegisterParams {
            coarse: Coarse::Ransac(RansacParams {
                min_inliers: 30,
                ..Default::default()
            }),
            ..Default::default()
        };
        let r = register_views(&[boxes], &plane, &strict).unwrap();
        assert_eq!(r.best_view, None);
        assert!(!r.views[0].coarse.found && !r.views[0].coarse.reason.is_empty());
        assert!(r.views[0].refined.is_none());
    }
}
