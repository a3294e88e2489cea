//! The results a run publishes for other programs: one [`FrameResult`] per frame on the
//! service `posepipe/<run>/results`, written by the sink once every object of the frame has
//! its outcome. This module is the one description of the layout; the Python subscriber
//! example mirrors it with `ctypes` and checks the sizes below.
//!
//! Service (iceoryx2 0.10, `ipc` service type, publish-subscribe, no user header): payload
//! type name [`TYPE_NAME`] (a layout change changes the name, so iceoryx2 refuses a
//! subscriber of another layout at open), size [`FRAME_RESULT_SIZE`] bytes, alignment 8;
//! `max_publishers = 64`, `max_subscribers = 16`, safe overflow on, subscriber buffer
//! `queues.results.depth` (default 64). A subscriber that opens the service before the run
//! (to see its first frame) creates it with exactly these settings. A subscriber that falls
//! behind loses the oldest frames, never stalls the run. Frames are published as they
//! complete, which is not always in `seq` order; the end-of-run message's `frames` says how
//! many there were.
//!
//! Units: metres, seconds as nanoseconds of CLOCK_MONOTONIC (Python's `time.monotonic_ns()`
//! reads the same clock), the camera frame is OpenCV's (x right, y down, z forward).
//! All fields little-endian, native `repr(C)` layout with no implicit padding:
//!
//! ```text
//! FrameResult (3392 bytes)                ObjectResult (208 bytes)
//!   0 u64 seq                               0 f64[16] camera_from_model (row-major, m)
//!   8 u64 capture_ns                      128 u64 prepare_ns   (stage 2: crop preparation)
//!  16 u64 published_ns                    136 u64 coarse_ns    (stage 2: view registration)
//!  24 u64 classify_ns  (stage 1, frame)   144 u64 icp_ns       (stage 3)
//!  32 u32 scene_id                        152 u32 obj_index
//!  36 u32 im_id                           156 u32 obj_id       (instance; 0: none)
//!  40 u32 count        (objects carried)  160 f32 score        (stage 1 top probability)
//!  44 u32 overflow     (not carried)      164 u32 state        (ObjectState)
//!  48 u32 end_of_run   (1: last message)  168 u32 status       (ResultStatus)
//!  52 u32 frames       (published so far) 172 u32 view         (chosen stored view)
//!  56 u32 empty        (EmptyFrame, or 0) 176 i32[4] bbox      (x, y, w, h pixels)
//!  60 u32 reserved     (0)
//!  64 ObjectResult[16] objects            192 u32 inliers
//!                                         196 f32 fitness      (ICP, or 0)
//!                                         200 f32 rmse_m       (ICP inlier RMSE, or 0)
//!                                         204 u32 refined      (1: ICP refined the pose)
//! ```
//!
//! `state` is the plan's decision ([`crate::msg::ObjectState`]: 1 dispatched, 2 skipped by
//! cadence, 3 no points, 4 bad box, 5 classified only, 6 not in database, 7 unknown: stage 1
//! was not sure enough, not registered); `status` says how a dispatched object ended
//! ([`ResultStatus`]); `camera_from_model` is meaningful only for `status == 1` (found).
//! `empty` says why a frame from the depth detector has no objects
//! ([`crate::msg::EmptyFrame`]: 1 no valid depth, 2 no supporting plane, 3 nothing on it).
//! The last message of a run has `end_of_run = 1`, no objects and `frames` = the number of
//! frame messages published before it.

use iceoryx2::prelude::ZeroCopySend;

use crate::msg::MAX_OBJECTS;

/// The payload's iceoryx2 type name.
pub const TYPE_NAME: &str = "posepipe_FrameResult_v1";
pub const FRAME_RESULT_SIZE: usize = 3392;
pub const OBJECT_RESULT_SIZE: usize = 208;

/// How a dispatched object ended (`ObjectResult::status`).
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResultStatus {
    /// Not registered (see `state`).
    None = 0,
    Found = 1,
    /// No stored view reached the minimum of consistent correspondences.
    NotFound = 2,
    /// The job could not be done (its worker died twice, ...).
    Failed = 3,
    /// No result reached the sink before the run ended.
    Lost = 4,
}

/// One object of a frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("posepipe_ObjectResult_v1")]
pub struct ObjectResult {
    pub camera_from_model: [f64; 16],
    pub prepare_ns: u64,
    pub coarse_ns: u64,
    pub icp_ns: u64,
    pub obj_index: u32,
    pub obj_id: u32,
    pub score: f32,
    pub state: u32,
    pub status: u32,
    pub view: u32,
    pub bbox: [i32; 4],
    pub inliers: u32,
    pub fitness: f32,
    pub rmse_m: f32,
    pub refined: u32,
}

/// Every object of one frame, or (`end_of_run = 1`) the end of the run.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("posepipe_FrameResult_v1")]
pub struct FrameResult {
    pub seq: u64,
    pub capture_ns: u64,
    pub published_ns: u64,
    pub classify_ns: u64,
    pub scene_id: u32,
    pub im_id: u32,
    pub count: u32,
    pub overflow: u32,
    pub end_of_run: u32,
    pub frames: u32,
    pub empty: u32,
    pub reserved: u32,
    pub objects: [ObjectResult; MAX_OBJECTS],
}

impl FrameResult {
    /// The carried objects (a count past [`MAX_OBJECTS`] is clamped, never trusted).
    pub fn objects(&self) -> &[ObjectResult] {
        &self.objects[..(self.count as usize).min(MAX_OBJECTS)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn the_layout_is_the_documented_one() {
        assert_eq!(size_of::<ObjectResult>(), OBJECT_RESULT_SIZE);
        assert_eq!(size_of::<FrameResult>(), FRAME_RESULT_SIZE);
        assert_eq!(align_of::<FrameResult>(), 8);
        assert_eq!(offset_of!(FrameResult, objects), 64);
        assert_eq!(offset_of!(FrameResult, frames), 52);
        assert_eq!(offset_of!(ObjectResult, obj_index), 152);
        assert_eq!(offset_of!(ObjectResult, bbox), 176);
        assert_eq!(offset_of!(ObjectResult, refined), 204);
        // SAFETY: type_name only returns the attribute's string.
        assert_eq!(unsafe { FrameResult::type_name() }, TYPE_NAME);
    }
}
