//! A run's token: a random number the launcher draws and hands to the stages it starts
//! ([`RUN_TOKEN_ENV`]). Every message between the stages carries it (the node API stamps it
//! on send), and a reader refuses, counts (`run_token`) and skips a message without its
//! run's token: a message from another run, or from a program that is not part of this one.
//!
//! It is not a secret from the user the run belongs to: a process of that user can read the
//! stages' environment and shared memory. See SECURITY.md for what it does and does not
//! stop.

use crate::bus::BusError;

/// Environment variable holding a run's token, 16 hex digits. The launcher sets it for its
/// stages (taking it from its own environment if set there, else drawing one); a process
/// started by hand joins a launched run by being given the same value. Unset: token 0 (a
/// run of hand-started processes, all unset).
pub const RUN_TOKEN_ENV: &str = "POSEPIPE_RUN_TOKEN";

/// This process's run token, from [`RUN_TOKEN_ENV`] (0 when unset).
pub fn from_env() -> Result<u64, BusError> {
    match std::env::var(RUN_TOKEN_ENV) {
        Err(std::env::VarError::NotPresent) => Ok(0),
        Err(std::env::VarError::NotUnicode(_)) => Err(bad("is not UTF-8")),
        Ok(text) => parse(&text),
    }
}

/// A token written as [`format`] writes it.
pub fn parse(text: &str) -> Result<u64, BusError> {
    if text.len() != 16 {
        return Err(bad(&format!(
            "has {} characters, not 16 hex digits",
            text.len()
        )));
    }
    if !text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(bad("is not 16 hex digits"));
    }
    u64::from_str_radix(text, 16).map_err(|_| bad("is not 16 hex digits"))
}

pub fn format(token: u64) -> String {
    format!("{token:016x}")
}

/// A fresh random token (the kernel's random source), never 0.
pub fn draw() -> std::io::Result<u64> {
    use std::io::Read;
    let mut bytes = [0u8; 8];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    Ok(u64::from_le_bytes(bytes).max(1))
}

fn bad(why: &str) -> BusError {
    BusError::Config {
        message: format!("{RUN_TOKEN_ENV} {why}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_round_trip_and_bad_ones_are_named() {
        let t = draw().unwrap();
        assert_ne!(t, 0);
        assert_eq!(parse(&format(t)).unwrap(), t);
        assert_eq!(parse("00000000000000ff").unwrap(), 255);
        for bad in ["", "ff", "00000000000000fg", "+0000000000000ff"] {
            let e = parse(bad).unwrap_err().to_string();
            assert!(e.contains(RUN_TOKEN_ENV), "{e}");
        }
    }
}
