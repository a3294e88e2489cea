#![no_main]
use libfuzzer_sys::fuzz_target;

// The CRC stops random bytes early; the payload decoder is reached through inputs that fix the
// header up, so the fuzzer sees both paths.
fuzz_target!(|data: &[u8]| {
    let _ = posepipe_modeldb::format::decode(data);
    if data.len() >= 4 {
        let mut fixed = b"PPMODELS".to_vec();
        fixed.extend(posepipe_modeldb::format::VERSION.to_le_bytes());
        fixed.extend(0u32.to_le_bytes());
        fixed.extend((data.len() as u64).to_le_bytes());
        fixed.extend(crc32fast_hash(data).to_le_bytes());
        fixed.extend(0u32.to_le_bytes());
        fixed.extend(data);
        let _ = posepipe_modeldb::format::decode(&fixed);
    }
});

fn crc32fast_hash(b: &[u8]) -> u32 {
    crc32fast::hash(b)
}
