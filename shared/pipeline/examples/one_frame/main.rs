//! One frame of a BOP dataset through the stage functions, in this process: the frame message,
//! stage 1 (ground-truth instances here: no classifier needed), the per-object plan, stage 2
//! on each object to register and stage 3 on each pose found. See README.md beside this file.
//!
//!     cargo run --release -p posepipe-pipeline --example one_frame -- DATASET MODELS.ppdb

use posepipe_config::Config;
use posepipe_ipc::msg::{JobHeader, JobStatus, ObjectState, PoseResult};
use posepipe_modeldb::PreparedViews;
use posepipe_pipeline::frame_source::{read_frame, Replay};
use posepipe_pipeline::messages::{coarse_result, refined_result};
use posepipe_stages::classify::predict;
use posepipe_stages::coarse::{register, CoarseSettings};
use posepipe_stages::objects::frame_objects;
use posepipe_stages::plan::{plan_frame, Cadence, Rules};
use posepipe_stages::refine::refine_coarse;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [dataset, db] = args.as_slice() else {
        return Err("usage: one_frame BOP_DATASET MODELS.ppdb".into());
    };
    let mut cfg = Config::default();
    cfg.source.dataset = dataset.into();
    cfg.coarse.db = db.into();
    cfg.classifier.enabled = false;

    let replay = Replay::open(&cfg)?;
    let first = *replay
        .frames()
        .first()
        .ok_or("the test split has no frames")?;
    let mut payload = Vec::new();
    let h = read_frame(0, first, &mut payload)
        .map_err(|why| format!("the first frame cannot be read ({})", why.name()))?;
    let (rgb, depth) = payload.split_at(h.width as usize * h.height as usize * 3);

    let views = PreparedViews::load(&cfg.coarse.db)?;
    let settings = CoarseSettings::of(&cfg, &views)?;
    let objects = frame_objects(&h, depth, &cfg.detector);
    let predictions = predict(None, &h, rgb, &objects)?;
    let rules = Rules::of(&cfg, None)?;
    let plan = plan_frame(
        &h,
        rgb,
        depth,
        &objects,
        &predictions,
        &rules,
        &mut Cadence::new(1, 0),
        0,
    );
    for det in plan.detections.objects() {
        let state = ObjectState::from_u32(det.state).expect("the plan writes known states");
        let Some(job) = plan.jobs.iter().find(|j| j.obj_index == det.obj_index) else {
            println!(
                "object {} (instance {}): {}",
                det.obj_index,
                det.obj_id,
                state.name()
            );
            continue;
        };
        let jh = JobHeader {
            obj_index: job.obj_index,
            obj_id: job.obj_id,
            ..Default::default()
        };
        let outcome = register(&views, &settings, &jh, &job.points);
        let mut r = coarse_result(&outcome, PoseResult::for_job(&jh, 0));
        if let Some(prepared) = &outcome.scene {
            r = refined_result(&refine_coarse(&views, &cfg, &r, &prepared.fine), r);
        }
        let t = [3, 7, 11].map(|i| r.camera_from_model[i]);
        match JobStatus::from_u32(r.status) {
            Some(JobStatus::Found) => println!(
                "object {} (instance {}): found, view {}, {} inliers, ICP fitness {:.3}, t = [{:.3}, {:.3}, {:.3}] m",
                det.obj_index, det.obj_id, r.view, r.inliers, r.icp_fitness, t[0], t[1], t[2]
            ),
            _ => println!(
                "object {} (instance {}): not found ({})",
                det.obj_index,
                det.obj_id,
                r.reason()
            ),
        }
    }
    Ok(())
}
