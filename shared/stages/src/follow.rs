//! Following a tracked object: damped point-to-plane ICP of its track's stored view (or of
//! every view merged, `track.merged_views`) against the scene crop, from the track's
//! prediction, then the loss rule ([`TrackParams::lost`]). The refiner runs it for the
//! classifier's `follow` jobs; `posepipe_pipeline::inprocess` runs it in line.

use std::collections::HashMap;

use nalgebra::Matrix4;
use posepipe_ipc::clock::now_ns;
use posepipe_modeldb::PreparedViews;
use posepipe_registration::icp::{IcpParams, RegistrationResult};
use posepipe_registration::pipeline::{
    icp_from_start, prepare_fine, Fine, PrepareParams, Prepared,
};

use crate::crop::cloud_of;
use posepipe_config::Config;
use posepipe_config::TrackParams;

/// What following needs, set up once per run: the stored views, the scene preparation, the
/// damped ICP and (with `track.merged_views`) each instance's merged model, built the first
/// time it is followed.
pub struct Follower<'a> {
    views: &'a PreparedViews,
    prepare: PrepareParams,
    icp: IcpParams,
    track: TrackParams,
    merged: HashMap<u32, Prepared>,
}

impl<'a> Follower<'a> {
    pub fn new(views: &'a PreparedViews, prepare: &PrepareParams, cfg: &Config) -> Follower<'a> {
        Follower {
            views,
            prepare: prepare.clone(),
            icp: IcpParams {
                damping: cfg.track.icp_damping,
                ..cfg.refine.icp
            },
            track: cfg.track.clone(),
            merged: HashMap::new(),
        }
    }

    /// The model a track of `obj_id` follows: its chosen view, or every view merged.
    fn model(&mut self, obj_id: u32, view_index: u32) -> Result<&Prepared, String> {
        if !self.track.merged_views {
            return self
                .views
                .view(obj_id, view_index as usize)
                .ok_or_else(|| format!("view {view_index} of instance {obj_id} is not stored"));
        }
        let views = self
            .views
            .views(obj_id)
            .ok_or_else(|| format!("instance {obj_id} is not stored"))?;
        let voxel_m = self.prepare.voxel_m / 2.0;
        Ok(self
            .merged
            .entry(obj_id)
            .or_insert_with(|| merged(views, voxel_m)))
    }

    /// Follows an object of instance `obj_id` with its stored view `view` from `start` on
    /// its scene `points`: what ICP made of it and whether the track holds.
    pub fn follow(
        &mut self,
        obj_id: u32,
        view: u32,
        start: &Matrix4<f64>,
        points: &[f32],
    ) -> Followed {
        let mut f = Followed {
            view,
            started_ns: now_ns(),
            ..Default::default()
        };
        let fit = match prepare_fine(&cloud_of(points), &self.prepare) {
            Ok((fine, _)) => {
                let scene = Fine::new(fine);
                f.prepared_ns = now_ns();
                let icp = self.icp;
                self.model(obj_id, view).and_then(|model| {
                    icp_from_start(model, &scene, start, &icp).map_err(|e| e.to_string())
                })
            }
            Err(e) => Err(e.to_string()),
        };
        f.finished_ns = now_ns();
        f.lost = match &fit {
            Ok(fit) => self.track.lost(start, fit),
            Err(why) => Some(why.clone()),
        };
        f.fit = fit.ok();
        f
    }
}

/// What following one tracked object gave ([`Follower::follow`]).
#[derive(Debug, Clone, Default)]
pub struct Followed {
    pub view: u32,
    /// ICP's fit; `None` where it could not run (too few points, a view not stored).
    pub fit: Option<RegistrationResult>,
    /// Why the track lost its object (ICP could not run, or the loss rule); `None`: it holds.
    pub lost: Option<String>,
    /// When it began, when the scene crop was prepared (0: never) and when it ended, on
    /// this host's clock.
    pub started_ns: u64,
    pub prepared_ns: u64,
    pub finished_ns: u64,
}

impl Followed {
    /// The track's new pose, or why it lost its object.
    pub fn pose(&self) -> Result<Matrix4<f64>, String> {
        match (&self.lost, &self.fit) {
            (None, Some(fit)) => Ok(fit.target_from_source),
            (Some(why), _) => Err(why.clone()),
            (None, None) => Err("no ICP fit".into()),
        }
    }
}

/// Every stored view of an instance in its model frame, merged on a voxel grid: the whole
/// model as the views saw it (no keypoints or features: ICP needs points only).
fn merged(views: &[Prepared], voxel_m: f64) -> Prepared {
    let mut points = Vec::new();
    let mut colors = Vec::new();
    for v in views {
        points.extend_from_slice(&v.fine.points);
        match &v.fine.colors {
            Some(c) => colors.extend_from_slice(c),
            None => colors.extend(std::iter::repeat_n([128u8; 3], v.fine.points.len())),
        }
    }
    let mut cloud = posepipe_cloud::PointCloud::from_points(points);
    cloud.colors = Some(colors);
    let cloud = posepipe_registration::downsample::voxel_down_sample(&cloud, voxel_m);
    Prepared::from_parts(
        cloud,
        Vec::new(),
        posepipe_cloud::Descriptors {
            name: String::new(),
            dim: 0,
            values: Vec::new(),
        },
    )
}
