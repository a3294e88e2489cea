//! Stage 1 from the command line: `features`, `train-classifier` and `classify`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context};
use posepipe_datasets::crops::{self, Format, Selection};
use posepipe_datasets::splits::{self, SplitProtocol};
use posepipe_vision::classifier::ClassifierModel;
use posepipe_vision::features::FeatureSet;
use posepipe_vision::logreg::{LogRegParams, Stop};
use posepipe_vision::{Backbone, Classifier, PixelBox};

/// Which labelled boxes to read.
#[derive(clap::Args, Clone)]
pub struct DatasetArgs {
    /// Dataset folder: BOP, UW RGB-D Object (`<category>/<category>_<n>/*_crop.png`) or UW
    /// RGB-D Scenes (`<video>.mat` beside `<video>/`).
    #[arg(long)]
    pub dataset: Option<PathBuf>,
    /// Layout of --dataset; guessed from its files when left out.
    #[arg(long, value_parser = |s: &str| s.parse::<Format>())]
    pub format: Option<Format>,
    /// BOP split.
    #[arg(long, default_value = "train")]
    pub split: String,
    /// Inclusive frame range A-B (BOP image ids, UW Scenes frames, UW Object view numbers).
    #[arg(long, value_parser = crops::parse_frames)]
    pub frames: Option<(u32, u32)>,
    /// Backbone: `lite0`, `lite0-int8`, `mobilenetv2` (installed by deploy/setup.sh) or a config TOML.
    #[arg(long, default_value = posepipe_vision::home::DEFAULT_BACKBONE)]
    pub backbone: String,
    /// ONNX Runtime threads (0: all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// UW RGB-D Object's instance-recognition split (as the paper measured stage 1): lso
    /// (train on the 30- and 60-degree videos, test on the 45-degree one) or acf (each video in
    /// 3 contiguous runs, 2 of every 9 runs an instance tested, drawn by --split-seed).
    /// train-classifier trains on the train part and reports the test part's accuracy.
    #[arg(long, value_parser = |s: &str| s.parse::<SplitProtocol>())]
    pub split_protocol: Option<SplitProtocol>,
    /// With --split-protocol: which part `features` writes.
    #[arg(long, value_enum, default_value = "train", requires = "split_protocol")]
    pub part: Part,
    /// With --split-protocol acf: the seed that draws the test runs.
    #[arg(long, default_value_t = 0, requires = "split_protocol")]
    pub split_seed: u64,
}

/// A side of a split.
#[derive(Clone, Copy, PartialEq, Eq, Debug, clap::ValueEnum)]
pub enum Part {
    Train,
    Test,
}

/// Lists and featurizes the selected boxes, printing what was skipped and why.
pub fn extract(args: &DatasetArgs) -> anyhow::Result<FeatureSet> {
    let Some(dir) = &args.dataset else {
        bail!("give --dataset DIR (or --features PREFIX)");
    };
    let format = args.format.unwrap_or_else(|| Format::detect(dir));
    let sel = Selection {
        split: args.split.clone(),
        frames: args.frames,
    };
    let mut listing = crops::list(dir, format, &sel)?;
    if let Some(protocol) = args.split_protocol {
        if format != Format::UwObject {
            bail!(
                "--split-protocol splits UW RGB-D Object's videos; {} is {format:?} data",
                dir.display()
            );
        }
        let (train, test) = splits::split(
            std::mem::take(&mut listing.images),
            protocol,
            args.split_seed,
        )
        .with_context(|| format!("splitting {}", dir.display()))?;
        println!(
            "split {}: {} train and {} test views; reading the {} part",
            protocol.name(),
            train.len(),
            test.len(),
            if args.part == Part::Train {
                "train"
            } else {
                "test"
            }
        );
        listing.images = if args.part == Part::Train {
            train
        } else {
            test
        };
    }
    if !listing.missing.is_empty() {
        println!(
            "{} labelled frames have no image on disk (skipped), e.g. {}",
            listing.missing.len(),
            listing.missing[0].display()
        );
    }
    if listing.images.is_empty() {
        bail!(
            "{}: no labelled boxes in the selection ({format:?})",
            dir.display()
        );
    }
    let mut backbone = Backbone::from_name(&args.backbone, args.threads)?;
    let t = Instant::now();
    let set = FeatureSet::extract(&mut backbone, &args.backbone, &listing)?;
    println!(
        "features: {} boxes from {} images with {} in {:.1} s ({:?}, {})",
        set.len(),
        listing.images.len(),
        backbone.config().name,
        t.elapsed().as_secs_f64(),
        format,
        dir.display()
    );
    for (path, i, why) in &set.failures {
        println!("  skipped box {i} of {}: {why}", path.display());
    }
    if set.is_empty() {
        bail!("no box could be featurized");
    }
    Ok(set)
}

#[derive(clap::Args)]
pub struct FeaturesArgs {
    #[command(flatten)]
    pub data: DatasetArgs,
    /// Writes PREFIX.json (labels, groups, backbone) and PREFIX.f32 (rows).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn features(args: FeaturesArgs) -> anyhow::Result<ExitCode> {
    let set = extract(&args.data)?;
    set.save(&args.out)?;
    println!(
        "wrote {}.json/.f32: {} rows of {}",
        args.out.display(),
        set.len(),
        set.dim
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
pub struct TrainArgs {
    #[command(flatten)]
    pub data: DatasetArgs,
    /// Train from features saved by `posepipe features` instead of a dataset.
    #[arg(long, conflicts_with = "dataset")]
    pub features: Option<PathBuf>,
    /// Inverse L2 strength, as scikit-learn's C.
    #[arg(long, default_value_t = 1.0)]
    pub c: f64,
    /// Hold out the last N boxes of every label and report accuracy on them.
    #[arg(long, default_value_t = 0)]
    pub holdout_per_label: usize,
    /// Report accuracy on these saved features too.
    #[arg(long)]
    pub test_features: Option<PathBuf>,
    /// The classifier file to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// Fraction of rows the model labels correctly; rows of labels it never saw count as wrong.
pub fn accuracy(model: &ClassifierModel, set: &FeatureSet) -> (usize, usize) {
    let correct = (0..set.len())
        .filter(|&i| {
            let (c, _) = model.predict(set.row(i)).best();
            model.labels[c] == set.labels[i]
        })
        .count();
    (correct, set.len())
}

pub fn train(args: TrainArgs) -> anyhow::Result<ExitCode> {
    if args.data.part == Part::Test {
        bail!("train-classifier trains on the split's train part and reports the test part's accuracy; --part test is for `posepipe features`");
    }
    let all = match &args.features {
        Some(prefix) => FeatureSet::load(prefix)?,
        None => extract(&args.data)?,
    };
    let split_test = match args.data.split_protocol {
        Some(_) => Some(extract(&DatasetArgs {
            part: Part::Test,
            ..args.data.clone()
        })?),
        None => None,
    };
    let (train_set, held) = all.hold_out_per_label(args.holdout_per_label);
    if train_set.is_empty() {
        bail!(
            "nothing left to train on after holding out {} per label",
            args.holdout_per_label
        );
    }
    let backbone = train_set
        .backbone
        .clone()
        .context("the features do not name their backbone")?;
    let params = LogRegParams {
        c: args.c,
        ..Default::default()
    };
    let t = Instant::now();
    let dataset = match (&args.features, &args.data.dataset) {
        (Some(p), _) | (None, Some(p)) => p.display().to_string(),
        _ => String::new(),
    };
    let (model, report) = ClassifierModel::train(
        &train_set.rows,
        &train_set.labels,
        backbone,
        &dataset,
        &params,
    )?;
    println!(
        "trained: {} classes on {} boxes, C {}, {} L-BFGS iterations ({}), {:.2} s; train accuracy {:.1}%",
        model.labels.len(),
        train_set.len(),
        args.c,
        report.iterations,
        match report.stop {
            Stop::Gradient => "converged",
            Stop::NoProgress => "converged: no further decrease",
            Stop::MaxIter => "iteration limit reached",
        },
        t.elapsed().as_secs_f64(),
        100.0 * model.training.train_accuracy
    );
    let report_acc = |name: &str, set: &FeatureSet| {
        let (ok, n) = accuracy(&model, set);
        println!(
            "{name} accuracy: {ok}/{n} = {:.1}%",
            100.0 * ok as f64 / n.max(1) as f64
        );
    };
    if !held.is_empty() {
        report_acc("held-out", &held);
    }
    if let Some(prefix) = &args.test_features {
        report_acc("test", &FeatureSet::load(prefix)?);
    }
    if let (Some(set), Some(protocol)) = (&split_test, args.data.split_protocol) {
        report_acc(&format!("{} test", protocol.name()), set);
    }
    model.save(&args.out)?;
    // Kept beside it, so `posepipe enroll` and `forget` retrain without recomputing them.
    let kept = posepipe_vision::classifier::features_prefix(&args.out);
    train_set.save(&kept)?;
    println!(
        "wrote {} (its features: {}.json/.f32)",
        args.out.display(),
        kept.display()
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(clap::Args)]
pub struct ClassifyArgs {
    /// A classifier file from `posepipe train-classifier`.
    #[arg(long)]
    pub classifier: PathBuf,
    /// The RGB image (8-bit RGB or RGBA).
    pub image: PathBuf,
    /// A box x,y,w,h in pixels (repeat for several); the whole image when none is given.
    #[arg(long = "box", value_parser = parse_box)]
    pub boxes: Vec<PixelBox>,
    /// Classes to print per box.
    #[arg(long, default_value_t = 3)]
    pub top: usize,
    /// JSON output.
    #[arg(long)]
    pub json: bool,
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
}

fn parse_box(s: &str) -> Result<PixelBox, String> {
    let v: Vec<i64> = s
        .split(',')
        .map(|p| p.trim().parse::<i64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("`{s}` is not x,y,w,h"))?;
    match v[..] {
        [x, y, w, h] => Ok(PixelBox::new(x, y, w, h)),
        _ => Err(format!("`{s}` is not x,y,w,h")),
    }
}

/// Exit status 1 when any box failed; the others are still printed.
pub fn classify(args: ClassifyArgs) -> anyhow::Result<ExitCode> {
    let mut classifier = Classifier::load(&args.classifier, args.threads)?;
    let image = posepipe_cloud::rgbd::load_color(&args.image)?;
    let boxes = if args.boxes.is_empty() {
        vec![PixelBox::whole(&image)]
    } else {
        args.boxes.clone()
    };
    let results = classifier.classify(&image, &boxes)?;
    let mut failed = false;
    let mut out = Vec::new();
    for (b, r) in boxes.iter().zip(&results) {
        let entry = match r {
            Ok(p) => serde_json::json!({
                "box": [b.x, b.y, b.w, b.h],
                "classes": p.scores.iter().take(args.top).map(|(c, s)| serde_json::json!({
                    "label": classifier.label(*c), "score": s })).collect::<Vec<_>>(),
            }),
            Err(e) => {
                failed = true;
                serde_json::json!({ "box": [b.x, b.y, b.w, b.h], "error": e.to_string() })
            }
        };
        out.push(entry);
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
            "image": args.image, "classifier": args.classifier, "boxes": out }))?
        );
    } else {
        for (b, r) in boxes.iter().zip(&results) {
            match r {
                Ok(p) => {
                    let top: Vec<String> = p
                        .scores
                        .iter()
                        .take(args.top)
                        .map(|(c, s)| format!("{} {:.3}", classifier.label(*c), s))
                        .collect();
                    println!("{b}: {}", top.join(", "));
                }
                Err(e) => println!("{b}: error: {e}"),
            }
        }
    }
    Ok(if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}
