//! `posepipe info FILE...`

use std::path::PathBuf;
use std::process::ExitCode;

use posepipe_cloud::{read_cloud, CloudFile};
use serde::Serialize;

#[derive(clap::Args)]
pub struct Args {
    /// PCD or PLY files.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// One JSON object per line instead of text.
    #[arg(long)]
    pub json: bool,
}

/// What `info` reports for one file.
#[derive(Serialize)]
pub struct Summary {
    pub path: String,
    pub format: &'static str,
    pub version: String,
    pub encoding: String,
    pub points: usize,
    pub width: u32,
    pub height: u32,
    pub organized: bool,
    pub fields: Vec<String>,
    pub finite_points: usize,
    pub faces: usize,
    /// `[min, max]` corners in metres; absent without finite points.
    pub bbox_m: Option<[[f32; 3]; 2]>,
}

pub fn summarize(path: &std::path::Path, f: &CloudFile) -> Summary {
    let c = &f.cloud;
    Summary {
        path: path.display().to_string(),
        format: f.format,
        version: f.version.clone(),
        encoding: f.encoding.clone(),
        points: c.len(),
        width: c.width,
        height: c.height,
        organized: c.is_organized(),
        fields: f.fields.clone(),
        finite_points: c.finite_count(),
        faces: f.faces.len(),
        bbox_m: c.bounding_box().map(|b| [b.min, b.max]),
    }
}

pub fn print_text(s: &Summary) {
    println!("{}", s.path);
    println!("  format    {} {} ({})", s.format, s.version, s.encoding);
    println!(
        "  points    {} ({} x {}{}), finite {}",
        s.points,
        s.width,
        s.height,
        if s.organized { ", organized" } else { "" },
        s.finite_points
    );
    println!("  fields    {}", s.fields.join(" "));
    if s.faces > 0 {
        println!("  faces     {}", s.faces);
    }
    match s.bbox_m {
        Some([min, max]) => println!(
            "  bbox (m)  min [{:.4}, {:.4}, {:.4}] max [{:.4}, {:.4}, {:.4}] extent [{:.4}, {:.4}, {:.4}]",
            min[0], min[1], min[2], max[0], max[1], max[2],
            max[0] - min[0], max[1] - min[1], max[2] - min[2]
        ),
        None => println!("  bbox (m)  none (no finite points)"),
    }
}

/// Reports every readable file, then fails if any could not be read.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let mut failed = 0;
    for path in &args.files {
        match read_cloud(path) {
            Ok(f) => {
                let s = summarize(path, &f);
                if args.json {
                    println!("{}", serde_json::to_string(&s)?);
                } else {
                    print_text(&s);
                }
            }
            Err(e) => {
                eprintln!("error: {e}");
                failed += 1;
            }
        }
    }
    Ok(if failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
