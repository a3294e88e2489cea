//! `posepipe enroll` and `posepipe forget`: a user's own object into (and out of) a model
//! database and its classifier, from an RGB-D recording alone ([`posepipe_enroll`]).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context};
use posepipe_cloud::rgbd::Intrinsics;
use posepipe_datasets::bop::Dataset;
use posepipe_datasets::crops::{LabelledBox, LabelledImage, Listing};
use posepipe_datasets::recording;
use posepipe_enroll::{enroll, EnrollParams, Enrolled, Frame};
use posepipe_modeldb::{format, ModelDb, Object};
use posepipe_vision::classifier::{features_prefix, ClassifierModel};
use posepipe_vision::features::FeatureSet;
use posepipe_vision::logreg::LogRegParams;
use posepipe_vision::Backbone;

use crate::args::{camera_arg, detect, Format};

#[derive(clap::Args)]
pub struct Args {
    /// The recording: a TUM RGB-D folder, a folder of rgb/ and depth/ PNGs, or a BOP dataset
    /// (with --object: that scene of --split).
    #[arg(long)]
    pub dataset: PathBuf,
    /// What the recording is (default: found from its files).
    #[arg(long, value_enum)]
    pub format: Option<Format>,
    /// BOP split.
    #[arg(long, default_value = "train")]
    pub split: String,
    /// BOP: the object's id, and the scene of --split its images are in (a BOP train split
    /// has one scene per object). Also the id it is enrolled under.
    #[arg(long)]
    pub object: Option<u32>,
    /// A TUM or rgb/depth recording's camera: `fx,fy,cx,cy,depth_scale_m` (pixels, metres per
    /// depth unit). A BOP dataset carries its own.
    #[arg(long, value_delimiter = ',')]
    pub camera: Option<Vec<f32>>,
    /// The object's name (unique in the database).
    #[arg(long)]
    pub name: String,
    /// Its id (default: --object for BOP, else one past the database's largest).
    #[arg(long)]
    pub id: Option<u32>,
    /// The database to add it to (created if absent).
    #[arg(long)]
    pub db: PathBuf,
    /// The classifier to add it to (created if absent, with --backbone); its features are
    /// kept beside it (`NAME.features.json/.f32`).
    #[arg(long)]
    pub classifier: Option<PathBuf>,
    /// Backbone of a new classifier: `lite0`, `lite0-int8`, `mobilenetv2` or a config TOML.
    #[arg(long, default_value = posepipe_vision::home::DEFAULT_BACKBONE)]
    pub backbone: String,
    /// Stored views.
    #[arg(long, default_value_t = EnrollParams::default().views)]
    pub views: usize,
    /// Frames registered, evenly spread through the recording (the pairs grow with its square).
    #[arg(long, default_value_t = EnrollParams::default().max_frames)]
    pub max_frames: usize,
    /// The object's box in the first frame, x,y,w,h (default: the proposal nearest the centre).
    #[arg(long, value_delimiter = ',')]
    pub r#box: Option<Vec<i32>>,
    /// BOP only, for evaluation: express the model in the dataset's model frame through the
    /// first frame's annotated pose (no other annotation is read).
    #[arg(long)]
    pub gt_align: bool,
    /// Where the report goes (default: `<db>.enroll-<name>/` beside the database).
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Metres of the object's surroundings (the table under and around it) registered with
    /// it: they tell apart sides that look alike. 0 for a turntable, whose surroundings do not
    /// turn with the object.
    #[arg(long, default_value_t = EnrollParams::default().context_m)]
    pub context_m: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// ONNX Runtime threads (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

/// The recording's frames and, with `--gt-align`, the first frame's annotated pose.
fn frames(args: &Args) -> anyhow::Result<(Vec<Frame>, Option<nalgebra::Matrix4<f64>>)> {
    let format = match args.format {
        Some(f) => f,
        None => detect(&args.dataset)?,
    };
    if args.gt_align && format != Format::Bop {
        bail!("--gt-align needs annotated poses: only a BOP dataset has them");
    }
    if format != Format::Bop && args.object.is_some() {
        bail!("--object picks a BOP scene; a {format:?} recording is one object's already");
    }
    let camera = camera_arg(format, args.camera.as_deref())?;
    let pairs = |pairs: Vec<(PathBuf, PathBuf)>| -> Vec<Frame> {
        let c = camera.expect("checked by camera_arg");
        pairs
            .into_iter()
            .map(|(rgb, depth)| Frame {
                label: rgb
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                rgb,
                depth,
                intrinsics: Intrinsics {
                    fx: c.fx,
                    fy: c.fy,
                    cx: c.cx,
                    cy: c.cy,
                },
                depth_scale_m: c.depth_scale_m,
            })
            .collect()
    };
    Ok(match format {
        Format::Tum => (pairs(recording::tum_pairs(&args.dataset)?), None),
        Format::RgbdFolder => (pairs(recording::folder_pairs(&args.dataset)?), None),
        Format::Bop => {
            let Some(object) = args.object else {
                bail!("--object ID: which object (and train scene) of the BOP dataset to enroll");
            };
            bop_frames(&args.dataset, &args.split, object, args.gt_align)?
        }
    })
}

/// A BOP scene's frames (the object's train scene), and with `gt_align` the annotated pose
/// of the object in the first frame, the one annotation enrolling reads.
pub(crate) fn bop_frames(
    root: &Path,
    split: &str,
    object: u32,
    gt_align: bool,
) -> anyhow::Result<(Vec<Frame>, Option<nalgebra::Matrix4<f64>>)> {
    let ds = Dataset::open(root)?;
    let scene = ds.scene(split, object)?;
    let frames: Vec<Frame> = scene
        .frames
        .iter()
        .map(|(&im, f)| Frame {
            label: format!("scene {} image {im}", scene.id),
            rgb: scene.rgb_path(im),
            depth: scene.depth_path(im),
            intrinsics: f.intrinsics,
            depth_scale_m: f.depth_scale_m,
        })
        .collect();
    let align = if gt_align {
        let (&im, first) = scene
            .frames
            .iter()
            .next()
            .context("the scene has no images")?;
        let gt = first
            .objects
            .iter()
            .find(|o| o.obj_id == object)
            .with_context(|| {
                format!("--gt-align: scene {object} image {im} has no pose of object {object}")
            })?;
        Some(gt.camera_from_model)
    } else {
        None
    };
    Ok((frames, align))
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let t = Instant::now();
    if args.name.trim().is_empty() {
        bail!("--name must not be empty");
    }
    if !(args.context_m.is_finite() && (0.0..=0.5).contains(&args.context_m)) {
        bail!("--context-m {}: give 0 to 0.5 metres", args.context_m);
    }
    let first_box = match args.r#box.as_deref() {
        None => None,
        Some([x, y, w, h]) if *w > 0 && *h > 0 => Some([*x, *y, *w, *h]),
        Some(b) => bail!("--box takes x,y,w,h with a positive width and height; got {b:?}"),
    };
    let (frames, align) = frames(&args)?;
    // The database first: a name or id already there is refused before any work.
    let mut db = if args.db.exists() {
        format::load(&args.db)?
    } else {
        ModelDb {
            prepare: Default::default(),
            objects: Vec::new(),
        }
    };
    let id = args
        .id
        .or(args.object)
        .unwrap_or_else(|| db.objects.iter().map(|o| o.id).max().unwrap_or(0) + 1);
    if let Some(o) = db
        .objects
        .iter()
        .find(|o| o.id == id || o.name == args.name)
    {
        bail!(
            "{}: already has object {} `{}`; `posepipe forget --db {} --name {}` first, or choose another --name/--id",
            args.db.display(),
            o.id,
            o.name,
            args.db.display(),
            o.name
        );
    }
    let params = EnrollParams {
        views: args.views,
        max_frames: args.max_frames,
        first_box,
        camera0_from_model: align,
        prepare: db.prepare.clone(),
        seed: args.seed,
        context_m: args.context_m,
        ..Default::default()
    };
    let enrolled = enroll(&frames, &params)?;
    let report_dir = args.report.clone().unwrap_or_else(|| {
        let mut s = args.db.as_os_str().to_owned();
        s.push(format!(".enroll-{}", args.name));
        PathBuf::from(s)
    });
    write_report(&report_dir, &args.name, &enrolled, &params)?;
    let r = &enrolled.report;
    let registered = r.frames.iter().filter(|f| f.node.is_some()).count();
    println!(
        "enroll: `{}` (id {id}): {registered} of {} frames registered ({} pairs tried, {} edges), {} views; \
         sectors around it {}/12, largest gap {:.0} deg, elevation {:.0} to {:.0} deg; loop residuals up to {:.2} deg {:.1} mm",
        args.name,
        r.frames.len(),
        r.pairs_tried,
        r.edges.len(),
        enrolled.views.len(),
        r.coverage.sectors,
        r.coverage.largest_gap_deg,
        r.coverage.elevation_min_deg,
        r.coverage.elevation_max_deg,
        r.max_loop_residual_deg,
        r.max_loop_residual_m * 1e3
    );
    for w in &r.warnings {
        println!("warning: {w}");
    }
    if let Some(path) = &args.classifier {
        let crops = crops_listing(&enrolled, id, &args.name);
        add_to_classifier(path, &crops, &args.backbone, args.threads)?;
    }
    db.objects.push(Object {
        id,
        name: args.name.clone(),
        views: enrolled.views,
    });
    db.objects.sort_by_key(|o| o.id);
    format::save(&args.db, &db)?;
    println!(
        "wrote {} ({} objects), report {} ({:.1} s)",
        args.db.display(),
        db.objects.len(),
        report_dir.display(),
        t.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

fn write_report(dir: &Path, name: &str, e: &Enrolled, params: &EnrollParams) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}", dir.display()))?;
    let json = dir.join("report.json");
    std::fs::write(
        &json,
        serde_json::to_vec_pretty(&serde_json::json!({ "name": name, "report": e.report }))?,
    )
    .with_context(|| format!("{}", json.display()))?;
    // Front: towards the first view's camera.
    let front = e
        .views
        .first()
        .map(|v| {
            let m = posepipe_registration::transform::rigid_inverse(&v.camera_from_model);
            [m[(0, 3)], m[(1, 3)], m[(2, 3)]]
        })
        .unwrap_or([0.0, 0.0, 1.0]);
    let png = dir.join("model.png");
    posepipe_enroll::render::save_three_sides(
        &png,
        &e.fused,
        params.prepare.voxel_m / 2.0,
        e.up_model,
        front,
    )
    .with_context(|| format!("{}", png.display()))?;
    Ok(())
}

/// Every registered frame's box, labelled with the object's id.
fn crops_listing(e: &Enrolled, id: u32, name: &str) -> Listing {
    Listing {
        images: e
            .crops
            .iter()
            .map(|c| LabelledImage {
                rgb: c.rgb.clone(),
                group: format!("enroll:{name}"),
                frame: c.frame as u32,
                boxes: vec![LabelledBox {
                    xywh: Some(c.bbox),
                    label: id.to_string(),
                }],
            })
            .collect(),
        missing: Vec::new(),
    }
}

/// The classifier's kept features (none for a new one), their backbone's name for it.
fn kept_features(path: &Path, backbone: &str) -> anyhow::Result<(FeatureSet, String, f64)> {
    if !path.exists() {
        return Ok((FeatureSet::default(), backbone.to_owned(), 1.0));
    }
    let model = ClassifierModel::load(path)?;
    let prefix = features_prefix(path);
    let kept = FeatureSet::load(&prefix).with_context(|| {
        format!(
            "{}: its training features are not beside it ({}.json/.f32); retrain it with `posepipe train-classifier`, which keeps them",
            path.display(),
            prefix.display()
        )
    })?;
    Ok((kept, model.backbone.config.clone(), model.training.c))
}

/// Retrains `set` into the classifier at `path` and keeps its features beside it.
fn retrain(path: &Path, set: &FeatureSet, c: f64, what: &str) -> anyhow::Result<()> {
    let backbone = set
        .backbone
        .clone()
        .context("the features do not name their backbone")?;
    let (model, _) = ClassifierModel::train(
        &set.rows,
        &set.labels,
        backbone,
        what,
        &LogRegParams {
            c,
            ..Default::default()
        },
    )?;
    model.save(path)?;
    set.save(&features_prefix(path))?;
    println!(
        "classifier {}: {} classes on {} boxes, train accuracy {:.1}%",
        path.display(),
        model.labels.len(),
        set.len(),
        100.0 * model.training.train_accuracy
    );
    Ok(())
}

/// Adds the new object's crops to the classifier (the others' features kept, not recomputed).
fn add_to_classifier(
    path: &Path,
    crops: &Listing,
    backbone: &str,
    threads: usize,
) -> anyhow::Result<()> {
    let (mut set, config, c) = kept_features(path, backbone)?;
    let mut net = Backbone::from_name(&config, threads)?;
    let new = FeatureSet::extract(&mut net, &config, crops)?;
    for (p, i, why) in &new.failures {
        println!("  skipped box {i} of {}: {why}", p.display());
    }
    if new.is_empty() {
        bail!("no crop of the object could be featurized");
    }
    set.extend(&new)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    retrain(path, &set, c, "enrolled")
}

#[derive(clap::Args)]
pub struct ForgetArgs {
    /// The database to remove it from.
    #[arg(long)]
    pub db: PathBuf,
    /// The object's name.
    #[arg(long)]
    pub name: String,
    /// Its classifier, retrained without it (from the features kept beside it).
    #[arg(long)]
    pub classifier: Option<PathBuf>,
}

pub fn forget(args: ForgetArgs) -> anyhow::Result<ExitCode> {
    let mut db = format::load(&args.db)?;
    let Some(at) = db.objects.iter().position(|o| o.name == args.name) else {
        let names: Vec<&str> = db.objects.iter().map(|o| o.name.as_str()).collect();
        bail!(
            "{}: no object named `{}` (it has: {})",
            args.db.display(),
            args.name,
            names.join(", ")
        );
    };
    let id = db.objects[at].id;
    if let Some(path) = &args.classifier {
        let model = ClassifierModel::load(path)?;
        let (set, _, c) = kept_features(path, &model.backbone.config)?;
        let rest = set.without_label(&id.to_string());
        if rest.labels.is_empty() {
            bail!(
                "{}: `{}` is its only class; delete the classifier instead",
                path.display(),
                args.name
            );
        }
        retrain(path, &rest, c, "after forget")?;
    }
    db.objects.remove(at);
    format::save(&args.db, &db)?;
    println!(
        "forgot `{}` (id {id}): {} has {} objects",
        args.name,
        args.db.display(),
        db.objects.len()
    );
    Ok(ExitCode::SUCCESS)
}
