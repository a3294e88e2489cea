//! The install folder (`.posepipe/`) that `deploy/setup.sh` fills:
//! `lib/libonnxruntime.so.*` (from the PyPI onnxruntime wheel) and `models/*.onnx|toml`;
//! found from the executable's location (or `$POSEPIPE_HOME`), never from the working
//! directory.

use std::path::{Path, PathBuf};

/// The onnxruntime version the `ort` crate was built for (its `api-31` feature).
pub const ONNXRUNTIME_VERSION: &str = "1.31.1";

/// `$POSEPIPE_HOME`, else the `.posepipe` folder of the install the running program belongs
/// to: the first one beside the executable or above it (`target/release/posepipe` finds the
/// checkout's), else the one at the workspace root this crate was built in. Never searched
/// from the working directory: running inside an unpacked dataset must not load a library
/// or a model planted there.
pub fn home() -> PathBuf {
    if let Some(dir) = std::env::var_os("POSEPIPE_HOME") {
        return PathBuf::from(dir);
    }
    let exe = std::env::current_exe().ok();
    let beside_exe = exe.as_deref().and_then(|exe| {
        exe.ancestors()
            .skip(1)
            .map(|dir| dir.join(".posepipe"))
            .find(|candidate| candidate.is_dir())
    });
    beside_exe.unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.posepipe"))
}

/// `path` if it lies (after resolving links and `..`) inside one of `roots`; otherwise the
/// reason, naming the path and the roots.
pub fn confine(path: &Path, roots: &[&Path]) -> Result<PathBuf, String> {
    let real = path
        .canonicalize()
        .map_err(|e| format!("{}: {e}", path.display()))?;
    if roots
        .iter()
        .filter_map(|r| r.canonicalize().ok())
        .any(|r| real.starts_with(r))
    {
        return Ok(real);
    }
    let roots: Vec<String> = roots.iter().map(|r| r.display().to_string()).collect();
    Err(format!(
        "{} is outside {} (a classifier file may only name models beside it or installed)",
        path.display(),
        roots.join(" and ")
    ))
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

/// The backbone a new classifier gets unless told otherwise: EfficientNet-Lite0 quantized to
/// int8 (`tools/export-models/quantize.py`): about 2x the fp32 model's crops/s on one thread
/// where the CPU has int8 dot products (VNNI), 1.5x on AVX2 alone, instance accuracy within a
/// point of fp32 (scripts/BENCHMARKS.md, "An int8 stage 1"); `lite0` is the fp32 model.
pub const DEFAULT_BACKBONE: &str = "lite0-int8";

/// The config file for a backbone given by name (`lite0`, `lite0-int8`, `mobilenetv2`: the
/// exported ones) or by a path to its TOML config.
pub fn backbone_config_path(name_or_path: &str) -> PathBuf {
    match name_or_path {
        "lite0" | "efficientnet-lite0" => home().join("models/efficientnet-lite0.toml"),
        "lite0-int8" | "efficientnet-lite0-int8" => {
            home().join("models/efficientnet-lite0-int8.toml")
        }
        "mobilenetv2" => home().join("models/mobilenetv2.toml"),
        other => PathBuf::from(other),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_outside_the_roots_are_refused_even_through_dot_dot() {
        let dir = std::env::temp_dir().join(format!("pp-confine-{}", std::process::id()));
        let (inside, outside) = (dir.join("models"), dir.join("elsewhere"));
        std::fs::create_dir_all(&inside).unwrap();
        std::fs::create_dir_all(&outside).unwrap();
        std::fs::write(inside.join("a.toml"), "").unwrap();
        std::fs::write(outside.join("b.toml"), "").unwrap();
        assert!(confine(&inside.join("a.toml"), &[&inside]).is_ok());
        let sneaky = inside.join("../elsewhere/b.toml");
        let err = confine(&sneaky, &[&inside]).unwrap_err();
        assert!(err.contains("is outside"), "{err}");
        assert!(confine(&inside.join("missing.toml"), &[&inside]).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
