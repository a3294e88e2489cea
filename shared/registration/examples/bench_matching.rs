//! Exact nearest-neighbour search in FPFH space: the brute-force pass of `matching` against a
//! kiddo k-d tree over the same 33-dimensional rows, on real data (milk model vs the 30 cm crop
//! of the scene, and vs the whole scene). Prints milliseconds; single thread.

use std::num::NonZeroUsize;
use std::time::Instant;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use posepipe_cloud::{pcd, shared_data, Descriptors};
use posepipe_registration::matching::nearest_rows;
use posepipe_registration::pipeline::{prepare, PrepareParams};

fn rows33(d: &Descriptors) -> Vec<[f32; 33]> {
    d.values
        .chunks_exact(33)
        .map(|r| r.try_into().unwrap())
        .collect()
}

fn main() {
    let dir = shared_data::file("pcl").expect("shared data");
    let milk = pcd::read_pcd(dir.join("milk.pcd")).unwrap().0;
    let scene = pcd::read_pcd(dir.join("milk_cartoon_all_small_clorox.pcd"))
        .unwrap()
        .0
        .finite_only();
    let ids: Vec<usize> = (0..scene.len())
        .filter(|&i| {
            (scene.points[i][0] + 0.063).abs() < 0.15
                && (scene.points[i][1] + 0.138).abs() < 0.15
                && (scene.points[i][2] - 0.80).abs() < 0.15
        })
        .collect();
    let crop = scene.select(&ids);
    let pp = PrepareParams::default();
    let m = prepare(&milk, &pp).unwrap().features;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    for (name, target) in [("crop", &crop), ("scene", &scene)] {
        let t = prepare(target, &pp).unwrap().features;
        pool.install(|| {
            let s = Instant::now();
            let brute = nearest_rows(&m, &t);
            let brute_ms = s.elapsed().as_secs_f64() * 1e3;
            let s = Instant::now();
            let tree: ImmutableKdTree<f32, 33> = ImmutableKdTree::new_from_slice(&rows33(&t)).unwrap();
            let build_ms = s.elapsed().as_secs_f64() * 1e3;
            let s = Instant::now();
            let kd: Vec<u32> = rows33(&m)
                .iter()
                .map(|q| tree.query(q).nearest_n::<SquaredEuclidean<f32>>(NonZeroUsize::MIN).execute()[0].item)
                .collect();
            let query_ms = s.elapsed().as_secs_f64() * 1e3;
            let agree = brute.iter().zip(&kd).filter(|(a, b)| a == b).count();
            println!(
                "{name}: {} x {} rows: brute force {brute_ms:.2} ms; kiddo build {build_ms:.2} ms + queries {query_ms:.2} ms; same answer for {agree}/{}",
                m.rows(), t.rows(), brute.len()
            );
        });
    }
}
