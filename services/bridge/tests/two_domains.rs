//! Two hosts on one machine: two isolated iceoryx2 domains (distinct config roots and file
//! prefixes), bridged by Zenoh over mutual TLS on localhost with certificates made here.
//! Domain A runs the pipeline with no local worker; domain B runs workers 8 and 9. Worker 8
//! is killed once it has answered a job: every object of every frame is still accounted,
//! once, and the jobs were done on the other host. Before the run, a peer whose certificate
//! another CA signed is refused (one the run's CA signed joins); nothing but the two bridges'
//! messages crossed the link.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use posepipe_system_tests::*;

/// An iceoryx2 config of its own domain: root folder and shared-memory prefix.
fn domain(name: &str) -> PathBuf {
    let dir = fixture().dir.join(format!("iceoryx2-{name}"));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("iceoryx2.toml");
    let text = format!(
        "[global]\nroot-path = \"{}/\"\nprefix = \"pp{name}_\"\n",
        dir.display()
    );
    std::fs::write(&path, text).unwrap();
    path
}

fn spawn(binary: &Path, args: &[&str], cfg: &Path, domain: &Path) -> Child {
    Command::new(binary)
        .args(args)
        .arg("--config")
        .arg(cfg)
        .env(posepipe_ipc::bus::ICEORYX2_CONFIG_ENV, domain)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// A CA and the certificates it signs, as PEM files in a folder of their own.
struct Pki {
    dir: tempfile::TempDir,
    issuer: rcgen::Issuer<'static, rcgen::KeyPair>,
}

impl Pki {
    fn new(name: &str) -> Pki {
        let dir = tempfile::tempdir().unwrap();
        let mut params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
        params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
        params.distinguished_name.push(
            rcgen::DnType::CommonName,
            format!("posepipe test CA {name}"),
        );
        params.key_usages = vec![
            rcgen::KeyUsagePurpose::KeyCertSign,
            rcgen::KeyUsagePurpose::DigitalSignature,
        ];
        let key = rcgen::KeyPair::generate().unwrap();
        let cert = params.self_signed(&key).unwrap();
        std::fs::write(dir.path().join("ca.pem"), cert.pem()).unwrap();
        Pki {
            dir,
            issuer: rcgen::Issuer::new(params, key),
        }
    }

    fn ca(&self) -> PathBuf {
        self.dir.path().join("ca.pem")
    }

    /// A certificate for this machine (`127.0.0.1`, `localhost`) and its key.
    fn leaf(&self, name: &str) -> (PathBuf, PathBuf) {
        let mut params =
            rcgen::CertificateParams::new(vec!["127.0.0.1".into(), "localhost".into()]).unwrap();
        params
            .distinguished_name
            .push(rcgen::DnType::CommonName, name);
        params.extended_key_usages = vec![
            rcgen::ExtendedKeyUsagePurpose::ServerAuth,
            rcgen::ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let key = rcgen::KeyPair::generate().unwrap();
        let cert = params.signed_by(&key, &self.issuer).unwrap();
        let (c, k) = (
            self.dir.path().join(format!("{name}.pem")),
            self.dir.path().join(format!("{name}.key")),
        );
        std::fs::write(&c, cert.pem()).unwrap();
        std::fs::write(&k, key.serialize_pem()).unwrap();
        (c, k)
    }

    /// The bridge's TLS flags with this CA and `name`'s certificate.
    fn flags(&self, name: &str) -> Vec<String> {
        let (c, k) = self.leaf(name);
        [("--tls-ca", self.ca()), ("--tls-cert", c), ("--tls-key", k)]
            .into_iter()
            .flat_map(|(f, p)| [f.to_string(), p.display().to_string()])
            .collect()
    }
}

/// A Zenoh peer that joins `endpoint` trusting `ca` and showing `cert`: the session, or
/// Zenoh's error once it gave up (3 s).
fn join(
    endpoint: &str,
    ca: &Path,
    (cert, key): &(PathBuf, PathBuf),
) -> zenoh::Result<zenoh::Session> {
    use zenoh::Wait;
    let mut c = zenoh::Config::default();
    let tls = "transport/link/tls";
    for (k, v) in [
        ("mode", "\"peer\"".to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("listen/endpoints", "[]".into()),
        ("connect/endpoints", format!("[\"{endpoint}\"]")),
        ("connect/timeout_ms", "3000".into()),
        ("connect/exit_on_failure", "true".into()),
        (&format!("{tls}/enable_mtls"), "true".into()),
        (
            &format!("{tls}/root_ca_certificate"),
            format!("{:?}", ca.display().to_string()),
        ),
        (
            &format!("{tls}/connect_certificate"),
            format!("{:?}", cert.display().to_string()),
        ),
        (
            &format!("{tls}/connect_private_key"),
            format!("{:?}", key.display().to_string()),
        ),
    ] {
        c.insert_json5(k, &v).unwrap();
    }
    zenoh::open(c).wait()
}

/// `bridge <side>: <topic> <in|out>: N messages` lines of a bridge's log, by topic and way.
fn forwarded(log: &str) -> std::collections::BTreeMap<String, u64> {
    log.lines()
        .filter_map(|l| {
            let (_, rest) = l.split_once("bridge ")?;
            let (_, rest) = rest.split_once(": ")?;
            let (what, n) = rest.rsplit_once(": ")?;
            Some((what.to_string(), n.strip_suffix(" messages")?.parse().ok()?))
        })
        .collect()
}

/// A free localhost TCP port for Zenoh.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Waits for a result line that `pred` accepts; false on timeout.
fn wait_for(run: &str, pred: impl Fn(&serde_json::Value) -> bool) -> bool {
    let file = fixture().dir.join(run).join("results.jsonl");
    let deadline = Instant::now() + Duration::from_secs(120);
    while Instant::now() < deadline {
        let text = std::fs::read_to_string(&file).unwrap_or_default();
        if text
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .any(|l| pred(&l))
        {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

#[test]
fn a_remote_worker_killed_over_the_bridge_loses_no_job() {
    let run = "bridged";
    let loops = 4;
    // The surviving remote worker's heartbeats cross the bridge (its Zenoh stack unoptimized
    // in this build): with 1 s, a loaded CI run once lost 2 of 88 objects, likely worker 9
    // timed out too and its second attempts gone; 3 s still finds worker 8's death well
    // within the run.
    let cfg = config(
        run,
        "[supervise]\nrestart_workers = false\nworker_timeout_ms = 3000\n",
    );
    edit_config(
        &cfg,
        "[source]\n",
        &format!("[source]\nloops = {loops}\nfps = 4.0\n"),
    );
    edit_config(
        &cfg,
        "[coarse]\n",
        "[coarse]\nworkers = 0\nremote_workers = [8, 9]\n",
    );
    // Host A's run token, for its launch and the bridge that joins it.
    let token = posepipe_ipc::token::format(0x7e57_0000_0000_00a1);
    let (a, b) = (domain("a"), domain("b"));
    let endpoint = format!("tls/127.0.0.1:{}", free_port());
    let pki = Pki::new("run");
    let bridge = bin("posepipe-bridge");
    let bridge = bridge.as_path();
    let worker = bin("posepipe-worker");
    // Host B: its bridge listens, its two workers join through it.
    let b_flags = pki.flags("b");
    let mut b_args = vec![
        "--side",
        "workers",
        "--workers",
        "8,9",
        "--listen",
        &endpoint,
    ];
    b_args.extend(b_flags.iter().map(String::as_str));
    let mut b_bridge = spawn(bridge, &b_args, &cfg, &b);
    let mut w8 = spawn(&worker, &["--id", "8"], &cfg, &b);
    let mut w9 = spawn(&worker, &["--id", "9"], &cfg, &b);
    // Host A: its bridge connects; the run has no worker of its own.
    let mut a_bridge = Command::new(bridge)
        .args(["--side", "host", "--connect", &endpoint])
        .args(pki.flags("a"))
        .arg("--config")
        .arg(&cfg)
        .env(posepipe_ipc::bus::ICEORYX2_CONFIG_ENV, &a)
        .env(posepipe_ipc::token::RUN_TOKEN_ENV, &token)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Before the run: a peer the run's CA signed gets in; one another CA signed does not,
    // whatever it trusts (retried while host B's listener comes up).
    let rogue = Pki::new("rogue");
    let (rogue_leaf, probe_leaf) = (rogue.leaf("rogue"), pki.leaf("probe"));
    let deadline = Instant::now() + Duration::from_secs(60);
    let admitted = loop {
        match join(&endpoint, &pki.ca(), &probe_leaf) {
            Ok(session) => {
                drop(session);
                break Ok(());
            }
            Err(e) if Instant::now() > deadline => break Err(e),
            Err(_) => {}
        }
    };
    let refused = join(&endpoint, &pki.ca(), &rogue_leaf).err();
    let launch = Command::new(bin("posepipe"))
        .arg("launch")
        .arg(&cfg)
        .env(posepipe_ipc::bus::ICEORYX2_CONFIG_ENV, &a)
        .env(posepipe_ipc::token::RUN_TOKEN_ENV, &token)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let answered = wait_for(run, |l| l["worker"] == 8);
    w8.kill().unwrap();
    w8.wait().unwrap();
    let out = launch.wait_with_output().unwrap();
    for p in [&mut w9, &mut a_bridge, &mut b_bridge] {
        unsafe { libc::kill(p.id() as i32, libc::SIGTERM) };
    }
    let logs: Vec<String> = [w9, a_bridge, b_bridge]
        .into_iter()
        .map(|p| String::from_utf8_lossy(&p.wait_with_output().unwrap().stderr).into_owned())
        .collect();
    let stdout = assert_success(&out);
    assert!(
        refused.is_some(),
        "a peer with another CA's certificate joined"
    );
    assert!(admitted.is_ok(), "{admitted:?}: {}", logs[2]);
    assert!(
        answered,
        "worker 8 never answered over the bridge: {logs:?}\n{stdout}"
    );
    let s = summary(run);
    let frames = expected_objects().len() as u64 * loops;
    assert_eq!(s["frames_sent"], frames, "{s}");
    // A lost job once in a few fresh CI runs, never here: what each process said, to tell why.
    let tail = |t: &str| {
        let from = t.len().saturating_sub(6000);
        let from = (from..t.len())
            .find(|&i| t.is_char_boundary(i))
            .unwrap_or(t.len());
        t[from..].to_string()
    };
    let said = format!(
        "launch: {}
worker 9: {}
host bridge: {}
workers bridge: {}",
        tail(&String::from_utf8_lossy(&out.stderr)),
        tail(&logs[0]),
        tail(&logs[1]),
        tail(&logs[2])
    );
    assert_eq!(
        s["lost"], 0,
        "{s}
{said}"
    );
    assert_eq!(
        s["duplicates"], 0,
        "{s}
{said}"
    );
    let lines = results(run);
    assert_eq!(
        lines.len() as u64,
        expected_objects().values().sum::<usize>() as u64 * loops,
        "every object of every frame once: {s}"
    );
    // Every registered object was done on host B; the run went on on worker 9.
    let registered: Vec<_> = lines
        .iter()
        .filter(|l| l["state"] == "dispatched")
        .collect();
    assert!(!registered.is_empty(), "{s}");
    let by = |w: u64| registered.iter().filter(|l| l["worker"] == w).count();
    assert!(by(9) > 0, "{s}");
    assert_eq!(
        by(8) + by(9),
        registered
            .iter()
            .filter(|l| l["status"] != "failed")
            .count()
    );
    assert!(
        registered.iter().filter(|l| l["status"] == "found").count() * 2 > registered.len(),
        "most found: {s}"
    );
    // The bridges logged what they forwarded: what came in on one side the other sent (a
    // heartbeat may be on its way when both stop), nothing was refused or failed.
    let (host, workers) = (forwarded(&logs[1]), forwarded(&logs[2]));
    assert!(host.contains_key("jobs/9 out"), "{logs:?}");
    let way = |k: &str| {
        k.replace(" in", " \0")
            .replace(" out", " in")
            .replace(" \0", " out")
    };
    for (side, other) in [(&host, &workers), (&workers, &host)] {
        for (k, n) in side.iter().filter(|(k, _)| k.ends_with(" in")) {
            assert!(
                other.get(&way(k)).is_some_and(|sent| n <= sent),
                "{k}: {logs:?}"
            );
        }
        assert!(
            !side
                .keys()
                .any(|k| k.starts_with("refused") || k.starts_with("failed")),
            "{logs:?}"
        );
    }
}

#[test]
fn an_open_port_needs_tls() {
    let cfg = config("open_port", "");
    let out = Command::new(bin("posepipe-bridge"))
        .args([
            "--side",
            "workers",
            "--workers",
            "8",
            "--listen",
            "tcp/0.0.0.0:7447",
            "--config",
        ])
        .arg(&cfg)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("tcp/0.0.0.0:7447") && err.contains("refused") && err.contains("tls/"),
        "{err}"
    );
}

#[test]
fn bad_config_is_reported() {
    check_bad_config_is_reported(
        bin("posepipe-bridge"),
        &["--side", "host", "--workers", "1"],
    );
}
