//! `posepipe demo`: the README's main command until the full pipeline lands. It generates a
//! small synthetic tabletop scene itself (no downloaded or shared data), writes it in every
//! supported encoding and reports each file as `posepipe info` does.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use posepipe_cloud::pcd::{self, PcdEncoding};
use posepipe_cloud::ply::{self, Mesh, PlyEncoding};
use posepipe_cloud::{read_cloud, synthetic};

#[derive(clap::Args)]
pub struct Args {
    /// Output folder for the generated files.
    #[arg(long, default_value = "target/demo")]
    pub out: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    // A 7 x 20 x 7 cm carton standing on a table 0.9 m in front of the camera.
    let carton = synthetic::box_surface([0.0, 0.0, 0.9], [0.07, 0.2, 0.07], 0.002);
    let table = synthetic::floor_patch(0.0, 0.1, 0.9, 0.4, 0.004);
    let scene = synthetic::concat(&[carton.clone(), table]);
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
    Ok(ExitCode::SUCCESS)
}
