//! The parts stages 2 and 3 are made of, for one object: a cloud prepared for registration
//! ([`prepare`]: downsample, normals, keypoints, FPFH), colour agreement, and ICP of a view
//! from explicit starts ([`refine_view`]). [`crate::pipeline`] composes them with the coarse
//! methods and [`crate::turns`]; the turn search uses them too.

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
use crate::global::GlobalError;
use crate::grid::RadiusIndex;
use crate::icp::{icp_with_colors, Colors, IcpError, IcpMethod, IcpParams, RegistrationResult};
use crate::neighbors::{NeighborIndex, Search};
use crate::normals::{estimate_normals, NormalParams};
use crate::transform::Transform;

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

pub(crate) fn ms(t: Instant) -> f64 {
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
    /// The view to refine is not among the instance's views.
    #[error("view {0} is not among the instance's stored views")]
    NoView(usize),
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
            // Bounded: a point far from the scene (a turn being screened) ends its search early.
            index
                .nearest_within(&q, max_d2, &mut Default::default())
                .is_some_and(|n| {
                    let s = &sc[n.index as usize];
                    n.dist2 < max_d2 && colors_agree(c, s)
                })
        })
        .count();
    Some(agree as f64 / view.fine.len() as f64)
}

/// Open3D's figures of a coarse pose, as its RANSAC and FGR return them: the view's keypoints
/// (the cloud the features describe) moved by `target_from_source` against the scene's
/// keypoints, each paired with its nearest scene keypoint within `max_correspondence_m`;
/// `fitness` is the pairs over the view's keypoints, `inlier_rmse` their RMS distance
/// (Open3D's `evaluate_registration` on the feature clouds). Dense pairs, where the coarse
/// method's own inliers are feature matches.
pub fn keypoint_fit(
    view: &Prepared,
    scene: &Prepared,
    target_from_source: &Transform,
    max_correspondence_m: f64,
) -> RegistrationResult {
    let keys =
        |p: &Prepared| -> Vec<[f32; 3]> { p.keypoints.iter().map(|&i| p.fine.points[i]).collect() };
    let (source, target) = (keys(view), keys(scene));
    let index = NeighborIndex::new(&target);
    crate::icp::evaluate_registration(
        &source,
        &target,
        &index,
        max_correspondence_m,
        target_from_source,
    )
}

/// ICP of `view` from one start where nothing is chosen among results (a tracked object
/// followed frame to frame): the result [`refine_view`] gives for that start, without the
/// colour score it ranks starts by, which would cost a nearest-point search of every view
/// point more. Coloured ICP keeps `refine_view`'s two steps and its choice between them.
pub fn icp_from_start(
    view: &Prepared,
    scene: &Fine,
    start: &Transform,
    params: &IcpParams,
) -> Result<RegistrationResult, RegisterError> {
    if params.method == IcpMethod::Colored {
        return refine_view(view, scene, std::slice::from_ref(start), params).map(|r| r.result);
    }
    let normals = scene.normals.as_deref();
    let index = scene.index();
    Ok(icp_with_colors(
        &view.fine.points,
        &scene.points,
        normals,
        index,
        None,
        start,
        params,
    )?)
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
