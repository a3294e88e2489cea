//! posepipe-modeldb: the paper's model database. Per object, a few well-spread partial views,
//! each back-projected from a depth image under its visible mask, moved into the model frame
//! with the ground-truth pose (BOP) or kept in its camera frame (UW RGB-D Object, no pose),
//! prepared for registration (fine cloud with normals, 1 cm keypoints, 5 cm FPFH).
//!
//! - [`build`]: from a BOP split or a UW RGB-D Object folder.
//! - [`format`]: the versioned, checksummed file; loading is one read, one CRC and array copies.
//! - [`PreparedViews`]: the database as stages 2 and 3 use it, with each instance's centre and
//!   principal axes (the turn search after stage 3).

pub mod build;
pub mod format;

use std::collections::HashMap;
use std::path::Path;

use nalgebra::Matrix4;
use posepipe_cloud::{Descriptors, PointCloud};
use posepipe_registration::pipeline::{PrepareParams, Prepared};
use posepipe_registration::turns::Surface;
use rayon::prelude::*;

/// One stored view.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// Pose of the model in the capturing camera (identity where the dataset has no pose).
    pub camera_from_model: Matrix4<f64>,
    /// Fine cloud (model frame) with normals.
    pub fine: PointCloud,
    /// Indices into `fine`.
    pub keypoints: Vec<u32>,
    /// One row per keypoint.
    pub features: Descriptors,
}

impl View {
    /// A prepared cloud stored as a view (curvature is not needed downstream and not stored).
    pub fn from_prepared(camera_from_model: Matrix4<f64>, p: Prepared) -> View {
        let mut fine = p.fine.into_cloud();
        fine.curvature = None;
        View {
            camera_from_model,
            fine,
            keypoints: p.keypoints.iter().map(|&k| k as u32).collect(),
            features: p.features,
        }
    }

    /// The view as stage 2 consumes it.
    pub fn prepared(&self) -> Prepared {
        Prepared::from_parts(
            self.fine.clone(),
            self.keypoints.iter().map(|&k| k as usize).collect(),
            self.features.clone(),
        )
    }
}

/// One object's views.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    pub id: u32,
    pub name: String,
    pub views: Vec<View>,
}

/// The database: objects by ascending id, and how their views were prepared (a scene must
/// be prepared alike for its features to match).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ModelDb {
    pub prepare: PrepareParams,
    pub objects: Vec<Object>,
}

impl ModelDb {
    pub fn object(&self, id: u32) -> Option<&Object> {
        self.objects.iter().find(|o| o.id == id)
    }
}

/// The database as stages 2 and 3 use it: each instance's views prepared for registration.
pub struct PreparedViews {
    by_obj: HashMap<u32, Vec<Prepared>>,
    /// Each instance's surface (centre and principal axes too), from its views together.
    surfaces: HashMap<u32, Surface>,
    /// How the views were prepared.
    pub prepare: PrepareParams,
}

impl PreparedViews {
    pub fn new(db: &ModelDb) -> PreparedViews {
        let by_obj: HashMap<u32, Vec<Prepared>> = db
            .objects
            .iter()
            .map(|o| (o.id, o.views.iter().map(View::prepared).collect()))
            .collect();
        // In parallel: a surface's look-up grid takes 10-40 ms.
        let surfaces = by_obj
            .par_iter()
            .filter_map(|(id, views)| Some((*id, Surface::of(views)?)))
            .collect();
        PreparedViews {
            by_obj,
            surfaces,
            prepare: db.prepare.clone(),
        }
    }

    /// Reads a database file and prepares its views.
    pub fn load(path: impl AsRef<Path>) -> Result<PreparedViews, format::DbError> {
        Ok(PreparedViews::new(&format::load(path)?))
    }

    /// The views of an instance, `None` when it is not in the database.
    pub fn views(&self, obj_id: u32) -> Option<&[Prepared]> {
        self.by_obj.get(&obj_id).map(Vec::as_slice)
    }

    pub fn view(&self, obj_id: u32, view: usize) -> Option<&Prepared> {
        self.views(obj_id)?.get(view)
    }

    /// An instance's surface, centre and principal axes (model frame), `None` when it is not
    /// in the database or its views have no points.
    pub fn surface(&self, obj_id: u32) -> Option<&Surface> {
        self.surfaces.get(&obj_id)
    }

    pub fn contains(&self, obj_id: u32) -> bool {
        self.by_obj.contains_key(&obj_id)
    }
}
