//! Crafted files through the CLI as a user would hand them over, each command under a 4 GiB
//! address-space limit: a clear error naming the file and what is wrong (or, for one bad
//! frame of a dataset, that frame skipped, named and counted), never a panic (exit 101), an
//! abort or a kill (a signal), and a peak RSS under 1 GiB.

use std::io::{Read, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use posepipe_system_tests::*;

const ADDRESS_SPACE: u64 = 4 << 30;
const MAX_RSS_KB: i64 = 1 << 20;

/// How a command ended.
struct Ended {
    code: Option<i32>,
    signal: Option<i32>,
    max_rss_kb: i64,
    stderr: String,
}

/// `posepipe ARGS` under the address-space limit; its exit, peak RSS and stderr.
fn posepipe_limited(args: &[&std::ffi::OsStr]) -> Ended {
    let mut cmd = Command::new(bin("posepipe"));
    cmd.args(args).stdout(Stdio::null()).stderr(Stdio::piped());
    unsafe {
        cmd.pre_exec(|| {
            let limit = libc::rlimit {
                rlim_cur: ADDRESS_SPACE,
                rlim_max: ADDRESS_SPACE,
            };
            if libc::setrlimit(libc::RLIMIT_AS, &limit) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    // Reaped by wait4 below, which also gives its peak RSS.
    #[allow(clippy::zombie_processes)]
    let mut child = cmd.spawn().unwrap();
    let mut err = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    });
    let pid = child.id() as libc::pid_t;
    let deadline = Instant::now() + Duration::from_secs(120);
    let (mut status, mut usage) = (0, unsafe { std::mem::zeroed::<libc::rusage>() });
    loop {
        let r = unsafe { libc::wait4(pid, &mut status, libc::WNOHANG, &mut usage) };
        assert!(r >= 0, "wait4: {}", std::io::Error::last_os_error());
        if r == pid {
            break;
        }
        if Instant::now() > deadline {
            unsafe { libc::kill(pid, libc::SIGKILL) };
            panic!("posepipe {args:?} still running after 120 s");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ended {
        code: libc::WIFEXITED(status).then(|| libc::WEXITSTATUS(status)),
        signal: libc::WIFSIGNALED(status).then(|| libc::WTERMSIG(status)),
        max_rss_kb: usage.ru_maxrss,
        stderr: reader.join().unwrap(),
    }
}

/// Runs `args` and checks it was refused cleanly with every one of `said` in its error.
fn refused(case: &str, args: &[&std::ffi::OsStr], said: &[&str]) {
    ended(case, args, said, false)
}

/// Runs `args`, checks it ended cleanly (`ok`: with success; else refused) with every one of
/// `said` in its log.
fn ended(case: &str, args: &[&std::ffi::OsStr], said: &[&str], ok: bool) {
    let e = posepipe_limited(args);
    let what = format!(
        "{case}: exit {:?}, signal {:?}, RSS {} MiB, stderr:\n{}",
        e.code,
        e.signal,
        e.max_rss_kb >> 10,
        e.stderr
    );
    assert_eq!(e.signal, None, "{what}");
    assert!(e.code.is_some_and(|c| (c == 0) == ok && c != 101), "{what}");
    assert!(!e.stderr.contains("panicked"), "{what}");
    for s in said {
        assert!(e.stderr.contains(s), "expected {s:?}: {what}");
    }
    assert!(e.max_rss_kb < MAX_RSS_KB, "{what}");
    eprintln!(
        "{case}: RSS {} MiB: {}",
        e.max_rss_kb >> 10,
        e.stderr.trim_end().lines().last().unwrap_or("")
    );
}

fn os(s: &Path) -> &std::ffi::OsStr {
    s.as_os_str()
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

#[test]
fn crafted_point_clouds_are_refused_within_bounds() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let header = |fields: &str, size: &str, ty: &str, count: &str, width: u64, data: &str| {
        format!(
            "VERSION .7\nFIELDS {fields}\nSIZE {size}\nTYPE {ty}\nCOUNT {count}\nWIDTH {width}\n\
             HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {width}\nDATA {data}\n"
        )
        .into_bytes()
    };
    let mut compressed = header(
        "x y z",
        "4 4 4",
        "F F F",
        "1 1 1",
        1_000_000_000,
        "binary_compressed",
    );
    // compressed size 8, uncompressed size 12 GB's worth claimed (u32: 4 GB), then 8 bytes.
    compressed.extend(8u32.to_le_bytes());
    compressed.extend(u32::MAX.to_le_bytes());
    compressed.extend([0u8; 8]);
    let cases: Vec<(&str, Vec<u8>, &[&str])> = vec![
        ("count0.pcd", header("x y z", "4 4 4", "F F F", "0 0 0", 1_000_000_000_000, "binary"), &["COUNT 0"]),
        (
            "rgb_count0.pcd",
            header("x y z rgb", "4 4 4 4", "F F F U", "1 1 1 0", 10, "binary"),
            &["`rgb` has COUNT 0"],
        ),
        ("wide.pcd", header("x y z", "4 4 4", "F F F", "1 1 1", 1_000_000_000_000, "binary"), &["wide.pcd"]),
        ("size0.pcd", header("x y z", "0 0 0", "F F F", "1 1 1", 1_000_000_000, "binary"), &["size0.pcd"]),
        ("ascii.pcd", header("x y z", "4 4 4", "F F F", "1 1 1", 1_000_000_000_000, "ascii"), &["ascii.pcd"]),
        ("compressed.pcd", compressed, &["compressed.pcd"]),
        (
            "vertices.ply",
            b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\nproperty float x\n\
              property float y\nproperty float z\nend_header\n\0\0\0\0"
                .to_vec(),
            &["vertices.ply"],
        ),
        (
            "faces.ply",
            b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\n\
              property float y\nproperty float z\nelement face 4000000000\n\
              property list uchar int vertex_indices\nend_header\n\0\0\0\0\0\0\0\0\0\0\0\0\xff"
                .to_vec(),
            &["faces.ply"],
        ),
    ];
    for (name, bytes, said) in &cases {
        let path = write(d, name, bytes);
        let mut expect = said.to_vec();
        expect.push(name);
        refused(name, &["info".as_ref(), os(&path)], &expect);
    }
}

fn tag(ty: u32, data: &[u8]) -> Vec<u8> {
    let mut out = [ty.to_le_bytes(), (data.len() as u32).to_le_bytes()].concat();
    out.extend_from_slice(data);
    out.resize(out.len().div_ceil(8) * 8, 0);
    out
}

#[test]
fn a_mat_file_of_compressed_zeros_is_refused_within_bounds() {
    // UW RGB-D Scenes: `table_1.mat` beside `table_1/`, its one matrix 1 GiB of int8 zeros
    // (about 1 MB compressed), which as f64 values would take 8 GiB.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::create_dir(d.join("table_1")).unwrap();
    let n: usize = 1 << 30;
    let (mi_int8, mi_int32, mi_uint32, mi_matrix, mi_compressed) = (1u32, 5u32, 6u32, 14u32, 15u32);
    let mut head = tag(mi_uint32, &[8, 0, 0, 0, 0, 0, 0, 0]); // mxINT8_CLASS
    head.extend(tag(
        mi_int32,
        &[(n as i32).to_le_bytes(), 1i32.to_le_bytes()].concat(),
    ));
    head.extend(tag(mi_int8, b"bboxes"));
    let body_len = head.len() + 8 + n;
    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
    z.write_all(&mi_matrix.to_le_bytes()).unwrap();
    z.write_all(&(body_len as u32).to_le_bytes()).unwrap();
    z.write_all(&head).unwrap();
    z.write_all(&mi_int8.to_le_bytes()).unwrap();
    z.write_all(&(n as u32).to_le_bytes()).unwrap();
    let zeros = vec![0u8; 1 << 20];
    for _ in 0..(n >> 20) {
        z.write_all(&zeros).unwrap();
    }
    let zipped = z.finish().unwrap();
    let mut file = b"MATLAB 5.0 MAT-file, crafted".to_vec();
    file.resize(124, b' ');
    file.extend_from_slice(&[0, 1, b'I', b'M']);
    file.extend(mi_compressed.to_le_bytes());
    file.extend((zipped.len() as u32).to_le_bytes());
    file.extend(zipped);
    assert!(file.len() < 8 << 20, "{}", file.len());
    write(d, "table_1.mat", &file);
    let out = d.join("features");
    refused(
        "table_1.mat",
        &[
            "features".as_ref(),
            "--dataset".as_ref(),
            os(d),
            "--format".as_ref(),
            "uw-scenes".as_ref(),
            "--out".as_ref(),
            os(&out),
        ],
        &["table_1.mat", "MiB"],
    );
}

/// A copy of the fixture's first test scene (and what eval needs beside it) in `dir`.
fn one_scene(dir: &Path) -> PathBuf {
    let from = fixture().dir.join("synth");
    let to = dir.join("bop");
    let copy = |rel: &str| {
        let (src, dst) = (from.join(rel), to.join(rel));
        std::fs::create_dir_all(dst.parent().unwrap()).unwrap();
        if src.is_dir() {
            std::fs::create_dir_all(&dst).unwrap();
            for e in std::fs::read_dir(&src).unwrap() {
                let e = e.unwrap();
                std::fs::copy(e.path(), dst.join(e.file_name())).unwrap();
            }
        } else {
            std::fs::copy(&src, &dst).unwrap();
        }
    };
    for rel in ["camera.json", "object_names.json", "models"] {
        copy(rel);
    }
    for sub in ["depth", "rgb", "mask_visib"] {
        copy(&format!("test/000000/{sub}"));
    }
    for f in ["scene_camera.json", "scene_gt.json", "scene_gt_info.json"] {
        copy(&format!("test/000000/{f}"));
    }
    to
}

/// A PNG header alone: 16-bit greyscale of `w` x `h`, one empty IDAT.
fn png_header(w: u32, h: u32) -> Vec<u8> {
    let chunk = |ty: &[u8], data: &[u8]| {
        let mut c = (data.len() as u32).to_be_bytes().to_vec();
        c.extend_from_slice(ty);
        c.extend_from_slice(data);
        let crc = crc32fast::hash(&c[4..]);
        c.extend(crc.to_be_bytes());
        c
    };
    let mut ihdr = [w.to_be_bytes(), h.to_be_bytes()].concat();
    ihdr.extend([16, 0, 0, 0, 0]);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend(chunk(b"IHDR", &ihdr));
    png.extend(chunk(
        b"IDAT",
        &[0x78, 0x01, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
    ));
    png.extend(chunk(b"IEND", &[]));
    png
}

/// `posepipe eval` of `dataset` with `db`, refused with `said` in its error.
fn eval_refused(case: &str, dataset: &Path, db: &Path, said: &[&str]) {
    eval_ended(case, dataset, db, said, false);
}

/// `posepipe eval` of `dataset` with `db` (see [`ended`]); its metrics when it succeeded.
fn eval_ended(
    case: &str,
    dataset: &Path,
    db: &Path,
    said: &[&str],
    ok: bool,
) -> Option<serde_json::Value> {
    let out = dataset.with_extension("eval");
    ended(
        case,
        &[
            "eval".as_ref(),
            "--dataset".as_ref(),
            os(dataset),
            "--db".as_ref(),
            os(db),
            "--out".as_ref(),
            os(&out),
        ],
        said,
        ok,
    );
    let metrics = std::fs::read_to_string(out.join("metrics.json")).ok()?;
    Some(serde_json::from_str(&metrics).unwrap())
}

#[test]
fn crafted_dataset_files_and_databases_are_refused_within_bounds() {
    let db = fixture().dir.join("models.ppdb");
    let edit = |name: &str, rel: &str, change: &dyn Fn(&str) -> String| {
        let dir = tempfile::tempdir().unwrap();
        let data = one_scene(dir.path());
        let path = data.join(rel);
        let text = std::fs::read_to_string(&path).unwrap();
        let changed = change(&text);
        assert_ne!(changed, text, "{name}: the edit changed nothing");
        std::fs::write(&path, changed).unwrap();
        (dir, data)
    };
    // A 16000 x 16000 16-bit depth image in 100 bytes (488 MiB decoded, the camera's
    // 640x480): that frame skipped and named, the scene's other frame evaluated.
    {
        let dir = tempfile::tempdir().unwrap();
        let data = one_scene(dir.path());
        let depth = data.join("test/000000/depth/000000.png");
        std::fs::write(&depth, png_header(16000, 16000)).unwrap();
        let said = ["000000.png", "16000x16000", "skipped"];
        let m = eval_ended("huge depth", &data, &db, &said, true).unwrap();
        assert_eq!(m["run"]["frames"], 1, "{m}");
    }
    let first_key = |text: &str, key: &str, value: &str| -> String {
        let at = text.find(&format!("\"{key}\"")).unwrap();
        let start = at + text[at..].find(':').unwrap() + 1;
        let end = start + text[start..].find([',', '}']).unwrap();
        format!("{} {value}{}", &text[..start], &text[end..])
    };
    type Edit<'a> = &'a dyn Fn(&str) -> String;
    let cases: [(&str, &str, Edit, &[&str]); 3] = [
        (
            "obj_id 2^32+10",
            "test/000000/scene_gt.json",
            &|t: &str| first_key(t, "obj_id", "4294967306"),
            &["scene_gt.json", "4294967306"],
        ),
        (
            "depth_scale 0",
            "test/000000/scene_camera.json",
            &|t: &str| first_key(t, "depth_scale", "0.0"),
            &["scene_camera.json", "depth_scale"],
        ),
        (
            "depth_scale -1",
            "test/000000/scene_camera.json",
            &|t: &str| first_key(t, "depth_scale", "-1.0"),
            &["scene_camera.json", "depth_scale"],
        ),
    ];
    for (name, rel, change, said) in cases {
        let (_dir, data) = edit(name, rel, change);
        eval_refused(name, &data, &db, said);
    }
    // A zero focal length in cam_K.
    let (_dir, data) = edit("cam_K", "test/000000/scene_camera.json", &|t: &str| {
        let at = t.find("\"cam_K\"").unwrap();
        let open = at + t[at..].find('[').unwrap() + 1;
        let comma = open + t[open..].find(',').unwrap();
        format!("{}0.0{}", &t[..open], &t[comma..])
    });
    eval_refused("cam_K fx 0", &data, &db, &["scene_camera.json", "cam_K"]);
    // Databases whose CRC is right over wrong values: a NaN point, an infinite voxel.
    let good = posepipe_modeldb::format::load(&db).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut nan = good.clone();
    nan.objects[0].views[0].fine.points[0][0] = f32::NAN;
    let mut voxel = good.clone();
    voxel.prepare.voxel_m = f64::INFINITY;
    for (name, bad, why) in [
        ("nan.ppdb", &nan, "not finite"),
        ("voxel.ppdb", &voxel, "voxel inf"),
    ] {
        let path = write(dir.path(), name, &posepipe_modeldb::format::encode(bad));
        let data = one_scene(dir.path());
        eval_refused(name, &data, &path, &[name, why]);
    }
}
