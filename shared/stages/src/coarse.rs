//! Stage 2 on one job: for the job's instance, prepare the scene crop once (fine cloud with
//! normals, keypoints, FPFH), register every stored view to it (RANSAC or FGR, 1 cm) and keep
//! the view with the most consistent correspondences (at least the method's `min_inliers`);
//! where stage 1 was unsure, its runners-up too, keeping the instance that explains the box
//! best ([`crate::verify`]). The outcome is typed ([`CoarseOutcome`]); the worker process
//! turns it into a message.

use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::*;
use posepipe_modeldb::PreparedViews;
use posepipe_registration::pipeline::{
    coarse_views, prepare, refine_view, PrepareParams, Prepared, RegisterError, RegisterParams,
    ViewResult, ViewThreads,
};
use posepipe_registration::turns::TurnParams;

use crate::crop::cloud_of;
use crate::verify::{box_overlap, Verify};
use crate::SettingsError;
use posepipe_config::Config;

/// Stage 2's settings: the config's coarse method, the scene preparation the database's
/// views were made with, and when stage 1's answer is checked by registration.
#[derive(Debug, Clone, PartialEq)]
pub struct CoarseSettings {
    pub prepare: PrepareParams,
    pub register: RegisterParams,
    /// `None`: stage 1's instance is registered alone.
    pub verify: Option<Verify>,
}

impl CoarseSettings {
    pub fn of(cfg: &Config, views: &PreparedViews) -> Result<CoarseSettings, SettingsError> {
        Ok(CoarseSettings {
            prepare: cfg.prepare_params(&views.prepare).map_err(SettingsError)?,
            register: RegisterParams {
                coarse: cfg.coarse_params(),
                icp: None,
                mutual: true,
                color_weighted: cfg.coarse.color_weighted,
                turns: TurnParams::OFF,
            },
            verify: (cfg.coarse.verify_below > 0.0).then_some(Verify {
                below: cfg.coarse.verify_below,
                runners_up: cfg.coarse.verify_runners_up,
                icp: cfg.refine.icp,
            }),
        })
    }
}

/// One instance's coarse registration: the view stage 3 refines and its result, if one was
/// found. The views in turn, the pool's threads on each.
fn coarse_instance(
    model_views: &[Prepared],
    scene: &Prepared,
    register: &RegisterParams,
) -> Result<Option<(usize, ViewResult)>, RegisterError> {
    let mut all = coarse_views(model_views, scene, register, ViewThreads::Within)?;
    Ok(all.best_view.map(|b| (b, all.views.swap_remove(b))))
}

/// An instance's score where stage 1 was unsure: its probability times the refined fit (stage
/// 3's ICP from the coarse candidates, without the turn search) times how well the registered
/// view fills the box. 0 where ICP fails.
fn verified_score(view: &Prepared, scene: &Prepared, res: &ViewResult, p: f32, v: &Verify) -> f64 {
    let Ok(refined) = refine_view(view, &scene.fine, &res.coarse.starts(), &v.icp) else {
        return 0.0;
    };
    let t = &refined.result.target_from_source;
    p as f64 * refined.score * box_overlap(&view.fine.points, t, &scene.fine.points)
}

/// The instance stage 2 registered for a job.
#[derive(Debug, Clone)]
pub struct Registered {
    pub obj_id: u32,
    /// Stage 1's probability of this instance.
    pub probability: f32,
    /// Index of the stored view kept.
    pub view: usize,
    pub result: ViewResult,
}

/// What stage 2 made of one job.
// One per job, moved once into its outcome: boxing `Found` would only add an allocation.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Verdict {
    Found(Registered),
    /// No view registered, or the crop could not be prepared: the reason.
    NotFound(String),
    /// The job cannot be registered (an instance the database lacks, a registration error).
    Failed(String),
}

/// Stage 2's outcome for one job: the verdict, the prepared scene crop (`None` when it could
/// not be prepared) and the time each part took.
pub struct CoarseOutcome {
    pub verdict: Verdict,
    pub scene: Option<Prepared>,
    pub prepare_ns: u64,
    pub coarse_ns: u64,
}

/// Stage 2 of one job. Where stage 1 was unsure or its instance did not register, its
/// runners-up are registered too and the best explained instance replaces its answer
/// ([`crate::verify`]).
pub fn register(
    views: &PreparedViews,
    settings: &CoarseSettings,
    h: &JobHeader,
    points: &[f32],
) -> CoarseOutcome {
    let outcome = |verdict, scene, prepare_ns, coarse_ns| CoarseOutcome {
        verdict,
        scene,
        prepare_ns,
        coarse_ns,
    };
    let t = now_ns();
    if !views.contains(h.obj_id) {
        let why = format!("instance {} is not in the model database", h.obj_id);
        return outcome(Verdict::Failed(why), None, 0, 0);
    }
    let scene = match prepare(&cloud_of(points), &settings.prepare) {
        Ok(s) => s,
        Err(e) => return outcome(Verdict::NotFound(e.to_string()), None, now_ns() - t, 0),
    };
    let prepare_ns = now_ns() - t;
    let t = now_ns();
    let coarse = |obj_id: u32| -> Result<Option<(usize, ViewResult)>, RegisterError> {
        match views.views(obj_id) {
            Some(model_views) => coarse_instance(model_views, &scene, &settings.register),
            // A runner-up the database lacks is no hypothesis.
            None => Ok(None),
        }
    };
    let primary = coarse(h.obj_id);
    let runners_up = match (&settings.verify, &primary) {
        (Some(v), Ok(found)) if v.unsure(h) || found.is_none() => v.runners_up(h),
        _ => Vec::new(),
    };
    let mut hypotheses = vec![((h.obj_id, h.score), primary)];
    hypotheses.extend(runners_up.into_iter().map(|(id, p)| ((id, p), coarse(id))));
    let scored = hypotheses.len() > 1;
    // The best hypothesis and its score.
    let mut best: Option<(Registered, f64)> = None;
    for ((obj_id, probability), found) in hypotheses {
        let (view, result) = match found {
            Ok(Some(found)) => found,
            Ok(None) => continue,
            Err(e) => {
                let why = Verdict::Failed(e.to_string());
                return outcome(why, Some(scene), prepare_ns, now_ns() - t);
            }
        };
        let score = match (&settings.verify, views.view(obj_id, view)) {
            (Some(v), Some(stored)) if scored => {
                verified_score(stored, &scene, &result, probability, v)
            }
            _ => 1.0,
        };
        // Ties keep the earlier hypothesis: stage 1's answer first.
        if best.as_ref().is_none_or(|(_, b)| score > *b) {
            let registered = Registered {
                obj_id,
                probability,
                view,
                result,
            };
            best = Some((registered, score));
        }
    }
    let verdict = match best {
        Some((registered, _)) => Verdict::Found(registered),
        None => {
            Verdict::NotFound("no view reached the minimum of consistent correspondences".into())
        }
    };
    outcome(verdict, Some(scene), prepare_ns, now_ns() - t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use posepipe_cloud::synthetic::{box_surface, concat};
    use posepipe_cloud::PointCloud;
    use posepipe_modeldb::{ModelDb, Object, View};
    use posepipe_registration::transform::{from_axis_angle, pose_error, transform_cloud};

    use crate::crop::JOB_STRIDE;

    /// An asymmetric object: a tall box with a small box stuck to one side.
    fn object() -> PointCloud {
        concat(&[
            box_surface([0.0, 0.0, 0.0], [0.07, 0.2, 0.1], 0.002),
            box_surface([0.055, -0.06, 0.0], [0.04, 0.05, 0.06], 0.002),
        ])
    }

    fn view(cloud: &PointCloud, params: &PrepareParams) -> View {
        View::from_prepared(
            nalgebra::Matrix4::identity(),
            prepare(cloud, params).unwrap(),
        )
    }

    /// Instance 4 is the object, 7 a 4 cm cube; the scene crop is the object alone.
    fn setup() -> (
        PreparedViews,
        CoarseSettings,
        Vec<f32>,
        nalgebra::Matrix4<f64>,
    ) {
        let params = PrepareParams::default();
        let db = ModelDb {
            prepare: params.clone(),
            objects: vec![
                Object {
                    id: 4,
                    name: "object".into(),
                    views: vec![view(&object(), &params)],
                },
                Object {
                    id: 7,
                    name: "cube".into(),
                    views: vec![view(&box_surface([0.0; 3], [0.04; 3], 0.002), &params)],
                },
            ],
        };
        let views = PreparedViews::new(&db);
        let settings = CoarseSettings::of(&Config::default(), &views).unwrap();
        let truth = from_axis_angle([0.2, 1.0, 0.1], 0.5, [0.05, -0.02, 0.9]);
        let scene = transform_cloud(&object(), &truth);
        let points = scene
            .points
            .iter()
            .flat_map(|p| [p[0], p[1], p[2], 0.0])
            .collect::<Vec<f32>>();
        assert_eq!(points.len() % JOB_STRIDE, 0);
        (views, settings, points, truth)
    }

    fn job(obj_id: u32, score: f32, runner_up: (u32, f32)) -> JobHeader {
        JobHeader {
            obj_id,
            score,
            runners_up: [runner_up.0, 0],
            runner_up_scores: [runner_up.1, 0.0],
            attempt: 1,
            ..Default::default()
        }
    }

    #[test]
    fn an_unsure_answer_gives_way_to_the_runner_up_that_explains_the_box() {
        let (views, settings, points, truth) = setup();
        assert_eq!(settings.verify.as_ref().map(|v| v.below), Some(0.9));
        let h = job(7, 0.6, (4, 0.35));
        let outcome = register(&views, &settings, &h, &points);
        assert!(outcome.scene.is_some());
        let Verdict::Found(f) = &outcome.verdict else {
            panic!("not found: {:?}", outcome.verdict);
        };
        assert_eq!((f.obj_id, f.probability), (4, 0.35));
        let (deg, m) = pose_error(&truth, &f.result.target_from_source);
        // The coarse pose (stage 3 refines it).
        assert!(deg < 15.0 && m < 0.02, "{deg} deg {m} m");
    }

    #[test]
    fn without_verification_or_on_a_track_the_answer_stands() {
        let (views, mut settings, points, _) = setup();
        let mut tracked = job(7, 0.6, (4, 0.35));
        tracked.tracking = Tracked::New as u32;
        // Not found (instance 7's views do not explain the box) keeps the job's instance.
        let instance =
            |h: &JobHeader, settings: &CoarseSettings| match register(&views, settings, h, &points)
                .verdict
            {
                Verdict::Found(f) => f.obj_id,
                _ => h.obj_id,
            };
        assert_eq!(instance(&tracked, &settings), 7);
        settings.verify = None;
        assert_eq!(instance(&job(7, 0.6, (4, 0.35)), &settings), 7);
    }
}
