#!/usr/bin/env python3
"""Writes a RealSense recording (.db3) without a camera: librealsense's software device and
recorder fed generated RGB-D frames (publish.py's moving box), with the intrinsics and depth
scale given. For trying realsense.py, and for its test.

    .posepipe/venv/bin/python tools/camera/realsense_record.py OUT.db3 [--frames 30] \\
        [--width 640 --height 480 --fps 30] [--camera fx,fy,cx,cy,depth_scale_m]

Depth and colour share the camera (aligned already), so playing it back through
realsense.py gives the same pixels, intrinsics and depth scale.
"""

import argparse
import sys
import time

import numpy as np
import pyrealsense2 as rs

from publish import generated


def stream(kind, uid, fmt, bpp, w, h, fps, intrinsics):
    s = rs.video_stream()
    s.type, s.index, s.uid = kind, 0, uid
    s.width, s.height, s.fps, s.bpp, s.fmt = w, h, fps, bpp, fmt
    s.intrinsics = intrinsics
    return s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="the recording to write (librealsense wants .db3)")
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--fps", type=int, default=30)
    ap.add_argument("--camera", default="525,525,319.5,239.5,0.001",
                    help="fx,fy,cx,cy,depth_scale_m")
    args = ap.parse_args()
    try:
        fx, fy, cx, cy, scale = (float(v) for v in args.camera.split(","))
    except ValueError:
        print(f"--camera must be fx,fy,cx,cy,depth_scale_m, got {args.camera!r}", file=sys.stderr)
        return 2
    w, h = args.width, args.height
    k = rs.intrinsics()
    k.width, k.height, k.fx, k.fy, k.ppx, k.ppy = w, h, fx, fy, cx, cy
    k.model, k.coeffs = rs.distortion.none, [0.0] * 5
    device = rs.software_device()
    depth_sensor, colour_sensor = device.add_sensor("Depth"), device.add_sensor("Color")
    depth_profile = depth_sensor.add_video_stream(
        stream(rs.stream.depth, 0, rs.format.z16, 2, w, h, args.fps, k))
    colour_profile = colour_sensor.add_video_stream(
        stream(rs.stream.color, 1, rs.format.rgb8, 3, w, h, args.fps, k))
    depth_sensor.add_read_only_option(rs.option.depth_units, scale)
    device.create_matcher(rs.matchers.default)
    try:
        recorder = rs.recorder(args.out, device)
    except RuntimeError as e:
        print(f"realsense_record: {args.out}: {e}", file=sys.stderr)
        return 1
    sensors = ((depth_sensor, depth_profile, 2), (colour_sensor, colour_profile, 3))
    sink = rs.syncer()
    for sensor, profile, _ in sensors:
        sensor.open(profile)
        sensor.start(sink)
    for i in range(args.frames):
        colour, depth = generated(i, w, h)
        for (sensor, profile, bpp), pixels in zip(sensors, (depth, colour)):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = np.ascontiguousarray(pixels), bpp, w * bpp
            f.timestamp, f.frame_number = i * 1000.0 / args.fps, i
            f.domain = rs.timestamp_domain.hardware_clock
            f.profile = profile.as_video_stream_profile()
            sensor.on_video_frame(f)
        time.sleep(0.005)
    for sensor, _, _ in sensors:
        sensor.stop()
        sensor.close()
    del recorder  # closes the file
    print(f"wrote {args.frames} frames ({w}x{h}) to {args.out}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
