//! posepipe-enroll: a new object's stored views and classifier crops from an RGB-D recording
//! alone (colour, depth, intrinsics; no poses, no masks, no CAD model), the paper's database of
//! about ten partial views made by its user.
//!
//! 1. **Frames.** At most `max_frames`, evenly spread through the recording (the first always
//!    among them).
//! 2. **The object in each frame** ([`select`]): the depth proposals of `posepipe-detect`; in
//!    the first frame the one overlapping `first_box` most, or the one nearest the image centre;
//!    in each later frame the one nearest the previous frame's choice among those of about the
//!    first's size. Its mask's points and colours are the frame's object cloud.
//! 3. **Pairwise registration.** Every pair of frames: FPFH + RANSAC, then ICP from the
//!    candidates (coloured ICP by default: an object's print fixes turns its shape leaves
//!    free); a pair is an edge when the ICP fitness reaches `min_fitness`.
//! 4. **One consistent motion** ([`graph`]): starting poses along the spanning tree of the
//!    best edges from the first frame, then a pose graph over all of them (tree edges trusted,
//!    the others loop closures under a line process), as Choi et al. 2015 and Open3D's
//!    multiway registration do. Frames not joined to the first are left out.
//! 5. **Views.** The model frame is the object's centroid with the first frame's camera axes
//!    (or, for evaluation, the dataset's model frame through the first frame's annotated pose:
//!    [`EnrollParams::camera0_from_model`]). `views` frames spread over the viewing directions
//!    become stored views, exactly as the database stores them ([`posepipe_modeldb::build::view`]).
//! 6. **Report** ([`Report`]): per frame its outcome, per view its fitness and RMSE against the
//!    other frames fused, per edge its loop-closure residual and weight, the viewing directions
//!    covered around the table's up axis, and warnings where the recording covers too little
//!    of the object ([`render`] draws the fused model from three sides).

pub mod graph;
pub mod render;
pub mod select;

use std::path::PathBuf;
use std::time::Instant;

use nalgebra::Vector3;
use posepipe_cloud::rgbd::Intrinsics;
use posepipe_cloud::synthetic::concat;
use posepipe_cloud::PointCloud;
use posepipe_detect::DetectParams;
use posepipe_modeldb::build::spread;
use posepipe_modeldb::View;
use posepipe_registration::downsample::voxel_down_sample;
use posepipe_registration::global::RansacParams;
use posepipe_registration::icp::{evaluate_registration, IcpMethod, IcpParams};
use posepipe_registration::neighbors::NeighborIndex;
use posepipe_registration::pipeline::{
    coarse_view, color_agreement, prepare, refine_view, Coarse, PrepareError, PrepareParams,
    Prepared, RegisterParams,
};
use posepipe_registration::transform::{
    apply, rigid_inverse, rotation_deg, to_row_major, translation_m, Transform,
};
use rayon::prelude::*;
use serde::Serialize;
use thiserror::Error;

use graph::Edge;

/// One frame of a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// How the report names it (`scene 1 image 4`, a file name).
    pub label: String,
    pub rgb: PathBuf,
    pub depth: PathBuf,
    pub intrinsics: Intrinsics,
    pub depth_scale_m: f32,
}

/// Enrollment settings. `Default` is what `posepipe enroll` runs.
#[derive(Debug, Clone, PartialEq)]
pub struct EnrollParams {
    /// Stored views (the paper's ~10).
    pub views: usize,
    /// Frames registered, evenly spread through the recording (pairs grow with its square).
    pub max_frames: usize,
    /// The object's box `[x, y, w, h]` in the first frame; `None`: the proposal nearest the
    /// image centre.
    pub first_box: Option<[i32; 4]>,
    /// The model frame as seen by the first frame's camera; `None`: the object's centroid with
    /// the first camera's axes. (`--gt-align` gives the dataset's model frame here.)
    pub camera0_from_model: Option<Transform>,
    pub detect: DetectParams,
    pub prepare: PrepareParams,
    pub ransac: RansacParams,
    /// Pairwise refinement (default: coloured ICP at 1 cm).
    pub icp: IcpParams,
    /// Fewest of a frame's points that must land on the other's for a pair to be an edge.
    pub min_fitness: f64,
    /// The surroundings registered with the object (metres beyond it: the table under and
    /// around it), which tell apart the sides of an object that looks alike from several
    /// (a box's front and back). 0 for a turntable, whose surroundings do not turn with it.
    pub context_m: f64,
    pub seed: u64,
}

impl Default for EnrollParams {
    fn default() -> Self {
        EnrollParams {
            views: 10,
            max_frames: 24,
            first_box: None,
            camera0_from_model: None,
            detect: DetectParams {
                // Views from high above the table (a turntable's top ring) too ...
                max_tilt_deg: 85.0,
                // ... where a tall object shows mostly its top: fewer than the support rule's
                // 5% of its points are near the table. The object is the one being followed;
                // the rule is there to turn down shelves in a scene.
                support_m: 1.0,
                ..Default::default()
            },
            prepare: PrepareParams::default(),
            ransac: RansacParams {
                // A pair without overlap would run the default 100k hypotheses for nothing; one with
                // overlap meets the confidence exit well before 5k.
                max_iterations: 5_000,
                candidates: 1,
                ..Default::default()
            },
            icp: IcpParams {
                method: IcpMethod::Colored,
                damping: 1e-3,
                ..Default::default()
            },
            min_fitness: 0.3,
            context_m: 0.05,
            seed: 0,
        }
    }
}

/// Why an object could not be enrolled.
#[derive(Debug, Error)]
pub enum EnrollError {
    #[error("the recording has no frames")]
    NoFrames,
    /// The first frame decides the object: without it there is nothing to follow.
    #[error("first frame ({label}): {reason}")]
    FirstFrame { label: String, reason: String },
    #[error(
        "only {registered} frames could be registered together (need at least {needed}); {hint}"
    )]
    TooFewRegistered {
        registered: usize,
        needed: usize,
        hint: String,
    },
    #[error("{0}")]
    BadParameter(String),
    #[error("view from {label}: {source}")]
    View { label: String, source: PrepareError },
}

/// One frame's part in the enrollment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameReport {
    pub label: String,
    /// The object's box, where it was found.
    pub bbox: Option<[i32; 4]>,
    pub points: usize,
    /// Its node in the pose graph, when registered with the others.
    pub node: Option<usize>,
    /// Why it is not in the graph.
    pub skipped: Option<String>,
    /// Where the optimised motion puts the model in this frame's camera (row-major, metres).
    pub camera_from_model: Option<[f64; 16]>,
}

/// One edge of the pose graph after optimisation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EdgeReport {
    /// Frame indices (into [`Report::frames`]).
    pub source: usize,
    pub target: usize,
    /// `odometry` (spanning tree) or `loop`.
    pub kind: &'static str,
    /// The registration: source-frame points into the target frame (row-major, metres).
    pub target_from_source: [f64; 16],
    pub fitness: f64,
    pub inlier_rmse_m: f64,
    /// Of the source's points landing on the target, the fraction landing on their colour.
    pub color_precision: f64,
    /// What is left of the edge's measurement after the optimisation.
    pub residual_deg: f64,
    pub residual_m: f64,
    /// The line process's weight (1 for odometry; 0: pruned as inconsistent).
    pub weight: f64,
}

/// One stored view.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ViewReport {
    pub frame: usize,
    pub label: String,
    /// Against the other registered frames fused, at its optimised pose.
    pub fitness: f64,
    pub inlier_rmse_m: f64,
    /// Its viewing direction around the up axis (degrees from the first frame's) and above
    /// the table (degrees).
    pub azimuth_deg: f64,
    pub elevation_deg: f64,
}

/// Which viewing directions the registered frames cover.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Coverage {
    /// 30-degree sectors around the up axis with a registered frame, of 12.
    pub sectors: usize,
    /// The widest turn around the object no frame saw (degrees).
    pub largest_gap_deg: f64,
    pub elevation_min_deg: f64,
    pub elevation_max_deg: f64,
}

/// The enrollment's report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub frames: Vec<FrameReport>,
    pub edges: Vec<EdgeReport>,
    pub views: Vec<ViewReport>,
    pub coverage: Coverage,
    pub pairs_tried: usize,
    pub graph_iterations: usize,
    /// The largest loop-closure residual kept (degrees, metres).
    pub max_loop_residual_deg: f64,
    pub max_loop_residual_m: f64,
    /// Seconds: frames and proposals, pairwise registration, the rest.
    pub seconds: [f64; 3],
    /// What the recording lacks, with what to do about it.
    pub warnings: Vec<String>,
}

/// A crop for the classifier: a registered frame's colour image and the object's box.
#[derive(Debug, Clone, PartialEq)]
pub struct Crop {
    pub rgb: PathBuf,
    pub frame: usize,
    pub bbox: [i32; 4],
}

/// What [`enroll`] made.
pub struct Enrolled {
    /// The stored views, model frame.
    pub views: Vec<View>,
    /// Every registered frame's box, for the classifier.
    pub crops: Vec<Crop>,
    /// All registered frames' object points together (model frame, 5 mm grid, colours).
    pub fused: PointCloud,
    /// The table's up axis in the model frame.
    pub up_model: [f64; 3],
    pub report: Report,
}

/// A registered frame's object.
struct Node {
    frame: usize,
    cloud: PointCloud,
    prepared: Prepared,
    /// The table's up axis, this frame's camera.
    up: Vector3<f64>,
}

/// `n` indices spread evenly over `len`, the first included.
fn evenly(len: usize, n: usize) -> Vec<usize> {
    if len <= n {
        return (0..len).collect();
    }
    (0..n).map(|i| i * len / n).collect()
}

fn seed_of(base: u64, a: usize, b: usize) -> u64 {
    // SplitMix64 of the pair: one independent stream per pair, whatever the thread count.
    let mut z = base ^ ((a as u64) << 32 | b as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A registered pair.
struct Pair {
    source: usize,
    target: usize,
    target_from_source: Transform,
    fitness: f64,
    rmse: f64,
    precision: f64,
    score: f64,
    information: nalgebra::Matrix6<f64>,
}

fn register_pair(
    nodes: &[Node],
    (target, source): (usize, usize),
    p: &EnrollParams,
) -> Option<Pair> {
    let (src, tgt) = (&nodes[source].prepared, &nodes[target].prepared);
    let params = RegisterParams {
        coarse: Coarse::Ransac(RansacParams {
            seed: seed_of(p.seed, target, source),
            ..p.ransac.clone()
        }),
        icp: None,
        mutual: true,
        ..Default::default()
    };
    let coarse = coarse_view(src, tgt, &params).ok()?;
    if !coarse.coarse.found {
        return None;
    }
    let d = p.icp.max_correspondence_m;
    let refined = refine_view(src, &tgt.fine, &coarse.coarse.starts(), &p.icp).ok()?;
    let refined = turned_about_up(src, &tgt.fine, &nodes[target].up, refined, p);
    let r = refined.result;
    // Both frames see one table: the registration must carry one's up axis onto the other's
    // (an object turned over fits its look-alike side as well).
    let up_s = r.target_from_source.fixed_view::<3, 3>(0, 0) * nodes[source].up;
    if r.fitness < p.min_fitness || up_s.angle(&nodes[target].up).to_degrees() > MAX_UP_DEG {
        return None;
    }
    let index = tgt.fine.index();
    let corr: Vec<[f64; 3]> = src
        .fine
        .points
        .iter()
        .filter_map(|q| {
            let q = apply(&r.target_from_source, q);
            let n = index.nearest_within(&q, (d * d) as f32, &mut Default::default())?;
            (f64::from(n.dist2) < d * d).then(|| tgt.fine.points[n.index as usize].map(f64::from))
        })
        .collect();
    let precision = color_precision(src, &tgt.fine, &r, d).unwrap_or(1.0);
    Some(Pair {
        source,
        target,
        target_from_source: r.target_from_source,
        fitness: r.fitness,
        rmse: r.inlier_rmse,
        precision,
        // Colour decides: a side mistaken for its look-alike overlaps as much or more, and
        // two to four times as many of its points land on another colour (measured on the
        // synthetic objects: 10-20% against 30-60%).
        score: r.fitness * precision.powi(COLOR_EXPONENT),
        information: graph::information(corr.into_iter()),
    })
}

/// Two poses of one frame agree within this rotation (degrees) and translation (metres).
const AGREE_DEG: f64 = 10.0;
const AGREE_M: f64 = 0.05;

/// A loop closure's reach, in ICP correspondence distances (see [`enroll`]).
const LOOP_SCALE: f64 = 1.0;
/// How strongly a pair's colour precision weighs against its overlap in the spanning tree.
const COLOR_EXPONENT: i32 = 8;
/// Largest angle between two frames' table normals a registration may leave (degrees).
const MAX_UP_DEG: f64 = 10.0;
/// Turns about the up axis tried after a pair's ICP (degrees apart).
const TURN_STEP_DEG: f64 = 15.0;
/// The best-agreeing turns refined by ICP.
const TURNS_REFINED: usize = 2;

/// Of the source's points that land on the target (within the ICP distance), the fraction
/// landing on their colour; `None` without colours. A look-alike side (a box's back for its
/// front) may overlap more than the true pose does, but its colours disagree.
fn color_precision(
    src: &Prepared,
    tgt: &posepipe_registration::pipeline::Fine,
    r: &posepipe_registration::icp::RegistrationResult,
    d: f64,
) -> Option<f64> {
    let agree = color_agreement(src, tgt, &r.target_from_source, d)?;
    Some(if r.fitness > 0.0 {
        (agree / r.fitness).min(1.0)
    } else {
        0.0
    })
}

/// An object standing on a table looks alike turned about the vertical (a can, a box's front
/// and back): of the pair's pose and its turns about the target's up axis through the source's
/// centre, every `TURN_STEP_DEG`, the few whose colours agree best are refined by ICP, and of
/// those that still overlap by `min_fitness` the one whose overlap agrees best in colour
/// ([`color_precision`]) wins.
fn turned_about_up(
    src: &Prepared,
    tgt: &posepipe_registration::pipeline::Fine,
    up: &Vector3<f64>,
    refined: posepipe_registration::pipeline::Refined,
    p: &EnrollParams,
) -> posepipe_registration::pipeline::Refined {
    let d = p.icp.max_correspondence_m;
    let t = refined.result.target_from_source;
    let score = |r: &posepipe_registration::pipeline::Refined| {
        if r.result.fitness < p.min_fitness {
            return -1.0;
        }
        color_precision(src, tgt, &r.result, d).unwrap_or(0.0)
    };
    if color_agreement(src, tgt, &t, d).is_none() {
        return refined;
    }
    let moved: Vec<[f32; 3]> = src.fine.points.iter().map(|q| apply(&t, q)).collect();
    let c = Vector3::from(mean(&moved));
    let steps = (360.0 / TURN_STEP_DEG).round() as usize;
    let mut turns: Vec<(f64, Transform)> = (1..steps)
        .map(|k| {
            let r = nalgebra::Rotation3::from_axis_angle(
                &nalgebra::Unit::new_normalize(*up),
                (k as f64 * TURN_STEP_DEG).to_radians(),
            );
            let turn = posepipe_registration::transform::from_parts(r.matrix(), (c - r * c).into());
            let turned = turn * t;
            (color_agreement(src, tgt, &turned, d).unwrap_or(0.0), turned)
        })
        .collect();
    turns.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut best = refined;
    let mut best_score = score(&best);
    // Point-to-plane for the turns: coloured ICP's gradients would be made again per start.
    let geometric = IcpParams {
        method: IcpMethod::PointToPlane,
        ..p.icp
    };
    for (_, start) in turns.into_iter().take(TURNS_REFINED) {
        if let Ok(r) = refine_view(src, tgt, &[start], &geometric) {
            let s = score(&r);
            if s > best_score {
                (best, best_score) = (r, s);
            }
        }
    }
    best
}

/// The spanning tree grown from node 0 by consensus: at each step, of the poses the pairs
/// crossing into the tree give a frame outside it, the one that the most pairs agree with
/// (their scores summed) joins, by its best-scoring pair. One pair that registered an object
/// turned end for end (a box's front on its back: as good a fit, a worse colour match) is
/// outvoted by its neighbours. Returns each reached node's pose `root_from_node` and which
/// pairs are tree edges.
fn spanning_tree(n: usize, pairs: &[Pair]) -> (Vec<Option<Transform>>, Vec<bool>) {
    let mut poses: Vec<Option<Transform>> = vec![None; n];
    let mut in_tree = vec![false; pairs.len()];
    if n == 0 {
        return (poses, in_tree);
    }
    poses[0] = Some(Transform::identity());
    // The pose a pair gives its end outside the tree.
    let offer = |poses: &[Option<Transform>], e: &Pair| -> Option<(usize, Transform)> {
        match (poses[e.target], poses[e.source]) {
            (Some(t), None) => Some((e.source, t * e.target_from_source)),
            (None, Some(s)) => Some((e.target, s * rigid_inverse(&e.target_from_source))),
            _ => None,
        }
    };
    loop {
        let offers: Vec<(usize, usize, Transform)> = pairs
            .iter()
            .enumerate()
            .filter_map(|(k, e)| offer(&poses, e).map(|(node, pose)| (k, node, pose)))
            .collect();
        let best = offers
            .iter()
            .map(|(k, node, pose)| {
                let support: f64 = offers
                    .iter()
                    .filter(|(_, other, p)| {
                        other == node && {
                            let (deg, m) = posepipe_registration::transform::pose_error(p, pose);
                            deg < AGREE_DEG && m < AGREE_M
                        }
                    })
                    .map(|(j, ..)| pairs[*j].score)
                    .sum();
                (*k, *node, *pose, support)
            })
            .max_by(|a, b| {
                a.3.total_cmp(&b.3)
                    .then(pairs[a.0].score.total_cmp(&pairs[b.0].score))
                    .then(b.0.cmp(&a.0))
            });
        let Some((k, node, pose, _)) = best else {
            break;
        };
        in_tree[k] = true;
        poses[node] = Some(pose);
    }
    (poses, in_tree)
}

/// Enrolls the object of `frames` (see the crate docs).
pub fn enroll(frames: &[Frame], p: &EnrollParams) -> Result<Enrolled, EnrollError> {
    if frames.is_empty() {
        return Err(EnrollError::NoFrames);
    }
    if p.views == 0 || p.max_frames < 2 {
        return Err(EnrollError::BadParameter(
            "views must be at least 1 and max_frames at least 2".into(),
        ));
    }
    let t0 = Instant::now();
    let picks = evenly(frames.len(), p.max_frames);
    let picked: Vec<&Frame> = picks.iter().map(|&i| &frames[i]).collect();
    let found = select::objects(&picked, &p.detect, p.first_box, p.context_m)?;
    let t1 = Instant::now();
    // Object clouds, prepared with normals facing their camera.
    let prep = PrepareParams {
        viewpoint: [0.0; 3],
        ..p.prepare.clone()
    };
    let prepared: Vec<Result<Node, String>> = found
        .par_iter()
        .enumerate()
        .map(|(k, f)| {
            let f = f.as_ref().map_err(Clone::clone)?;
            let prepared = prepare(&f.context, &prep).map_err(|e| e.to_string())?;
            Ok(Node {
                frame: k,
                cloud: f.cloud.clone(),
                prepared,
                up: Vector3::from(f.up),
            })
        })
        .collect();
    let mut reports: Vec<FrameReport> = picked
        .iter()
        .zip(&found)
        .map(|(fr, f)| FrameReport {
            label: fr.label.clone(),
            bbox: f.as_ref().ok().map(|o| o.bbox),
            points: f.as_ref().map_or(0, |o| o.cloud.len()),
            node: None,
            skipped: None,
            camera_from_model: None,
        })
        .collect();
    let mut candidates = Vec::new();
    for (k, n) in prepared.into_iter().enumerate() {
        match n {
            Ok(n) => candidates.push(n),
            Err(why) => reports[k].skipped = Some(why),
        }
    }
    if candidates.first().is_none_or(|n| n.frame != 0) {
        return Err(EnrollError::FirstFrame {
            label: picked[0].label.clone(),
            reason: reports[0]
                .skipped
                .clone()
                .unwrap_or_else(|| "not usable".into()),
        });
    }
    let all_pairs: Vec<(usize, usize)> = (0..candidates.len())
        .flat_map(|j| (0..j).map(move |i| (i, j)))
        .collect();
    let pairs: Vec<Pair> = all_pairs
        .par_iter()
        .filter_map(|&ij| register_pair(&candidates, ij, p))
        .collect();
    let t2 = Instant::now();
    let (start, in_tree) = spanning_tree(candidates.len(), &pairs);
    // Graph nodes: the candidates joined to the first frame.
    let node_of: Vec<Option<usize>> = {
        let mut next = 0;
        start
            .iter()
            .map(|s| {
                s.map(|_| {
                    next += 1;
                    next - 1
                })
            })
            .collect()
    };
    for (c, n) in candidates.iter().zip(&node_of) {
        reports[c.frame].node = *n;
        if n.is_none() {
            reports[c.frame].skipped = Some("not registered to the other frames".into());
        }
    }
    let nodes: Vec<Node> = candidates
        .into_iter()
        .zip(&node_of)
        .filter(|(_, n)| n.is_some())
        .map(|(c, _)| c)
        .collect();
    let needed = 2.min(picked.len());
    if nodes.len() < needed {
        return Err(EnrollError::TooFewRegistered {
            registered: nodes.len(),
            needed,
            hint: "move the camera more slowly, so that neighbouring frames overlap".into(),
        });
    }
    let edges: Vec<Edge> = pairs
        .iter()
        .zip(&in_tree)
        .filter_map(|(e, &tree)| {
            Some(Edge {
                source: node_of[e.source]?,
                target: node_of[e.target]?,
                target_from_source: e.target_from_source,
                information: e.information,
                uncertain: !tree,
            })
        })
        .collect();
    let kept_pairs: Vec<&Pair> = pairs
        .iter()
        .filter(|e| node_of[e.source].is_some() && node_of[e.target].is_some())
        .collect();
    let start: Vec<Transform> = start.into_iter().flatten().collect();
    let d = p.icp.max_correspondence_m;
    let mean_corr =
        edges.iter().map(|e| e.information[(5, 5)]).sum::<f64>() / edges.len().max(1) as f64;
    // The line process's scale: a loop whose points the motion leaves off by more than about
    // LOOP_SCALE ICP distances on average fades out (three distances let loops 30 degrees off
    // bend the motion of sparse recordings).
    let reach = LOOP_SCALE * d;
    let optimized = graph::optimize(&start, &edges, reach * reach * mean_corr);
    let poses = &optimized.poses;

    let edge_reports: Vec<EdgeReport> = edges
        .iter()
        .zip(&kept_pairs)
        .zip(&optimized.weights)
        .map(|((e, pair), &w)| {
            let left = rigid_inverse(&poses[e.target])
                * poses[e.source]
                * rigid_inverse(&e.target_from_source);
            EdgeReport {
                source: nodes[e.source].frame,
                target: nodes[e.target].frame,
                kind: if e.uncertain { "loop" } else { "odometry" },
                target_from_source: to_row_major(&e.target_from_source),
                fitness: pair.fitness,
                inlier_rmse_m: pair.rmse,
                color_precision: pair.precision,
                residual_deg: rotation_deg(&left),
                residual_m: translation_m(&left),
                weight: w,
            }
        })
        .collect();
    let kept_loops = edge_reports
        .iter()
        .filter(|e| e.kind == "loop" && e.weight > 0.0);
    let max_loop_residual_deg = kept_loops
        .clone()
        .map(|e| e.residual_deg)
        .fold(0.0, f64::max);
    let max_loop_residual_m = kept_loops.map(|e| e.residual_m).fold(0.0, f64::max);

    // Every registered frame's object on the fine grid, in the first camera's frame.
    let in_root: Vec<PointCloud> = nodes
        .iter()
        .zip(poses)
        .map(|(n, x)| {
            let fine = voxel_down_sample(&n.cloud, p.prepare.voxel_m / 2.0);
            posepipe_registration::transform::transform_cloud(&fine, x)
        })
        .collect();
    let all = concat(&in_root);
    let fused_root = voxel_down_sample(&all, p.prepare.voxel_m / 2.0);
    let centroid = mean(&fused_root.points);
    let camera0_from_model = p.camera0_from_model.unwrap_or_else(|| {
        posepipe_registration::transform::from_parts(&nalgebra::Matrix3::identity(), centroid)
    });
    let model_from_camera0 = rigid_inverse(&camera0_from_model);
    for (n, x) in nodes.iter().zip(poses) {
        reports[n.frame].camera_from_model =
            Some(to_row_major(&(rigid_inverse(x) * camera0_from_model)));
    }

    // Viewing directions (object to camera) and the table's up axis, first camera's frame.
    let c = Vector3::from(centroid);
    let dirs: Vec<Vector3<f64>> = poses
        .iter()
        .map(|x| (Vector3::new(x[(0, 3)], x[(1, 3)], x[(2, 3)]) - c).normalize())
        .collect();
    let up = Vector3::from(select::up_axis(&found[0]));
    let angles: Vec<(f64, f64)> = dirs
        .iter()
        .map(|d| angles_about(d, &dirs[0], &up))
        .collect();
    let coverage = coverage_of(&angles);

    let chosen = spread(&dirs, p.views);
    let views: Vec<(View, ViewReport)> = chosen
        .par_iter()
        .map(|&k| {
            let n = &nodes[k];
            let camera_from_model = rigid_inverse(&poses[k]) * camera0_from_model;
            let model_from_camera = rigid_inverse(&camera_from_model);
            let cloud =
                posepipe_registration::transform::transform_cloud(&n.cloud, &model_from_camera);
            let label = reports[n.frame].label.clone();
            let view = posepipe_modeldb::build::view(&cloud, camera_from_model, &p.prepare)
                .map_err(|source| EnrollError::View {
                    label: label.clone(),
                    source,
                })?;
            // Its fit against the other frames together.
            let others: Vec<PointCloud> = in_root
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != k)
                .map(|(_, c)| c.clone())
                .collect();
            let others = concat(&others);
            let (fitness, rmse) = if others.is_empty() {
                (0.0, 0.0)
            } else {
                let index = NeighborIndex::new(&others.points);
                let r = evaluate_registration(
                    &in_root[k].points,
                    &others.points,
                    &index,
                    d,
                    &Transform::identity(),
                );
                (r.fitness, r.inlier_rmse)
            };
            Ok((
                view,
                ViewReport {
                    frame: n.frame,
                    label,
                    fitness,
                    inlier_rmse_m: rmse,
                    azimuth_deg: angles[k].0,
                    elevation_deg: angles[k].1,
                },
            ))
        })
        .collect::<Result<_, EnrollError>>()?;
    let (views, view_reports): (Vec<View>, Vec<ViewReport>) = views.into_iter().unzip();

    let crops = nodes
        .iter()
        .filter_map(|n| {
            Some(Crop {
                rgb: picked[n.frame].rgb.clone(),
                frame: picks[n.frame],
                bbox: reports[n.frame].bbox?,
            })
        })
        .collect();
    let fused = posepipe_registration::transform::transform_cloud(&fused_root, &model_from_camera0);
    let up_m = model_from_camera0.fixed_view::<3, 3>(0, 0) * up;
    let registered = nodes.len();
    let warnings = warnings(&coverage, registered, picked.len(), p.views, &edge_reports);
    let t3 = Instant::now();
    Ok(Enrolled {
        views,
        crops,
        fused,
        up_model: [up_m[0], up_m[1], up_m[2]],
        report: Report {
            frames: reports,
            edges: edge_reports,
            views: view_reports,
            coverage,
            pairs_tried: all_pairs.len(),
            graph_iterations: optimized.iterations,
            max_loop_residual_deg,
            max_loop_residual_m,
            seconds: [
                (t1 - t0).as_secs_f64(),
                (t2 - t1).as_secs_f64(),
                (t3 - t2).as_secs_f64(),
            ],
            warnings,
        },
    })
}

fn mean(points: &[[f32; 3]]) -> [f64; 3] {
    let mut s = [0.0; 3];
    for p in points {
        for k in 0..3 {
            s[k] += p[k] as f64;
        }
    }
    let n = points.len().max(1) as f64;
    [s[0] / n, s[1] / n, s[2] / n]
}

/// A viewing direction's azimuth about `up` from `first`'s (degrees, 0..360) and its
/// elevation above the plane normal to `up` (degrees).
fn angles_about(d: &Vector3<f64>, first: &Vector3<f64>, up: &Vector3<f64>) -> (f64, f64) {
    let flat = |v: &Vector3<f64>| v - up * v.dot(up);
    let (a, f) = (flat(d), flat(first));
    let side = up.cross(&f);
    let az = a.dot(&side).atan2(a.dot(&f)).to_degrees().rem_euclid(360.0);
    let el = d.dot(up).clamp(-1.0, 1.0).asin().to_degrees();
    (az, el)
}

fn coverage_of(angles: &[(f64, f64)]) -> Coverage {
    let mut sectors = [false; 12];
    let mut az: Vec<f64> = angles.iter().map(|a| a.0).collect();
    for a in &az {
        sectors[((a / 30.0) as usize).min(11)] = true;
    }
    az.sort_by(f64::total_cmp);
    let largest_gap_deg = if az.len() < 2 {
        360.0
    } else {
        az.windows(2)
            .map(|w| w[1] - w[0])
            .chain(std::iter::once(360.0 - az[az.len() - 1] + az[0]))
            .fold(0.0, f64::max)
    };
    let el = angles.iter().map(|a| a.1);
    Coverage {
        sectors: sectors.iter().filter(|s| **s).count(),
        largest_gap_deg,
        elevation_min_deg: el.clone().fold(f64::INFINITY, f64::min),
        elevation_max_deg: el.fold(f64::NEG_INFINITY, f64::max),
    }
}

/// Largest turn around the object no frame saw before the report warns (degrees).
pub const MAX_GAP_DEG: f64 = 90.0;
/// Smallest spread of heights the frames are taken from before the report warns (degrees).
pub const MIN_ELEVATION_SPAN_DEG: f64 = 10.0;

fn warnings(
    c: &Coverage,
    registered: usize,
    frames: usize,
    views: usize,
    edges: &[EdgeReport],
) -> Vec<String> {
    let mut w = Vec::new();
    if c.largest_gap_deg > MAX_GAP_DEG {
        w.push(format!(
            "no frame sees the object from a {:.0} degree turn around it: it cannot be registered from that side; \
             move the camera (or turn the object) all the way around (README: \"Teach it your objects\")",
            c.largest_gap_deg
        ));
    }
    if c.elevation_max_deg - c.elevation_min_deg < MIN_ELEVATION_SPAN_DEG {
        w.push(format!(
            "every frame looks from about one height ({:.0} to {:.0} degrees above the table): add a pass from higher or lower",
            c.elevation_min_deg, c.elevation_max_deg
        ));
    }
    if registered * 2 < frames {
        w.push(format!(
            "only {registered} of {frames} frames registered with the first: move the camera more slowly, keep the \
             object whole in view at 0.5 to 1 m, with even light"
        ));
    }
    if registered < views {
        w.push(format!(
            "{registered} frames registered, fewer than the {views} views asked for: record more of the object"
        ));
    }
    let loops = edges.iter().filter(|e| e.kind == "loop").count();
    let pruned = edges
        .iter()
        .filter(|e| e.kind == "loop" && e.weight == 0.0)
        .count();
    if loops > 0 && pruned * 2 > loops {
        w.push(format!(
            "{pruned} of {loops} loop closures disagree with the motion and were dropped: the object may look alike \
             from several sides (add texture cues in view, or record closer)"
        ));
    }
    w
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directions_cover_sectors_and_gaps() {
        let up = Vector3::new(0.0, 0.0, 1.0);
        let first = Vector3::new(1.0, 0.0, 0.3).normalize();
        let dirs: Vec<Vector3<f64>> = (0..6)
            .map(|k| {
                let a = (k as f64 * 40.0).to_radians();
                Vector3::new(a.cos(), a.sin(), 0.3 + 0.05 * k as f64).normalize()
            })
            .collect();
        let angles: Vec<(f64, f64)> = dirs.iter().map(|d| angles_about(d, &first, &up)).collect();
        assert!((angles[1].0 - 40.0).abs() < 1e-9);
        let c = coverage_of(&angles);
        assert_eq!(c.sectors, 6);
        assert!((c.largest_gap_deg - 160.0).abs() < 1e-9, "{c:?}");
        let w = warnings(&c, 6, 6, 10, &[]);
        assert!(w.iter().any(|s| s.contains("160 degree turn")), "{w:?}");
        assert!(
            w.iter().any(|s| s.contains("fewer than the 10 views")),
            "{w:?}"
        );
    }

    #[test]
    fn evenly_keeps_the_first_frame() {
        assert_eq!(evenly(5, 10), vec![0, 1, 2, 3, 4]);
        assert_eq!(evenly(60, 4), vec![0, 15, 30, 45]);
    }
}
