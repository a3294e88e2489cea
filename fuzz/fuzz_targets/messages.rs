#![no_main]
use libfuzzer_sys::fuzz_target;
use posepipe_ipc::msg::*;
use posepipe_ipc::published::FrameResult;
use posepipe_ipc::validate::Message;

/// A message from raw bytes, as another process could have left it in shared memory (every
/// field is an integer or a float, so every bit pattern is a value).
fn from_bytes<T: Copy + Default>(data: &[u8]) -> T {
    let mut v = T::default();
    let n = data.len().min(std::mem::size_of::<T>());
    // SAFETY: T is a repr(C) struct of integers and floats (no padding is read back as a
    // reference, no invalid bit patterns); at most size_of::<T>() bytes are written.
    unsafe { std::ptr::copy_nonoverlapping(data.as_ptr(), &mut v as *mut T as *mut u8, n) };
    v
}

// First byte: which message; next two: the payload length; the rest: the message's bytes.
// A message that validates must be safe to read by every accessor a stage uses.
fuzz_target!(|data: &[u8]| {
    if data.len() < 3 {
        return;
    }
    let payload_len = u16::from_le_bytes([data[1], data[2]]) as usize * 4;
    let body = &data[3..];
    match data[0] % 10 {
        0 => {
            let h: FrameHeader = from_bytes(body);
            if h.validate(payload_len).is_ok() {
                assert_eq!(h.payload_len(), payload_len);
                assert!(h.objects().len() <= MAX_OBJECTS);
            }
        }
        1 => {
            let d: Detections = from_bytes(body);
            if d.validate(0).is_ok() {
                for o in d.objects() {
                    assert!(ObjectState::from_u32(o.state).is_some());
                }
            }
        }
        2 => {
            let j: JobHeader = from_bytes(body);
            if j.validate(payload_len).is_ok() {
                assert_eq!(payload_len % posepipe_ipc::topics::JOB_STRIDE, 0);
            }
        }
        3 => {
            let r: PoseResult = from_bytes(body);
            if r.validate(payload_len).is_ok() {
                assert!(JobStatus::from_u32(r.status).is_some());
                assert!(r.candidates().len() <= MAX_CANDIDATES);
                let _ = r.reason();
            }
        }
        4 => {
            let _ = from_bytes::<Heartbeat>(body).validate(0);
        }
        5 => {
            let _ = from_bytes::<JobDone>(body).validate(0);
        }
        6 => {
            let _ = from_bytes::<StreamEnd>(body).validate(0);
        }
        8 => {
            let u: TrackUpdate = from_bytes(body);
            if u.validate(0).is_ok() {
                assert!(TrackOutcome::from_u32(u.outcome).is_some());
            }
        }
        7 => {
            let p: Progress = from_bytes(body);
            if p.validate(0).is_ok() {
                let _ = p.process();
            }
        }
        _ => {
            let f: FrameResult = from_bytes(body);
            if f.validate(0).is_ok() {
                assert!(f.objects().len() <= MAX_OBJECTS);
            }
        }
    }
});
