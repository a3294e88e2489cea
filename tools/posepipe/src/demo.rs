//! `posepipe demo`: the README's main command until the full pipeline lands. It generates a
//! small synthetic tabletop scene itself (no downloaded or shared data), writes it in every
//! supported encoding, reports each file as `posepipe info` does, then runs stages 2 and 3
//! (FPFH + RANSAC and FGR, ICP) to find the object, moved by a known pose, in the scene.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use posepipe_cloud::pcd::{self, PcdEncoding};
use posepipe_cloud::ply::{self, Mesh, PlyEncoding};
use posepipe_cloud::{read_cloud, synthetic, PointCloud};
use posepipe_registration::global::{FgrParams, RansacParams};
use posepipe_registration::pipeline::{
    prepare, register_views, Coarse, PrepareParams, RegisterParams,
};
use posepipe_registration::transform::{from_axis_angle, pose_error, transform_cloud};

#[derive(clap::Args)]
pub struct Args {
    /// Output folder for the generated files.
    #[arg(long, default_value = "target/demo")]
    pub out: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    // A carton with a box-shaped handle standing on a table 0.9 m in front of the camera,
    // beside a second, different box.
    let carton = synthetic::concat(&[
        synthetic::box_surface([0.0, 0.0, 0.9], [0.07, 0.2, 0.07], 0.002),
        synthetic::box_surface([0.05, -0.05, 0.9], [0.03, 0.05, 0.04], 0.002),
    ]);
    let other = synthetic::box_surface([0.15, 0.05, 0.95], [0.1, 0.1, 0.06], 0.002);
    let table = synthetic::floor_patch(0.0, 0.1, 0.9, 0.4, 0.004);
    let scene = synthetic::concat(&[carton.clone(), other, table]);
    let mut written = Vec::new();
    for enc in [
        PcdEncoding::Ascii,
        PcdEncoding::Binary,
        PcdEncoding::BinaryCompressed,
    ] {
        let p = args.out.join(format!("scene_{enc}.pcd"));
        pcd::write_pcd(&p, &scene, enc)?;
        written.push(p);
    }
    for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian] {
        let p = args.out.join(format!("carton_{enc}.ply"));
        ply::write_ply(
            &p,
            &Mesh {
                vertices: carton.clone(),
                faces: Vec::new(),
            },
            enc,
        )?;
        written.push(p);
    }
    for p in &written {
        let f = read_cloud(p)?;
        let expected = if p.extension().is_some_and(|e| e == "ply") {
            &carton
        } else {
            &scene
        };
        anyhow::ensure!(
            f.cloud.points == expected.points,
            "{} did not read back as written",
            p.display()
        );
        crate::info::print_text(&crate::info::summarize(p, &f));
    }
    println!(
        "demo: {} files written to {} and read back exactly",
        written.len(),
        args.out.display()
    );
    find_carton(&carton, &scene)
}

/// Stages 2 and 3 on the generated data: the carton model, moved 40 degrees and 25 cm away,
/// registered back into the scene; prints the pose error against the known truth.
fn find_carton(carton: &PointCloud, scene: &PointCloud) -> anyhow::Result<ExitCode> {
    let model_from_scene = from_axis_angle([0.3, 1.0, -0.2], 40f64.to_radians(), [0.25, -0.1, 0.1]);
    let model = transform_cloud(carton, &model_from_scene);
    let truth = model_from_scene.try_inverse().expect("rigid");
    let params = PrepareParams::default();
    let scene_p = prepare(scene, &params)?;
    let view = prepare(&model, &params)?;
    let mut ok = true;
    for (name, coarse) in [
        ("ransac", Coarse::Ransac(RansacParams::default())),
        ("fgr", Coarse::Fgr(FgrParams::default())),
    ] {
        let t = std::time::Instant::now();
        let r = register_views(
            std::slice::from_ref(&view),
            &scene_p,
            &RegisterParams {
                coarse,
                ..Default::default()
            },
        )?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let v = &r.views[0];
        let (deg, m) = pose_error(&truth, &v.target_from_source);
        println!(
            "register {name}: found {} with {} of {} correspondences, error {deg:.3} deg {:.2} mm after ICP, {ms:.1} ms",
            v.coarse.found, v.coarse.inliers, v.coarse.correspondences, m * 1e3
        );
        ok &= r.best_view.is_some() && deg < 2.0 && m < 0.01;
    }
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
