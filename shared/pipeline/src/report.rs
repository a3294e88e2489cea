//! Each stage process's own counts, written when it exits as
//! `<sink.out>/stages/<process>-<pid>.json`: the messages its inputs refused
//! ([`posepipe_ipc::validate`]), and what a camera source saw of its camera. The launcher
//! folds them into the sink's `summary.json` (`refused_messages`, `camera`) once every stage
//! has stopped, since the sink finishes first.

use std::collections::BTreeMap;
use std::path::Path;

use posepipe_ipc::Node;
use serde::{Deserialize, Serialize};

use crate::StageError;
use posepipe_config::record::{CameraSeen, ReadError, Summary};
use posepipe_config::Config;

/// One process's report.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct StageReport {
    pub process: String,
    /// `"<topic>: <reason>"` -> messages refused.
    pub refused_messages: BTreeMap<String, u64>,
    /// A camera source's view of its camera.
    #[serde(default)]
    pub camera: Option<CameraSeen>,
}

/// Writes this process's report (nothing when it refused nothing).
pub fn write(cfg: &Config, node: &Node, process: &str) -> Result<(), StageError> {
    write_with_camera(cfg, node, process, None)
}

/// [`write()`], with what a camera source saw of its camera.
pub fn write_with_camera(
    cfg: &Config,
    node: &Node,
    process: &str,
    camera: Option<CameraSeen>,
) -> Result<(), StageError> {
    let refused = node.refused();
    if refused.is_empty() && camera.is_none() {
        return Ok(());
    }
    let dir = cfg.sink.out.join("stages");
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| StageError::Io { path, source }
    };
    std::fs::create_dir_all(&dir).map_err(io(&dir))?;
    let file = dir.join(format!(
        "{}-{}.json",
        process.replace(' ', "-"),
        std::process::id()
    ));
    let report = StageReport {
        process: process.into(),
        refused_messages: refused,
        camera,
    };
    let text = serde_json::to_string_pretty(&report).expect("reports serialize");
    std::fs::write(&file, text).map_err(io(&file))
}

/// Adds `refused` of `process` to a summary, keyed `"<process>: <topic>: <reason>"`.
pub fn add_refused(summary: &mut Summary, process: &str, refused: &BTreeMap<String, u64>) {
    for (key, n) in refused {
        *summary
            .refused_messages
            .entry(format!("{process}: {key}"))
            .or_default() += n;
    }
}

/// Folds every stage report under `out/stages/` into `out/summary.json`; returns the summary.
pub fn fold_into_summary(out: &Path) -> Result<Summary, ReadError> {
    let path = out.join("summary.json");
    let mut summary = Summary::read(&path)?;
    let dir = out.join("stages");
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| ReadError::Io { path, source }
    };
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Ok(summary);
    };
    let mut files: Vec<_> = entries.flatten().map(|e| e.path()).collect();
    files.sort();
    for file in files {
        let text = std::fs::read_to_string(&file).map_err(io(&file))?;
        let report: StageReport =
            serde_json::from_str(&text).map_err(|source| ReadError::Line {
                path: file.clone(),
                line: 1,
                source,
            })?;
        add_refused(&mut summary, &report.process, &report.refused_messages);
        if report.camera.is_some() {
            summary.camera = report.camera;
        }
        std::fs::remove_file(&file).map_err(io(&file))?;
    }
    let _ = std::fs::remove_dir(&dir);
    let text = serde_json::to_string_pretty(&summary).expect("json");
    std::fs::write(&path, text).map_err(io(&path))?;
    Ok(summary)
}
