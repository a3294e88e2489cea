//! What every received message must satisfy before a stage reads it. Shared memory is written
//! by other processes: a count, a length or an enum value is checked here, with checked
//! arithmetic, and a message that fails is counted by its reason and skipped by the node API
//! ([`crate::node`]), so no stage indexes past an array or trusts a size it was given.

use thiserror::Error;

use crate::camera::{CameraFrame, CaptureClock, ColorFormat, MAX_SIDE};
use crate::msg::*;
use crate::published::FrameResult;

/// Why a received message was refused.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum Invalid {
    /// A count past what the message can carry.
    #[error("{field} = {value}, over the limit {max}")]
    OverLimit {
        field: &'static str,
        value: u64,
        max: u64,
    },
    /// The payload does not have the length the header implies.
    #[error("payload of {got} elements, the header implies {expected}")]
    PayloadLength { expected: u64, got: u64 },
    /// The payload is not a whole number of points.
    #[error("payload of {got} floats is not a whole number of {stride}-float points")]
    PayloadStride { got: u64, stride: u64 },
    /// An enum field holds no known value.
    #[error("{field} = {value} is not a known value")]
    Unknown { field: &'static str, value: u64 },
    /// A number that must be finite (and positive where it is a scale) is not.
    #[error("{field} is not a finite{} number", if *.positive { " positive" } else { "" })]
    NotFinite { field: &'static str, positive: bool },
    /// Two carried objects share an index.
    #[error("object index {0} appears twice")]
    RepeatedIndex(u32),
    /// Fields that contradict each other.
    #[error("{0}")]
    Inconsistent(&'static str),
    /// Not this run's token ([`crate::token`]): another run's message, or a program's that
    /// is not part of the run.
    #[error("not this run's token")]
    RunToken,
    /// Well-formed, but not what the reader expects of its peers (a worker it did not
    /// launch, a completion of a job it did not give, a result nobody announced).
    #[error("{0}")]
    Unexpected(&'static str),
}

impl Invalid {
    /// A short, stable key for counting (`over_limit:gt_count`, `payload_length`, ...).
    pub fn key(&self) -> String {
        match self {
            Invalid::OverLimit { field, .. } => format!("over_limit:{field}"),
            Invalid::PayloadLength { .. } => "payload_length".into(),
            Invalid::PayloadStride { .. } => "payload_stride".into(),
            Invalid::Unknown { field, .. } => format!("unknown:{field}"),
            Invalid::NotFinite { field, .. } => format!("not_finite:{field}"),
            Invalid::RepeatedIndex(_) => "repeated_index".into(),
            Invalid::Inconsistent(what) => format!("inconsistent:{what}"),
            Invalid::RunToken => "run_token".into(),
            Invalid::Unexpected(what) => format!("unexpected:{what}"),
        }
    }
}

/// A message that can check itself; `payload_len` is its slice's length (0 for a message
/// without one).
pub trait Message {
    fn validate(&self, payload_len: usize) -> Result<(), Invalid>;

    /// The run token it carries ([`crate::token`]); `None` for a message to or from other
    /// programs (the published results), which carries none.
    fn run_token(&self) -> Option<u64> {
        None
    }

    fn set_run_token(&mut self, _token: u64) {}
}

/// The token methods of a message between a run's stages (its field `run_token`).
macro_rules! carries_run_token {
    () => {
        fn run_token(&self) -> Option<u64> {
            Some(self.run_token)
        }
        fn set_run_token(&mut self, token: u64) {
            self.run_token = token;
        }
    };
}

fn at_most(field: &'static str, value: u64, max: usize) -> Result<(), Invalid> {
    if value > max as u64 {
        return Err(Invalid::OverLimit {
            field,
            value,
            max: max as u64,
        });
    }
    Ok(())
}

fn finite(field: &'static str, values: &[f64]) -> Result<(), Invalid> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Invalid::NotFinite {
            field,
            positive: false,
        })
    }
}

/// A camera's `fx fy cx cy`: positive focal lengths, a finite centre.
fn intrinsics(k: &[f32; 4]) -> Result<(), Invalid> {
    positive("fx", k[0])?;
    positive("fy", k[1])?;
    finite("cx, cy", &[k[2] as f64, k[3] as f64])
}

fn positive(field: &'static str, v: f32) -> Result<(), Invalid> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(Invalid::NotFinite {
            field,
            positive: true,
        })
    }
}

fn known(field: &'static str, value: u32, ok: bool) -> Result<(), Invalid> {
    if ok {
        Ok(())
    } else {
        Err(Invalid::Unknown {
            field,
            value: value as u64,
        })
    }
}

fn stride(payload_len: usize, stride: usize) -> Result<(), Invalid> {
    if !payload_len.is_multiple_of(stride) {
        return Err(Invalid::PayloadStride {
            got: payload_len as u64,
            stride: stride as u64,
        });
    }
    Ok(())
}

fn distinct(indices: impl Iterator<Item = u32>) -> Result<(), Invalid> {
    let mut seen = 0u64;
    for i in indices {
        // Indices past 63 cannot repeat within 16 objects unless equal: compare directly.
        if i < 64 {
            if seen & (1 << i) != 0 {
                return Err(Invalid::RepeatedIndex(i));
            }
            seen |= 1 << i;
        }
    }
    Ok(())
}

impl Message for FrameHeader {
    carries_run_token!();
    fn validate(&self, payload_len: usize) -> Result<(), Invalid> {
        at_most("gt_count", self.gt_count as u64, MAX_OBJECTS)?;
        let expected = (self.width as u64)
            .checked_mul(self.height as u64)
            .and_then(|n| n.checked_mul(5))
            .ok_or(Invalid::Inconsistent("width x height overflows"))?;
        if self.width == 0 || self.height == 0 {
            return Err(Invalid::Inconsistent("an empty image"));
        }
        if expected != payload_len as u64 {
            return Err(Invalid::PayloadLength {
                expected,
                got: payload_len as u64,
            });
        }
        intrinsics(&self.intrinsics)?;
        positive("depth_scale_m", self.depth_scale_m)?;
        for o in self.objects() {
            finite("gt camera_from_model", &o.camera_from_model)?;
            if o.bbox[2] < 0 || o.bbox[3] < 0 {
                return Err(Invalid::Inconsistent("a box of negative size"));
            }
        }
        Ok(())
    }
}

impl Message for Detections {
    carries_run_token!();
    fn validate(&self, _: usize) -> Result<(), Invalid> {
        at_most("count", self.count as u64, MAX_OBJECTS)?;
        if self.empty != 0 {
            known(
                "empty",
                self.empty,
                EmptyFrame::from_u32(self.empty).is_some(),
            )?;
        }
        for d in self.objects() {
            known("state", d.state, ObjectState::from_u32(d.state).is_some())?;
            if !d.score.is_finite() {
                return Err(Invalid::NotFinite {
                    field: "score",
                    positive: false,
                });
            }
        }
        distinct(self.objects().iter().map(|d| d.obj_index))
    }
}

impl Message for JobHeader {
    carries_run_token!();
    fn validate(&self, payload_len: usize) -> Result<(), Invalid> {
        stride(payload_len, JOB_STRIDE)?;
        if self.attempt == 0 {
            return Err(Invalid::Inconsistent("attempt 0"));
        }
        tracking(self.tracking)?;
        finite("runner_up_scores", &self.runner_up_scores.map(f64::from))?;
        if matches!(
            self.tracked(),
            Some(Tracked::Tracked | Tracked::Check | Tracked::CatchUp)
        ) {
            finite("start", &self.start)?;
        }
        // A follow puts its crop back on the frame's pixel grid.
        if matches!(self.tracked(), Some(Tracked::Tracked | Tracked::CatchUp)) {
            intrinsics(&self.intrinsics)?;
        }
        Ok(())
    }
}

fn tracking(value: u32) -> Result<(), Invalid> {
    known(
        "tracking",
        value,
        value == 0 || Tracked::from_u32(value).is_some(),
    )
}

impl Message for TrackUpdate {
    carries_run_token!();
    fn validate(&self, _: usize) -> Result<(), Invalid> {
        let outcome = TrackOutcome::from_u32(self.outcome);
        known("outcome", self.outcome, outcome.is_some())?;
        if self.track_id == 0 {
            return Err(Invalid::Inconsistent("track 0"));
        }
        if matches!(
            outcome,
            Some(TrackOutcome::Followed | TrackOutcome::CoarseFound)
        ) {
            finite("camera_from_model", &self.camera_from_model)?;
        }
        Ok(())
    }
}

impl Message for PoseResult {
    carries_run_token!();
    fn validate(&self, payload_len: usize) -> Result<(), Invalid> {
        stride(payload_len, COARSE_STRIDE)?;
        known(
            "status",
            self.status,
            JobStatus::from_u32(self.status).is_some(),
        )?;
        at_most(
            "candidate_count",
            self.candidate_count as u64,
            MAX_CANDIDATES,
        )?;
        tracking(self.tracking)?;
        if self.tracked() == Some(Tracked::Check) {
            finite("prior", &self.prior)?;
        }
        if self.job_status() == Some(JobStatus::Found) {
            finite("camera_from_model", &self.camera_from_model)?;
            for c in self.candidates() {
                finite("candidates", c)?;
            }
        }
        Ok(())
    }
}

impl Message for Heartbeat {
    carries_run_token!();
    fn validate(&self, _: usize) -> Result<(), Invalid> {
        known("leaving", self.leaving, self.leaving <= 1)?;
        if self.pid == 0 {
            return Err(Invalid::Inconsistent("pid 0"));
        }
        Ok(())
    }
}

impl Message for JobDone {
    carries_run_token!();
    fn validate(&self, _: usize) -> Result<(), Invalid> {
        if self.pid == 0 {
            return Err(Invalid::Inconsistent("pid 0"));
        }
        Ok(())
    }
}

impl Message for StreamEnd {
    carries_run_token!();
    fn validate(&self, _: usize) -> Result<(), Invalid> {
        if self.frames_sent > 0 && self.last_seq.checked_add(1) != Some(self.frames_sent) {
            return Err(Invalid::Inconsistent("last_seq + 1 is not frames_sent"));
        }
        let by_reason = self
            .skipped_by_reason
            .iter()
            .try_fold(0u64, |a, &n| a.checked_add(n));
        if by_reason != Some(self.frames_skipped) {
            return Err(Invalid::Inconsistent("skips by reason do not add up"));
        }
        Ok(())
    }
}

impl Message for Progress {
    carries_run_token!();
    fn validate(&self, _: usize) -> Result<(), Invalid> {
        if self.pid == 0 || self.process[0] == 0 {
            return Err(Invalid::Inconsistent("no process"));
        }
        Ok(())
    }
}

impl Message for CameraFrame {
    fn validate(&self, payload_len: usize) -> Result<(), Invalid> {
        for (field, side) in [("width", self.width), ("height", self.height)] {
            if side == 0 {
                return Err(Invalid::Inconsistent("an empty image"));
            }
            at_most(field, side as u64, MAX_SIDE as usize)?;
        }
        let expected = self.payload_len().expect("sides bounded above");
        if expected != payload_len {
            return Err(Invalid::PayloadLength {
                expected: expected as u64,
                got: payload_len as u64,
            });
        }
        let clock = CaptureClock::from_u32(self.clock);
        known("clock", self.clock, clock.is_some())?;
        let format = ColorFormat::from_u32(self.color_format);
        known("color_format", self.color_format, format.is_some())?;
        intrinsics(&self.intrinsics)?;
        positive("depth_scale_m", self.depth_scale_m)?;
        if self.depth_aligned != 1 {
            return Err(Invalid::Inconsistent(
                "depth not registered to colour (depth_aligned != 1)",
            ));
        }
        Ok(())
    }
}

impl Message for FrameResult {
    fn validate(&self, _: usize) -> Result<(), Invalid> {
        at_most("count", self.count as u64, MAX_OBJECTS)?;
        known("end_of_run", self.end_of_run, self.end_of_run <= 1)?;
        for o in self.objects() {
            finite("camera_from_model", &o.camera_from_model)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> FrameHeader {
        FrameHeader {
            width: 4,
            height: 2,
            intrinsics: [500.0, 500.0, 2.0, 1.0],
            depth_scale_m: 0.001,
            gt_count: 1,
            ..Default::default()
        }
    }

    #[test]
    fn a_good_frame_passes_and_each_bad_field_is_named() {
        let h = frame();
        assert_eq!(h.validate(40), Ok(()));
        assert_eq!(
            h.validate(39),
            Err(Invalid::PayloadLength {
                expected: 40,
                got: 39
            })
        );
        let bad = |f: fn(&mut FrameHeader)| {
            let mut h = frame();
            f(&mut h);
            h.validate(40).unwrap_err().key()
        };
        assert_eq!(bad(|h| h.gt_count = 17), "over_limit:gt_count");
        assert_eq!(bad(|h| h.gt_count = u32::MAX), "over_limit:gt_count");
        assert_eq!(
            bad(|h| (h.width, h.height) = (u32::MAX, u32::MAX)),
            "inconsistent:width x height overflows"
        );
        assert_eq!(bad(|h| h.width = u32::MAX), "payload_length");
        assert_eq!(
            bad(|h| h.depth_scale_m = f32::NAN),
            "not_finite:depth_scale_m"
        );
        assert_eq!(bad(|h| h.intrinsics[0] = 0.0), "not_finite:fx");
        assert_eq!(
            bad(|h| h.gt[0].camera_from_model[3] = f64::INFINITY),
            "not_finite:gt camera_from_model"
        );
        let mut h = frame();
        (h.width, h.height) = (0, 0);
        assert_eq!(
            h.validate(0).unwrap_err().key(),
            "inconsistent:an empty image"
        );
    }

    #[test]
    fn detections_need_known_states_and_distinct_indices() {
        let mut d = Detections {
            count: 2,
            ..Default::default()
        };
        for (i, o) in d.objects.iter_mut().take(2).enumerate() {
            (o.obj_index, o.state) = (i as u32, ObjectState::Unknown as u32);
        }
        assert_eq!(d.validate(0), Ok(()));
        d.objects[1].obj_index = 0;
        assert_eq!(d.validate(0), Err(Invalid::RepeatedIndex(0)));
        d.objects[1].obj_index = 1;
        d.objects[1].state = 99;
        assert_eq!(d.validate(0).unwrap_err().key(), "unknown:state");
        d.count = 40;
        assert_eq!(d.validate(0).unwrap_err().key(), "over_limit:count");
    }

    #[test]
    fn results_and_jobs_check_status_counts_and_strides() {
        let mut r = PoseResult {
            status: JobStatus::Found as u32,
            ..Default::default()
        };
        assert_eq!(r.validate(14), Ok(()));
        assert_eq!(r.validate(15).unwrap_err().key(), "payload_stride");
        r.candidate_count = 9;
        assert_eq!(
            r.validate(0).unwrap_err().key(),
            "over_limit:candidate_count"
        );
        r.candidate_count = 0;
        r.camera_from_model[0] = f64::NAN;
        assert_eq!(
            r.validate(0).unwrap_err().key(),
            "not_finite:camera_from_model"
        );
        r.status = 0;
        assert_eq!(r.validate(0).unwrap_err().key(), "unknown:status");
        let j = JobHeader {
            attempt: 1,
            ..Default::default()
        };
        assert_eq!(j.validate(8), Ok(()));
        assert_eq!(j.validate(6).unwrap_err().key(), "payload_stride");
        // A follow needs the frame's intrinsics (its crop goes back on the pixel grid).
        let follow = JobHeader {
            tracking: Tracked::Tracked as u32,
            start: [0.0; 16],
            ..j
        };
        assert_eq!(follow.validate(8).unwrap_err().key(), "not_finite:fx");
        let follow = JobHeader {
            intrinsics: [570.0, 570.0, 319.0, 239.0],
            ..follow
        };
        assert_eq!(follow.validate(8), Ok(()));
        let end = StreamEnd {
            frames_sent: 3,
            last_seq: 2,
            ..Default::default()
        };
        assert_eq!(end.validate(0), Ok(()));
        let end = StreamEnd {
            last_seq: u64::MAX,
            ..end
        };
        assert!(end.validate(0).is_err());
    }

    #[test]
    fn each_bad_camera_frame_field_is_named() {
        let good = CameraFrame {
            clock: CaptureClock::Monotonic as u32,
            width: 4,
            height: 2,
            color_format: ColorFormat::Bgr8 as u32,
            intrinsics: [500.0, 500.0, 2.0, 1.0],
            depth_scale_m: 0.001,
            depth_aligned: 1,
            ..Default::default()
        };
        assert_eq!(good.validate(40), Ok(()));
        let bad = |f: fn(&mut CameraFrame), len| {
            let mut h = good;
            f(&mut h);
            h.validate(len).unwrap_err().key()
        };
        assert_eq!(bad(|_| {}, 39), "payload_length");
        assert_eq!(bad(|h| h.width = 0, 0), "inconsistent:an empty image");
        assert_eq!(bad(|h| h.height = u32::MAX, 40), "over_limit:height");
        assert_eq!(bad(|h| h.clock = 9, 40), "unknown:clock");
        assert_eq!(bad(|h| h.color_format = 0, 40), "unknown:color_format");
        assert_eq!(bad(|h| h.intrinsics[1] = f32::NAN, 40), "not_finite:fy");
        assert_eq!(
            bad(|h| h.depth_scale_m = 0.0, 40),
            "not_finite:depth_scale_m"
        );
        assert!(bad(|h| h.depth_aligned = 0, 40).starts_with("inconsistent:depth"));
    }
}
