//! The paper's stages 2 and 3 for one object, composed from [`crate::parts`]: prepare clouds
//! (downsample, normals, keypoints, FPFH), register each stored view to the scene crop with RANSAC or FGR, keep the view with the
//! most inliers, refine it with ICP, check its turns. One call, [`register_views`], runs it;
//! its halves are what processes that run one stage call: [`coarse_views`] (stage 2 over an
//! instance's views) and [`refine_turned`] (stage 3 from explicit starts). The parts stay
//! public for callers that cache prepared views (the model database).
//!
//! Levels: the *fine* cloud (voxel grid of `voxel_m / 2`, with normals) is the FPFH support and
//! the ICP cloud; *keypoints* are real points of it kept by uniform sampling at `voxel_m`
//! (the paper: 1 cm), described by FPFH over the fine neighbourhoods (5 cm radius).

use std::time::Instant;

use posepipe_cloud::PointCloud;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::global::{fgr, ransac, FgrParams, GlobalResult, RansacParams};
use crate::icp::{IcpMethod, IcpParams, RegistrationResult};
use crate::matching::match_features;
use crate::transform::Transform;
use crate::turns::{search, Surface, TurnParams, Turned};

use crate::parts::ms;
// The parts it composes, under the name callers have always used.
pub use crate::parts::{
    color_agreement, colors_agree, icp_from_start, keypoint_fit, prepare, prepare_fine,
    refine_view, Fine, PrepareError, PrepareParams, PrepareTimings, Prepared, Refined,
    RegisterError, COLOR_AGREEMENT_MAX_DIFF,
};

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
    /// The view stage 3 refines: most coarse inliers weighted by colour agreement (true), or
    /// by inliers alone (the paper).
    pub color_weighted: bool,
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
            color_weighted: true,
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
    /// Open3D's fitness and inlier RMSE of the coarse pose ([`keypoint_fit`]), for the chosen
    /// view only ([`coarse_fit`]).
    pub keypoint_fit: Option<RegistrationResult>,
    /// The view's [`color_agreement`] at its coarse pose, for the chosen view only
    /// ([`coarse_fit`]; `None` where either cloud has no colours or the choice ignores colour).
    pub color_agreement: Option<f64>,
    /// ICP result, for the chosen view only.
    pub refined: Option<RegistrationResult>,
    /// Final pose: refined for the chosen view, else coarse.
    pub target_from_source: Transform,
    pub timings: ViewTimings,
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
        keypoint_fit: None,
        color_agreement: None,
        refined: None,
        timings: ViewTimings {
            matching_ms: t_match,
            coarse_ms: t_coarse,
            icp_ms: 0.0,
        },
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

/// The chosen view's Open3D figures at its coarse pose ([`keypoint_fit`], at the coarse
/// method's inlier distance), kept in `result.keypoint_fit`, and its colour agreement there.
pub fn coarse_fit(
    view: &Prepared,
    scene: &Prepared,
    result: &mut ViewResult,
    params: &RegisterParams,
) {
    let d = coarse_distance_m(params);
    result.keypoint_fit = Some(keypoint_fit(
        view,
        scene,
        &result.coarse.target_from_source,
        d,
    ));
    // What weighed its inliers when it was chosen (not computed where colour had no say).
    result.color_agreement = params
        .color_weighted
        .then(|| color_agreement(view, &scene.fine, &result.coarse.target_from_source, d))
        .flatten();
}

/// Which of the `found` views (index into `views`, its coarse result) stage 3 refines: the most
/// coarse inliers, weighted by the view's [`color_agreement`] at its coarse pose where both
/// clouds have colours and `params.color_weighted` (so a box turned end for end, as consistent
/// in shape, loses to the turn whose print matches); ties to the lowest index.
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
            let a = params
                .color_weighted
                .then(|| color_agreement(&views[*i], &scene.fine, &r.coarse.target_from_source, d))
                .flatten();
            (*i, r.coarse.inliers as f64 * a.unwrap_or(1.0))
        })
        .collect();
    scores
        .iter()
        .max_by(|(i, a), (j, b)| a.total_cmp(b).then(j.cmp(i)))
        .map(|(i, _)| *i)
}

/// How stage 2 spreads an instance's views over the pool's threads (the answers are the
/// same either way).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ViewThreads {
    /// A view a task: the views of one object registered together (an evaluation, a
    /// benchmark).
    Across,
    /// The views in turn, the pool's threads on each view's hypotheses: a worker beside other
    /// processes, whose memory holds one view's work at a time.
    Within,
}

/// Stage 2 over an instance's views: each registered to the scene ([`coarse_view`]), the
/// found view stage 3 refines chosen ([`choose_view`]) with its Open3D figures and colour
/// agreement ([`coarse_fit`]). No refinement: `best_view` is stage 2's choice.
pub fn coarse_views(
    views: &[Prepared],
    scene: &Prepared,
    params: &RegisterParams,
    threads: ViewThreads,
) -> Result<MultiViewResult, RegisterError> {
    let mut results: Vec<ViewResult> = match threads {
        ViewThreads::Across => views
            .par_iter()
            .map(|v| coarse_view(v, scene, params))
            .collect::<Result<_, _>>()?,
        ViewThreads::Within => views
            .iter()
            .map(|v| coarse_view(v, scene, params))
            .collect::<Result<_, _>>()?,
    };
    let found: Vec<(usize, &ViewResult)> = results
        .iter()
        .enumerate()
        .filter(|(_, v)| v.coarse.found)
        .collect();
    let best_view = choose_view(views, scene, &found, params);
    if let Some(b) = best_view {
        coarse_fit(&views[b], scene, &mut results[b], params);
    }
    Ok(MultiViewResult {
        views: results,
        best_view,
    })
}

/// Stage 3 for `views[view]` from stage 2's `starts`: ICP from each ([`refine_view`]), then,
/// where `surface` is given, the turns only colour tells apart ([`search`]: a kept turn
/// brings the view it was refined with).
pub fn refine_turned(
    views: &[Prepared],
    view: usize,
    scene: &Fine,
    starts: &[Transform],
    surface: Option<&Surface>,
    icp: &IcpParams,
    turns: &TurnParams,
) -> Result<Turned, RegisterError> {
    let stored = views.get(view).ok_or(RegisterError::NoView(view))?;
    let refined = refine_view(stored, scene, starts, icp)?;
    match surface {
        Some(surface) => search(views, view, scene, refined, surface, icp, turns),
        None => Ok(Turned { refined, view }),
    }
}

/// The paper's stages 2 and 3 over several views: [`coarse_views`] (a view a task), and only
/// the chosen view refined by ICP, then checked against its turns about the views' principal
/// axes ([`refine_turned`], judged by the views together: [`Surface`]).
pub fn register_views(
    views: &[Prepared],
    scene: &Prepared,
    params: &RegisterParams,
) -> Result<MultiViewResult, RegisterError> {
    let mut result = coarse_views(views, scene, params, ViewThreads::Across)?;
    if let (Some(b), Some(icp)) = (result.best_view, &params.icp) {
        let surface = params.turns.enabled().then(|| Surface::of(views)).flatten();
        let starts = result.views[b].coarse.starts();
        let turned = refine_turned(
            views,
            b,
            &scene.fine,
            &starts,
            surface.as_ref(),
            icp,
            &params.turns,
        )?;
        let r = &mut result.views[turned.view];
        r.refined = Some(turned.refined.result);
        r.target_from_source = turned.refined.result.target_from_source;
        r.timings.icp_ms = turned.refined.ms;
        result.best_view = Some(turned.view);
    }
    Ok(result)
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
            // Every view keypoint lands near a scene keypoint (the object is all in the
            // scene): Open3D's fitness near 1, its RMSE inside the 1 cm inlier distance.
            let k = r.views[0].keypoint_fit.expect("the chosen view is scored");
            assert!(k.fitness > 0.8 && k.inlier_rmse < 0.01, "{k:?}");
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
