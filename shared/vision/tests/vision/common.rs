#![allow(dead_code)] // each test binary uses a different part
//! Finds the models `deploy/setup.sh` installs. Without them a test skips with a message,
//! unless POSEPIPE_REQUIRE_MODELS=1 (set by .ci/run), where their absence is a failure.

use std::path::PathBuf;

pub const BACKBONES: [&str; 2] = ["efficientnet-lite0", "mobilenetv2"];
/// int8 models of an exported backbone (tools/export-models/quantize.py): checked against
/// onnxruntime-python and their fp32 source, not against numpy.
pub const INT8: [&str; 1] = ["efficientnet-lite0-int8"];

pub fn models_dir() -> Option<PathBuf> {
    let dir = posepipe_vision::home::home().join("models");
    let present = BACKBONES
        .iter()
        .chain(&INT8)
        .all(|b| dir.join(format!("{b}.onnx")).exists())
        && posepipe_vision::home::onnxruntime_library().exists();
    if present {
        return Some(dir);
    }
    if std::env::var("POSEPIPE_REQUIRE_MODELS").as_deref() == Ok("1") {
        panic!(
            "models missing under {} (run deploy/setup.sh)",
            dir.display()
        );
    }
    eprintln!(
        "skipping: no models under {} (run deploy/setup.sh)",
        dir.display()
    );
    None
}

pub fn read_f32(path: &std::path::Path) -> Vec<f32> {
    std::fs::read(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

pub fn argmax(v: &[f32]) -> usize {
    v.iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .unwrap()
        .0
}
