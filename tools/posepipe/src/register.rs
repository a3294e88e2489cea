//! `posepipe register`: the paper's stages 2 and 3 offline, on PCD/PLY files, as one JSON object.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context};
use posepipe_cloud::read_cloud;
use posepipe_registration::global::{FgrParams, RansacParams};
use posepipe_registration::icp::IcpParams;
use posepipe_registration::pipeline::{
    prepare, register_views, Coarse, CoarseMethod, PrepareParams, Prepared, RegisterParams,
};
use posepipe_registration::transform::{from_row_major, to_row_major, Transform};
use posepipe_registration::turns::TurnParams;
use serde_json::json;

use crate::args::{IcpArg, MethodArg};

#[derive(clap::Args)]
pub struct Args {
    /// Source cloud(s): stored views of the object. Several: each is registered, the best kept.
    #[arg(long = "source", required = true)]
    pub sources: Vec<PathBuf>,
    /// Target cloud (the scene or the scene crop).
    #[arg(long)]
    pub target: PathBuf,
    /// Coarse method: ransac, fgr, or none (ICP from --init).
    #[arg(long, default_value = "fgr")]
    pub method: MethodArg,
    /// Initial target_from_source, 16 numbers row-major (for --method none).
    #[arg(long, num_args = 16, allow_negative_numbers = true)]
    pub init: Option<Vec<f64>>,
    /// Refinement: point-to-plane, point-to-point, colored (needs colours in both clouds) or
    /// none.
    #[arg(long, default_value = "point-to-plane")]
    pub icp: IcpArg,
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
    /// After ICP, turns about the model's principal axes (the sources' centre and axes) every
    /// this many degrees are checked; one wins where it lands more of the view on the target
    /// with its colour (0: off).
    #[arg(long, default_value_t = TurnParams::default().step_deg)]
    pub turn_step_deg: f64,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print the whole result as one JSON object (default: a short summary).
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
    let coarse = match args.method.0 {
        Some(CoarseMethod::Ransac) => {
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
        Some(CoarseMethod::Fgr) => Coarse::Fgr(FgrParams {
            max_correspondence_m: args.max_corr,
            seed: args.seed,
            ..Default::default()
        }),
        None => Coarse::None { init },
    };
    let step = posepipe_config::ranges::range_of("refine.turns.step_deg")
        .expect("the turn step has a range");
    if !step.contains(args.turn_step_deg) {
        bail!("--turn-step-deg must be {step}, got {}", args.turn_step_deg);
    }
    let turns = TurnParams {
        step_deg: args.turn_step_deg,
        ..Default::default()
    };
    let icp = args.icp.0.map(|method| IcpParams {
        method,
        max_correspondence_m: args.max_corr,
        ..Default::default()
    });
    let result = register_views(
        &views,
        &scene,
        &RegisterParams {
            coarse,
            icp,
            mutual: true,
            color_weighted: true,
            turns,
        },
    )?;
    let view_json: Vec<_> = result
        .views
        .iter()
        .zip(&views)
        .zip(&args.sources)
        .map(|((v, p), path)| {
            let (fitness, rmse) = v.refined.map_or((None, v.coarse.inlier_rmse), |r| {
                (Some(r.fitness), r.inlier_rmse)
            });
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
                    "downsample": p.timings.downsample_ms, "normals": p.timings.normals_ms,
                    "fpfh": p.timings.fpfh_ms, "matching": v.timings.matching_ms,
                    "coarse": v.timings.coarse_ms, "icp": v.timings.icp_ms,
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
    let prep = |f: fn(&Prepared) -> f64| f(&scene) + views.iter().map(f).sum::<f64>();
    let stage = |f: fn(&posepipe_registration::pipeline::ViewTimings) -> f64| {
        result.views.iter().map(|v| f(&v.timings)).sum::<f64>()
    };
    obj.insert(
        "timings_ms".into(),
        json!({
            "downsample": prep(|p| p.timings.downsample_ms),
            "normals": prep(|p| p.timings.normals_ms),
            "fpfh": prep(|p| p.timings.fpfh_ms),
            "matching": stage(|t| t.matching_ms),
            "coarse": stage(|t| t.coarse_ms),
            "icp": stage(|t| t.icp_ms),
            "total": total.elapsed().as_secs_f64() * 1e3,
        }),
    );
    if args.sources.len() > 1 {
        obj.insert("views".into(), json!(view_json));
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        print!("{}", summary(&out, &args.sources));
    }
    Ok(if best.is_some() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

/// A few lines for a person: the chosen view, its scores and the transformation.
fn summary(out: &serde_json::Value, sources: &[PathBuf]) -> String {
    let Some(best) = out["best_view"].as_u64() else {
        return format!("no view found: {}\n", out["reason"].as_str().unwrap_or(""));
    };
    let f = |k: &str| out[k].as_f64().unwrap_or(f64::NAN);
    let mut s = format!(
        "best view {best} ({}): fitness {:.3}, inlier RMSE {:.2} mm, {} of {} correspondences inliers, {:.0} ms in all\ntarget_from_source:\n",
        sources[best as usize].display(),
        f("fitness"),
        f("inlier_rmse") * 1e3,
        out["inliers"],
        out["correspondences"],
        out["timings_ms"]["total"].as_f64().unwrap_or(f64::NAN)
    );
    for row in out["transformation"].as_array().into_iter().flatten() {
        let cells: Vec<String> = row
            .as_array()
            .into_iter()
            .flatten()
            .map(|v| format!("{:>10.6}", v.as_f64().unwrap_or(f64::NAN)))
            .collect();
        s += &format!("  {}\n", cells.join(" "));
    }
    s
}

fn rows(t: &Transform) -> Vec<Vec<f64>> {
    to_row_major(t).chunks(4).map(<[f64]>::to_vec).collect()
}
