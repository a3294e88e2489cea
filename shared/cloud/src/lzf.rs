//! LZF (Marc Lehmann's liblzf format), as used by PCD `binary_compressed`.
//!
//! Written here because the only crate for it is deprecated. The stream is a sequence of
//! control bytes: `c < 32` starts a literal run of `c + 1` bytes; otherwise `c >> 5` is the
//! back-reference length minus 2 (7 means "add the next byte") and the low 5 bits plus the next
//! byte are the distance minus 1 (so distances reach 8192).

use thiserror::Error;

/// Why a compressed block could not be expanded.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum LzfError {
    /// The stream ended inside a literal run or a back-reference.
    #[error("compressed stream ends inside a token at byte {0}")]
    Truncated(usize),
    /// A back-reference points before the start of the output.
    #[error(
        "back-reference at byte {at} reaches {distance} bytes back but only {written} are written"
    )]
    BadReference {
        at: usize,
        distance: usize,
        written: usize,
    },
    /// The expanded data would be longer than declared.
    #[error("expands past the declared {0} bytes")]
    Overflow(usize),
    /// The expanded data is shorter than declared.
    #[error("expands to {got} bytes, header declares {expected}")]
    Short { got: usize, expected: usize },
}

/// Largest expansion one input byte can produce (a 3-byte token yields 264 bytes): used by callers
/// to reject declared sizes that no stream of the given length can reach, before allocating.
pub const MAX_RATIO: usize = 132;

/// Expands `input` into exactly `expected_len` bytes.
pub fn decompress(input: &[u8], expected_len: usize) -> Result<Vec<u8>, LzfError> {
    let mut out = Vec::with_capacity(expected_len);
    let mut i = 0;
    while i < input.len() {
        let ctrl = input[i] as usize;
        i += 1;
        if ctrl < 32 {
            let run = ctrl + 1;
            if i + run > input.len() {
                return Err(LzfError::Truncated(i - 1));
            }
            if out.len() + run > expected_len {
                return Err(LzfError::Overflow(expected_len));
            }
            out.extend_from_slice(&input[i..i + run]);
            i += run;
        } else {
            let at = i - 1;
            let mut len = ctrl >> 5;
            if len == 7 {
                len += *input.get(i).ok_or(LzfError::Truncated(at))? as usize;
                i += 1;
            }
            len += 2;
            let low = *input.get(i).ok_or(LzfError::Truncated(at))? as usize;
            i += 1;
            let distance = ((ctrl & 0x1f) << 8) + low + 1;
            if distance > out.len() {
                return Err(LzfError::BadReference {
                    at,
                    distance,
                    written: out.len(),
                });
            }
            if out.len() + len > expected_len {
                return Err(LzfError::Overflow(expected_len));
            }
            let start = out.len() - distance;
            if distance >= len {
                out.extend_from_within(start..start + len);
            } else {
                // Overlapping copy repeats the last `distance` bytes: byte by byte.
                for k in 0..len {
                    let b = out[start + k];
                    out.push(b);
                }
            }
        }
    }
    if out.len() != expected_len {
        return Err(LzfError::Short {
            got: out.len(),
            expected: expected_len,
        });
    }
    Ok(out)
}

const HASH_BITS: u32 = 14;
const MAX_OFF: usize = 1 << 13;
const MAX_REF: usize = (1 << 8) + (1 << 3); // 264

#[inline]
fn hash3(a: u8, b: u8, c: u8) -> usize {
    let v = ((a as u32) << 16) | ((b as u32) << 8) | c as u32;
    (v.wrapping_mul(2_654_435_761) >> (32 - HASH_BITS)) as usize
}

/// Compresses `input` into a stream [`decompress`] (and liblzf) read back.
pub fn compress(input: &[u8]) -> Vec<u8> {
    let n = input.len();
    let mut out = Vec::with_capacity(n / 2 + 16);
    let mut table = vec![usize::MAX; 1 << HASH_BITS];
    let mut lit_start = 0;
    let mut i = 0;

    let flush = |out: &mut Vec<u8>, from: usize, to: usize| {
        let mut s = from;
        while s < to {
            let run = (to - s).min(32);
            out.push((run - 1) as u8);
            out.extend_from_slice(&input[s..s + run]);
            s += run;
        }
    };

    while i + 2 < n {
        let h = hash3(input[i], input[i + 1], input[i + 2]);
        let r = table[h];
        table[h] = i;
        if r != usize::MAX && i - r <= MAX_OFF && input[r..r + 3] == input[i..i + 3] {
            let max_len = (n - i).min(MAX_REF);
            let mut len = 3;
            while len < max_len && input[r + len] == input[i + len] {
                len += 1;
            }
            flush(&mut out, lit_start, i);
            let off = i - r - 1;
            let l = len - 2;
            if l < 7 {
                out.push(((off >> 8) as u8) | ((l as u8) << 5));
            } else {
                out.push(((off >> 8) as u8) | (7 << 5));
                out.push((l - 7) as u8);
            }
            out.push((off & 0xff) as u8);
            // Index the positions inside the match so later data can refer to them.
            let end = i + len;
            let mut k = i + 1;
            while k < end && k + 2 < n {
                table[hash3(input[k], input[k + 1], input[k + 2])] = k;
                k += 1;
            }
            i = end;
            lit_start = i;
        } else {
            i += 1;
        }
    }
    flush(&mut out, lit_start, n);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn roundtrip(data: &[u8]) {
        let c = compress(data);
        assert_eq!(decompress(&c, data.len()).unwrap(), data);
    }

    #[test]
    fn roundtrips_varied_inputs() {
        roundtrip(b"");
        roundtrip(b"a");
        roundtrip(b"abcabcabcabcabcabcabcabcabcabcabcabcabc");
        roundtrip(&vec![0u8; 100_000]);
        let mut x: u32 = 12345;
        let noise: Vec<u8> = (0..50_000)
            .map(|_| {
                x = x.wrapping_mul(1_103_515_245).wrapping_add(12345);
                (x >> 24) as u8
            })
            .collect();
        roundtrip(&noise);
        let mixed: Vec<u8> = (0..70_000u32).map(|i| ((i / 7) % 13) as u8).collect();
        roundtrip(&mixed);
    }

    #[test]
    fn compresses_repetitive_data() {
        let data = vec![7u8; 10_000];
        assert!(compress(&data).len() < 200);
    }

    #[test]
    fn rejects_bad_streams() {
        assert_eq!(decompress(&[5, 1, 2], 6), Err(LzfError::Truncated(0)));
        assert!(matches!(
            decompress(&[0, 9, 0x20, 5], 10),
            Err(LzfError::BadReference { .. })
        ));
        assert_eq!(decompress(&[1, 1, 2], 1), Err(LzfError::Overflow(1)));
        assert_eq!(
            decompress(&[0, 1], 4),
            Err(LzfError::Short {
                got: 1,
                expected: 4
            })
        );
        assert_eq!(decompress(&[0xe0], 4), Err(LzfError::Truncated(0)));
    }
}
