//! One hop of a 640x480 RGB-D frame (RGB8 + depth u16 = 1.5 MB) between two processes:
//! iceoryx2 zero-copy against copying it over a Unix domain socket, same run, same machine.
//! The reader busy-polls and takes the monotonic time at receipt; the writer stamps the time
//! just before sending, so each sample is one-way latency. For iceoryx2 two spans:
//! `send -> receive` (the frame already in shared memory, as the frame-source writes it) and
//! `fill + send -> receive` (copying the frame into the loaned sample first); and the hop to a
//! reader that is a [`Stage`] asleep in `Node::run` between frames, as every stage process
//! is, woken by the writer's notification. Also the cost of the per-frame trace (one
//! CLOCK_MONOTONIC read per point).
//!
//!     cargo run --release -p posepipe-bench --example bench_hop [FRAMES]

use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::{Command, Stdio};
use std::time::Duration;

use posepipe_ipc::clock::now_ns;
use posepipe_ipc::msg::{FrameHeader, Point, Trace, POINTS};
use posepipe_ipc::node::{SliceInput, SliceOutput};
use posepipe_ipc::{topics, BusError, Node, Policy, Queue, Stage};

const W: u32 = 640;
const H: u32 = 480;
const LEN: usize = (W * H * 5) as usize;

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[(((p / 100.0) * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1]
}

fn child_iox(run: &str, n: usize) {
    let node = Node::new(run, "reader").unwrap();
    let input = node
        .input(&topics::frames(Queue::new(4, Policy::Block)))
        .unwrap();
    println!("ready");
    let mut lat = Vec::with_capacity(n);
    let mut lat_fill = Vec::with_capacity(n);
    while lat.len() < n {
        if let Some(s) = input.recv().unwrap() {
            let t = now_ns();
            let h = s.header();
            std::hint::black_box(s.payload()[LEN - 1]);
            lat.push((t - h.trace.t_ns[Point::SourceSent as usize]) as f64 / 1e3);
            lat_fill.push((t - h.trace.t_ns[Point::Capture as usize]) as f64 / 1e3);
        }
    }
    println!("{}", serde_json_line(&lat, &lat_fill));
}

/// A reader asleep in the run loop between frames: the latency is the wake-up's too.
struct Woken {
    input: SliceInput<FrameHeader, u8>,
    lat: Vec<f64>,
    n: usize,
}

impl Stage for Woken {
    type Event = f64;
    type Error = BusError;
    fn next_event(&mut self) -> Result<Option<f64>, BusError> {
        Ok(self.input.recv()?.map(|s| {
            let t = now_ns();
            (t - s.header().trace.t_ns[Point::SourceSent as usize]) as f64 / 1e3
        }))
    }
    fn handle(&mut self, us: f64) -> Result<(), BusError> {
        self.lat.push(us);
        Ok(())
    }
    fn finished(&self) -> bool {
        self.lat.len() >= self.n
    }
}

fn child_wake(run: &str, n: usize) {
    let node = Node::new(run, "reader").unwrap();
    let input = node
        .input(&topics::frames(Queue::new(4, Policy::Block)))
        .unwrap();
    let mut stage = Woken {
        input,
        lat: Vec::with_capacity(n),
        n,
    };
    // Node::run announces `ready` on stdout.
    node.run(&mut stage).unwrap();
    println!("{}", serde_json_line(&stage.lat, &[]));
}

/// Starts `mode`'s reader, sends it `n` frames one at a time, returns its two latency lists.
fn iceoryx2_hops(mode: &str, n: usize, frame: &[u8]) -> (Vec<f64>, Vec<f64>) {
    let exe = std::env::current_exe().unwrap();
    let run = format!("hop{}{mode}", std::process::id());
    let node = Node::new(&run, "writer").unwrap();
    // The frame-source's port: a fixed segment sized for its frames.
    let topic = topics::frames(Queue::new(4, Policy::Block)).fixed_len(LEN);
    let output: SliceOutput<FrameHeader, u8> = node.output(&topic).unwrap();
    let mut child = Command::new(&exe)
        .args([mode, &run, &n.to_string()])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    std::io::BufRead::read_line(&mut out, &mut line).unwrap();
    std::thread::sleep(Duration::from_millis(100));
    for seq in 0..n as u64 {
        let t_fill = now_ns();
        let mut h = FrameHeader {
            seq,
            width: W,
            height: H,
            intrinsics: [525.0, 525.0, 319.5, 239.5],
            depth_scale_m: 0.001,
            ..Default::default()
        };
        h.trace.t_ns[Point::Capture as usize] = t_fill;
        output
            .send_copy_with(h, frame, |h| {
                h.trace.t_ns[Point::SourceSent as usize] = now_ns();
            })
            .unwrap();
        std::thread::sleep(Duration::from_millis(2)); // one frame at a time: latency, not queueing
    }
    line.clear();
    std::io::BufRead::read_line(&mut out, &mut line).unwrap();
    child.wait().unwrap();
    parse(line.trim())
}

fn child_uds(path: &str, n: usize) {
    let mut s = UnixStream::connect(path).unwrap();
    let mut buf = vec![0u8; 8 + LEN];
    let mut lat = Vec::with_capacity(n);
    for _ in 0..n {
        s.read_exact(&mut buf).unwrap();
        let t = now_ns();
        let sent = u64::from_le_bytes(buf[..8].try_into().unwrap());
        lat.push((t - sent) as f64 / 1e3);
        s.write_all(&[1]).unwrap();
    }
    println!("{}", serde_json_line(&lat, &[]));
}

fn serde_json_line(a: &[f64], b: &[f64]) -> String {
    let f = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.3}"))
            .collect::<Vec<_>>()
            .join(",")
    };
    format!("{}|{}", f(a), f(b))
}

fn parse(line: &str) -> (Vec<f64>, Vec<f64>) {
    let (a, b) = line.split_once('|').unwrap();
    let p = |s: &str| {
        s.split(',')
            .filter(|x| !x.is_empty())
            .map(|x| x.parse().unwrap())
            .collect()
    };
    (p(a), p(b))
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    match args.get(1).map(String::as_str) {
        Some("child-iox") => return child_iox(&args[2], args[3].parse().unwrap()),
        Some("child-uds") => return child_uds(&args[2], args[3].parse().unwrap()),
        Some("child-wake") => return child_wake(&args[2], args[3].parse().unwrap()),
        _ => {}
    }
    let n: usize = args.get(1).map(|s| s.parse().unwrap()).unwrap_or(500);
    let exe = std::env::current_exe().unwrap();
    let frame: Vec<u8> = (0..LEN).map(|i| (i * 31 % 251) as u8).collect();

    // iceoryx2: a busy-polling reader, then a stage asleep in its run loop.
    let (mut iox, mut iox_fill) = iceoryx2_hops("child-iox", n, &frame);
    let (mut woken, _) = iceoryx2_hops("child-wake", n, &frame);

    // Unix domain socket: the same bytes, written and read in full.
    let path = std::env::temp_dir().join(format!("pp-hop-{}.sock", std::process::id()));
    let _ = std::fs::remove_file(&path);
    let listener = UnixListener::bind(&path).unwrap();
    let mut child = Command::new(&exe)
        .args(["child-uds", path.to_str().unwrap(), &n.to_string()])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let (mut sock, _) = listener.accept().unwrap();
    let mut msg = vec![0u8; 8 + LEN];
    msg[8..].copy_from_slice(&frame);
    let mut ack = [0u8; 1];
    for _ in 0..n {
        let t = now_ns();
        msg[..8].copy_from_slice(&t.to_le_bytes());
        sock.write_all(&msg).unwrap();
        sock.read_exact(&mut ack).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    let mut text = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut text)
        .unwrap();
    child.wait().unwrap();
    let _ = std::fs::remove_file(&path);
    let (mut uds, _) = parse(text.trim());

    // Trace cost: one clock read per point.
    let reps = 200_000;
    let mut tr = Trace::default();
    let t = now_ns();
    for _ in 0..reps {
        for p in Point::ALL {
            tr.mark(p);
        }
        std::hint::black_box(&tr);
    }
    let per_frame_ns = (now_ns() - t) as f64 / reps as f64;

    println!(
        "one hop of a 640x480 RGB-D frame ({:.2} MB), {n} frames, microseconds",
        LEN as f64 / 1e6
    );
    println!("{:34} {:>9} {:>9} {:>9}", "", "median", "p99", "max");
    let row = |name: &str, v: &mut Vec<f64>| {
        let (m, p, x) = (pct(v, 50.0), pct(v, 99.0), pct(v, 100.0));
        println!("{name:34} {m:9.1} {p:9.1} {x:9.1}");
        (m, p)
    };
    let (a, ap) = row("iceoryx2 send -> receive", &mut iox);
    let (b, bp) = row("iceoryx2 fill + send -> receive", &mut iox_fill);
    row("iceoryx2 send -> a sleeping stage", &mut woken);
    let (c, cp) = row("unix socket write -> read", &mut uds);
    println!(
        "ratio socket / iceoryx2: median {:.0}x (p99 {:.0}x); with the fill {:.1}x (p99 {:.1}x)",
        c / a,
        cp / ap,
        c / b,
        cp / bp
    );
    println!("trace: {POINTS} clock reads per frame = {per_frame_ns:.0} ns per frame");
}
