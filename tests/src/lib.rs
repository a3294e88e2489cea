//! Helpers for the cross-process tests: a small generated dataset with its database and
//! classifier, configs, and the built binaries (the README's test command builds them first:
//! `cargo build --release` shares its build with `cargo test --release`).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::sync::OnceLock;

/// `target/<profile>`, where the binaries of this build are.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test exe");
    exe.parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps/..")
        .to_owned()
}

pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(
        p.exists(),
        "{} missing: run `cargo build --release` first (the README's test command does)",
        p.display()
    );
    p
}

/// A synthetic BOP set (2 test scenes x 2 frames, 12 train views per object), its model
/// database and, when the models are installed, a classifier: built once per test binary.
pub struct Fixture {
    pub dir: PathBuf,
    pub classifier: Option<PathBuf>,
}

pub fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        sweep_stale_fixtures();
        let dir = std::env::temp_dir().join(format!("pp-system-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let data = dir.join("synth");
        posepipe_datasets::synth::generate(
            &data,
            &posepipe_datasets::synth::SynthParams {
                seed: 3,
                train_views: 12,
                test_scenes: 2,
                frames_per_scene: 2,
                noise: true,
                sequence: false,
                touching: false,
            },
        )
        .unwrap();
        let db = posepipe_modeldb::build::from_bop(&data, "train", &Default::default()).unwrap();
        posepipe_modeldb::format::save(dir.join("models.ppdb"), &db).unwrap();
        // The default backbone's model (train-classifier below uses it).
        let models = posepipe_vision::home::home().join("models/efficientnet-lite0-int8.onnx");
        let classifier = if models.exists() {
            let out = Command::new(bin("posepipe"))
                .args(["train-classifier", "--dataset"])
                .arg(&data)
                .arg("--out")
                .arg(dir.join("classifier.json"))
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            Some(dir.join("classifier.json"))
        } else if std::env::var("POSEPIPE_REQUIRE_MODELS").as_deref() == Ok("1") {
            panic!("models missing (run deploy/setup.sh)");
        } else {
            eprintln!("no models installed: the classifier stage runs on ground-truth instances");
            None
        };
        Fixture { dir, classifier }
    })
}

/// Removes the fixture folders of test processes that have exited (each run leaves its own,
/// ~50 MB, for inspection until the next run).
fn sweep_stale_fixtures() {
    let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = name
            .strip_prefix("pp-system-")
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        if pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// `posepipe eval` of `dataset` with the fixture's database (and its classifier, when the
/// models are installed), writing to `out`.
pub fn eval_command(dataset: &Path, out: &Path) -> Command {
    let f = fixture();
    let mut cmd = Command::new(bin("posepipe"));
    cmd.arg("eval")
        .arg("--dataset")
        .arg(dataset)
        .arg("--db")
        .arg(f.dir.join("models.ppdb"))
        .arg("--out")
        .arg(out);
    if let Some(c) = &f.classifier {
        cmd.arg("--classifier").arg(c);
    }
    cmd
}

/// A config for `run` writing to `<fixture>/<run>`; `extra` is appended (TOML).
pub fn config(run: &str, extra: &str) -> PathBuf {
    let f = fixture();
    let classifier = match &f.classifier {
        Some(p) => format!("enabled = true\nmodel = \"{}\"", p.display()),
        None => "enabled = false".into(),
    };
    let text = format!(
        "run = \"{run}\"\n[source]\ndataset = \"{}\"\n[classifier]\n{classifier}\n[coarse]\ndb = \"{}\"\n[sink]\nout = \"{}\"\n{extra}\n",
        f.dir.join("synth").display(),
        f.dir.join("models.ppdb").display(),
        f.dir.join(run).display()
    );
    let path = f.dir.join(format!("{run}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

pub fn launch(config: &Path) -> Output {
    Command::new(bin("posepipe"))
        .arg("launch")
        .arg(config)
        .output()
        .unwrap()
}

pub fn launch_spawn(config: &Path) -> Child {
    launch_command(config).spawn().unwrap()
}

/// A launch of `config` whose run token is `token` (a test's own node can then join it:
/// `Node::with_token`).
pub fn launch_spawn_with_token(config: &Path, token: u64) -> Child {
    launch_command(config)
        .env(
            posepipe_ipc::token::RUN_TOKEN_ENV,
            posepipe_ipc::token::format(token),
        )
        .spawn()
        .unwrap()
}

/// Reads a spawned launch's stdout and stderr as they come (a test that waits on the run
/// while its stages log must not let the pipes fill: the stages would block writing), and
/// gives them, with the exit status, once it ends.
pub struct Drained {
    child: Child,
    out: std::thread::JoinHandle<Vec<u8>>,
    err: std::thread::JoinHandle<Vec<u8>>,
}

impl Drained {
    pub fn new(mut child: Child) -> Drained {
        fn read_all(
            mut r: impl std::io::Read + Send + 'static,
        ) -> std::thread::JoinHandle<Vec<u8>> {
            std::thread::spawn(move || {
                let mut buf = Vec::new();
                let _ = r.read_to_end(&mut buf);
                buf
            })
        }
        let out = read_all(child.stdout.take().expect("piped stdout"));
        let err = read_all(child.stderr.take().expect("piped stderr"));
        Drained { child, out, err }
    }

    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// The launch still runs.
    pub fn running(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }

    pub fn wait(mut self) -> Output {
        let status = self.child.wait().unwrap();
        Output {
            status,
            stdout: self.out.join().unwrap(),
            stderr: self.err.join().unwrap(),
        }
    }
}

fn launch_command(config: &Path) -> Command {
    let mut c = Command::new(bin("posepipe"));
    c.arg("launch")
        .arg(config)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    c
}

/// Waits until the run's sink has written a result line (every stage is up).
pub fn wait_for_results(run: &str) {
    let file = fixture().dir.join(run).join("results.jsonl");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while std::fs::read_to_string(&file).map_or(0, |t| t.lines().count()) == 0 {
        assert!(
            std::time::Instant::now() < deadline,
            "no results within 120 s"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// A camera run's frames from its summary: sent on, and replaced in the camera queue.
pub fn camera_frames(s: &serde_json::Value) -> (u64, u64) {
    let sent = s["frames_sent"].as_u64().unwrap();
    let replaced = s["frames_skipped_by_reason"]["replaced_in_camera_queue"]
        .as_u64()
        .unwrap_or(0);
    (sent, replaced)
}

/// A summary with no object lost and no message refused.
pub fn assert_none_lost_or_refused(s: &serde_json::Value) {
    assert_eq!(s["lost"], 0, "{s}");
    assert!(
        s["refused_messages"]
            .as_object()
            .is_none_or(|m| m.is_empty()),
        "{s}"
    );
}

pub fn summary(run: &str) -> serde_json::Value {
    let path = fixture().dir.join(run).join("summary.json");
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
}

pub fn results(run: &str) -> Vec<serde_json::Value> {
    let path = fixture().dir.join(run).join("results.jsonl");
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Objects per frame in the fixture's test split (every visible object), keyed (scene, im).
pub fn expected_objects() -> std::collections::BTreeMap<(u64, u64), usize> {
    let ds = posepipe_datasets::bop::Dataset::open(fixture().dir.join("synth")).unwrap();
    let mut m = std::collections::BTreeMap::new();
    for sid in ds.scene_ids("test").unwrap() {
        let scene = ds.scene("test", sid).unwrap();
        for (im, f) in &scene.frames {
            m.insert(
                (sid as u64, *im as u64),
                f.objects.iter().filter(|o| o.bbox_visib.is_some()).count(),
            );
        }
    }
    m
}

/// A service binary given a config with a bad value fails with one line naming the file and
/// the field (tests/system/services.rs and the bridge's test call this).
pub fn check_bad_config_is_reported(binary: impl AsRef<Path>, extra_args: &[&str]) {
    let binary = binary.as_ref();
    let dir = std::env::temp_dir().join(format!(
        "pp-svc-{}-{}",
        binary.file_name().unwrap().to_string_lossy(),
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(&path, "[source]\nfps = -1.0\n").unwrap();
    let out = Command::new(binary)
        .arg("--config")
        .arg(&path)
        .args(extra_args)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml") && err.contains("fps"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Replaces `from` by `to` in a config written by [`config`].
pub fn edit_config(path: &Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.contains(from), "{} has no `{from}`", path.display());
    std::fs::write(path, text.replace(from, to)).unwrap();
}

/// Asserts the process succeeded (showing both outputs if not); returns its stdout.
pub fn assert_success(out: &Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// The summary's `stages_ran` of a finished run.
pub fn stages_ran(run: &str) -> Vec<String> {
    summary(run)["stages_ran"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect()
}
