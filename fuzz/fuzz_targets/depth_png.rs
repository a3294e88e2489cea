#![no_main]
use libfuzzer_sys::fuzz_target;

// The depth loader goes through a file path; write the input to a per-process temp file.
fuzz_target!(|data: &[u8]| {
    let path = std::env::temp_dir().join(format!("posepipe-fuzz-depth-{}.png", std::process::id()));
    std::fs::write(&path, data).unwrap();
    if let Ok(d) = posepipe_cloud::rgbd::load_depth_png(&path) {
        assert_eq!(d.data.len(), (d.width * d.height) as usize);
    }
});
