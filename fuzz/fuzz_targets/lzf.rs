#![no_main]
use libfuzzer_sys::fuzz_target;
use posepipe_cloud::lzf;

fuzz_target!(|data: &[u8]| {
    // Arbitrary streams never panic; compressing arbitrary data always round-trips.
    let _ = lzf::decompress(data, data.len() * 3);
    let c = lzf::compress(data);
    assert_eq!(lzf::decompress(&c, data.len()).unwrap(), data);
});
