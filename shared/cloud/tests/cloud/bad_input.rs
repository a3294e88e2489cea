//! Bad files give errors that name the file and the problem; nothing panics or allocates huge
//! buffers. Inputs are cut from real files where possible.

use std::path::PathBuf;

use posepipe_cloud::{read_cloud, rgbd, shared_data};

fn tmp(name: &str, bytes: &[u8]) -> PathBuf {
    let d = std::env::temp_dir().join(format!("posepipe-bad-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// Reads `bytes` as a cloud file and checks the error names the file and contains `needle`.
fn expect_error(name: &str, bytes: &[u8], needle: &str) {
    let path = tmp(name, bytes);
    let Err(err) = read_cloud(&path) else {
        panic!("{name} read without error");
    };
    let err = err.to_string();
    assert!(err.contains(name), "error does not name the file: {err}");
    assert!(err.contains(needle), "{name}: `{err}` lacks `{needle}`");
    assert_eq!(err.lines().count(), 1, "not one line: {err}");
}

#[test]
fn broken_pcd_files_are_reported() {
    let Some(dir) = shared_data::file("pcl") else {
        return;
    };
    let scene = std::fs::read(dir.join("milk_cartoon_all_small_clorox.pcd")).unwrap();
    let bunny = std::fs::read(dir.join("bunny.pcd")).unwrap();
    let bunny_text = String::from_utf8(bunny.clone()).unwrap();
    expect_error("empty.pcd", b"", "not a PCD or PLY");
    expect_error(
        "garbage.pcd",
        &[0xff, 0x00, 0x13, 0x37, 0x80],
        "not a PCD or PLY",
    );
    expect_error("cut_compressed.pcd", &scene[..scene.len() / 2], "truncated");
    let data_line = scene.windows(5).position(|w| w == b"DATA ").unwrap();
    expect_error("cut_header.pcd", &scene[..data_line], "no DATA line");
    expect_error(
        "cut_viewpoint.pcd",
        &scene[..data_line - 20],
        "VIEWPOINT takes seven",
    );
    expect_error("cut_ascii.pcd", &bunny[..bunny.len() - 200], "truncated");
    expect_error(
        "wrong_points.pcd",
        bunny_text.replace("POINTS 397", "POINTS 398").as_bytes(),
        "POINTS",
    );
    expect_error(
        "bad_type.pcd",
        bunny_text.replace("TYPE F F F", "TYPE F F X").as_bytes(),
        "TYPE",
    );
    expect_error(
        "bad_size.pcd",
        bunny_text.replace("SIZE 4 4 4", "SIZE 4 4 16").as_bytes(),
        "SIZE 16",
    );
    expect_error(
        "huge.pcd",
        bunny_text
            .replace("WIDTH 397", "WIDTH 900000000000")
            .replace("POINTS 397", "POINTS 900000000000")
            .as_bytes(),
        "truncated",
    );
    // Header declares four values per point, the data lines hold three.
    expect_error(
        "header_vs_data.pcd",
        bunny_text
            .replace("FIELDS x y z", "FIELDS x y z w")
            .replace("SIZE 4 4 4", "SIZE 4 4 4 4")
            .replace("TYPE F F F", "TYPE F F F F")
            .replace("COUNT 1 1 1", "COUNT 1 1 1 1")
            .as_bytes(),
        "fewer than the 4 values",
    );
    // Compressed sizes that disagree with the header.
    let data_at = scene
        .windows(23)
        .position(|w| w == b"DATA binary_compressed\n")
        .unwrap()
        + 23;
    let mut bad_sizes = scene.clone();
    bad_sizes[data_at + 4..data_at + 8].copy_from_slice(&1234u32.to_le_bytes());
    expect_error("bad_sizes.pcd", &bad_sizes, "uncompressed size 1234");
    // Corrupt LZF stream.
    let mut corrupt = scene.clone();
    for b in &mut corrupt[data_at + 8..data_at + 64] {
        *b = 0xff;
    }
    expect_error("corrupt_lzf.pcd", &corrupt, "binary_compressed");
}

#[test]
fn broken_ply_files_are_reported() {
    let header = "ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    let mut ok = header.as_bytes().to_vec();
    ok.extend([0u8; 24]);
    assert!(read_cloud(tmp("ok.ply", &ok)).is_ok());
    expect_error("cut.ply", &ok[..ok.len() - 5], "truncated");
    expect_error(
        "no_end.ply",
        b"ply\nformat ascii 1.0\nelement vertex 1\n",
        "end_header",
    );
    expect_error(
        "bad_prop.ply",
        header.replace("float z", "quaternion z").as_bytes(),
        "unknown type",
    );
    expect_error(
        "no_xyz.ply",
        header.replace("float z", "float w").as_bytes(),
        "x, y and z",
    );
    expect_error(
        "huge.ply",
        header
            .replace("vertex 2", "vertex 4000000000000")
            .as_bytes(),
        "truncated",
    );
    expect_error(
        "bad_value.ply",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 zz\n",
        "not a number",
    );
}

#[test]
fn png_of_wrong_bit_depth_is_reported() {
    let Some(dir) = shared_data::file("uw/rgbd-scenes/table/table_1") else {
        return;
    };
    let rgb_as_depth = dir.join("table_1_51.png");
    let err = rgbd::load_depth_png(&rgb_as_depth).unwrap_err().to_string();
    assert!(
        err.contains("table_1_51.png") && err.contains("16-bit"),
        "{err}"
    );
    let depth_as_rgb = dir.join("table_1_51_depth.png");
    let err = rgbd::load_rgb(&depth_as_rgb).unwrap_err().to_string();
    assert!(err.contains("8-bit colour"), "{err}");
    let garbage = tmp("garbage.png", b"\x89PNG\r\n\x1a\nthis is not a png");
    let err = rgbd::load_depth_png(&garbage).unwrap_err().to_string();
    assert!(err.contains("garbage.png"), "{err}");
}
