//! ICP refiner: stage 3. Every found coarse result is refined by point-to-plane ICP (1 cm)
//! of the chosen stored view against the job's scene points; results that found nothing or
//! failed pass through unchanged, so the sink hears about every job.

use std::time::Duration;

use posepipe_cloud::Descriptors;
use posepipe_ipc::bus::{publisher, recv_err, send_err, subscriber, Bus};
use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::*;
use posepipe_registration::global::GlobalResult;
use posepipe_registration::icp::{IcpMethod, IcpParams};
use posepipe_registration::pipeline::{
    prepare_fine, refine_view, PrepareParams, Prepared, RegisterParams, ViewResult,
};

use crate::worker::{cloud_of, register_params, Views};
use crate::{from_array, to_array, Config, StageError};

/// Stage 3 of one found result, in place.
pub fn refine(views: &Views, params: &RegisterParams, r: &mut PoseResult, points: &[f32]) {
    let t = now_ns();
    let Some(view) = views
        .by_obj
        .get(&r.obj_id)
        .and_then(|v| v.get(r.view as usize))
    else {
        r.set_reason("refiner: chosen view not in the model database");
        return;
    };
    let Ok((fine, _)) = prepare_fine(&cloud_of(points), &PrepareParams::default()) else {
        r.set_reason("refiner: too few scene points for ICP");
        return;
    };
    let scene = Prepared::from_parts(
        fine,
        Vec::new(),
        Descriptors {
            name: "fpfh".into(),
            dim: 33,
            values: Vec::new(),
        },
    );
    let start = from_array(&r.camera_from_model);
    let mut vr = ViewResult {
        coarse: GlobalResult {
            target_from_source: start,
            found: true,
            reason: String::new(),
            inliers: r.inliers as usize,
            correspondences: r.correspondences as usize,
            inlier_rmse: r.coarse_rmse as f64,
            iterations: 0,
            candidates: vec![start],
        },
        refined: None,
        target_from_source: start,
        timings_ms: [0.0; 3],
    };
    if refine_view(view, &scene, &mut vr, params).is_ok() {
        if let Some(icp) = vr.refined {
            r.refined = 1;
            r.icp_fitness = icp.fitness as f32;
            r.icp_rmse = icp.inlier_rmse as f32;
            r.camera_from_model = to_array(&vr.target_from_source);
        }
    }
    r.icp_ns = now_ns() - t;
}

/// Stage 3's parameters: the coarse ones plus point-to-plane ICP (1 cm).
pub fn refine_params(cfg: &Config) -> RegisterParams {
    let mut params = register_params(cfg);
    params.icp = Some(IcpParams {
        method: IcpMethod::PointToPlane,
        ..Default::default()
    });
    params
}

pub fn run(cfg: &Config) -> Result<(), StageError> {
    let bus = Bus::new(&cfg.run, "refiner")?;
    let views = Views::load(cfg)?;
    let params = refine_params(cfg);
    let in_topic = bus.topic("coarse");
    let q = &cfg.queues;
    let input = subscriber(&bus.coarse(q.coarse)?, q.coarse)?;
    let out_topic = bus.topic("poses");
    let out = publisher(&bus.poses(q.poses)?, q.poses)?;
    crate::ready("refiner");
    loop {
        match input.receive().map_err(|e| recv_err(&in_topic, e))? {
            Some(sample) => {
                let mut r = *sample.user_header();
                r.trace.mark(Point::RefinerIn);
                if r.status == JobStatus::Found as u32 {
                    refine(&views, &params, &mut r, sample.payload());
                }
                r.trace.mark(Point::RefinerOut);
                out.send_copy(r).map_err(|e| send_err(&out_topic, e))?;
            }
            None => {
                if !bus.tick(Duration::from_micros(500)) {
                    break;
                }
            }
        }
    }
    Ok(())
}
