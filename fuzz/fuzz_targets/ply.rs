#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok((mesh, _)) = posepipe_cloud::ply::parse_ply(data) {
        assert!(mesh.vertices.check_consistent().is_ok());
        let n = mesh.vertices.len() as u32;
        assert!(mesh.faces.iter().flatten().all(|&v| v < n));
    }
});
