//! Turns that geometry cannot see. A shape that is (nearly) symmetric — a box end for end, a can
//! about its axis, a mug whose handle is hidden, a ball any way — fits the scene about as well
//! turned, so features and ICP settle on one of those poses by chance, and only the print tells
//! them apart. [`search`] turns stage 3's pose about the model's own principal axes (through its
//! centre) in steps, keeps the turns whose shape still lands on the scene nearly as well, refines
//! those whose colours agree best, and takes a refined turn where it scores higher than the pose
//! by the rule [`refine_view`] chooses among starts with (ICP fitness x colour agreement).

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::icp::IcpParams;
use crate::nearest::Hint;
use crate::pipeline::{colors_agree, refine_view, Fine, Prepared, Refined, RegisterError};
use crate::transform::{apply, Transform};

/// Levenberg-Marquardt damping (at least) of ICP from a turn (see `IcpParams::damping`).
const TURN_DAMPING: f64 = 1e-3;

/// How [`search`] looks for turns. Defaults: 30 degree steps, 2 refined.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TurnParams {
    /// Step of the turns about each principal axis (degrees): 360 / step - 1 turns an axis.
    /// 0 turns the search off.
    pub step_deg: f64,
    /// A turn is a candidate where at least this fraction as many view points land on the
    /// scene as at the pose (within twice ICP's distance: a turn is up to half a step off).
    pub min_overlap_ratio: f64,
    /// Candidates refined by ICP, the best by overlap x colour agreement first; 0 turns the
    /// search off.
    pub refine: usize,
    /// View points the screening looks at, at most (evenly strided).
    pub max_points: usize,
}

impl Default for TurnParams {
    fn default() -> Self {
        TurnParams {
            step_deg: 30.0,
            min_overlap_ratio: 0.8,
            refine: 2,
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

    fn enabled(&self) -> bool {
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

/// Of the `view`'s points at `sample`, moved by `t`: the share within `max_d` of a scene point,
/// and the share that also meet one of about their colour (every near one where either cloud
/// has no colours).
fn overlap(
    view: &Prepared,
    scene: &Fine,
    sample: &[usize],
    t: &Transform,
    max_d: f64,
) -> (f64, f64) {
    let max_d2 = (max_d * max_d) as f32;
    let index = scene.index();
    let colours = view.fine.colors.as_deref().zip(scene.colors.as_deref());
    let (mut near, mut agree) = (0usize, 0usize);
    // Neighbouring sample points search from each other's leaf, within the bound only.
    let mut hint = Hint::default();
    for &i in sample {
        let q = apply(t, &view.fine.points[i]);
        let Some(n) = index.nearest_within(&q, max_d2, &mut hint) else {
            continue;
        };
        near += 1;
        agree +=
            colours.is_none_or(|(vc, sc)| colors_agree(&vc[i], &sc[n.index as usize])) as usize;
    }
    let n = sample.len().max(1) as f64;
    (near as f64 / n, agree as f64 / n)
}

/// Stage 3's `refined` pose of `view`, or a turn of it about `frame`'s axes that scores higher
/// once refined (see the module docs). The result keeps `refined.start`; its time includes the
/// search.
pub fn search(
    view: &Prepared,
    scene: &Fine,
    refined: Refined,
    frame: &ModelFrame,
    icp: &IcpParams,
    params: &TurnParams,
) -> Result<Refined, RegisterError> {
    if !params.enabled() || view.fine.is_empty() || scene.is_empty() {
        return Ok(refined);
    }
    let t0 = std::time::Instant::now();
    let stride = view.fine.len().div_ceil(params.max_points);
    let sample: Vec<usize> = (0..view.fine.len())
        .step_by(stride)
        .filter(|&i| view.fine.points[i].iter().all(|c| c.is_finite()))
        .collect();
    let d = 2.0 * icp.max_correspondence_m;
    let pose = refined.result.target_from_source;
    let (base_near, base_agree) = overlap(view, scene, &sample, &pose, d);
    let turns = frame.turns(params.step_deg.to_radians());
    let screened: Vec<(usize, f64, f64)> = turns
        .par_iter()
        .enumerate()
        .map(|(i, turn)| {
            let (near, agree) = overlap(view, scene, &sample, &(pose * turn), d);
            (i, near, agree)
        })
        .collect();
    let mut candidates: Vec<(usize, f64)> = screened
        .into_iter()
        .filter(|&(_, near, agree)| {
            near >= params.min_overlap_ratio * base_near && agree > base_agree
        })
        .map(|(i, _, agree)| (i, agree))
        .collect();
    candidates.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    candidates.truncate(params.refine);
    if candidates.is_empty() {
        return Ok(refined);
    }
    // On a ball-like shape each candidate climbs by smaller turns about the axes (a third, then
    // a ninth of a step) while its colours agree better: there the shape holds no turn, so ICP
    // cannot finish it. Elsewhere ICP settles what the shape constrains, and a climb by colour
    // alone trades fit for print (measured: a plain red cap's brim on the table, 22 -> 25 deg).
    let step = params.step_deg.to_radians();
    let climbs: &[f64] = if frame.isotropic() {
        &[step / 3.0, step / 3.0, step / 9.0, step / 9.0]
    } else {
        &[]
    };
    let starts: Vec<Transform> = candidates
        .iter()
        .map(|&(i, agree)| {
            let mut best = (pose * turns[i], agree);
            for &fine in climbs {
                let climbed = frame
                    .nudges(fine)
                    .iter()
                    .map(|n| {
                        let t = best.0 * n;
                        (t, overlap(view, scene, &sample, &t, d).1)
                    })
                    .max_by(|a, b| a.1.total_cmp(&b.1));
                match climbed {
                    Some(c) if c.1 > best.1 => best = c,
                    _ => {}
                }
            }
            best.0
        })
        .collect();
    // A turn of a nearly symmetric shape leaves the ICP system nearly free along the symmetry:
    // damped, as the follower's ICP is, so that a step along it cannot throw the pose off.
    let damped = IcpParams {
        damping: icp.damping.max(TURN_DAMPING),
        ..*icp
    };
    let turned = refine_view(view, scene, &starts, &damped)?;
    let ms = refined.ms + t0.elapsed().as_secs_f64() * 1e3;
    Ok(if turned.score > refined.score {
        Refined {
            result: turned.result,
            start: refined.start,
            score: turned.score,
            ms,
        }
    } else {
        Refined { ms, ..refined }
    })
}

#[cfg(test)]
mod tests {
    use posepipe_cloud::{synthetic, PointCloud};

    use super::*;
    use crate::pipeline::{prepare, PrepareParams};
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

    fn turn_search(
        view: &Prepared,
        scene: &Fine,
        refined: Refined,
        frame: &ModelFrame,
        params: &TurnParams,
    ) -> Refined {
        search(view, scene, refined, frame, &IcpParams::default(), params).unwrap()
    }

    fn refined_from(view: &Prepared, scene: &Fine, start: Transform) -> Refined {
        refine_view(view, scene, &[start], &IcpParams::default()).unwrap()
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
        let fixed = turn_search(&view, &scene, wrong, &frame, &TurnParams::default());
        let (deg, m) = pose_error(&camera_from_model(), &fixed.result.target_from_source);
        assert!(deg < 0.5 && m < 1e-3, "{deg} deg {m} m");
        assert!(fixed.score > wrong.score);
        assert_eq!(fixed.start, wrong.start);
        // Searching from the right pose keeps it.
        let right = refined_from(&view, &scene, camera_from_model());
        let kept = turn_search(&view, &scene, right, &frame, &TurnParams::default());
        assert_eq!(kept.result, right.result);
    }

    #[test]
    fn without_colour_or_turned_off_the_pose_stays() {
        let (view, scene, frame) = setup(false);
        let wrong = refined_from(&view, &scene, end_for_end(&frame));
        let kept = turn_search(&view, &scene, wrong, &frame, &TurnParams::default());
        assert_eq!(
            kept.result, wrong.result,
            "shape alone cannot prefer a turn"
        );
        let (view, scene, frame) = setup(true);
        let wrong = refined_from(&view, &scene, end_for_end(&frame));
        let off = turn_search(&view, &scene, wrong, &frame, &TurnParams::OFF);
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
        let fixed = turn_search(&view, &scene, wrong, &frame, &TurnParams::default());
        let (deg, m) = pose_error(&pose, &fixed.result.target_from_source);
        assert!(deg < 6.0 && m < 1e-3, "{deg} deg {m} m");
    }
}
