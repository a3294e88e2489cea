//! Each service binary given a config with a bad value fails with one line naming the file
//! and the field.

use posepipe_system_tests::{bin, check_bad_config_is_reported};

#[test]
fn frame_source_reports_a_bad_config() {
    check_bad_config_is_reported(bin("posepipe-frame-source"), &[]);
}

#[test]
fn classifier_reports_a_bad_config() {
    check_bad_config_is_reported(bin("posepipe-classifier"), &[]);
}

#[test]
fn worker_reports_a_bad_config() {
    check_bad_config_is_reported(bin("posepipe-worker"), &["--id", "0"]);
}

#[test]
fn refiner_reports_a_bad_config() {
    check_bad_config_is_reported(bin("posepipe-refiner"), &[]);
}

#[test]
fn sink_reports_a_bad_config() {
    check_bad_config_is_reported(bin("posepipe-sink"), &[]);
}
