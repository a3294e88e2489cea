//! `posepipe demo`: the README's main command. On a fresh machine it generates the embedded
//! default data (the seeded synthetic BOP set), builds the model database from its train split,
//! then runs stages 2 and 3 on every annotated object of the test split inside its ground-truth
//! box (the paper's protocol): the stored views of the object are registered to the scene points
//! in the box (FPFH + RANSAC, best view, point-to-plane ICP) and the pose is scored with ADD-S
//! against the ground truth. Stage 1 picks the views: the EfficientNet-Lite0 logits of each box
//! (crop, resize to 224) go through a logistic regression trained here on the train split's
//! boxes, and the predicted instance's stored views are registered (a wrong class fails its
//! pose, as it would in use).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use posepipe_cloud::rgbd;
use posepipe_datasets::bop::Dataset;
use posepipe_datasets::crops::{self, Format, Selection};
use posepipe_datasets::synth::{generate, SynthParams};
use posepipe_eval::{boxes, pr};
use posepipe_modeldb::build::{from_bop, BuildParams};
use posepipe_modeldb::format;
use posepipe_registration::global::RansacParams;
use posepipe_registration::metrics::add_s;
use posepipe_registration::pipeline::{
    prepare, register_views, Coarse, PrepareParams, Prepared, RegisterParams,
};
use posepipe_registration::transform;
use posepipe_vision::classifier::ClassifierModel;
use posepipe_vision::features::FeatureSet;
use posepipe_vision::logreg::LogRegParams;
use posepipe_vision::{Backbone, PixelBox};

#[derive(clap::Args)]
pub struct Args {
    /// Working folder for the generated dataset and database.
    #[arg(long, default_value = "target/demo")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Test scenes to generate and evaluate.
    #[arg(long, default_value_t = 3)]
    pub scenes: usize,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let data = args.out.join("synth");
    let t = Instant::now();
    let params = SynthParams {
        seed: args.seed,
        train_views: 36,
        test_scenes: args.scenes,
        frames_per_scene: 2,
        noise: true,
    };
    let s = generate(&data, &params)?;
    println!(
        "data: {} objects, {} train + {} test images generated in {:.1} s ({})",
        s.objects,
        s.train_images,
        s.test_images,
        t.elapsed().as_secs_f64(),
        data.display()
    );
    let t = Instant::now();
    let db = from_bop(&data, "train", &BuildParams::default())?;
    let db_path = args.out.join("models.ppdb");
    format::save(&db_path, &db)?;
    let db = format::load(&db_path)?;
    println!(
        "database: {} objects x {} views built in {:.1} s ({})",
        db.objects.len(),
        db.objects[0].views.len(),
        t.elapsed().as_secs_f64(),
        db_path.display()
    );
    let t = Instant::now();
    let listing = crops::list(&data, Format::Bop, &Selection::default())?;
    let mut backbone = Backbone::from_name("lite0", 0)?;
    let train = FeatureSet::extract(&mut backbone, "lite0", &listing)?;
    let (model, _) = ClassifierModel::train(
        &train.rows,
        &train.labels,
        train.backbone.clone().context("backbone feature size")?,
        &data.display().to_string(),
        &LogRegParams::default(),
    )?;
    let clf_path = args.out.join("classifier.json");
    model.save(&clf_path)?;
    println!(
        "classifier: EfficientNet-Lite0 logits + logistic regression on {} train boxes, {} classes, trained in {:.1} s ({})",
        train.len(),
        model.labels.len(),
        t.elapsed().as_secs_f64(),
        clf_path.display()
    );
    let views: Vec<(u32, Vec<Prepared>)> = db
        .objects
        .iter()
        .map(|o| (o.id, o.views.iter().map(|v| v.prepared()).collect()))
        .collect();

    let ds = Dataset::open(&data)?;
    let info = ds.models_info()?;
    let (mut n, mut ok, mut found, mut classified_ok) = (0, 0, 0, 0);
    let mut cls_ms = Vec::new();
    let (mut prep_ms, mut reg_ms, mut adds_rel) = (Vec::new(), Vec::new(), Vec::new());
    let mut detections = Vec::new();
    for sid in ds.scene_ids("test")? {
        let scene = ds.scene("test", sid)?;
        for (&im, frame) in &scene.frames {
            let depth = rgbd::load_depth_png(scene.depth_path(im))?;
            let cloud = rgbd::depth_to_cloud(&depth, None, &frame.intrinsics, frame.depth_scale_m)?;
            // The paper's protocol: ground-truth boxes, objects at least half visible.
            let objects: Vec<_> = frame
                .objects
                .iter()
                .filter(|o| o.bbox_visib.is_some() && o.visib_fract >= 0.5)
                .collect();
            let rgb = rgbd::load_color(scene.rgb_path(im))?;
            let boxes: Vec<PixelBox> = objects
                .iter()
                .map(|o| {
                    let [x, y, w, h] = o.bbox_visib.expect("filtered");
                    PixelBox::new(x as i64, y as i64, w as i64, h as i64)
                })
                .collect();
            let t = Instant::now();
            let feats = backbone.features(&rgb, &boxes)?;
            if !boxes.is_empty() {
                cls_ms.push(t.elapsed().as_secs_f64() * 1e3 / boxes.len() as f64);
            }
            for (obj, f) in objects.iter().zip(feats) {
                let [x, y, w, h] = obj.bbox_visib.expect("filtered");
                let predicted: u32 = match f {
                    Ok(f) => model.labels[model.predict(&f).best().0].parse()?,
                    Err(_) => 0,
                };
                classified_ok += (predicted == obj.obj_id) as usize;
                let ids: Vec<usize> = (y.max(0)..(y + h).min(depth.height as i32))
                    .flat_map(|r| {
                        (x.max(0)..(x + w).min(depth.width as i32))
                            .map(move |c| r as usize * depth.width as usize + c as usize)
                    })
                    .filter(|&i| cloud.points[i][2].is_finite())
                    .collect();
                n += 1;
                let t = Instant::now();
                let box_points = cloud.select(&ids);
                let Ok(crop) = prepare(&box_points, &PrepareParams::default()) else {
                    continue;
                };
                prep_ms.push(t.elapsed().as_secs_f64() * 1e3);
                let Some((_, model_views)) = views.iter().find(|(id, _)| *id == predicted) else {
                    continue;
                };
                let t = Instant::now();
                let r = register_views(
                    model_views,
                    &crop,
                    &RegisterParams {
                        coarse: Coarse::Ransac(RansacParams::default()),
                        ..Default::default()
                    },
                )?;
                reg_ms.push(t.elapsed().as_secs_f64() * 1e3);
                let Some(b) = r.best_view else { continue };
                found += 1;
                // The paper's detection test: the 3-D box of the scene points in the ground-truth
                // box against the box of the chosen view moved by the estimated pose.
                let view_points: Vec<[f32; 3]> = model_views[b]
                    .fine
                    .points
                    .iter()
                    .map(|p| transform::apply(&r.views[b].target_from_source, p))
                    .collect();
                let tp = match (
                    boxes::robust_box(&box_points.points, 0.02),
                    boxes::robust_box(&view_points, 0.02),
                ) {
                    (Some(truth), Some(est)) => boxes::is_true_positive(&est, &truth),
                    _ => false,
                };
                detections.push((r.views[b].coarse.inliers as f64, tp));
                let model = ds.load_model(obj.obj_id)?;
                let err = add_s(
                    &model.vertices.points,
                    &r.views[b].target_from_source,
                    &obj.camera_from_model,
                );
                let rel = err / info[&obj.obj_id].diameter_m;
                adds_rel.push(rel);
                ok += (rel < 0.1) as usize;
            }
        }
    }
    println!("objects evaluated (ground-truth boxes, visible >= 50%): {n}");
    println!(
        "  instance classification accuracy (stage 1): {classified_ok}/{n} ({:.1}%), median {:.1} ms per box",
        100.0 * classified_ok as f64 / n.max(1) as f64,
        median(&mut cls_ms)
    );
    println!("  found (>= 3 consistent correspondences): {found}/{n}");
    println!(
        "  ADD-S < 10% of diameter: {ok}/{n} ({:.1}%)",
        100.0 * ok as f64 / n.max(1) as f64
    );
    println!(
        "  median ADD-S: {:.1}% of diameter",
        100.0 * median(&mut adds_rel)
    );
    let curve = pr::pr_curve(&detections, n, 3.0);
    println!(
        "  detections correct by 3-D box (IoU >= 0.25 or MIR >= 0.9): {}/{n}; precision-recall AUC over the inlier threshold (3 up): {:.3}",
        detections.iter().filter(|d| d.1).count(),
        pr::auc(&curve)
    );
    println!(
        "  median time per object: scene crop prepare {:.1} ms, 10-view registration + ICP {:.1} ms",
        median(&mut prep_ms),
        median(&mut reg_ms)
    );
    Ok(if n > 0 && ok * 2 >= n {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
