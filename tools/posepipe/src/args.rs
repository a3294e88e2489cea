//! Argument types shared by several commands: the library's method names, plus `none`; what
//! a recording is and its camera.

use std::path::Path;
use std::str::FromStr;

use anyhow::bail;
use posepipe_config::Camera;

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

/// `--rerun FILE.rrd` / `--rerun-connect ADDR`: a Rerun recording of the run (eval, launch).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct RerunArgs {
    /// Write a Rerun recording of the run: per frame the images, boxes, scene crops and the
    /// chosen stored view under the estimated (and true) pose, stage times (`rerun FILE`
    /// opens it; entity paths in the README).
    #[arg(long, value_name = "FILE.rrd")]
    pub rerun: Option<std::path::PathBuf>,
    /// Stream the recording to a running Rerun viewer instead, at its gRPC proxy address
    /// (`rerun+http://127.0.0.1:9876/proxy` for one started with `rerun`; plain http only).
    #[arg(long, value_name = "ADDR", conflicts_with = "rerun")]
    pub rerun_connect: Option<String>,
}

impl RerunArgs {
    pub fn wanted(&self) -> bool {
        self.rerun.is_some() || self.rerun_connect.is_some()
    }

    /// Refuses a recording this build cannot make.
    pub fn check(&self) -> anyhow::Result<()> {
        if self.wanted() && !cfg!(feature = "rerun") {
            bail!("{NO_RERUN}");
        }
        Ok(())
    }
}

/// Why a build without the `rerun` feature refuses a recording.
pub const NO_RERUN: &str = "this posepipe was built without Rerun: build it with `cargo build --release --features posepipe-cli/rerun` (README, \"See what it sees\")";

/// `posepipe view`'s arguments.
#[derive(clap::Args)]
pub struct ViewArgs {
    /// The run's launch config: its run name, source (where the frames' images are read) and
    /// database (the stored views drawn under the poses).
    pub config: std::path::PathBuf,
    /// Write the recording to this .rrd file instead of a viewer.
    #[arg(long, value_name = "FILE.rrd")]
    pub save: Option<std::path::PathBuf>,
    /// Stream to the viewer at this gRPC proxy address instead of spawning one
    /// (`rerun+http://HOST:9876/proxy`).
    #[arg(long, value_name = "ADDR", conflicts_with = "save")]
    pub connect: Option<String>,
}

/// The Rerun viewer `deploy/setup.sh` installs (PyPI `rerun-sdk`, the crate's version).
pub fn rerun_viewer() -> std::path::PathBuf {
    posepipe_vision::home::home().join("venv/bin/rerun")
}
