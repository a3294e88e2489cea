//! What every service binary's `main` does: logs to stderr (`RUST_LOG`, default info), reads
//! the config, runs its stage, and reports a failure as one line naming its cause.

use std::path::Path;
use std::process::ExitCode;

use crate::StageError;
use posepipe_config::Config;

pub fn main(config: &Path, stage: impl FnOnce(&Config) -> Result<(), StageError>) -> ExitCode {
    crate::logging::init("info");
    match Config::load(config)
        .map_err(StageError::from)
        .and_then(|c| stage(&c))
    {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
