//! The `posepipe` binary as a user runs it.

use std::process::Command;

use posepipe_cloud::shared_data;

fn posepipe(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_posepipe"))
        .args(args)
        .output()
        .expect("posepipe runs")
}

#[test]
fn info_reports_real_files_and_fails_on_bad_ones() {
    let Some(dir) = shared_data::file("pcl") else {
        return;
    };
    let scene = dir.join("milk_cartoon_all_small_clorox.pcd");
    let out = posepipe(&["info", "--json", scene.to_str().unwrap()]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["points"], 307200);
    assert_eq!(v["finite_points"], 241407);
    assert_eq!(
        (v["width"].clone(), v["height"].clone()),
        (640.into(), 480.into())
    );
    assert_eq!(v["encoding"], "binary_compressed");
    let z_min = v["bbox_m"][0][2].as_f64().unwrap();
    assert!((z_min - 0.50).abs() < 0.01, "{z_min}");

    // A bad file among good ones: the good one is still reported, the status is non-zero and
    // the reason is one line naming the file.
    let bad = dir.join("SOURCE.md");
    let out = posepipe(&["info", scene.to_str().unwrap(), bad.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("640 x 480, organized"));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("SOURCE.md") && err.contains("not a PCD or PLY"),
        "{err}"
    );
}

#[test]
fn demo_writes_and_reads_back() {
    let out_dir = std::env::temp_dir().join(format!("posepipe-demo-{}", std::process::id()));
    let out = posepipe(&["demo", "--out", out_dir.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("5 files written"));
}
