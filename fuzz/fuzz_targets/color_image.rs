#![no_main]
use libfuzzer_sys::fuzz_target;

// The colour loader goes through a file path; write the input to a per-process temp file.
fuzz_target!(|data: &[u8]| {
    let path = std::env::temp_dir().join(format!("posepipe-fuzz-color-{}.png", std::process::id()));
    std::fs::write(&path, data).unwrap();
    if let Ok(c) = posepipe_cloud::rgbd::load_color(&path) {
        assert_eq!(c.data.len(), (c.width * c.height) as usize);
    }
});
