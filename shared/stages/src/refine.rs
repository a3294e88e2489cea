//! Stage 3 on one coarse result: ICP (point-to-plane, 1 cm by default) of the chosen stored
//! view against the scene crop the worker prepared, from each coarse candidate (the best
//! fitness wins, as `register_views` does), then the turn search; a result that found nothing
//! or failed passes through unchanged. An ICP error keeps the coarse pose and names the
//! error. On a track's periodic check the coarse pose replaces the followed one only when it
//! fits clearly better ([`refine_coarse`]). The outcome is typed ([`RefineOutcome`]); the
//! refiner process turns it into a message.

use nalgebra::Matrix4;
use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::*;
use posepipe_modeldb::PreparedViews;
use posepipe_registration::pipeline::{refine_turned, refine_view, Fine};
use posepipe_registration::transform::from_row_major;
use posepipe_registration::turns::{TurnParams, Turned};

use posepipe_config::Config;
use posepipe_config::RefineStage;

/// A pose stage 3 refined.
#[derive(Debug, Clone, Copy)]
pub struct IcpPose {
    /// The stored view it was refined with (a kept turn brings its own).
    pub view: u32,
    /// Which of the starts ICP reached it from.
    pub start: u32,
    pub camera_from_model: Matrix4<f64>,
    pub fitness: f64,
    pub inlier_rmse: f64,
    /// Fitness x colour agreement.
    pub score: f64,
}

/// What stage 3 made of one coarse result.
#[derive(Debug, Clone, Default)]
pub struct RefineOutcome {
    /// ICP's pose from the coarse candidates.
    pub refined: Option<IcpPose>,
    /// Why there is no refined pose (the coarse pose stays).
    pub failure: Option<String>,
    /// A track's check kept the followed pose (found, `confirmed`).
    pub confirmed: Option<IcpPose>,
    pub icp_ns: u64,
}

/// Stage 3 of one found result: ICP from each of its candidates (or its pose) against `scene`,
/// then the turns only colour tells apart ([`posepipe_registration::turns::search`]; a kept turn brings the view it
/// was refined with). The refined pose and its start, or why there is none (the coarse pose
/// then stays).
pub fn refine(
    views: &PreparedViews,
    stage: &RefineStage,
    coarse: &PoseResult,
    scene: &Fine,
) -> Result<IcpPose, String> {
    let view_index = coarse.view as usize;
    let Some(all) = views
        .views(coarse.obj_id)
        .filter(|all| view_index < all.len())
    else {
        return Err(format!(
            "refiner: view {} of instance {} is not in the model database",
            coarse.view, coarse.obj_id
        ));
    };
    let mut starts: Vec<_> = coarse.candidates().iter().map(from_row_major).collect();
    if starts.is_empty() {
        starts.push(from_row_major(&coarse.camera_from_model));
    }
    let surface = views.surface(coarse.obj_id);
    let refined = refine_turned(
        all,
        view_index,
        scene,
        &starts,
        surface,
        &stage.icp,
        &stage.turns,
    );
    match refined {
        Ok(Turned { refined, view }) => Ok(IcpPose {
            view: view as u32,
            start: refined.start as u32,
            camera_from_model: refined.result.target_from_source,
            fitness: refined.result.fitness,
            inlier_rmse: refined.result.inlier_rmse,
            score: refined.score,
        }),
        Err(e) => Err(format!("refiner: {e}")),
    }
}

/// Stage 3 of a coarse result: [`refine`] when it found the object (a check without the turn
/// search). A track's periodic check (`tracking = check`) also runs ICP from the track's prior
/// (its prediction) with the followed view and with coarse's, keeps the better, and keeps that
/// pose (`confirmed`) when it holds by the loss rule and coarse found nothing or scored at most
/// `track.check_margin` higher: a coarse pose of a nearly symmetric
/// object (a cap's brim on the table, a mug's hidden handle) that fits about as well is no
/// reason to turn a track that was right, while a drifted track loses to a clearly better fit.
pub fn refine_coarse(
    views: &PreparedViews,
    cfg: &Config,
    r: &PoseResult,
    scene: &Fine,
) -> RefineOutcome {
    let found = r.job_status() == Some(JobStatus::Found);
    let check = r.tracked() == Some(Tracked::Check);
    // A check looks for drift: the track's turn was chosen by colour when it began, and a turn
    // found now from a view that happens to fit colours better is no reason to flip it.
    let without_turns;
    let stage = if check {
        without_turns = RefineStage {
            turns: TurnParams::OFF,
            ..cfg.refine.clone()
        };
        &without_turns
    } else {
        &cfg.refine
    };
    let mut out = RefineOutcome::default();
    if found {
        let t = now_ns();
        match refine(views, stage, r, scene) {
            Ok(refined) => out.refined = Some(refined),
            Err(why) => out.failure = Some(why),
        }
        out.icp_ns = now_ns() - t;
    }
    if !check || scene.points.is_empty() {
        return out;
    }
    // The prior is judged with the view it was followed with and with coarse's (like for
    // like), the better of the two: coarse's view alone may be another side of the object,
    // which a right prior fits worse than a wrong coarse pose does.
    let coarse_view = match (found, &out.refined) {
        (true, Some(p)) => p.view,
        (true, None) => r.view,
        (false, _) => r.prior_view,
    };
    let mut candidates = vec![r.prior_view];
    if coarse_view != r.prior_view {
        candidates.push(coarse_view);
    }
    let t = now_ns();
    let prior = from_row_major(&r.prior);
    let held = candidates
        .into_iter()
        .filter_map(|v| {
            let view = views.view(r.obj_id, v as usize)?;
            let held = refine_view(view, scene, &[prior], &cfg.refine.icp).ok()?;
            Some((v, held))
        })
        .max_by(|a, b| a.1.score.total_cmp(&b.1.score).then(b.0.cmp(&a.0)));
    out.icp_ns += now_ns() - t;
    let Some((view_index, held)) = held else {
        return out;
    };
    if cfg.track.lost(&prior, &held.result).is_some() {
        return out;
    }
    let coarse_score = out.refined.map(|p| p.score);
    if coarse_score.is_some_and(|c| c > held.score * (1.0 + cfg.track.check_margin)) {
        return out;
    }
    out.confirmed = Some(IcpPose {
        view: view_index,
        start: 0, // its one start, the prior
        camera_from_model: held.result.target_from_source,
        fitness: held.result.fitness,
        inlier_rmse: held.result.inlier_rmse,
        score: held.score,
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    use nalgebra::{Rotation3, Vector3};
    use posepipe_cloud::synthetic::box_surface;
    use posepipe_modeldb::{ModelDb, Object, View};
    use posepipe_registration::pipeline::{prepare, PrepareParams};
    use posepipe_registration::transform::{to_row_major, transform_cloud};

    /// One object (a 20 x 10 x 6 cm box) with one view, and a scene of it at `camera_from_model`.
    fn setup() -> (PreparedViews, Fine, Matrix4) {
        let params = PrepareParams::default();
        let model = prepare(&box_surface([0.0; 3], [0.2, 0.1, 0.06], 0.004), &params).unwrap();
        let view = View::from_prepared(Matrix4::identity(), model);
        let db = ModelDb {
            prepare: params.clone(),
            objects: vec![Object {
                id: 4,
                name: "box".into(),
                views: vec![view],
            }],
        };
        let mut truth = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.3).to_homogeneous();
        truth[(2, 3)] = 0.8;
        let scene_cloud = transform_cloud(&box_surface([0.0; 3], [0.2, 0.1, 0.06], 0.004), &truth);
        let scene = prepare(&scene_cloud, &params).unwrap().fine;
        (PreparedViews::new(&db), scene, truth)
    }

    type Matrix4 = nalgebra::Matrix4<f64>;

    fn offset(m: &Matrix4, dx: f64) -> Matrix4 {
        let mut m = *m;
        m[(0, 3)] += dx;
        m
    }

    /// The defaults with tracking on.
    fn tracking() -> Config {
        Config {
            track: posepipe_config::TrackParams {
                enabled: true,
                ..Default::default()
            },
            ..Default::default()
        }
    }

    fn check(found: bool, coarse_pose: &Matrix4, prior: &Matrix4) -> RefineOutcome {
        let r = PoseResult {
            obj_id: 4,
            status: if found {
                JobStatus::Found
            } else {
                JobStatus::NotFound
            } as u32,
            tracking: Tracked::Check as u32,
            camera_from_model: to_row_major(coarse_pose),
            prior: to_row_major(prior),
            ..Default::default()
        };
        let (views, scene, _) = setup();
        refine_coarse(&views, &tracking(), &r, &scene)
    }

    /// The outcome's pose: the confirmed track's, else ICP's from coarse.
    fn pose(o: &RefineOutcome) -> &IcpPose {
        o.confirmed.as_ref().or(o.refined.as_ref()).expect("a pose")
    }

    fn error_m(o: &RefineOutcome, truth: &Matrix4) -> f64 {
        let p = pose(o).camera_from_model;
        (p.fixed_view::<3, 1>(0, 3) - truth.fixed_view::<3, 1>(0, 3)).norm()
    }

    #[test]
    fn a_check_keeps_the_track_unless_coarse_fits_clearly_better() {
        let (_, _, truth) = setup();
        // Both reach the truth: the followed pose stays (confirmed).
        let o = check(true, &offset(&truth, 0.003), &offset(&truth, -0.003));
        assert!(o.confirmed.is_some());
        assert!(error_m(&o, &truth) < 0.002, "{}", error_m(&o, &truth));
        // Coarse found nothing: the followed pose stays (confirmed: found).
        let o = check(false, &truth, &offset(&truth, 0.002));
        assert!(o.confirmed.is_some());
        // The track drifted half a box off: coarse's pose wins, refined, not confirmed.
        let o = check(true, &truth, &offset(&truth, 0.1));
        assert!(o.confirmed.is_none() && o.refined.is_some());
        assert!(error_m(&o, &truth) < 0.002);
    }

    /// A right track followed with the box's front face; coarse chose the back face turned
    /// half round onto the front (the same shape, other colours). Judged with coarse's view
    /// alone the prior would put the back face where the scene has nothing and lose; judged
    /// with its own view too it holds.
    #[test]
    fn a_check_judges_the_prior_with_the_view_it_was_followed_with() {
        let params = PrepareParams::default();
        let model = box_surface([0.0; 3], [0.2, 0.1, 0.06], 0.004);
        let face = |side: f32| {
            let keep: Vec<usize> = (0..model.points.len())
                .filter(|&i| model.points[i][2] * side > 0.029)
                .collect();
            model.select(&keep)
        };
        let (front, back) = (face(-1.0), face(1.0));
        let mut truth = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.2).to_homogeneous();
        truth[(2, 3)] = 0.8;
        let scene = prepare(&transform_cloud(&front, &truth), &params)
            .unwrap()
            .fine;
        let view = |c: &posepipe_cloud::PointCloud| {
            View::from_prepared(Matrix4::identity(), prepare(c, &params).unwrap())
        };
        let db = ModelDb {
            prepare: params.clone(),
            objects: vec![Object {
                id: 4,
                name: "box".into(),
                views: vec![view(&front), view(&back)],
            }],
        };
        let views = PreparedViews::new(&db);
        let flipped = truth * Rotation3::from_axis_angle(&Vector3::x_axis(), PI).to_homogeneous();
        let r = PoseResult {
            obj_id: 4,
            status: JobStatus::Found as u32,
            tracking: Tracked::Check as u32,
            view: 1,
            camera_from_model: to_row_major(&flipped),
            prior_view: 0,
            prior: to_row_major(&truth),
            ..Default::default()
        };
        let o = refine_coarse(&views, &tracking(), &r, &scene);
        let confirmed = o.confirmed.expect("the track confirmed");
        assert_eq!(confirmed.view, 0);
        let (deg, _) =
            posepipe_registration::transform::pose_error(&confirmed.camera_from_model, &truth);
        assert!(deg < 2.0, "{deg} degrees from the truth");
    }
}
