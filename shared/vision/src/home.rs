//! The project-local install folder (`.posepipe/`) that `deploy/setup.sh` fills:
//! `lib/libonnxruntime.so.*` (from the PyPI onnxruntime wheel) and `models/*.onnx|toml`.

use std::path::{Path, PathBuf};

/// The onnxruntime version the `ort` crate was built for (its `api-31` feature).
pub const ONNXRUNTIME_VERSION: &str = "1.31.1";

/// `$POSEPIPE_HOME`, else the first `.posepipe` folder in the current directory or one of its
/// ancestors, else `.posepipe` at the workspace root this crate was built in.
pub fn home() -> PathBuf {
    if let Some(dir) = std::env::var_os("POSEPIPE_HOME") {
        return PathBuf::from(dir);
    }
    if let Ok(cwd) = std::env::current_dir() {
        for dir in cwd.ancestors() {
            let candidate = dir.join(".posepipe");
            if candidate.is_dir() {
                return candidate;
            }
        }
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.posepipe")
}

/// `$ORT_DYLIB_PATH`, else `<home>/lib/libonnxruntime.so.<version>`.
pub fn onnxruntime_library() -> PathBuf {
    match std::env::var_os("ORT_DYLIB_PATH") {
        Some(p) => PathBuf::from(p),
        None => home()
            .join("lib")
            .join(format!("libonnxruntime.so.{ONNXRUNTIME_VERSION}")),
    }
}

/// The config file for a backbone given by name (`lite0`, `mobilenetv2`: the exported ones)
/// or by a path to its TOML config.
pub fn backbone_config_path(name_or_path: &str) -> PathBuf {
    match name_or_path {
        "lite0" | "efficientnet-lite0" => home().join("models/efficientnet-lite0.toml"),
        "mobilenetv2" => home().join("models/mobilenetv2.toml"),
        other => PathBuf::from(other),
    }
}
