//! Reading the 640x480 `binary_compressed` Kinect scene. `scripts/bench_pcd_read.sh` runs this
//! beside Open3D's `read_point_cloud` on the same file and prints the ratio.

use criterion::{criterion_group, criterion_main, Criterion};
use posepipe_cloud::{pcd, shared_data};

fn read_scene(c: &mut Criterion) {
    let Some(path) = shared_data::file("pcl/milk_cartoon_all_small_clorox.pcd") else {
        return;
    };
    let bytes = std::fs::read(&path).expect("scene file readable");
    c.bench_function("pcd_read_scene_binary_compressed", |b| {
        b.iter(|| pcd::read_pcd(&path).expect("scene parses"))
    });
    c.bench_function("pcd_parse_scene_in_memory", |b| {
        b.iter(|| pcd::parse_pcd(&bytes).expect("scene parses"))
    });
}

criterion_group!(benches, read_scene);
criterion_main!(benches);
