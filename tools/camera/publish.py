#!/usr/bin/env python3
"""Publishes RGB-D frames (numpy arrays) into a posepipe run, as a camera driver would.

A run with `[source] format = "camera"` takes frames on the iceoryx2 service
`posepipe/<run>/camera`: one CameraFrame header and the frame's bytes (colour, then depth as
little-endian u16) per sample. shared/ipc/src/camera.rs is the one description of the layout
and the service's settings; this file mirrors it with ctypes and checks the size.

As a library (your driver gives the arrays):

    from publish import CameraPublisher
    cam = CameraPublisher("myrun", width=640, height=480)
    cam.publish(color, depth, fx=525, fy=525, cx=319.5, cy=239.5, depth_scale_m=0.001)

As a program, it publishes generated frames (a box moving over a floor):

    .posepipe/venv/bin/python tools/camera/publish.py RUN [--frames 90] [--rate 30] [--bgr]

Start the run first: a camera does not wait, and frames published before the run reads the
service are not seen. Needs numpy and iceoryx2 0.10.0 from PyPI (deploy/setup.sh installs both).
"""

import argparse
import ctypes
import os
import sys
import time

import numpy as np
import iceoryx2 as iox2

# shared/ipc/python: the iceoryx2 config rule of posepipe's processes, in one place.
here = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(here, "..", "..", "shared", "ipc", "python"))
from posepipe_iceoryx2 import iceoryx2_config  # noqa: E402

CLOCK_MONOTONIC, CLOCK_REALTIME, CLOCK_DEVICE = 1, 2, 3
RGB8, BGR8 = 1, 2


class CameraFrame(ctypes.Structure):
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("capture_ns", ctypes.c_uint64),
        ("clock", ctypes.c_uint32),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("color_format", ctypes.c_uint32),
        ("intrinsics", ctypes.c_float * 4),  # fx, fy, cx, cy (pixels)
        ("depth_scale_m", ctypes.c_float),
        ("depth_aligned", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32 * 2),
    ]

    @staticmethod
    def type_name() -> str:
        # The name carries the layout version: iceoryx2 refuses another layout at open.
        return "posepipe_CameraFrame_v1"


# The size camera.rs documents; a mismatch means this file and the layout disagree.
assert ctypes.sizeof(CameraFrame) == 64


class CameraPublisher:
    """The camera service of one run, opened with the run's settings (camera.rs)."""

    def __init__(self, run: str, width: int, height: int, queue_depth: int = 2):
        self.width, self.height = width, height
        self.seq = 0
        name = iox2.ServiceName.new(f"posepipe/{run}/camera")
        self.node = iox2.NodeBuilder.new().config(iceoryx2_config()).create(iox2.ServiceType.Ipc)
        service = (
            self.node.service_builder(name)
            .publish_subscribe(iox2.Slice[ctypes.c_uint8])
            .user_header(CameraFrame)
            .max_publishers(64)
            .max_subscribers(2)
            .subscriber_max_borrowed_samples(1)
            .subscriber_max_buffer_size(queue_depth)
            .enable_safe_overflow(True)
            .open_or_create()
        )
        self.publisher = (
            service.publisher_builder()
            .initial_max_slice_len(width * height * 5)
            .create()
        )
        # The run's frame-source sleeps until a notification on the event service of the
        # same name (without one it looks every 2 ms).
        event = (
            self.node.service_builder(name)
            .event()
            .max_listeners(2)
            .max_notifiers(64)
            .open_or_create()
        )
        self.notifier = event.notifier_builder().create()

    def publish(self, color: np.ndarray, depth: np.ndarray, fx: float, fy: float, cx: float,
                cy: float, depth_scale_m: float, bgr: bool = False, capture_ns: int = None,
                clock: int = CLOCK_MONOTONIC) -> int:
        """Publishes one frame: color (H, W, 3) uint8, depth (H, W) uint16 registered to it.
        Returns its sequence number."""
        h, w = self.height, self.width
        if color.shape != (h, w, 3) or color.dtype != np.uint8:
            raise ValueError(f"color must be ({h}, {w}, 3) uint8, got {color.shape} {color.dtype}")
        if depth.shape != (h, w) or depth.dtype != np.uint16:
            raise ValueError(f"depth must be ({h}, {w}) uint16, got {depth.shape} {depth.dtype}")
        n = w * h * 5
        sample = self.publisher.loan_slice_uninit(n)
        header = sample.user_header().contents
        header.seq = self.seq
        header.capture_ns = time.monotonic_ns() if capture_ns is None else capture_ns
        header.clock = clock
        header.width, header.height = w, h
        header.color_format = BGR8 if bgr else RGB8
        header.intrinsics[:] = [fx, fy, cx, cy]
        header.depth_scale_m = depth_scale_m
        header.depth_aligned = 1
        data = np.ctypeslib.as_array(
            ctypes.cast(sample.payload().data_ptr, ctypes.POINTER(ctypes.c_uint8)), shape=(n,))
        data[: w * h * 3] = np.ascontiguousarray(color).reshape(-1)
        data[w * h * 3:] = np.ascontiguousarray(depth).astype("<u2").view(np.uint8).reshape(-1)
        sample.assume_init().send()
        self.notifier.notify()
        self.seq += 1
        return self.seq - 1


def generated(seq: int, w: int, h: int):
    """A floor 1.2 m away with a colour gradient, a red box 1 m away moving to the right."""
    ys, xs = np.mgrid[0:h, 0:w]
    color = np.stack([xs * 255 // w, ys * 255 // h, np.full_like(xs, 120)], -1).astype(np.uint8)
    depth = np.full((h, w), 1200, np.uint16)
    x0 = 200 + (seq * 2) % 200
    color[180:300, x0:x0 + 80] = [200, 40, 40]
    depth[180:300, x0:x0 + 80] = 1000
    return color, depth


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="the run's name (`run` in its launch config)")
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--rate", type=float, default=30.0, help="frames per second")
    ap.add_argument("--bgr", action="store_true", help="publish BGR8 (as many drivers do)")
    args = ap.parse_args()
    if not 0 < args.rate <= 1000:
        print(f"--rate must be in (0, 1000], got {args.rate}", file=sys.stderr)
        return 2
    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    w, h = 640, 480
    cam = CameraPublisher(args.run, w, h)
    start = time.monotonic()
    for i in range(args.frames):
        color, depth = generated(i, w, h)
        if args.bgr:
            color = color[..., ::-1]
        cam.publish(color, depth, 525.0, 525.0, 319.5, 239.5, 0.001, bgr=args.bgr)
        time.sleep(max(0.0, start + (i + 1) / args.rate - time.monotonic()))
    print(f"published {args.frames} frames on posepipe/{args.run}/camera", flush=True)
    time.sleep(0.5)  # a sample lives in the publisher's memory until the run has taken it
    return 0


if __name__ == "__main__":
    sys.exit(main())
