//! Argument types shared by several commands: the library's method names, plus `none`; what
//! a recording is and its camera.

use std::path::Path;
use std::str::FromStr;

use anyhow::bail;
use posepipe_pipeline::config::Camera;

use posepipe_registration::icp::IcpMethod;
use posepipe_registration::pipeline::CoarseMethod;

/// `--method ransac|fgr|none`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MethodArg(pub Option<CoarseMethod>);

impl FromStr for MethodArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(MethodArg(None)),
            s => s.parse().map(|m| MethodArg(Some(m))),
        }
    }
}

/// `--icp point-to-plane|point-to-point|none`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IcpArg(pub Option<IcpMethod>);

impl FromStr for IcpArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(IcpArg(None)),
            s => s.parse().map(|m| IcpArg(Some(m))),
        }
    }
}

/// What a recording is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Tum,
    RgbdFolder,
    Bop,
}

/// A recording's format from its files.
pub fn detect(dir: &Path) -> anyhow::Result<Format> {
    if dir.join("rgb.txt").is_file() && dir.join("depth.txt").is_file() {
        Ok(Format::Tum)
    } else if dir.join("rgb").is_dir() && dir.join("depth").is_dir() {
        Ok(Format::RgbdFolder)
    } else if dir.join("camera.json").is_file() {
        Ok(Format::Bop)
    } else {
        bail!(
            "{}: no rgb.txt and depth.txt (TUM), rgb/ and depth/ (a folder of pairs) or camera.json (BOP); give --format",
            dir.display()
        )
    }
}

/// `--camera fx,fy,cx,cy,depth_scale_m`: needed by a TUM or rgb/depth recording, refused for
/// a BOP dataset (it carries its own).
pub fn camera_arg(format: Format, camera: Option<&[f32]>) -> anyhow::Result<Option<Camera>> {
    match (format, camera) {
        (Format::Bop, Some(_)) => bail!("--camera: a BOP dataset carries its own camera"),
        (Format::Bop, None) => Ok(None),
        (_, None) => {
            bail!("--camera fx,fy,cx,cy,depth_scale_m is needed for a TUM or rgb/depth recording")
        }
        (_, Some(v)) if v.len() != 5 => bail!(
            "--camera takes 5 numbers, fx,fy,cx,cy,depth_scale_m; got {}",
            v.len()
        ),
        (_, Some(v)) => {
            if !v.iter().all(|x| x.is_finite() && *x > 0.0) {
                bail!(
                    "--camera {v:?}: fx, fy, cx, cy and the depth scale must be positive numbers"
                );
            }
            Ok(Some(Camera {
                fx: v[0],
                fy: v[1],
                cx: v[2],
                cy: v[3],
                depth_scale_m: v[4],
            }))
        }
    }
}
