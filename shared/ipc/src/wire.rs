//! The messages as bytes, for a transport between hosts (`posepipe-bridge`): a message's
//! plain-data header (`bytemuck::Pod`: no padding, checked at compile time) then its payload
//! elements, both in this machine's byte order, so both ends must share an architecture
//! family (little-endian: x86-64, aarch64). Decoding checks the length only; the receiving
//! stage's input validates the content as for any message.

use bytemuck::Pod;
use thiserror::Error;

/// Why bytes are not a message of the expected type.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum WireError {
    #[error("{got} bytes, shorter than the {need}-byte header")]
    Short { got: usize, need: usize },
    #[error("{extra} bytes after the header are not a whole number of {size}-byte elements")]
    Ragged { extra: usize, size: usize },
    #[error("a header-only message carries {0} extra bytes")]
    Trailing(usize),
}

/// `header` then `payload`, as bytes.
pub fn encode<H: Pod, E: Pod>(header: &H, payload: &[E]) -> Vec<u8> {
    let mut out = Vec::with_capacity(size_of::<H>() + std::mem::size_of_val(payload));
    out.extend_from_slice(bytemuck::bytes_of(header));
    out.extend_from_slice(bytemuck::cast_slice(payload));
    out
}

/// The header and payload of [`encode`]'s bytes (any alignment).
pub fn decode<H: Pod, E: Pod>(bytes: &[u8]) -> Result<(H, Vec<E>), WireError> {
    let need = size_of::<H>();
    if bytes.len() < need {
        return Err(WireError::Short {
            got: bytes.len(),
            need,
        });
    }
    let (head, rest) = bytes.split_at(need);
    let size = size_of::<E>().max(1);
    if !rest.len().is_multiple_of(size) {
        return Err(WireError::Ragged {
            extra: rest.len(),
            size,
        });
    }
    Ok((
        bytemuck::pod_read_unaligned(head),
        bytemuck::pod_collect_to_vec(rest),
    ))
}

/// A message with no payload.
pub fn decode_plain<H: Pod>(bytes: &[u8]) -> Result<H, WireError> {
    let (h, rest) = decode::<H, u8>(bytes)?;
    if !rest.is_empty() {
        return Err(WireError::Trailing(rest.len()));
    }
    Ok(h)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Heartbeat, JobHeader, PoseResult};

    #[test]
    fn messages_survive_the_round_trip_and_bad_lengths_are_named() {
        let mut h = JobHeader {
            job_id: 7,
            seq: 3,
            obj_id: 12,
            score: 0.5,
            ..Default::default()
        };
        h.start[15] = 1.0;
        let points = [1.0f32, -2.0, 0.25, 8.0];
        let bytes = encode(&h, &points);
        assert_eq!(bytes.len(), size_of::<JobHeader>() + 16);
        // Decoding does not need the bytes aligned.
        let shifted: Vec<u8> = std::iter::once(0).chain(bytes.iter().copied()).collect();
        assert_eq!(
            decode::<JobHeader, f32>(&shifted[1..]),
            Ok((h, points.to_vec()))
        );
        let mut r = PoseResult::default();
        r.set_reason("found");
        assert_eq!(
            decode::<PoseResult, f32>(&encode(&r, &[] as &[f32])),
            Ok((r, vec![]))
        );
        let hb = Heartbeat {
            worker: 2,
            remote_host: 9,
            ..Default::default()
        };
        assert_eq!(
            decode_plain::<Heartbeat>(&encode(&hb, &[] as &[u8])),
            Ok(hb)
        );
        assert!(matches!(
            decode::<JobHeader, f32>(&bytes[..10]),
            Err(WireError::Short { got: 10, .. })
        ));
        assert_eq!(
            decode::<JobHeader, f32>(&bytes[..bytes.len() - 1]),
            Err(WireError::Ragged { extra: 15, size: 4 })
        );
        assert_eq!(
            decode_plain::<Heartbeat>(&encode(&hb, &[1u8])),
            Err(WireError::Trailing(1))
        );
    }
}
