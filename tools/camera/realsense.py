#!/usr/bin/env python3
"""Publishes an Intel RealSense camera, or a recording of one, into a posepipe run.

A live D4xx camera (depth aligned to colour, intrinsics and depth scale from the device):

    .posepipe/venv/bin/python tools/camera/realsense.py --run RUN [--serial S] \\
        [--width 640 --height 480 --fps 30] [--bgr]

A recording played back as the camera would (librealsense's playback device; current
releases record `.db3`, older ones `.bag`), at its own pace or, with --no-realtime, as fast
as this script publishes:

    .posepipe/venv/bin/python tools/camera/realsense.py --run RUN --bag FILE.db3

The run has `[source] format = "camera"` and `source.frame_size` of the colour stream; start
it first (a camera does not wait). Capture times: a live camera's global or system time is
Unix time (clock 2), its hardware clock the device's own (clock 3); a played-back frame is
stamped when it is published (clock 1), since its recorded times are another session's.
Needs pyrealsense2 (deploy/setup.sh installs it, and libusb-1.0 when run as root), numpy and
iceoryx2 0.10.0.
"""

import argparse
import sys
import time

import numpy as np
import pyrealsense2 as rs

from publish import CLOCK_DEVICE, CLOCK_MONOTONIC, CLOCK_REALTIME, CameraPublisher, iox2


def start(args):
    """The started pipeline, whether it plays a file, and the depth scale (m per unit)."""
    config = rs.config()
    if args.bag:
        config.enable_device_from_file(args.bag, repeat_playback=False)
    else:
        if args.serial:
            config.enable_device(args.serial)
        config.enable_stream(rs.stream.depth, args.width, args.height, rs.format.z16, args.fps)
        colour = rs.format.bgr8 if args.bgr else rs.format.rgb8
        config.enable_stream(rs.stream.color, args.width, args.height, colour, args.fps)
    pipeline = rs.pipeline()
    profile = pipeline.start(config)
    device = profile.get_device()
    if args.bag:
        device.as_playback().set_real_time(not args.no_realtime)
    return pipeline, bool(args.bag), device.first_depth_sensor().get_depth_scale()


def capture(frame, played: bool):
    """(capture_ns, clock) of a frame."""
    if played:
        return time.monotonic_ns(), CLOCK_MONOTONIC
    domain = frame.get_frame_timestamp_domain()
    ns = int(frame.get_timestamp() * 1e6)  # librealsense: milliseconds
    if domain in (rs.timestamp_domain.global_time, rs.timestamp_domain.system_time):
        return ns, CLOCK_REALTIME
    return ns, CLOCK_DEVICE


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="the run's name (`run` in its launch config)")
    ap.add_argument("--bag", help="play this recording (.db3 or .bag) instead of a camera")
    ap.add_argument("--serial", help="the camera's serial number (default: the first found)")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--fps", type=int, default=30)
    ap.add_argument("--bgr", action="store_true", help="ask a live camera for BGR8 colour")
    ap.add_argument("--frames", type=int, default=0, help="stop after this many (0: never)")
    ap.add_argument("--no-realtime", action="store_true",
                    help="play a recording as fast as it is published, not at its own pace")
    args = ap.parse_args()
    if args.bag and (args.serial or args.bgr):
        print("--serial and --bgr are for a live camera, not with --bag", file=sys.stderr)
        return 2
    if args.no_realtime and not args.bag:
        print("--no-realtime is for a recording (--bag)", file=sys.stderr)
        return 2
    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    try:
        pipeline, played, depth_scale = start(args)
    except RuntimeError as e:
        print(f"realsense: {args.bag or 'camera'}: {e}", file=sys.stderr)
        return 1
    align = rs.align(rs.stream.color)
    cam, published, incomplete, warned = None, 0, 0, False
    # librealsense drops frames this script did not take in time (a gap in the colour
    # stream's frame numbers): counted, since the run never sees them.
    next_number, dropped = None, 0
    try:
        while args.frames == 0 or published < args.frames:
            ok, frames = pipeline.try_wait_for_frames(2000 if played else 5000)
            if not ok:
                if played:
                    break  # the end of the recording
                print("realsense: no frames from the camera in 5 s", file=sys.stderr)
                return 1
            frames = align.process(frames)
            depth, colour = frames.get_depth_frame(), frames.get_color_frame()
            if not depth or not colour:
                incomplete += 1
                continue
            stream = colour.profile.as_video_stream_profile()
            fmt = stream.format()
            if fmt not in (rs.format.rgb8, rs.format.bgr8):
                print(f"realsense: colour format {fmt}: posepipe takes rgb8 or bgr8",
                      file=sys.stderr)
                return 1
            k = stream.intrinsics
            if not warned and any(abs(c) > 1e-6 for c in k.coeffs):
                print(f"realsense: colour distortion {k.model} {list(k.coeffs)} is ignored "
                      "(posepipe takes a pinhole camera)", file=sys.stderr)
                warned = True
            if cam is None:
                cam = CameraPublisher(args.run, k.width, k.height)
            number = colour.get_frame_number()
            if next_number is not None and number > next_number:
                dropped += number - next_number
            next_number = number + 1
            capture_ns, clock = capture(colour, played)
            cam.publish(np.asanyarray(colour.get_data()), np.asanyarray(depth.get_data()),
                        k.fx, k.fy, k.ppx, k.ppy, depth_scale, bgr=fmt == rs.format.bgr8,
                        capture_ns=capture_ns, clock=clock)
            published += 1
    except KeyboardInterrupt:
        pass
    finally:
        pipeline.stop()
    if cam is not None:
        time.sleep(0.5)  # a sample lives in the publisher's memory until the run has taken it
    print(f"published {published} frames on posepipe/{args.run}/camera"
          f" ({incomplete} without both depth and colour, {dropped} dropped by librealsense"
          f" before they were taken), depth scale {depth_scale:.6g} m", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
