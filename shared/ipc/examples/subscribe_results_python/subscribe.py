#!/usr/bin/env python3
"""Reads a live posepipe run's results with the iceoryx2 package from PyPI (0.10.0).

Prints one JSON object per frame (seq, capture time, each object's box, instance, score,
state, status, camera_from_model, fitness, stage times) and a last {"end_of_run": ...} line.
The layout mirrors shared/ipc/src/published.rs (the one description of it).

    python subscribe.py RUN [--depth 64] [--timeout-s 0]
"""

import argparse
import ctypes
import json
import os
import sys
import time

import iceoryx2 as iox2

# shared/ipc/python: the iceoryx2 config rule of posepipe's processes, in one place.
here = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(here, "..", "..", "python"))
from posepipe_iceoryx2 import iceoryx2_config  # noqa: E402

MAX_OBJECTS = 16
STATES = {1: "dispatched", 2: "skipped_cadence", 3: "no_points", 4: "bad_box",
          5: "classified_only", 6: "not_in_database", 7: "unknown", 9: "awaiting_track",
          10: "unclassified"}
EMPTY = {0: None, 1: "no_valid_depth", 2: "no_plane", 3: "nothing_on_surface"}
STATUSES = {0: None, 1: "found", 2: "not_found", 3: "failed", 4: "lost"}


class ObjectResult(ctypes.Structure):
    _fields_ = [
        ("camera_from_model", ctypes.c_double * 16),  # row-major, metres
        ("prepare_ns", ctypes.c_uint64),
        ("coarse_ns", ctypes.c_uint64),
        ("icp_ns", ctypes.c_uint64),
        ("obj_index", ctypes.c_uint32),
        ("obj_id", ctypes.c_uint32),
        ("score", ctypes.c_float),
        ("state", ctypes.c_uint32),
        ("status", ctypes.c_uint32),
        ("view", ctypes.c_uint32),
        ("bbox", ctypes.c_int32 * 4),  # x, y, w, h pixels
        ("inliers", ctypes.c_uint32),
        ("fitness", ctypes.c_float),
        ("rmse_m", ctypes.c_float),
        ("refined", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "posepipe_ObjectResult_v1"


class FrameResult(ctypes.Structure):
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("capture_ns", ctypes.c_uint64),  # CLOCK_MONOTONIC, as time.monotonic_ns()
        ("published_ns", ctypes.c_uint64),
        ("classify_ns", ctypes.c_uint64),
        ("scene_id", ctypes.c_uint32),
        ("im_id", ctypes.c_uint32),
        ("count", ctypes.c_uint32),
        ("overflow", ctypes.c_uint32),
        ("end_of_run", ctypes.c_uint32),
        ("frames", ctypes.c_uint32),
        ("empty", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
        ("objects", ObjectResult * MAX_OBJECTS),
    ]

    @staticmethod
    def type_name() -> str:
        # The name carries the layout version: iceoryx2 refuses another layout at open.
        return "posepipe_FrameResult_v1"


# The sizes published.rs documents; a mismatch means this file and the layout disagree.
assert ctypes.sizeof(ObjectResult) == 208 and ctypes.sizeof(FrameResult) == 3392


def frame_json(f: FrameResult) -> dict:
    objects = []
    for o in f.objects[: min(f.count, MAX_OBJECTS)]:
        objects.append({
            "obj_index": o.obj_index,
            "obj_id": o.obj_id,
            "score": o.score,
            "state": STATES.get(o.state, o.state),
            "status": STATUSES.get(o.status, o.status),
            "bbox": list(o.bbox),
            "camera_from_model": list(o.camera_from_model) if o.status == 1 else None,
            "view": o.view,
            "inliers": o.inliers,
            "fitness": o.fitness,
            "rmse_m": o.rmse_m,
            "refined": bool(o.refined),
            "stage_ms": {"prepare": o.prepare_ns / 1e6, "coarse": o.coarse_ns / 1e6,
                         "icp": o.icp_ns / 1e6},
        })
    return {
        "seq": f.seq,
        "scene_id": f.scene_id,
        "im_id": f.im_id,
        "capture_ns": f.capture_ns,
        "capture_to_publish_ms": (f.published_ns - f.capture_ns) / 1e6 if f.capture_ns else None,
        "classify_ms": f.classify_ns / 1e6,
        "overflow": f.overflow,
        "empty": EMPTY.get(f.empty, f.empty),
        "objects": objects,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="the run's name (`run` in the launch config)")
    ap.add_argument("--depth", type=int, default=64, help="the run's queues.results depth")
    ap.add_argument("--timeout-s", type=float, default=0.0,
                    help="give up after this long without the end of the run (0: never)")
    args = ap.parse_args()

    iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    node = iox2.NodeBuilder.new().config(iceoryx2_config()).create(iox2.ServiceType.Ipc)
    # Created with the run's own settings (published.rs), so the subscriber may start first
    # and see the run's first frame; if the run is up already this opens its service.
    service = (
        node.service_builder(iox2.ServiceName.new(f"posepipe/{args.run}/results"))
        .publish_subscribe(FrameResult)
        .max_publishers(64)
        .max_subscribers(16)
        .subscriber_max_buffer_size(args.depth)
        .enable_safe_overflow(True)
        .open_or_create()
    )
    subscriber = service.subscriber_builder().buffer_size(args.depth).create()
    print(json.dumps({"ready": True}), flush=True)

    started = time.monotonic()
    received = 0
    while True:
        sample = subscriber.receive()
        if sample is None:
            if args.timeout_s and time.monotonic() - started > args.timeout_s:
                print(f"no end of run within {args.timeout_s} s", file=sys.stderr)
                return 1
            try:
                node.wait(iox2.Duration.from_millis(1))
            except iox2.NodeWaitFailure:
                return 0  # Ctrl-C
            continue
        f = sample.payload().contents
        if f.end_of_run:
            print(json.dumps({"end_of_run": True, "frames": f.frames, "received": received}),
                  flush=True)
            return 0
        received += 1
        print(json.dumps(frame_json(f)), flush=True)


if __name__ == "__main__":
    sys.exit(main())
