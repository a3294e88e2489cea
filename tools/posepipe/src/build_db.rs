//! `posepipe build-db`: the model database of stage 2 from a dataset.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::ValueEnum;
use posepipe_modeldb::build::{from_bop, from_uw_object, BuildParams};
use posepipe_modeldb::format;

#[derive(Clone, Copy, ValueEnum)]
pub enum Format {
    Bop,
    UwObject,
}

#[derive(clap::Args)]
pub struct Args {
    /// Dataset folder (BOP root, or a UW RGB-D Object folder of `<category>/<instance>/`).
    #[arg(long)]
    pub dataset: PathBuf,
    #[arg(long, value_enum, default_value = "bop")]
    pub format: Format,
    /// BOP split to take views from.
    #[arg(long, default_value = "train")]
    pub split: String,
    /// Views per object.
    #[arg(long, default_value_t = 10)]
    pub views: usize,
    /// Only these object ids, comma separated.
    #[arg(long, value_delimiter = ',')]
    pub objects: Option<Vec<u32>>,
    /// Output database file.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let t = std::time::Instant::now();
    let params = BuildParams {
        views: args.views,
        objects: args.objects,
        ..Default::default()
    };
    let db = match args.format {
        Format::Bop => from_bop(&args.dataset, &args.split, &params)?,
        Format::UwObject => from_uw_object(&args.dataset, &params)?,
    };
    format::save(&args.out, &db)?;
    let views: usize = db.objects.iter().map(|o| o.views.len()).sum();
    println!(
        "build-db: {} objects, {views} views -> {} ({:.1} s)",
        db.objects.len(),
        args.out.display(),
        t.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}
