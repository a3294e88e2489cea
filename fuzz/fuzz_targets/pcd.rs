#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok((cloud, _)) = posepipe_cloud::pcd::parse_pcd(data) {
        assert!(cloud.check_consistent().is_ok());
    }
});
