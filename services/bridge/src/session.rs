//! The bridge's Zenoh session: its config (Zenoh's own file if given, then the bridge's
//! flags) and the rules a link must meet before it opens.
//!
//! Rules:
//! - Peer mode, multicast scouting and gossip off, unless `--zenoh-config` sets them: which
//!   hosts a run talks to is configured, not discovered.
//! - With no listen endpoint configured the bridge listens on `tcp/127.0.0.1:7447` if it
//!   connects nowhere, and on nothing if it connects (never Zenoh's `tcp/[::]:0`).
//! - A plain endpoint (TCP, UDP, WebSocket) must be a loopback address unless `--insecure`
//!   is given (then each is logged as a warning): over a network, only TLS. A `tls/`
//!   listener needs a certificate and key; a `tls/` connection needs the CA to check the
//!   peer's. With a CA and a certificate the link is mutual TLS: each side takes only peers
//!   whose certificate the CA signed.
//! - Zenoh drops any message over the run's largest one (`max_message_bytes`) before it is
//!   reassembled, so a peer cannot make the bridge hold more.

use std::net::{IpAddr, ToSocketAddrs};
use std::path::{Path, PathBuf};

use posepipe_pipeline::StageError;
use serde_json::Value;

/// Where a plain listener goes when none is configured and the bridge connects nowhere.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";

/// A `--zenoh-config` file larger than this is refused unread (a Zenoh config is a few kB).
const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// The bridge's TLS files (PEM).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Tls {
    /// The CA that signed the peers' certificates (checks the peer; with `cert`, mutual TLS).
    pub ca: Option<PathBuf>,
    /// This bridge's certificate and its private key, for listening and connecting.
    pub cert: Option<PathBuf>,
    pub key: Option<PathBuf>,
}

/// How the link is set up (the bridge's command line).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LinkParams {
    /// Zenoh endpoints to listen on (`tls/0.0.0.0:7447`) and to connect to.
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// Zenoh's own config file (JSON5), read first; the flags override it.
    pub zenoh_config: Option<PathBuf>,
    pub tls: Tls,
    /// Allows plain (unencrypted, unauthenticated) endpoints on non-loopback addresses.
    pub insecure: bool,
}

fn bad(what: impl std::fmt::Display) -> StageError {
    StageError::Bridge(what.to_string())
}

/// The value at a `/`-separated `key` of a JSON object, if set (and not null).
fn lookup<'a>(v: &'a Value, key: &str) -> Option<&'a Value> {
    key.split('/')
        .try_fold(v, |v, k| v.get(k))
        .filter(|v| !v.is_null())
}

/// The Zenoh config of a link, with the endpoints it will use; warnings to log.
pub struct Built {
    pub config: zenoh::Config,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub warnings: Vec<String>,
}

/// Builds and checks the link's Zenoh config (see the module's rules).
pub fn build(p: &LinkParams, max_message_bytes: usize) -> Result<Built, StageError> {
    let (mut config, file) = match &p.zenoh_config {
        Some(path) => read_file(path)?,
        None => (zenoh::Config::default(), Value::Null),
    };
    let from_file = |key: &str| lookup(&file, key).cloned();
    let set = |c: &mut zenoh::Config, key: &str, value: &Value| {
        let text = value.to_string();
        c.insert_json5(key, &text)
            .map_err(|e| bad(format!("zenoh config {key} = {text}: {e}")))
    };
    for (key, default) in [
        ("mode", Value::from("peer")),
        ("scouting/multicast/enabled", Value::from(false)),
        ("scouting/gossip/enabled", Value::from(false)),
    ] {
        if from_file(key).is_none() {
            set(&mut config, key, &default)?;
        }
    }
    let endpoints = |flag: &[String], key: &str| -> Result<Option<Vec<String>>, StageError> {
        if !flag.is_empty() {
            return Ok(Some(flag.to_vec()));
        }
        from_file(key).map(|v| endpoint_list(&v, key)).transpose()
    };
    let connect = endpoints(&p.connect, "connect/endpoints")?.unwrap_or_default();
    let listen = endpoints(&p.listen, "listen/endpoints")?.unwrap_or_else(|| {
        if connect.is_empty() {
            vec![DEFAULT_LISTEN.to_string()]
        } else {
            Vec::new()
        }
    });
    set(
        &mut config,
        "connect/endpoints",
        &Value::from(connect.clone()),
    )?;
    set(
        &mut config,
        "listen/endpoints",
        &Value::from(listen.clone()),
    )?;
    let tls = "transport/link/tls";
    let mut file_path = |key: &str, path: &Option<PathBuf>| -> Result<bool, StageError> {
        if let Some(path) = path {
            let text = path
                .to_str()
                .ok_or_else(|| bad(format!("{}: not a UTF-8 path", path.display())))?;
            if !path.is_file() {
                return Err(bad(format!("{}: no such file ({key})", path.display())));
            }
            set(&mut config, &format!("{tls}/{key}"), &Value::from(text))?;
        }
        Ok(lookup(&file, &format!("{tls}/{key}")).is_some() || path.is_some())
    };
    let has_ca = file_path("root_ca_certificate", &p.tls.ca)?;
    let has_cert = file_path("listen_certificate", &p.tls.cert)?
        & file_path("connect_certificate", &p.tls.cert)?;
    let has_key = file_path("listen_private_key", &p.tls.key)?
        & file_path("connect_private_key", &p.tls.key)?;
    if has_cert != has_key {
        return Err(bad("--tls-cert and --tls-key go together"));
    }
    let mutual = has_ca && has_cert;
    if from_file(&format!("{tls}/enable_mtls")).is_none() {
        set(
            &mut config,
            &format!("{tls}/enable_mtls"),
            &Value::from(mutual),
        )?;
    }
    // Zenoh's own bound (1 GiB by default) as the run's largest message, unless the file
    // asks for less.
    let key = "transport/link/rx/max_message_size";
    let bound = from_file(key)
        .and_then(|v| v.as_u64())
        .map_or(max_message_bytes, |n| (n as usize).min(max_message_bytes));
    set(&mut config, key, &Value::from(bound))?;
    let warnings = check_endpoints(&listen, &connect, has_ca, has_cert, p.insecure)?;
    Ok(Built {
        config,
        listen,
        connect,
        warnings,
    })
}

fn read_file(path: &Path) -> Result<(zenoh::Config, Value), StageError> {
    let name = path.display();
    let meta = std::fs::metadata(path).map_err(|e| bad(format!("{name}: {e}")))?;
    if meta.len() > MAX_CONFIG_BYTES {
        return Err(bad(format!(
            "{name}: {} bytes, more than a Zenoh config's {MAX_CONFIG_BYTES}",
            meta.len()
        )));
    }
    let text = std::fs::read_to_string(path).map_err(|e| bad(format!("{name}: {e}")))?;
    let value: Value =
        json5::from_str(&text).map_err(|e| bad(format!("{name}: not JSON5: {e}")))?;
    if !value.is_object() {
        return Err(bad(format!("{name}: a Zenoh config is a JSON5 object")));
    }
    let config = zenoh::Config::from_json5(&text)
        .map_err(|e| bad(format!("{name}: not a Zenoh config: {e}")))?;
    Ok((config, value))
}

/// Endpoints as Zenoh's config holds them: a list, or lists by mode (all are checked).
fn endpoint_list(v: &Value, key: &str) -> Result<Vec<String>, StageError> {
    let strings = |v: &Value| -> Option<Vec<String>> {
        v.as_array()?
            .iter()
            .map(|e| e.as_str().map(str::to_string))
            .collect()
    };
    match v {
        Value::Object(by_mode) => by_mode
            .values()
            .map(|v| {
                strings(v)
                    .ok_or_else(|| bad(format!("zenoh config {key}: {v}: not a list of endpoints")))
            })
            .collect::<Result<Vec<_>, _>>()
            .map(|v| v.concat()),
        v => strings(v)
            .ok_or_else(|| bad(format!("zenoh config {key}: {v}: not a list of endpoints"))),
    }
}

/// An endpoint's protocol and address (`tls/host:port?meta#config`).
fn split(endpoint: &str) -> Result<(&str, &str), StageError> {
    let (proto, rest) = endpoint
        .split_once('/')
        .ok_or_else(|| bad(format!("endpoint {endpoint:?}: not <protocol>/<address>")))?;
    let address = rest.split(['?', '#']).next().unwrap_or(rest);
    Ok((proto, address))
}

/// Whether `address` (`host:port`, `[v6]:port`) names only this machine.
fn is_loopback(address: &str) -> bool {
    let host = address
        .rsplit_once(':')
        .map_or(address, |(h, _)| h)
        .trim_start_matches('[')
        .trim_end_matches(']');
    if let Ok(ip) = host.parse::<IpAddr>() {
        return ip.is_loopback();
    }
    if host.eq_ignore_ascii_case("localhost") {
        return true;
    }
    // A name: loopback only if every address it resolves to is.
    match address.to_socket_addrs() {
        Ok(addrs) => {
            let addrs: Vec<_> = addrs.collect();
            !addrs.is_empty() && addrs.iter().all(|a| a.ip().is_loopback())
        }
        Err(_) => false,
    }
}

/// Refuses what the module's rules forbid; returns the warnings for what `insecure` allows.
fn check_endpoints(
    listen: &[String],
    connect: &[String],
    has_ca: bool,
    has_cert: bool,
    insecure: bool,
) -> Result<Vec<String>, StageError> {
    let mut warnings = Vec::new();
    for (endpoint, listening) in listen
        .iter()
        .map(|e| (e, true))
        .chain(connect.iter().map(|e| (e, false)))
    {
        let (proto, address) = split(endpoint)?;
        match proto {
            "tls" if listening && !has_cert => {
                return Err(bad(format!(
                    "listening on {endpoint} needs --tls-cert and --tls-key"
                )))
            }
            "tls" if !listening && !has_ca => {
                return Err(bad(format!(
                    "connecting to {endpoint} needs --tls-ca (the CA that signed its certificate)"
                )))
            }
            "tls" if listening && !has_ca => warnings.push(format!(
                "{endpoint}: TLS without client certificates (no --tls-ca): any peer that reaches it can join"
            )),
            "tls" => {}
            _ if is_loopback(address) => {}
            _ if insecure => warnings.push(format!(
                "{endpoint}: plain {proto} on a non-loopback address (--insecure): anyone who reaches it can read and inject jobs and poses"
            )),
            _ => {
                return Err(bad(format!(
                    "{endpoint}: plain {proto} on a non-loopback address is refused: use tls/ with --tls-ca, --tls-cert and --tls-key (or --insecure on a network you trust)"
                )))
            }
        }
    }
    Ok(warnings)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn strings(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    fn check(
        listen: &[&str],
        connect: &[&str],
        ca: bool,
        cert: bool,
        insecure: bool,
    ) -> Result<usize, String> {
        check_endpoints(&strings(listen), &strings(connect), ca, cert, insecure)
            .map(|w| w.len())
            .map_err(|e| e.to_string())
    }

    #[test]
    fn plain_endpoints_only_on_loopback_unless_insecure() {
        for ok in [
            "tcp/127.0.0.1:7447",
            "tcp/[::1]:7447",
            "tcp/localhost:7447",
            "tcp/127.0.0.2:1?x=1",
        ] {
            assert_eq!(check(&[ok], &[ok], false, false, false), Ok(0), "{ok}");
        }
        for open in [
            "tcp/0.0.0.0:7447",
            "tcp/[::]:0",
            "udp/192.168.1.20:7447",
            "tcp/example.invalid:7447",
        ] {
            let e = check(&[open], &[], false, false, false).unwrap_err();
            assert!(
                e.contains(open) && e.contains("refused") && e.contains("--insecure"),
                "{e}"
            );
            let e = check(&[], &[open], false, false, false).unwrap_err();
            assert!(e.contains(open), "{e}");
            assert_eq!(check(&[open], &[open], false, false, true), Ok(2), "{open}");
        }
    }

    #[test]
    fn tls_needs_its_files() {
        let e = check(&["tls/0.0.0.0:7447"], &[], true, false, false).unwrap_err();
        assert!(e.contains("--tls-cert"), "{e}");
        let e = check(&[], &["tls/10.0.0.2:7447"], false, true, false).unwrap_err();
        assert!(e.contains("--tls-ca"), "{e}");
        assert_eq!(
            check(
                &["tls/0.0.0.0:7447"],
                &["tls/10.0.0.2:7447"],
                true,
                true,
                false
            ),
            Ok(0)
        );
        // Server-only TLS is allowed, and said to let anyone in.
        assert_eq!(check(&["tls/0.0.0.0:7447"], &[], false, true, false), Ok(1));
        assert!(check(&["0.0.0.0:7447"], &[], false, false, false)
            .unwrap_err()
            .contains("<protocol>"));
    }

    fn params(listen: &[&str], connect: &[&str]) -> LinkParams {
        LinkParams {
            listen: strings(listen),
            connect: strings(connect),
            ..LinkParams::default()
        }
    }

    fn json(c: &zenoh::Config, key: &str) -> Value {
        serde_json::from_str(&c.get_json(key).unwrap()).unwrap()
    }

    #[test]
    fn defaults_listen_on_loopback_and_discover_nothing() {
        let b = build(&params(&[], &[]), 1000).unwrap();
        assert_eq!(b.listen, [DEFAULT_LISTEN]);
        let b = build(&params(&[], &["tcp/127.0.0.1:9"]), 1000).unwrap();
        assert!(b.listen.is_empty());
        assert_eq!(
            json(&b.config, "listen/endpoints"),
            Value::from(Vec::<String>::new())
        );
        assert_eq!(
            json(&b.config, "scouting/gossip/enabled"),
            Value::from(false)
        );
        assert_eq!(
            json(&b.config, "scouting/multicast/enabled"),
            Value::from(false)
        );
        assert_eq!(
            json(&b.config, "transport/link/rx/max_message_size"),
            Value::from(1000)
        );
        assert_eq!(
            json(&b.config, "transport/link/tls/enable_mtls"),
            Value::from(false)
        );
    }

    #[test]
    fn a_zenoh_file_is_the_base_and_the_flags_override_it() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("z.json5");
        std::fs::write(
            &file,
            r#"{ // Zenoh's own syntax
              listen: { endpoints: ["tcp/127.0.0.1:7001"] },
              scouting: { gossip: { enabled: true } },
              transport: { link: { rx: { max_message_size: 500 } },
                           auth: { usrpwd: { user: "a", password: "b" } } },
            }"#,
        )
        .unwrap();
        let mut p = params(&[], &[]);
        p.zenoh_config = Some(file.clone());
        let b = build(&p, 1000).unwrap();
        assert_eq!(b.listen, ["tcp/127.0.0.1:7001"]);
        assert_eq!(
            json(&b.config, "scouting/gossip/enabled"),
            Value::from(true)
        );
        assert_eq!(
            json(&b.config, "scouting/multicast/enabled"),
            Value::from(false)
        );
        assert_eq!(
            json(&b.config, "transport/link/rx/max_message_size"),
            Value::from(500)
        );
        assert_eq!(
            json(&b.config, "transport/auth/usrpwd/user"),
            Value::from("a")
        );
        p.listen = strings(&["tcp/127.0.0.1:7002"]);
        assert_eq!(build(&p, 100).unwrap().listen, ["tcp/127.0.0.1:7002"]);
        // A file's open listener meets the same rule as a flag's.
        std::fs::write(
            &file,
            r#"{ listen: { endpoints: { peer: ["tcp/0.0.0.0:7001"] } } }"#,
        )
        .unwrap();
        p.listen.clear();
        let e = build(&p, 100).err().unwrap().to_string();
        assert!(e.contains("tcp/0.0.0.0:7001"), "{e}");
        for (text, why) in [
            ("[1, 2]", "JSON5 object"),
            ("{ mode: ", "not JSON5"),
            ("{ mode: \"sideways\" }", "not a Zenoh config"),
        ] {
            std::fs::write(&file, text).unwrap();
            let e = build(&p, 100).err().unwrap().to_string();
            assert!(e.contains("z.json5") && e.contains(why), "{text}: {e}");
        }
        p.zenoh_config = Some(dir.path().join("missing.json5"));
        assert!(build(&p, 100)
            .err()
            .unwrap()
            .to_string()
            .contains("missing.json5"));
    }

    #[test]
    fn tls_files_make_mutual_tls() {
        let dir = tempfile::tempdir().unwrap();
        let f = |n: &str| {
            let p = dir.path().join(n);
            std::fs::write(&p, "pem").unwrap();
            Some(p)
        };
        let mut p = params(&["tls/0.0.0.0:7447"], &[]);
        p.tls = Tls {
            ca: f("ca.pem"),
            cert: f("c.pem"),
            key: f("k.pem"),
        };
        let b = build(&p, 100).unwrap();
        assert!(b.warnings.is_empty());
        assert_eq!(
            json(&b.config, "transport/link/tls/enable_mtls"),
            Value::from(true)
        );
        p.tls.key = None;
        assert!(build(&p, 100)
            .err()
            .unwrap()
            .to_string()
            .contains("go together"));
        p.tls.key = Some(dir.path().join("absent.pem"));
        assert!(build(&p, 100)
            .err()
            .unwrap()
            .to_string()
            .contains("absent.pem"));
    }
}
