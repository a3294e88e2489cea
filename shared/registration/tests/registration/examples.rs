//! The examples run and say what their READMEs promise (cargo test builds them first).

use std::path::PathBuf;
use std::process::Command;

use posepipe_cloud::shared_data;

fn example(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let path = exe
        .parent()
        .and_then(|deps| deps.parent())
        .unwrap()
        .join("examples")
        .join(name);
    assert!(
        path.exists(),
        "{} missing: `cargo test` builds the examples",
        path.display()
    );
    path
}

#[test]
fn register_two_clouds_finds_the_milk_carton_at_the_identity() {
    let dir = shared_data::file("pcl").expect("the shared data folder (../shared/data)");
    let out = Command::new(example("register_two_clouds"))
        .arg(dir.join("milk.pcd"))
        .arg(dir.join("milk_cartoon_all_small_clorox.pcd"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.starts_with("found: fitness"), "{text}");
    let rows: Vec<Vec<f64>> = text
        .lines()
        .skip(2)
        .map(|l| l.split(' ').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 4, "{text}");
    for (r, row) in rows.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            let expected = if r == c { 1.0 } else { 0.0 };
            // Rotation within ~0.6 degrees, translation within 1 cm.
            assert!((v - expected).abs() < 0.01, "{text}");
        }
    }
    let usage = Command::new(example("register_two_clouds"))
        .output()
        .unwrap();
    assert!(!usage.status.success());
    assert!(String::from_utf8_lossy(&usage.stderr).contains("usage"));
}
