//! Location of the shared real data set (`../shared/data` beside the checkout, or
//! `$POSEPIPE_SHARED_DATA`). The data is never copied into the project.

use std::path::PathBuf;

/// The shared data folder, if it exists. Looks at `$POSEPIPE_SHARED_DATA`, then at `shared/data`
/// in the checkout's parent folder (found from this crate's manifest directory).
pub fn dir() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("POSEPIPE_SHARED_DATA") {
        let p = PathBuf::from(p);
        return p.is_dir().then_some(p);
    }
    let manifest = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    manifest
        .ancestors()
        .map(|a| a.join("../shared/data"))
        .find(|p| p.join("pcl").is_dir())
}

/// A file below the shared data folder, or `None` (with a message on stderr saying the test
/// skips) where the folder is absent. CI checks the folder exists, so there it never skips.
pub fn file(rel: &str) -> Option<PathBuf> {
    match dir() {
        Some(d) => Some(d.join(rel)),
        None => {
            eprintln!("skipping: shared data folder not found (set POSEPIPE_SHARED_DATA)");
            None
        }
    }
}
