//! `posepipe register`: the paper's stages 2 and 3 offline, on PCD/PLY files, as one JSON object.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context};
use clap::ValueEnum;
use posepipe_cloud::read_cloud;
use posepipe_registration::global::{FgrParams, RansacParams};
use posepipe_registration::icp::{IcpMethod, IcpParams};
use posepipe_registration::pipeline::{
    prepare, register_views, Coarse, PrepareParams, Prepared, RegisterParams,
};
use posepipe_registration::transform::{from_row_major, to_row_major, Transform};
use serde_json::json;

#[derive(Clone, Copy, ValueEnum)]
pub enum Method {
    Ransac,
    Fgr,
    None,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum Icp {
    PointToPlane,
    PointToPoint,
    None,
}

#[derive(clap::Args)]
pub struct Args {
    /// Source cloud(s): stored views of the object. Several: each is registered, the best kept.
    #[arg(long = "source", required = true)]
    pub sources: Vec<PathBuf>,
    /// Target cloud (the scene or the scene crop).
    #[arg(long)]
    pub target: PathBuf,
    #[arg(long, value_enum, default_value = "fgr")]
    pub method: Method,
    /// Initial target_from_source, 16 numbers row-major (for --method none).
    #[arg(long, num_args = 16, allow_negative_numbers = true)]
    pub init: Option<Vec<f64>>,
    #[arg(long, value_enum, default_value = "point-to-plane")]
    pub icp: Icp,
    /// Keypoint spacing in metres (the fine cloud uses half).
    #[arg(long, default_value_t = 0.01)]
    pub voxel: f64,
    /// Normal radius in metres.
    #[arg(long, default_value_t = 0.02)]
    pub normal_radius: f32,
    /// FPFH radius in metres.
    #[arg(long, default_value_t = 0.05)]
    pub fpfh_radius: f32,
    /// Inlier distance for the coarse method and ICP, metres.
    #[arg(long, default_value_t = 0.01)]
    pub max_corr: f64,
    /// RANSAC hypothesis budget: `practical` (100k, 0.999 confidence) or `paper` (4M, 500
    /// validations).
    #[arg(long, default_value = "practical")]
    pub ransac_budget: String,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print the result as JSON (the only output format; kept for scripts that pass it).
    #[arg(long)]
    pub json: bool,
}

fn load(path: &PathBuf, params: &PrepareParams) -> anyhow::Result<(Prepared, f64)> {
    let t = Instant::now();
    let f = read_cloud(path)?;
    let read_ms = t.elapsed().as_secs_f64() * 1e3;
    let p = prepare(&f.cloud, params).with_context(|| format!("{}", path.display()))?;
    Ok((p, read_ms))
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let threads = args.threads.unwrap_or(0);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    pool.install(|| run_in_pool(args))
}

fn run_in_pool(args: Args) -> anyhow::Result<ExitCode> {
    let total = Instant::now();
    let init = match &args.init {
        Some(v) => {
            from_row_major(&<[f64; 16]>::try_from(v.as_slice()).expect("clap takes 16 numbers"))
        }
        None => Transform::identity(),
    };
    let prep = PrepareParams {
        voxel_m: args.voxel,
        normal_radius_m: args.normal_radius,
        fpfh_radius_m: args.fpfh_radius,
        ..Default::default()
    };
    let (scene, _) = load(&args.target, &prep)?;
    let mut views = Vec::new();
    for s in &args.sources {
        views.push(load(s, &prep)?.0);
    }
    let coarse = match args.method {
        Method::Ransac => {
            let base = match args.ransac_budget.as_str() {
                "practical" => RansacParams::default(),
                "paper" => RansacParams::paper(),
                other => bail!("--ransac-budget must be `practical` or `paper`, not `{other}`"),
            };
            Coarse::Ransac(RansacParams {
                max_correspondence_m: args.max_corr,
                seed: args.seed,
                ..base
            })
        }
        Method::Fgr => Coarse::Fgr(FgrParams {
            max_correspondence_m: args.max_corr,
            seed: args.seed,
            ..Default::default()
        }),
        Method::None => Coarse::None { init },
    };
    let icp = match args.icp {
        Icp::None => None,
        m => Some(IcpParams {
            method: if matches!(m, Icp::PointToPoint) {
                IcpMethod::PointToPoint
            } else {
                IcpMethod::PointToPlane
            },
            max_correspondence_m: args.max_corr,
            ..Default::default()
        }),
    };
    let result = register_views(
        &views,
        &scene,
        &RegisterParams {
            coarse,
            icp,
            mutual: true,
        },
    )?;
    let view_json: Vec<_> = result
        .views
        .iter()
        .zip(&views)
        .zip(&args.sources)
        .map(|((v, p), path)| {
            let (fitness, rmse) = v.refined.map_or((None, v.coarse.inlier_rmse), |r| (Some(r.fitness), r.inlier_rmse));
            json!({
                "source": path.display().to_string(),
                "found": v.coarse.found,
                "reason": v.coarse.reason,
                "transformation": rows(&v.target_from_source),
                "fitness": fitness,
                "inlier_rmse": rmse,
                "correspondences": v.coarse.correspondences,
                "inliers": v.coarse.inliers,
                "coarse_iterations": v.coarse.iterations,
                "icp_iterations": v.refined.map(|r| r.iterations),
                "timings_ms": {
                    "downsample": p.timings_ms[0], "normals": p.timings_ms[1], "fpfh": p.timings_ms[2],
                    "matching": v.timings_ms[0], "coarse": v.timings_ms[1], "icp": v.timings_ms[2],
                },
            })
        })
        .collect();
    let best = result.best_view;
    let mut out = match best {
        Some(b) => view_json[b].clone(),
        None => {
            json!({ "found": false, "reason": result.views.first().map(|v| v.coarse.reason.clone()).unwrap_or_default() })
        }
    };
    let obj = out.as_object_mut().expect("object");
    obj.insert("best_view".into(), json!(best));
    // Stage times summed over the scene and every view (views run in parallel: `total` is wall).
    let mut prep_ms = scene.timings_ms;
    for v in &views {
        for (acc, t) in prep_ms.iter_mut().zip(v.timings_ms) {
            *acc += t;
        }
    }
    let stage = |i: usize| result.views.iter().map(|v| v.timings_ms[i]).sum::<f64>();
    obj.insert(
        "timings_ms".into(),
        json!({
            "downsample": prep_ms[0], "normals": prep_ms[1], "fpfh": prep_ms[2],
            "matching": stage(0), "coarse": stage(1), "icp": stage(2),
            "total": total.elapsed().as_secs_f64() * 1e3,
        }),
    );
    if args.sources.len() > 1 {
        obj.insert("views".into(), json!(view_json));
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(if best.is_some() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

fn rows(t: &Transform) -> Vec<Vec<f64>> {
    to_row_major(t).chunks(4).map(<[f64]>::to_vec).collect()
}
