//! Following a tracked object: damped point-to-plane ICP of its track's stored view (on the
//! coarser `track.follow_voxel_m` grid; or every view merged, `track.merged_views`) against
//! the scene crop (normals from `track.follow_normal_radius_m`), from the track's prediction,
//! then the loss rule ([`TrackParams::lost`]). The refiner runs it for the
//! classifier's `follow` jobs; `posepipe_pipeline::inprocess` runs it in line.

use std::collections::HashMap;

use nalgebra::Matrix4;
use posepipe_ipc::clock::now_ns;
use posepipe_modeldb::PreparedViews;
use posepipe_registration::icp::{IcpParams, RegistrationResult};
use posepipe_registration::pipeline::{
    icp_from_start, prepare_fine, Fine, PrepareParams, Prepared,
};

use crate::crop::{cloud_of, JOB_STRIDE};
use posepipe_cloud::rgbd::Intrinsics;
use posepipe_config::{Config, FollowAssociation, TrackParams};
use posepipe_registration::projective::{projective_icp, PixelGrid};

/// What following needs, set up once per run: the stored views, the scene preparation, the
/// damped ICP and the models followed (each view on the `track.follow_voxel_m` grid, or with
/// `track.merged_views` each instance's merged model), built the first time each is
/// followed.
pub struct Follower<'a> {
    views: &'a PreparedViews,
    prepare: PrepareParams,
    icp: IcpParams,
    track: TrackParams,
    models: HashMap<(u32, u32), Prepared>,
}

impl<'a> Follower<'a> {
    pub fn new(views: &'a PreparedViews, prepare: &PrepareParams, cfg: &Config) -> Follower<'a> {
        Follower {
            views,
            prepare: PrepareParams {
                normal_radius_m: match cfg.track.follow_normal_radius_m {
                    r if r > 0.0 => r,
                    _ => prepare.normal_radius_m,
                },
                ..prepare.clone()
            },
            icp: IcpParams {
                damping: cfg.track.icp_damping,
                ..cfg.refine.icp
            },
            track: cfg.track.clone(),
            models: HashMap::new(),
        }
    }

    /// The model a track of `obj_id` follows: its chosen view (on the follow grid), or every
    /// view merged.
    fn model(&mut self, obj_id: u32, view_index: u32) -> Result<&Prepared, String> {
        let views = self
            .views
            .views(obj_id)
            .ok_or_else(|| format!("instance {obj_id} is not stored"))?;
        if self.track.merged_views {
            let fine_m = self.prepare.voxel_m / 2.0;
            return Ok(self
                .models
                .entry((obj_id, u32::MAX))
                .or_insert_with(|| points_only(views.iter(), fine_m)));
        }
        let view = views
            .get(view_index as usize)
            .ok_or_else(|| format!("view {view_index} of instance {obj_id} is not stored"))?;
        let voxel_m = self.track.follow_voxel_m;
        if voxel_m <= 0.0 {
            return Ok(view);
        }
        Ok(self
            .models
            .entry((obj_id, view_index))
            .or_insert_with(|| points_only(std::iter::once(view), voxel_m)))
    }

    /// Follows an object of instance `obj_id` with its stored view `view` from `start` on
    /// its scene `points` (seen through the frame's `intrinsics`, `fx fy cx cy`): what ICP
    /// made of it and whether the track holds.
    pub fn follow(
        &mut self,
        obj_id: u32,
        view: u32,
        start: &Matrix4<f64>,
        points: &[f32],
        intrinsics: [f32; 4],
    ) -> Followed {
        let mut f = Followed {
            view,
            started_ns: now_ns(),
            ..Default::default()
        };
        let fit = self.scene(points, intrinsics).and_then(|mut scene| {
            f.prepared_ns = now_ns();
            let icp = self.icp;
            let model = self.model(obj_id, view)?;
            match &mut scene {
                Scene::Grid(grid) => {
                    projective_icp(&model.fine.points, grid, start, &icp).map_err(|e| e.to_string())
                }
                Scene::Crop(crop) => {
                    icp_from_start(model, crop, start, &icp).map_err(|e| e.to_string())
                }
            }
        });
        f.finished_ns = now_ns();
        f.lost = match &fit {
            Ok(fit) => self.track.lost(start, fit),
            Err(why) => Some(why.clone()),
        };
        f.fit = fit.ok();
        f
    }
}

/// A follow's scene crop as its association needs it.
enum Scene {
    /// `projective`: on the frame's pixel grid.
    Grid(PixelGrid),
    /// `nearest`: prepared (voxel grid, normals; the tree on first use).
    Crop(Fine),
}

impl Follower<'_> {
    /// The crop `points` (seen through `intrinsics`) as the association needs it.
    fn scene(&self, points: &[f32], intrinsics: [f32; 4]) -> Result<Scene, String> {
        match self.track.follow_association {
            FollowAssociation::Projective => {
                let [fx, fy, cx, cy] = intrinsics;
                let xyz = points.chunks_exact(JOB_STRIDE).map(|p| [p[0], p[1], p[2]]);
                let k = Intrinsics { fx, fy, cx, cy };
                PixelGrid::new(xyz, k, self.prepare.normal_radius_m)
                    .map(Scene::Grid)
                    .map_err(|e| e.to_string())
            }
            FollowAssociation::Nearest => prepare_fine(&cloud_of(points), &self.prepare)
                .map(|(fine, _)| Scene::Crop(Fine::new(fine)))
                .map_err(|e| e.to_string()),
        }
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

/// Stored views in their model frame, merged on a voxel grid of `voxel_m`: the whole model
/// as the views saw it, or one view thinned (no keypoints or features: ICP needs points only).
fn points_only<'v>(views: impl Iterator<Item = &'v Prepared>, voxel_m: f64) -> Prepared {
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

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};
    use posepipe_cloud::synthetic::{as_seen, box_surface};
    use posepipe_modeldb::{ModelDb, Object, View};
    use posepipe_registration::pipeline::prepare;
    use posepipe_registration::transform::{pose_error, transform_cloud};

    /// A followed view on the follow grid has fewer points than stored and, with the crop's
    /// normals from the follow radius, reaches the same pose from a prediction a few
    /// millimetres and a degree off, by either association.
    #[test]
    fn a_view_followed_on_the_coarser_grid_reaches_the_pose_with_fewer_points() {
        let params = PrepareParams::default();
        let model = box_surface([0.0; 3], [0.2, 0.1, 0.06], 0.004);
        let db = ModelDb {
            prepare: params.clone(),
            objects: vec![Object {
                id: 4,
                name: "box".into(),
                views: vec![View::from_prepared(
                    Matrix4::identity(),
                    prepare(&model, &params).unwrap(),
                )],
            }],
        };
        let views = PreparedViews::new(&db);
        let mut truth = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.3).to_homogeneous();
        truth[(2, 3)] = 0.8;
        // The box as a depth camera sees it (the crop on a pixel grid, for `projective`).
        let k = Intrinsics::UW_KINECT;
        let scene = as_seen(&transform_cloud(&model, &truth), &k);
        let points: Vec<f32> = scene
            .points
            .iter()
            .flat_map(|p| [p[0], p[1], p[2], crate::crop::pack_rgb([90, 120, 200])])
            .collect();
        let mut start =
            truth * Rotation3::from_axis_angle(&Vector3::x_axis(), 0.02).to_homogeneous();
        start[(0, 3)] += 0.004;
        for (follow_voxel_m, follow_normal_radius_m, follow_association) in [
            (0.0, 0.0, FollowAssociation::Nearest),
            (0.0075, 0.012, FollowAssociation::Nearest),
            (0.0075, 0.012, FollowAssociation::Projective),
        ] {
            let cfg = Config {
                track: TrackParams {
                    enabled: true,
                    follow_voxel_m,
                    follow_normal_radius_m,
                    follow_association,
                    ..Default::default()
                },
                ..Default::default()
            };
            let mut follower = Follower::new(&views, &params, &cfg);
            let stored = views.view(4, 0).unwrap().fine.points.len();
            let followed = follower.model(4, 0).unwrap().fine.points.len();
            if follow_voxel_m > 0.0 {
                assert!(followed * 2 < stored, "{followed} of {stored} points");
            } else {
                assert_eq!(followed, stored);
            }
            let f = follower.follow(4, 0, &start, &points, [k.fx, k.fy, k.cx, k.cy]);
            let (deg, m) = pose_error(&f.pose().unwrap(), &truth);
            assert!(
                deg < 0.3 && m < 0.001,
                "grid {follow_voxel_m}, {follow_association:?}: {deg} deg, {m} m"
            );
            // A crop that is not on the frame's grid is named, not followed.
            if follow_association == FollowAssociation::Projective {
                let off = follower.follow(4, 0, &start, &points, [k.fx * 0.9, k.fy, k.cx, k.cy]);
                assert!(
                    off.pose().unwrap_err().contains("pixel grid"),
                    "{:?}",
                    off.lost
                );
            }
        }
    }
}
