//! A bad config is a one-line error naming the file (this test also makes
//! `cargo test --workspace` build the binary that tests/ launches).

#[test]
fn bad_config_is_reported() {
    posepipe_system_tests::check_bad_config_is_reported(
        env!("CARGO_BIN_EXE_posepipe-worker"),
        &["--id", "0"],
    );
}
