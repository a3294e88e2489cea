//! posepipe-registration: the geometry of the paper's stages 2 and 3.
//!
//! Small composed parts, each usable alone:
//! - [`downsample`]: PCL uniform sampling (keypoints stay measured points) and Open3D voxel grid.
//! - [`neighbors`]: k-NN / radius / hybrid search on a k-d tree (FPFH's neighbourhoods);
//!   [`grid`]: a uniform grid for the fixed-radius neighbourhoods of normals; [`nearest`]:
//!   single nearest points searched from the last answer's leaf (ICP correspondences).
//! - [`normals`]: PCA normals with curvature, oriented towards a viewpoint.
//! - [`fpfh`]: Fast Point Feature Histograms (33 bins), for all points or a keypoint subset.
//! - [`matching`]: nearest neighbours in feature space, mutual filter.
//! - [`global`]: RANSAC and FGR on correspondences (the paper's stage 2).
//! - [`parts`]: a cloud prepared for registration, colour agreement, ICP of a view from explicit
//!   starts: what the composition and the turn search share.
//! - [`pipeline`]: the one composition of the stages: stage 2 over an instance's views
//!   ([`pipeline::coarse_views`]), stage 3 with the turn search from explicit starts
//!   ([`pipeline::refine_turned`]), both in one call ([`pipeline::register_views`]). A process
//!   that runs one stage calls its half; the evaluation and the benchmarks call the whole.
//! - [`icp`]: point-to-point, point-to-plane and coloured ICP, and `evaluate_registration`;
//!   [`colored`]: the target's colour gradients coloured ICP needs; [`projective`]: ICP from a
//!   close start with projective association on the crop's pixel grid (a tracked object's
//!   follow: no voxel grid, tree or normals of the whole crop).
//! - [`turns`]: turns of a (nearly) symmetric shape that only colour tells apart, searched
//!   after stage 3 ([`turns::search`]).
//! - [`transform`]: rigid transforms as `nalgebra::Matrix4<f64>`, named `target_from_source`.
//!
//! Every per-point loop runs on rayon; results do not depend on the thread count (each point's
//! result is computed independently and reductions are done in a fixed order).

pub mod colored;
pub mod downsample;
pub mod fpfh;
pub mod global;
pub mod grid;
pub mod icp;
pub mod matching;
pub mod nearest;
pub mod nearest_grid;
pub mod neighbors;
pub mod normals;
pub mod parts;
pub mod pipeline;
pub mod projective;
pub mod transform;
pub mod turns;

pub use neighbors::{Neighbor, NeighborIndex, Search};
