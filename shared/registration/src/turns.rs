//! Turns that geometry cannot see. A shape that is (nearly) symmetric — a box end for end, a can
//! about its axis, a cap whose brim lies on the table, a mug whose handle is hidden, a ball any
//! way — fits the scene about as well turned, so features and ICP settle on one of those poses
//! by chance, and only the print (or a part the camera sees on one side only) tells them apart.
//! [`search`] turns stage 3's pose about the model's own principal axes (through its centre) in
//! steps, keeps the turns whose shape still lands on the scene nearly as well, settles them by
//! a few ICP steps, and judges them by the object's whole [`Surface`] (every stored view
//! together): how many scene points it explains with their colour. The best is refined by ICP
//! with the stored view that faces the camera at that turn, and kept where it explains more
//! of the scene than the pose.

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::downsample::uniform_sampling;
use crate::icp::{converged, result_of, row, solve, IcpMethod, IcpParams, Sums};
use crate::nearest::Hint;
use crate::nearest_grid::NearestGrid;
use crate::neighbors::{NeighborIndex, Search};
use crate::parts::{colors_agree, refine_view, Fine, Prepared, Refined, RegisterError};
use crate::transform::{apply, rigid_inverse, rotate, Transform};

/// Levenberg-Marquardt damping (at least) of ICP from a turn (see `IcpParams::damping`).
const TURN_DAMPING: f64 = 1e-3;

/// How [`search`] looks for turns. Defaults: 30 degree steps, 1 refined.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TurnParams {
    /// Step of the turns about each principal axis (degrees): 360 / step - 1 turns an axis.
    /// 0 turns the search off.
    pub step_deg: f64,
    /// A turn is a candidate where its surface lies within twice ICP's distance of at least
    /// this fraction as many scene points as at the pose (a turn is up to half a step off).
    pub min_overlap_ratio: f64,
    /// Candidates refined by ICP, those explaining most scene points with their colour first;
    /// 0 turns the search off.
    pub refine: usize,
    /// Scene points the screening looks at, at most (evenly strided; geometry on half of them).
    pub max_points: usize,
}

impl Default for TurnParams {
    fn default() -> Self {
        TurnParams {
            step_deg: 30.0,
            min_overlap_ratio: 0.8,
            refine: 1,
            max_points: 200,
        }
    }
}

impl TurnParams {
    /// No search.
    pub const OFF: TurnParams = TurnParams {
        step_deg: 0.0,
        min_overlap_ratio: 0.8,
        refine: 0,
        max_points: 200,
    };

    /// Whether it searches at all.
    pub fn enabled(&self) -> bool {
        self.step_deg > 0.0 && self.refine > 0 && self.max_points > 0
    }
}

/// An object's centre and principal axes in its model frame (metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelFrame {
    pub centre: Vector3<f64>,
    /// Unit axes, largest spread first.
    pub axes: [Vector3<f64>; 3],
    /// The variance of the points along each axis (square metres).
    pub spread: [f64; 3],
}

/// Least spread over largest at which a shape has no principal axes to speak of (a ball, a
/// cube): its turns are then searched about every direction.
pub const ISOTROPIC_SPREAD_RATIO: f64 = 0.7;

impl ModelFrame {
    /// The centroid and principal axes of the object's stored views taken together: views from
    /// around the object see all of it, so these are its centre and, where it has them, its
    /// axes of symmetry. `None` without finite points.
    pub fn of(views: &[Prepared]) -> Option<ModelFrame> {
        let points = || {
            views
                .iter()
                .flat_map(|v| v.fine.points.iter())
                .filter(|p| p.iter().all(|c| c.is_finite()))
                .map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64))
        };
        let n = points().count();
        if n == 0 {
            return None;
        }
        let centre = points().sum::<Vector3<f64>>() / n as f64;
        let cov = points()
            .map(|p| (p - centre) * (p - centre).transpose())
            .sum::<Matrix3<f64>>()
            / n as f64;
        let eigen = cov.symmetric_eigen();
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
        let axes = order.map(|i| eigen.eigenvectors.column(i).into_owned().normalize());
        let spread = order.map(|i| eigen.eigenvalues[i].max(0.0));
        Some(ModelFrame {
            centre,
            axes,
            spread,
        })
    }

    /// Turns by `+-angle_rad` about each principal axis through the centre (six).
    fn nudges(&self, angle_rad: f64) -> Vec<Transform> {
        let mut out = Vec::new();
        for axis in &self.axes {
            for a in [angle_rad, -angle_rad] {
                out.push(self.turn(axis, a));
            }
        }
        out
    }

    /// The turn by `angle_rad` about `axis` through the centre.
    fn turn(&self, axis: &Vector3<f64>, angle_rad: f64) -> Transform {
        let r = Rotation3::from_axis_angle(&Unit::new_normalize(*axis), angle_rad);
        let mut t = Transform::identity();
        t.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
        t.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&(self.centre - r * self.centre));
        t
    }

    /// Whether the shape spreads about equally along every axis ([`ISOTROPIC_SPREAD_RATIO`]).
    pub fn isotropic(&self) -> bool {
        self.spread[2] >= ISOTROPIC_SPREAD_RATIO * self.spread[0]
    }

    /// The turns (`model_from_model`) through the centre by every multiple of `step_rad` short
    /// of a full turn about each principal axis, axis by axis; for an [`isotropic`] shape,
    /// about directions spread evenly over the sphere (about `step_rad` apart) by every
    /// multiple up to a half turn, which covers every rotation to within about a step.
    ///
    /// [`isotropic`]: Self::isotropic
    pub fn turns(&self, step_rad: f64) -> Vec<Transform> {
        use std::f64::consts::PI;
        // At most 41k turns for a ball: a step of 1e-9 rad asked for a 4 GiB list (configs
        // refuse steps under 1 degree; this holds for every caller).
        let step_rad = step_rad.max(1f64.to_radians());
        let mut axes: Vec<(Vector3<f64>, usize)> = Vec::new();
        if self.isotropic() {
            // A Fibonacci sphere: n directions cover 4 pi / n steradians each.
            let n = ((4.0 * PI / (step_rad * step_rad)).round() as usize).max(6);
            let golden = PI * (3.0 - 5f64.sqrt());
            let half_turn = ((PI / step_rad).floor() as usize).max(1);
            for i in 0..n {
                let z = 1.0 - (2 * i + 1) as f64 / n as f64;
                let r = (1.0 - z * z).sqrt();
                let a = golden * i as f64;
                axes.push((Vector3::new(r * a.cos(), r * a.sin(), z), half_turn + 1));
            }
        } else {
            let per_axis = ((2.0 * PI / step_rad).round() as usize).max(1);
            axes.extend(self.axes.iter().map(|a| (*a, per_axis)));
        }
        let mut out = Vec::new();
        for (axis, steps) in axes {
            for k in 1..steps {
                out.push(self.turn(&axis, k as f64 * step_rad));
            }
        }
        out
    }
}

/// Spacing (metres) of a [`Surface`]'s points: half the scene crop's 1 cm voxels, so a scene
/// point of the object has surface points from several views within ICP's distance.
const SURFACE_LEAF_M: f32 = 0.005;

/// Distance from the surface within which the grid answers nearest points (metres): the
/// screen's reach, three times ICP's default 1 cm (farther bounds go to the tree).
const GRID_MARGIN_M: f32 = 0.03;

/// ICP steps that settle a turn on the scene (what its shape constrains) before its colours
/// are judged: a turn about an axis through the centroid leaves a cap's dome a little off and
/// tilted, and a print of 30 degree stripes does not agree until it sits.
const ALIGN_ITERATIONS: usize = 6;

/// Scene points a turn is finally judged on, per point screened.
const JUDGED_POINTS_PER_SAMPLED: usize = 4;

/// Surface points near a scene point whose colours are compared with its own, at most.
const AGREEMENT_NEIGHBOURS: usize = 8;

/// Translation steps that bring a turn back onto the scene before it is screened.
const RECENTRE_STEPS: usize = 3;

/// Share of the screen's count under which a turn recentred once is given up.
const RECENTRE_GIVE_UP: f64 = 0.7;

/// What explains a scene point: a surface point near it, or one near it of about its colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Explained {
    Near,
    NearInColour,
}

/// How far a count of explained scene points goes: a turn is judged against the best so far,
/// and most lose, so most counts can stop early.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Need {
    /// Every point: the count.
    All,
    /// A count of at least this many, else `None` as soon as the points left cannot bring it
    /// there.
    AtLeast(usize),
    /// As `AtLeast`, and stopping as soon as it gets there.
    Reach(usize),
}

/// An object's whole surface as its stored views saw it, in the model frame: the views' points
/// together, one per 5 mm voxel, with their normals and colours, and the object's centre and
/// axes. A turn of a pose is judged by how many scene points this explains with their colour:
/// a single view, turned, puts its points on the object's far side, while the surface shows
/// whatever side the turn brings to the camera; and counting scene points (not view points)
/// notices what only one turn explains, as a cap's brim on the table.
pub struct Surface {
    pub frame: ModelFrame,
    points: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    colors: Option<Vec<[u8; 3]>>,
    index: NeighborIndex,
    /// The nearest surface points of the search's queries, by look-up.
    grid: NearestGrid,
    /// Largest distance of a surface point from the centre (metres).
    radius_m: f64,
}

impl Surface {
    /// The surface of an object's `views` (model frame, with normals); `None` without finite
    /// points or where a view has no normals.
    pub fn of(views: &[Prepared]) -> Option<Surface> {
        let frame = ModelFrame::of(views)?;
        let (mut all, mut all_normals, mut all_colors) = (Vec::new(), Vec::new(), Vec::new());
        let coloured = views.iter().all(|v| v.fine.colors.is_some());
        for v in views {
            all.extend_from_slice(&v.fine.points);
            all_normals.extend_from_slice(v.fine.normals.as_deref()?);
            if let Some(c) = v.fine.colors.as_deref().filter(|_| coloured) {
                all_colors.extend_from_slice(c);
            }
        }
        let keep = uniform_sampling(&all, SURFACE_LEAF_M);
        if keep.is_empty() {
            return None;
        }
        let points: Vec<[f32; 3]> = keep.iter().map(|&i| all[i]).collect();
        let radius_m = points
            .iter()
            .map(|p| (to_f64(p) - frame.centre).norm())
            .fold(0.0, f64::max);
        let index = NeighborIndex::new(&points);
        let grid = NearestGrid::new(&points, &index, SURFACE_LEAF_M, GRID_MARGIN_M);
        Some(Surface {
            frame,
            normals: keep.iter().map(|&i| all_normals[i]).collect(),
            colors: coloured.then(|| keep.iter().map(|&i| all_colors[i]).collect()),
            grid,
            index,
            points,
            radius_m,
        })
    }

    /// The surface point nearest `q` and its squared distance, where within `bound2`: by the
    /// grid where the bound lies within its margin, else by the tree.
    #[inline]
    fn nearest(&self, q: &[f32; 3], bound2: f32, hint: &mut Hint) -> Option<(u32, f32)> {
        // (A bound computed as the margin may round a little past its square.)
        if bound2 <= self.grid.margin_m().powi(2) * (1.0 + 1e-5) {
            self.grid.nearest_within(&self.points, q, bound2)
        } else {
            let n = self.index.nearest_within(q, bound2, hint)?;
            Some((n.index, n.dist2))
        }
    }

    /// How many of the scene points at `sample` the surface posed by `camera_from_model`
    /// explains `by` its points within `max_d` (with colours: any near one of about the scene
    /// point's colour; where either has no colours, any near one), as far as `need` asks.
    fn count(
        &self,
        scene: &Fine,
        sample: &[usize],
        camera_from_model: &Transform,
        max_d: f64,
        by: Explained,
        need: Need,
    ) -> Option<usize> {
        let model_from_camera = rigid_inverse(camera_from_model);
        let colours = match by {
            Explained::Near => None,
            Explained::NearInColour => self.colors.as_deref().zip(scene.colors.as_deref()),
        };
        let (least, stop_there) = match need {
            Need::All => (0, false),
            Need::AtLeast(n) => (n, false),
            Need::Reach(n) => (n, true),
        };
        let max_d2 = (max_d * max_d) as f32;
        let mut agree = 0;
        let (mut hint, mut hits) = (Hint::default(), Vec::new());
        for (k, &i) in sample.iter().enumerate() {
            if agree + (sample.len() - k) < least {
                return None;
            }
            if stop_there && agree >= least {
                return Some(agree);
            }
            let q = apply(&model_from_camera, &scene.points[i]);
            let Some((nearest, _)) = self.nearest(&q, max_d2, &mut hint) else {
                continue;
            };
            let Some((mc, sc)) = colours else {
                agree += 1;
                continue;
            };
            // The nearest point settles most; the views' shading differs, so any near one of
            // the scene point's colour counts.
            agree += (colors_agree(&mc[nearest as usize], &sc[i]) || {
                let search = Search::Hybrid {
                    radius_m: max_d as f32,
                    max_nn: AGREEMENT_NEIGHBOURS,
                };
                self.index.search(&q, search, &mut hits);
                hits.iter()
                    .any(|h| colors_agree(&mc[h.index as usize], &sc[i]))
            }) as usize;
        }
        (agree >= least).then_some(agree)
    }

    /// `camera_from_model` moved so that the scene points at `sample` meet the surface on
    /// average (a mean shift over the points within `reach_m` of it, `RECENTRE_STEPS` steps),
    /// where at least `need` of them lie within `near_m` of the surface before the last step;
    /// `None` where fewer do, or where fewer than `RECENTRE_GIVE_UP` times `need` are within
    /// reach after one step (none of 4950 turns of the 4 x 90 sequence under 0.8 of it then
    /// passed after three). A turn about an axis through the centroid moves a shape whose
    /// centroid is off its axis of symmetry (a cap with its brim) off the scene, and a step or
    /// two of translation brings it back. The last step's nearest points give the count (that
    /// step is short), so a turn is screened without a pass of its own.
    fn recentred(
        &self,
        scene: &Fine,
        sample: &[usize],
        camera_from_model: &Transform,
        reach_m: f64,
        near_m: f64,
        need: usize,
    ) -> Option<Transform> {
        let reach2 = (reach_m * reach_m) as f32;
        let near2 = (near_m * near_m) as f32;
        let mut t = *camera_from_model;
        for step in 0..RECENTRE_STEPS {
            let model_from_camera = rigid_inverse(&t);
            let (mut sum, mut n, mut near) = (Vector3::zeros(), 0usize, 0usize);
            let mut hint = Hint::default();
            for &i in sample {
                let q = apply(&model_from_camera, &scene.points[i]);
                if let Some((m, dist2)) = self.nearest(&q, reach2, &mut hint) {
                    sum += to_f64(&self.points[m as usize]) - to_f64(&q);
                    n += 1;
                    near += (dist2 <= near2) as usize;
                }
            }
            let last = step + 1 == RECENTRE_STEPS;
            if n == 0
                || (last && near < need)
                || (step >= 1 && (n as f64) < RECENTRE_GIVE_UP * need as f64)
            {
                return None;
            }
            let mut shift = Transform::identity();
            shift
                .fixed_view_mut::<3, 1>(0, 3)
                .copy_from(&(-sum / n as f64));
            t *= shift;
        }
        Some(t)
    }

    /// ICP of the scene points at `sample` onto the surface from `camera_from_model`, a few
    /// damped steps at `max_d`: the pose with what the shape constrains settled.
    fn settle(
        &self,
        scene: &Fine,
        sample: &[usize],
        camera_from_model: &Transform,
        max_d: f64,
    ) -> Transform {
        let max_d2 = max_d * max_d;
        // The f32 search bound a little wider, so rounding never hides a point the f64 test
        // accepts (as ICP's).
        let bound2 = (max_d2 * (1.0 + 1e-4)) as f32;
        let params = IcpParams {
            max_correspondence_m: max_d,
            max_iterations: ALIGN_ITERATIONS,
            damping: TURN_DAMPING,
            ..IcpParams::default()
        };
        let mut hint = Hint::default();
        // Point-to-plane ICP of the scene points onto the surface, as `icp` steps it.
        let sums = |model_from_camera: &Transform, hint: &mut Hint| {
            let mut s = Sums::zero();
            let (r, t) = (
                model_from_camera.fixed_view::<3, 3>(0, 0),
                model_from_camera.fixed_view::<3, 1>(0, 3),
            );
            for &i in sample {
                let q = r * to_f64(&scene.points[i]) + t;
                let qf = [q[0] as f32, q[1] as f32, q[2] as f32];
                let Some((j, _)) = self.nearest(&qf, bound2, hint) else {
                    continue;
                };
                let (tp, n) = (
                    to_f64(&self.points[j as usize]),
                    to_f64(&self.normals[j as usize]),
                );
                let dv = q - tp;
                let d2 = dv.norm_squared();
                if d2 >= max_d2 {
                    continue;
                }
                s.count += 1;
                s.err2 += d2;
                s.add_row(&row(&q.into(), &n.into()), dv.dot(&n));
            }
            s
        };
        let mut t = rigid_inverse(camera_from_model);
        let mut s = sums(&t, &mut hint);
        if s.count == 0 {
            return *camera_from_model;
        }
        let mut result = result_of(&s, sample.len(), t, 0);
        for it in 1..=params.max_iterations {
            let Some(update) = solve(&s, IcpMethod::PointToPlane, params.damping) else {
                break;
            };
            t = update * t;
            s = sums(&t, &mut hint);
            let prev = result;
            result = result_of(&s, sample.len(), t, it);
            if converged(&prev, &result, &update, &params) {
                break;
            }
        }
        if result.fitness > 0.0 {
            rigid_inverse(&result.target_from_source)
        } else {
            *camera_from_model
        }
    }
}

fn to_f64(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// The view of `views` that faces the camera most squarely at `camera_from_model`: the
/// highest mean cosine between its normals and the direction to the camera (normals face
/// the capturing camera, so a view seen from where it was taken scores near 1). A turn
/// brings another side of the object to the camera; ICP from it needs the view of that side.
pub fn facing_view(views: &[Prepared], camera_from_model: &Transform) -> Option<usize> {
    const SAMPLE: usize = 200;
    let facing = |v: &Prepared| -> f64 {
        let Some(normals) = v.fine.normals.as_deref() else {
            return f64::NEG_INFINITY;
        };
        let stride = v.fine.len().div_ceil(SAMPLE).max(1);
        let (mut sum, mut n) = (0.0, 0usize);
        for i in (0..v.fine.len()).step_by(stride) {
            let p = to_f64(&apply(camera_from_model, &v.fine.points[i]));
            let m = to_f64(&rotate(camera_from_model, &normals[i]));
            let (pn, mn) = (p.norm(), m.norm());
            if pn > 0.0 && mn > 0.0 && pn.is_finite() && mn.is_finite() {
                sum += -p.dot(&m) / (pn * mn);
                n += 1;
            }
        }
        if n == 0 {
            f64::NEG_INFINITY
        } else {
            sum / n as f64
        }
    };
    views
        .iter()
        .map(facing)
        .enumerate()
        .filter(|(_, f)| f.is_finite())
        .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)))
        .map(|(i, _)| i)
}

/// What [`search`] settled on: the pose (refined), and the view it was refined with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Turned {
    pub refined: Refined,
    pub view: usize,
}

/// Stage 3's `refined` pose of `views[view]`, or a turn of it about the object's axes that
/// explains more of the scene with its colours once refined (see the module docs). The scene
/// points judged are those within the object's reach of its centre (turns keep the centre).
/// Turns whose shape lands on them about as well as the pose's (`min_overlap_ratio`, at twice
/// ICP's distance) are settled by a few ICP steps onto the surface; the best `refine` of those
/// whose colours agree better than the pose's are refined by ICP with the view that faces the
/// camera at the turn; the one explaining the most scene points with their colour, if more
/// than the pose, wins. The result keeps `refined.start`; its time includes the search.
pub fn search(
    views: &[Prepared],
    view: usize,
    scene: &Fine,
    refined: Refined,
    surface: &Surface,
    icp: &IcpParams,
    params: &TurnParams,
) -> Result<Turned, RegisterError> {
    let kept = |refined| Ok(Turned { refined, view });
    if !params.enabled() || scene.is_empty() || view >= views.len() {
        return kept(refined);
    }
    let t0 = std::time::Instant::now();
    let d = icp.max_correspondence_m;
    let pose = refined.result.target_from_source;
    let centre =
        pose.fixed_view::<3, 3>(0, 0) * surface.frame.centre + pose.fixed_view::<3, 1>(0, 3);
    let reach2 = (surface.radius_m + d).powi(2);
    let around: Vec<usize> = (0..scene.len())
        .filter(|&i| (to_f64(&scene.points[i]) - centre).norm_squared() <= reach2)
        .collect();
    let strided = |n: usize| -> Vec<usize> {
        let stride = around.len().div_ceil(n).max(1);
        around.iter().copied().step_by(stride).collect()
    };
    let sample = strided(params.max_points);
    // The last word on a turn, on more of them.
    let judged = strided(JUDGED_POINTS_PER_SAMPLED * params.max_points);
    // Geometry is screened, settled and moved back onto the scene on half as many. (A mean
    // shift on half of those again gained 0.35 points of ADD(-S) per frame on the 4 x 90
    // sequence but cost a tracked cap its first pose: 2.0 points tracked.)
    let coarse_sample: Vec<usize> = sample.iter().copied().step_by(2).collect();
    let all = |sample: &[usize], max_d, by| {
        let n = surface.count(scene, sample, &pose, max_d, by, Need::All);
        n.unwrap_or_default()
    };
    let base_near = all(&coarse_sample, 2.0 * d, Explained::Near);
    let base_agree = all(&sample, d, Explained::NearInColour);
    if base_near == 0 {
        return kept(refined);
    }
    let turns = surface.frame.turns(params.step_deg.to_radians());
    // The best few then climb by smaller turns about the axes (a third, then a ninth of a
    // step) while they explain more with their colours: a shape that holds a turn loosely (a
    // cap's brim on the table) or not at all (a ball) leaves ICP unable to finish it.
    let step = params.step_deg.to_radians();
    let climbs: &[f64] = if surface.frame.isotropic() {
        &[step / 3.0, step / 3.0, step / 9.0, step / 9.0]
    } else {
        &[step / 3.0, step / 9.0]
    };
    let need = (params.min_overlap_ratio * base_near as f64).ceil() as usize;
    let screened: Vec<(usize, Transform)> = (0..turns.len())
        .into_par_iter()
        .filter_map(|i| {
            let turned = pose * turns[i];
            let t = surface.recentred(scene, &coarse_sample, &turned, 3.0 * d, 2.0 * d, need)?;
            Some((i, t))
        })
        .collect();
    let mut candidates: Vec<(usize, Transform, usize)> = screened
        .par_iter()
        .filter_map(|&(i, t)| {
            let t = surface.settle(scene, &coarse_sample, &t, 2.0 * d);
            let more = Need::AtLeast(base_agree + 1);
            let agree = surface.count(scene, &sample, &t, d, Explained::NearInColour, more)?;
            Some((i, t, agree))
        })
        .collect();
    candidates.sort_by(|a, b| b.2.cmp(&a.2).then(a.0.cmp(&b.0)));
    candidates.truncate(params.refine);
    for (_, t, agree) in &mut candidates {
        for &fine in climbs {
            // The nudge explaining the most (the last of equals), where more than `agree`.
            let mut climbed: Option<(Transform, usize)> = None;
            for n in surface.frame.nudges(fine) {
                let c = *t * n;
                let need = Need::AtLeast(climbed.map_or(*agree + 1, |b| b.1));
                let by = Explained::NearInColour;
                if let Some(k) = surface.count(scene, &sample, &c, d, by, need) {
                    climbed = Some((c, k));
                }
            }
            if let Some(c) = climbed {
                (*t, *agree) = c;
            }
        }
    }
    if candidates.is_empty() {
        return kept(refined);
    }
    // A turn of a nearly symmetric shape leaves the ICP system nearly free along the symmetry:
    // damped, as the follower's ICP is, so that a step along it cannot throw the pose off.
    let damped = IcpParams {
        damping: icp.damping.max(TURN_DAMPING),
        ..*icp
    };
    let base_explained = all(&judged, d, Explained::NearInColour);
    let mut best: Option<(Refined, usize, usize)> = None;
    for (k, (_, start, _)) in candidates.iter().enumerate() {
        // Refined only where it already explains more than the pose: ICP is the cost here.
        let (more, by) = (base_explained + 1, Explained::NearInColour);
        if surface
            .count(scene, &judged, start, d, by, Need::Reach(more))
            .is_none()
        {
            continue;
        }
        let v = facing_view(views, start).unwrap_or(view);
        let turned = refine_view(&views[v], scene, &[*start], &damped)?;
        let last = k + 1 == candidates.len();
        let need = best.as_ref().map_or(more, |b| b.2 + 1);
        let need = if last {
            Need::Reach(need)
        } else {
            Need::AtLeast(need)
        };
        let pose = turned.result.target_from_source;
        if let Some(explained) = surface.count(scene, &judged, &pose, d, by, need) {
            best = Some((turned, v, explained));
        }
    }
    let ms = refined.ms + t0.elapsed().as_secs_f64() * 1e3;
    Ok(match best {
        Some((turned, v, _)) => Turned {
            refined: Refined {
                result: turned.result,
                start: refined.start,
                score: turned.score,
                ms,
            },
            view: v,
        },
        None => Turned {
            refined: Refined { ms, ..refined },
            view,
        },
    })
}

#[cfg(test)]
mod tests {
    use posepipe_cloud::{synthetic, PointCloud};

    use super::*;
    use crate::parts::{prepare, PrepareParams};
    use crate::transform::{from_axis_angle, pose_error, transform_cloud};

    /// A closed box whose faces have different colours (box_surface's per-face print): every
    /// half turn about an axis fits its shape exactly, only colour tells them apart.
    fn printed_box() -> PointCloud {
        synthetic::box_surface([0.01, -0.02, 0.03], [0.2, 0.1, 0.3], 0.003)
    }

    fn camera_from_model() -> Transform {
        from_axis_angle([0.3, 1.0, 0.2], 0.8, [0.05, -0.02, 0.9])
    }

    fn setup(colours: bool) -> (Prepared, Fine, ModelFrame) {
        let mut model = printed_box();
        if !colours {
            model.colors = None;
        }
        let p = PrepareParams::default();
        let view = prepare(&model, &p).unwrap();
        let scene = prepare(&transform_cloud(&model, &camera_from_model()), &p).unwrap();
        let frame = ModelFrame::of(std::slice::from_ref(&view)).unwrap();
        (view, scene.fine, frame)
    }

    /// The pose end for end (a half turn about the box's middle axis through its centre).
    fn end_for_end(frame: &ModelFrame) -> Transform {
        let turn = ModelFrame {
            axes: [frame.axes[1]; 3],
            ..*frame
        }
        .turns(std::f64::consts::PI);
        camera_from_model() * turn[0]
    }

    /// [`search`] with one view.
    fn turn_search(
        view: &Prepared,
        scene: &Fine,
        refined: Refined,
        params: &TurnParams,
    ) -> Refined {
        let views = std::slice::from_ref(view);
        let surface = Surface::of(views).unwrap();
        let turned = search(
            views,
            0,
            scene,
            refined,
            &surface,
            &IcpParams::default(),
            params,
        );
        turned.unwrap().refined
    }

    fn refined_from(view: &Prepared, scene: &Fine, start: Transform) -> Refined {
        refine_view(view, scene, &[start], &IcpParams::default()).unwrap()
    }

    /// The printed box's surface, its scene, its frame, and every 7th scene point.
    fn surface_setup() -> (Surface, Fine, ModelFrame, Vec<usize>) {
        let (view, scene, frame) = setup(true);
        let surface = Surface::of(std::slice::from_ref(&view)).unwrap();
        let sample = (0..scene.len()).step_by(7).collect();
        (surface, scene, frame, sample)
    }

    #[test]
    fn the_bounded_counts_settle_as_the_full_ones() {
        let (surface, scene, frame, sample) = surface_setup();
        let d = 0.01;
        for pose in [camera_from_model(), end_for_end(&frame)] {
            let count = |by, need| surface.count(&scene, &sample, &pose, d, by, need);
            let (agree, near) = (
                count(Explained::NearInColour, Need::All).unwrap(),
                count(Explained::Near, Need::All).unwrap(),
            );
            // Near, counted by brute force.
            let model_from_camera = rigid_inverse(&pose);
            let brute = sample
                .iter()
                .filter(|&&i| {
                    let q = apply(&model_from_camera, &scene.points[i]);
                    surface.points.iter().any(|p| {
                        let dd: f32 = (0..3).map(|k| (p[k] - q[k]).powi(2)).sum();
                        dd < (d * d) as f32
                    })
                })
                .count();
            assert_eq!(near, brute);
            assert!(agree > 2 && agree <= near, "{agree} {near}");
            for need in [0, 1, agree / 2, agree, agree + 1, sample.len() + 1] {
                let full = (agree >= need).then_some(agree);
                let colour = Explained::NearInColour;
                assert_eq!(count(colour, Need::AtLeast(need)), full, "need {need}");
                let stopped = count(colour, Need::Reach(need));
                assert_eq!(stopped.is_some(), full.is_some(), "need {need}");
                assert!(stopped.is_none_or(|k| k >= need && k <= agree));
                let covered = count(Explained::Near, Need::Reach(need));
                assert_eq!(covered.is_some(), near >= need, "need {need}");
            }
        }
    }

    #[test]
    fn recentring_brings_a_shifted_pose_back_and_screens_what_cannot_fit() {
        let (surface, scene, frame, sample) = surface_setup();
        let d = 0.01;
        let near = |pose: &Transform| {
            let n = surface.count(&scene, &sample, pose, 2.0 * d, Explained::Near, Need::All);
            n.unwrap()
        };
        let truth = camera_from_model();
        let mut off = truth;
        off[(0, 3)] += 0.006;
        off[(2, 3)] -= 0.004;
        let need = (0.8 * near(&truth) as f64).ceil() as usize;
        let back = surface
            .recentred(&scene, &sample, &off, 3.0 * d, 2.0 * d, need)
            .expect("a pose 7 mm off still fits");
        let (_, start_m) = pose_error(&off, &truth);
        let (_, back_m) = pose_error(&back, &truth);
        assert!(back_m < 0.5 * start_m, "{back_m} m from {start_m} m");
        // Nothing reaches more points than the sample has; a quarter turn of a 20 x 10 x 30 cm
        // box about its longest axis leaves much of the scene uncovered.
        let all = sample.len() + 1;
        assert!(surface
            .recentred(&scene, &sample, &off, 3.0 * d, 2.0 * d, all)
            .is_none());
        let quarter = frame.turn(&frame.axes[0], std::f64::consts::FRAC_PI_2);
        let turned = truth * quarter;
        let screened = surface.recentred(&scene, &sample, &turned, 3.0 * d, 2.0 * d, need);
        assert!(screened.is_none(), "{} of {need}", near(&turned));
    }

    #[test]
    fn frame_is_the_box_centre_and_its_axes_longest_first() {
        let (_, _, f) = setup(true);
        assert!(
            (f.centre - Vector3::new(0.01, -0.02, 0.03)).norm() < 2e-3,
            "{}",
            f.centre
        );
        for (axis, along) in f.axes.iter().zip([2, 0, 1]) {
            assert!(axis[along].abs() > 0.999, "{axis}");
        }
        let turns = f.turns(30f64.to_radians());
        assert_eq!(turns.len(), 33);
        // Each turn keeps the centre where it is.
        for t in &turns {
            let c = t.fixed_view::<3, 3>(0, 0) * f.centre + t.fixed_view::<3, 1>(0, 3);
            assert!((c - f.centre).norm() < 1e-9);
        }
    }

    #[test]
    fn colour_turns_a_box_left_end_for_end_back() {
        let (view, scene, frame) = setup(true);
        let wrong = refined_from(&view, &scene, end_for_end(&frame));
        // ICP alone stays: the turned box fits the shape exactly.
        let (deg, _) = pose_error(&camera_from_model(), &wrong.result.target_from_source);
        assert!(deg > 170.0, "{deg}");
        let fixed = turn_search(&view, &scene, wrong, &TurnParams::default());
        let (deg, m) = pose_error(&camera_from_model(), &fixed.result.target_from_source);
        assert!(deg < 0.5 && m < 1e-3, "{deg} deg {m} m");
        assert!(fixed.score > wrong.score);
        assert_eq!(fixed.start, wrong.start);
        // Searching from the right pose keeps it.
        let right = refined_from(&view, &scene, camera_from_model());
        let kept = turn_search(&view, &scene, right, &TurnParams::default());
        assert_eq!(kept.result, right.result);
    }

    #[test]
    fn without_colour_or_turned_off_the_pose_stays() {
        let (view, scene, frame) = setup(false);
        let wrong = refined_from(&view, &scene, end_for_end(&frame));
        let kept = turn_search(&view, &scene, wrong, &TurnParams::default());
        assert_eq!(
            kept.result, wrong.result,
            "shape alone cannot prefer a turn"
        );
        let (view, scene, frame) = setup(true);
        let wrong = refined_from(&view, &scene, end_for_end(&frame));
        let off = turn_search(&view, &scene, wrong, &TurnParams::OFF);
        assert_eq!(off, wrong);
    }

    /// A ball with a print of three colour caps on white: its shape fits every turn.
    fn printed_ball(radius: f32) -> PointCloud {
        let n = 6000;
        let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
        let (mut points, mut normals, mut colors) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..n {
            let z = 1.0 - (2 * i + 1) as f32 / n as f32;
            let r = (1.0 - z * z).sqrt();
            let a = golden * i as f32;
            let d = [r * a.cos(), r * a.sin(), z];
            points.push(d.map(|c| c * radius));
            normals.push(d);
            colors.push(if d[0] > 0.6 {
                [220, 30, 30]
            } else if d[1] > 0.5 {
                [30, 40, 210]
            } else if d[2] > 0.7 || (d[2] < -0.3 && d[0] < 0.0) {
                [30, 170, 40]
            } else {
                [235, 235, 235]
            });
        }
        let mut c = PointCloud::from_points(points);
        c.normals = Some(normals);
        c.colors = Some(colors);
        c
    }

    #[test]
    fn a_printed_ball_turned_any_way_comes_back_by_its_print() {
        let ball = printed_ball(0.06);
        let p = PrepareParams::default();
        let view = prepare(&ball, &p).unwrap();
        let frame = ModelFrame::of(std::slice::from_ref(&view)).unwrap();
        assert!(frame.isotropic());
        let turns = frame.turns(30f64.to_radians());
        assert!(turns.len() > 200, "{}", turns.len());
        // The camera sees the half facing it.
        let pose = camera_from_model();
        let mut seen = transform_cloud(&ball, &pose);
        let keep: Vec<bool> = seen
            .points
            .iter()
            .zip(seen.normals.as_ref().unwrap())
            .map(|(q, n)| (0..3).map(|k| q[k] * n[k]).sum::<f32>() < 0.0)
            .collect();
        fn pick<T: Copy>(v: &[T], keep: &[bool]) -> Vec<T> {
            v.iter()
                .zip(keep)
                .filter(|(_, k)| **k)
                .map(|(x, _)| *x)
                .collect()
        }
        seen = PointCloud {
            points: pick(&seen.points, &keep),
            normals: Some(pick(seen.normals.as_ref().unwrap(), &keep)),
            colors: Some(pick(seen.colors.as_ref().unwrap(), &keep)),
            ..PointCloud::from_points(Vec::new())
        };
        seen.width = seen.points.len() as u32;
        let scene = prepare(&seen, &p).unwrap().fine;
        let wrong = pose * from_axis_angle([1.0, 2.0, 0.5], 100f64.to_radians(), [0.0; 3]);
        let wrong = refined_from(&view, &scene, wrong);
        let (deg, _) = pose_error(&pose, &wrong.result.target_from_source);
        assert!(deg > 60.0, "ICP alone cannot turn a ball: {deg}");
        let fixed = turn_search(&view, &scene, wrong, &TurnParams::default());
        let (deg, m) = pose_error(&pose, &fixed.result.target_from_source);
        assert!(deg < 6.0 && m < 1e-3, "{deg} deg {m} m");
    }

    /// A red can (model frame, z up, on z = 0; tall, so that its axis is its longest principal
    /// one) with a white label round its +x side: only the label shows its turn. Points every
    /// 4 mm with outward normals.
    fn labelled_can() -> PointCloud {
        use std::f32::consts::PI;
        let (r, h, step) = (0.04f32, 0.14f32, 0.004f32);
        let (mut points, mut normals, mut colors) = (Vec::new(), Vec::new(), Vec::new());
        let around = (2.0 * PI * r / step) as usize;
        for i in 0..around {
            let a = 2.0 * PI * i as f32 / around as f32 - PI;
            for j in 0..=(h / step) as usize {
                let z = j as f32 * step;
                points.push([r * a.cos(), r * a.sin(), z]);
                normals.push([a.cos(), a.sin(), 0.0]);
                let label = a.abs() < 1.0 && (0.03..0.11).contains(&z);
                colors.push(if label {
                    [235, 235, 225]
                } else {
                    [200, 40, 40]
                });
            }
        }
        for ring in 0..(r / step) as usize {
            let rr = ring as f32 * step;
            let n = ((2.0 * PI * rr / step) as usize).max(1);
            for i in 0..n {
                let a = 2.0 * PI * i as f32 / n as f32;
                points.push([rr * a.cos(), rr * a.sin(), h]);
                normals.push([0.0, 0.0, 1.0]);
                colors.push([200, 40, 40]);
            }
        }
        let mut c = PointCloud::from_points(points);
        c.normals = Some(normals);
        c.colors = Some(colors);
        c
    }

    /// OpenCV `camera_from_model` of a camera at `eye` (model frame, z up) looking at `at`.
    fn looking(eye: [f64; 3], at: [f64; 3]) -> Transform {
        let (eye, at) = (Vector3::from(eye), Vector3::from(at));
        let forward = (at - eye).normalize();
        let right = forward.cross(&Vector3::z()).normalize();
        let down = forward.cross(&right);
        let r = Matrix3::from_rows(&[right.transpose(), down.transpose(), forward.transpose()]);
        crate::transform::from_parts(&r, (-(r * eye)).into())
    }

    /// The points of `c` whose normals face `eye` (model frame).
    fn facing(c: &PointCloud, eye: [f32; 3]) -> PointCloud {
        let normals = c.normals.as_ref().unwrap();
        let keep: Vec<usize> = (0..c.len())
            .filter(|&i| {
                (0..3)
                    .map(|k| (eye[k] - c.points[i][k]) * normals[i][k])
                    .sum::<f32>()
                    > 0.0
            })
            .collect();
        let mut out = PointCloud::from_points(keep.iter().map(|&i| c.points[i]).collect());
        out.normals = Some(keep.iter().map(|&i| normals[i]).collect());
        out.colors = c
            .colors
            .as_ref()
            .map(|cs| keep.iter().map(|&i| cs[i]).collect());
        out
    }

    #[test]
    fn a_label_only_other_views_saw_turns_a_can_back_with_the_view_that_sees_it() {
        use crate::parts::PrepareParams;
        let p = PrepareParams::default();
        // Views from four sides; the one from behind (3) never saw the label.
        let view_from = |eye: [f32; 3]| {
            let prep = PrepareParams {
                viewpoint: eye,
                ..p.clone()
            };
            prepare(&facing(&labelled_can(), eye), &prep).unwrap()
        };
        let views = [
            view_from([0.6, 0.0, 0.35]),
            view_from([0.0, 0.6, 0.35]),
            view_from([0.0, -0.6, 0.35]),
            view_from([-0.6, 0.0, 0.35]),
        ];
        assert!(views[3]
            .fine
            .colors
            .as_ref()
            .unwrap()
            .iter()
            .all(|c| c[1] < 100));
        // The scene: the can seen from the label's side.
        let eye = [0.6, 0.1, 0.35];
        let camera_from_model = looking(eye, [0.0, 0.0, 0.07]);
        let seen = facing(&labelled_can(), eye.map(|v| v as f32));
        let scene = prepare(&transform_cloud(&seen, &camera_from_model), &p)
            .unwrap()
            .fine;
        // Turned about its axis, seen by the view from behind, which fits it just as well
        // (damped ICP: a can's axis leaves the system free).
        let icp = IcpParams {
            damping: TURN_DAMPING,
            ..IcpParams::default()
        };
        let z = from_axis_angle([0.0, 0.0, 1.0], 150f64.to_radians(), [0.0; 3]);
        let wrong = refine_view(&views[3], &scene, &[camera_from_model * z], &icp).unwrap();
        let (deg, _) = pose_error(&camera_from_model, &wrong.result.target_from_source);
        assert!(deg > 120.0, "{deg}");
        let params = TurnParams::default();
        let surface = Surface::of(&views).unwrap();
        let turned = search(&views, 3, &scene, wrong, &surface, &icp, &params).unwrap();
        let (deg, m) = pose_error(
            &camera_from_model,
            &turned.refined.result.target_from_source,
        );
        // ICP has no grip about the axis: the climb (last step 3.3 deg) and the label's edge at
        // the 1 cm voxels set the resolution.
        assert!(deg < 10.0 && m < 2e-3, "{deg} deg {m} m");
        assert_eq!(
            turned.view, 0,
            "refined with the view that faces the camera"
        );
        assert_eq!(facing_view(&views, &camera_from_model), Some(0));
        // The view from behind alone, turned, never shows the label: the old rule's blind spot.
        let blind = Surface::of(&views[3..]).unwrap();
        let kept = search(&views[3..], 0, &scene, wrong, &blind, &icp, &params).unwrap();
        let (deg, _) = pose_error(&camera_from_model, &kept.refined.result.target_from_source);
        assert!(deg > 60.0, "{deg}");
    }
}
