//! The binary as the launcher runs it: a bad config is a one-line error naming the file.
//! (This test also makes `cargo test --workspace` build the binary for tests/.)

#[test]
fn bad_config_is_reported() {
    let dir = std::env::temp_dir().join(format!("pp-svc-worker-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(&path, "[source]\nfps = -1.0\n").unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_posepipe-worker"))
        .args(["--config", path.to_str().unwrap(), "--id", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml") && err.contains("fps"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
