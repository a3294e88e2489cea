//! Registers a stored view of an object to a scene with the library's one-call helper: both
//! clouds prepared alike (1 cm keypoints, 5 cm FPFH), FGR for the coarse pose, point-to-plane
//! ICP to refine it. See README.md beside this file.
//!
//!     cargo run --release -p posepipe-registration --example register_two_clouds -- VIEW SCENE

use posepipe_cloud::read_cloud;
use posepipe_registration::pipeline::{prepare, register_views, PrepareParams, RegisterParams};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [view, scene] = args.as_slice() else {
        return Err("usage: register_two_clouds VIEW.pcd|ply SCENE.pcd|ply".into());
    };
    let params = PrepareParams::default();
    let view = prepare(&read_cloud(view)?.cloud, &params)?;
    let scene = prepare(&read_cloud(scene)?.cloud, &params)?;
    let result = register_views(
        std::slice::from_ref(&view),
        &scene,
        &RegisterParams::default(),
    )?;
    let Some(best) = result.best_view else {
        println!("not found: {}", result.views[0].coarse.reason);
        std::process::exit(2);
    };
    let v = &result.views[best];
    let icp = v
        .refined
        .expect("the default parameters refine the found view");
    println!(
        "found: fitness {:.3}, inlier RMSE {:.2} mm",
        icp.fitness,
        icp.inlier_rmse * 1e3
    );
    println!("target_from_source (row-major):");
    for r in 0..4 {
        let row: Vec<String> = (0..4)
            .map(|c| format!("{:.4}", v.target_from_source[(r, c)]))
            .collect();
        println!("{}", row.join(" "));
    }
    Ok(())
}
