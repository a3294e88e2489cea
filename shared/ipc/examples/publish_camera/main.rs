//! Publishes RGB-D frames on a run's camera service, as your own camera driver would: one
//! `CameraFrame` header (`posepipe_ipc::camera`: the layout, field by field) and the frame's
//! colour then depth bytes per sample. The frames here are generated (a colour gradient over a
//! floor 1.2 m away, a box standing on it); a driver fills the same buffer from its device.
//!
//! Usage: publish_camera RUN [FRAMES] [RATE_HZ]  (default 90 frames at 30 Hz; start the run
//! first: a camera does not wait, and frames published before the run reads are not seen).

use std::time::{Duration, Instant};

use posepipe_ipc::camera::{CameraFrame, CaptureClock, ColorFormat};
use posepipe_ipc::{clock, topics, BusError, Node, Policy, Queue};

const WIDTH: u32 = 640;
const HEIGHT: u32 = 480;
const INTRINSICS: [f32; 4] = [525.0, 525.0, 319.5, 239.5];

/// Frame `seq`: RGB8 then depth in millimetres (u16 LE), a box moving slowly to the right.
fn fill(payload: &mut [u8], seq: u64) {
    let (w, h) = (WIDTH as usize, HEIGHT as usize);
    let (colour, depth) = payload.split_at_mut(w * h * 3);
    let box_x = 200 + (seq as usize * 2) % 200;
    for y in 0..h {
        for x in 0..w {
            let on_box = (box_x..box_x + 80).contains(&x) && (180..300).contains(&y);
            let px = &mut colour[(y * w + x) * 3..][..3];
            px.copy_from_slice(&if on_box {
                [200, 40, 40]
            } else {
                [(x * 255 / w) as u8, (y * 255 / h) as u8, 120]
            });
            let mm: u16 = if on_box { 1000 } else { 1200 };
            depth[(y * w + x) * 2..][..2].copy_from_slice(&mm.to_le_bytes());
        }
    }
}

fn main() -> Result<(), BusError> {
    let args: Vec<String> = std::env::args().collect();
    let run = args.get(1).map_or("demo", String::as_str);
    let frames: u64 = args.get(2).and_then(|a| a.parse().ok()).unwrap_or(90);
    let rate: f64 = args
        .get(3)
        .and_then(|a| a.parse().ok())
        .filter(|r: &f64| *r > 0.0)
        .unwrap_or(30.0);
    let node = Node::new(run, "camera")?;
    // The run's settings for the service (`queues.camera`, default depth 2, drop-oldest).
    let out = node.output(&topics::camera(Queue::new(2, Policy::DropOldest)))?;
    let mut payload = vec![0u8; (WIDTH * HEIGHT * 5) as usize];
    let start = Instant::now();
    let mut published = 0;
    for seq in 0..frames {
        fill(&mut payload, seq);
        let header = CameraFrame {
            seq,
            capture_ns: clock::now_ns(),
            clock: CaptureClock::Monotonic as u32,
            width: WIDTH,
            height: HEIGHT,
            color_format: ColorFormat::Rgb8 as u32,
            intrinsics: INTRINSICS,
            depth_scale_m: 0.001,
            depth_aligned: 1,
            ..Default::default()
        };
        out.send(header, &payload)?;
        published += 1;
        let next = start + Duration::from_secs_f64((seq + 1) as f64 / rate);
        if !node.tick(next.saturating_duration_since(Instant::now())) {
            break; // Ctrl-C
        }
    }
    println!("published {published} frames on posepipe/{run}/camera");
    // A sample lives in the publisher's memory: stay until the run has taken the last one.
    node.tick(Duration::from_millis(500));
    Ok(())
}
