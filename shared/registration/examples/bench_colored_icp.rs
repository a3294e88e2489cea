//! Coloured ICP's time on the real coloured pair of the parity test (2 cm, 30 iterations from
//! the same start as Open3D's reference), median over repeats; `scripts/bench_colored.sh` runs
//! Open3D's on the same pair and prints the ratio.
//!
//!     cargo run --release -p posepipe-registration --example bench_colored_icp -- [REPEATS]

use std::time::Instant;

use posepipe_registration::colored::color_gradients;
use posepipe_registration::icp::{icp_with_colors, Colors, IcpMethod, IcpParams};
use posepipe_registration::transform::from_axis_angle;
use posepipe_registration::NeighborIndex;

#[path = "../tests/registration/common/colored_pair.rs"]
mod colored_pair;

fn main() {
    let repeats: usize = std::env::args()
        .nth(1)
        .map_or(10, |s| s.parse().expect("REPEATS is a number"));
    let (source, target) = colored_pair::pair().expect("the shared data folder (../shared/data)");
    // The reference script's start: 3 degrees about (0.3, 1, 0.2), then (6, -4, 3) mm.
    let start = from_axis_angle([0.3, 1.0, 0.2], 3f64.to_radians(), [0.006, -0.004, 0.003]);
    let params = IcpParams {
        method: IcpMethod::Colored,
        max_correspondence_m: 0.02,
        max_iterations: 30,
        ..Default::default()
    };
    let run = || {
        // Everything Open3D's call does: the target's tree and gradients, then ICP.
        let index = NeighborIndex::new(&target.points);
        let gradients = color_gradients(
            &target.points,
            target.normals.as_deref().unwrap(),
            target.colors.as_deref().unwrap(),
            &index,
            0.04,
            30,
        );
        let colors = Colors {
            source: source.colors.as_deref().unwrap(),
            target: target.colors.as_deref().unwrap(),
            target_gradients: &gradients,
        };
        icp_with_colors(
            &source.points,
            &target.points,
            target.normals.as_deref(),
            &index,
            Some(colors),
            &start,
            &params,
        )
        .unwrap()
    };
    let r = run();
    let mut ms: Vec<f64> = (0..repeats)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(run());
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    ms.sort_by(f64::total_cmp);
    println!(
        "{{\"colored_ms\": {:.3}, \"fitness\": {:.4}, \"iterations\": {}}}",
        ms[ms.len() / 2],
        r.fitness,
        r.iterations
    );
}
