//! ICP refiner: stage 3. Every found coarse result is refined by ICP (point-to-plane, 1 cm by
//! default) of the chosen stored view against the scene crop the worker prepared, from each
//! coarse candidate (the best fitness wins, as `register_views` does); results that found nothing or failed pass through unchanged, so the sink
//! hears about every job. An ICP error keeps the coarse pose and names the error.

use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::*;
use posepipe_ipc::{topics, Flow, Node};
use posepipe_modeldb::PreparedViews;
use posepipe_registration::icp::IcpParams;
use posepipe_registration::pipeline::{refine_view, Fine};
use posepipe_registration::transform::{from_row_major, to_row_major};

use crate::crop::fine_of;
use crate::{Config, StageError};

/// Stage 3 of one found result, in place: ICP from each of its candidates (or its pose) against
/// `scene`.
pub fn refine(views: &PreparedViews, icp: &IcpParams, r: &mut PoseResult, scene: &Fine) {
    let t = now_ns();
    let Some(view) = views.view(r.obj_id, r.view as usize) else {
        r.set_reason(&format!(
            "refiner: view {} of instance {} is not in the model database",
            r.view, r.obj_id
        ));
        return;
    };
    let mut starts: Vec<_> = r.candidates().iter().map(from_row_major).collect();
    if starts.is_empty() {
        starts.push(from_row_major(&r.camera_from_model));
    }
    match refine_view(view, scene, &starts, icp) {
        Ok(refined) => {
            r.refined = 1;
            r.icp_start = refined.start as u32;
            r.icp_fitness = refined.result.fitness as f32;
            r.icp_rmse = refined.result.inlier_rmse as f32;
            r.camera_from_model = to_row_major(&refined.result.target_from_source);
        }
        Err(e) => r.set_reason(&format!("refiner: {e}")),
    }
    r.icp_ns = now_ns() - t;
}

pub fn run(cfg: &Config) -> Result<(), StageError> {
    let node = Node::new(&cfg.run, "refiner")?;
    let views = PreparedViews::load(&cfg.coarse.db)?;
    let q = &cfg.queues;
    let input = node.input(&topics::coarse(q.coarse))?;
    let out = node.output(&topics::poses(q.poses))?;
    node.run(|stopping| {
        if stopping {
            return Ok::<_, StageError>(Flow::Done);
        }
        let Some(sample) = input.recv()? else {
            return Ok(Flow::Idle);
        };
        let mut r = *sample.header();
        r.trace.mark(Point::RefinerIn);
        if r.status == JobStatus::Found as u32 {
            refine(&views, &cfg.refine.icp, &mut r, &fine_of(sample.payload()));
        }
        r.trace.mark(Point::RefinerOut);
        out.send(r)?;
        Ok(Flow::Busy)
    })?;
    crate::report::write(cfg, &node, "refiner")
}
