//! Frames a camera driver publishes for a run: one [`CameraFrame`] header and the frame's
//! bytes per sample on the service `posepipe/<run>/camera`, read by the frame-source of a run
//! with `[source] format = "camera"`. This module is the one description of the layout; the
//! publishers (`shared/ipc/examples/publish_camera`, `posepipe replay`) follow it.
//!
//! Service (iceoryx2 0.10, `ipc` service type, publish-subscribe): payload a slice of `u8`
//! (iceoryx2 type name `u8`), user header type name [`TYPE_NAME`] (a layout change changes the
//! name, so iceoryx2 refuses a publisher of another layout at open), [`CAMERA_FRAME_SIZE`]
//! bytes, alignment 8; `max_publishers = 64`, `max_subscribers = 2`,
//! `subscriber_max_borrowed_samples = 1`, safe overflow on, subscriber buffer
//! `queues.camera.depth` (default 2). A publisher that creates the service before the run does
//! so with exactly these settings. The newest frame wins: a frame the run has not taken when
//! the next arrives is overwritten (never waited for), and the frame-source counts it from the
//! gap in `seq` (`camera_queue`).
//!
//! Payload: `width * height * 3` colour bytes (row-major, `color_format` order), then
//! `width * height` depth values as little-endian u16 (`depth * depth_scale_m` metres, 0 = no
//! depth), the depth image registered to the colour one pixel for pixel.
//!
//! ```text
//! CameraFrame (64 bytes)
//!   0 u64 seq            (the camera's frame counter, +1 per frame)
//!   8 u64 capture_ns     (when the frame was exposed, on `clock`)
//!  16 u32 clock          (CaptureClock: 1 monotonic, 2 realtime, 3 the device's own)
//!  20 u32 width          (pixels, colour and depth)
//!  24 u32 height
//!  28 u32 color_format   (ColorFormat: 1 RGB8, 2 BGR8)
//!  32 f32[4] intrinsics  (fx, fy, cx, cy of the colour camera, pixels)
//!  48 f32 depth_scale_m  (metres per depth unit: 0.001 for millimetres)
//!  52 u32 depth_aligned  (1: depth registered to colour; frames with 0 are refused)
//!  56 u32[2] reserved    (0)
//! ```
//!
//! Units: pixels, metres, nanoseconds. `clock = 1` is CLOCK_MONOTONIC of the run's host
//! (Python's `time.monotonic_ns()`, posepipe's trace clock): capture-to-result latency is
//! measured from it. `2` is CLOCK_REALTIME (Unix time; converted with the offset between the
//! two clocks when the frame is taken). `3` is a clock of the device's own, with an unknown
//! epoch: the frame's arrival at the frame-source stands in for its capture time.

use iceoryx2::prelude::ZeroCopySend;

/// The user header's iceoryx2 type name.
pub const TYPE_NAME: &str = "posepipe_CameraFrame_v1";
pub const CAMERA_FRAME_SIZE: usize = 64;
/// Largest frame side a camera frame may have, pixels.
pub const MAX_SIDE: u32 = 8192;

/// The clock of `CameraFrame::capture_ns`.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CaptureClock {
    Monotonic = 1,
    Realtime = 2,
    Device = 3,
}

impl CaptureClock {
    pub fn from_u32(v: u32) -> Option<CaptureClock> {
        [Self::Monotonic, Self::Realtime, Self::Device]
            .into_iter()
            .find(|c| *c as u32 == v)
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Monotonic => "monotonic",
            Self::Realtime => "realtime",
            Self::Device => "device",
        }
    }
}

/// The byte order of the colour image.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColorFormat {
    Rgb8 = 1,
    Bgr8 = 2,
}

impl ColorFormat {
    pub fn from_u32(v: u32) -> Option<ColorFormat> {
        [Self::Rgb8, Self::Bgr8]
            .into_iter()
            .find(|c| *c as u32 == v)
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Rgb8 => "rgb8",
            Self::Bgr8 => "bgr8",
        }
    }
}

/// The header of one camera frame (see the module docs for the layout).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("posepipe_CameraFrame_v1")]
pub struct CameraFrame {
    pub seq: u64,
    pub capture_ns: u64,
    pub clock: u32,
    pub width: u32,
    pub height: u32,
    pub color_format: u32,
    pub intrinsics: [f32; 4],
    pub depth_scale_m: f32,
    pub depth_aligned: u32,
    pub reserved: [u32; 2],
}

impl CameraFrame {
    /// Bytes of the payload this header implies (colour then depth), if it fits a `usize`.
    pub fn payload_len(&self) -> Option<usize> {
        (self.width as usize)
            .checked_mul(self.height as usize)?
            .checked_mul(5)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn the_layout_is_the_documented_one() {
        assert_eq!(size_of::<CameraFrame>(), CAMERA_FRAME_SIZE);
        assert_eq!(align_of::<CameraFrame>(), 8);
        assert_eq!(offset_of!(CameraFrame, clock), 16);
        assert_eq!(offset_of!(CameraFrame, color_format), 28);
        assert_eq!(offset_of!(CameraFrame, intrinsics), 32);
        assert_eq!(offset_of!(CameraFrame, depth_scale_m), 48);
        assert_eq!(offset_of!(CameraFrame, depth_aligned), 52);
        // SAFETY: type_name only returns the attribute's string.
        assert_eq!(unsafe { CameraFrame::type_name() }, TYPE_NAME);
    }
}
