//! The objects of a frame: the dataset's annotated boxes, or proposals from its depth image
//! (`posepipe-detect`), at most [`MAX_OBJECTS`], each with the box the stages use.

use posepipe_cloud::rgbd::Intrinsics;
use posepipe_detect::{propose, DepthFrame, Empty};
use posepipe_ipc::msg::{FrameHeader, GtObject, MAX_OBJECTS};

use posepipe_config::{BoxSource, DetectorStage};

/// An object of a frame: the box the stages use, a proposal's pixels, the annotation.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameObject {
    /// `[x, y, w, h]` pixels.
    pub bbox: [i32; 4],
    /// A proposal's pixels (row-major indices); `None` for an annotated box (every pixel in it).
    pub pixels: Option<Vec<u32>>,
    /// The annotated object (empty for a proposal).
    pub gt: GtObject,
}

/// A frame's objects, at most [`MAX_OBJECTS`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameObjects {
    pub objects: Vec<FrameObject>,
    /// Objects beyond the message limit, not carried.
    pub overflow: u32,
    /// Why a depth frame gave no proposals.
    pub empty: Option<Empty>,
}

/// The objects of a frame: the header's annotated boxes, or the proposals of `depth` (the
/// frame's depth bytes, u16 LE).
pub fn frame_objects(h: &FrameHeader, depth: &[u8], detector: &DetectorStage) -> FrameObjects {
    match detector.kind {
        BoxSource::Gt => FrameObjects {
            objects: h
                .objects()
                .iter()
                .map(|g| FrameObject {
                    bbox: g.bbox,
                    pixels: None,
                    gt: *g,
                })
                .collect(),
            overflow: h.overflow,
            empty: None,
        },
        BoxSource::Depth => {
            let d: Vec<u16> = depth
                .chunks_exact(2)
                .map(|b| u16::from_le_bytes([b[0], b[1]]))
                .collect();
            let [fx, fy, cx, cy] = h.intrinsics;
            let det = propose(
                &DepthFrame {
                    width: h.width,
                    height: h.height,
                    depth: &d,
                    depth_scale_m: h.depth_scale_m,
                    intrinsics: Intrinsics { fx, fy, cx, cy },
                },
                &detector.depth,
            );
            let overflow = det.proposals.len().saturating_sub(MAX_OBJECTS) as u32;
            FrameObjects {
                objects: det
                    .proposals
                    .into_iter()
                    .take(MAX_OBJECTS)
                    .map(|p| FrameObject {
                        bbox: p.bbox,
                        pixels: detector.mask.then_some(p.pixels),
                        gt: GtObject::default(),
                    })
                    .collect(),
                overflow,
                empty: det.empty,
            }
        }
    }
}
