//! posepipe-cloud: the point-cloud type every stage shares, and its file formats.
//!
//! - [`cloud`]: [`PointCloud`] (struct-of-arrays, metres, organized or not).
//! - [`pcd`], [`ply`]: readers and writers; [`lzf`]: PCD's compression.
//! - [`rgbd`]: depth + colour images to organized clouds and back to pixels.
//! - [`any`]: open a cloud file by its content, whatever the format.
//! - [`synthetic`]: procedural clouds with exact geometry.
//! - [`shared_data`]: where tests and benchmarks find the project's shared real data.

pub mod any;
pub mod cloud;
pub mod file_error;
pub mod lzf;
pub mod pcd;
pub mod ply;
pub mod rgbd;
pub mod shared_data;
pub mod synthetic;

pub use any::{read_cloud, CloudFile, CloudFileError};
pub use cloud::{Aabb, Descriptors, PointCloud};
pub use file_error::FileError;
