"""Latency of a 640x480 RGB-D frame from a publisher process to a subscriber process, and the codec's cost.

Topology as in ``scout run``: a hub (router session) in this process, the subscriber a peer here, the publisher
a peer in a child process, all on loopback. Latency is measured from just before ``encode`` in the publisher to
just after ``decode`` in the subscriber (one machine, one clock). Targets: p50 < 10 ms, codec < 2 ms.

    python bench/transport.py [--frames 300] [--rate-hz 30]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import keys as K
from common import messages as m
from common.bus import BusConfig, Node
from common.geometry import PinholeIntrinsics, camera_pose
from common.testing import LoopbackBus, RouterSession, wait_until


def make_frame(frame_id: int, *, width: int = 640, height: int = 480) -> m.Frame:
    rng = np.random.default_rng(frame_id)
    return m.Frame(
        frame_id=frame_id, goal_id=0, stamp_s=time.time(),
        T_world_cam=camera_pose(x_m=0.0, y_m=0.0, yaw_rad=0.1, height_m=1.0, pitch_rad=0.2),
        intrinsics=PinholeIntrinsics.from_fov(width=width, height=height, fov_y_rad=1.0),
        rgb=rng.integers(0, 255, (height, width, 3), dtype=np.uint8),
        depth=rng.uniform(0.3, 4.0, (height, width)).astype(np.float32),
    )


def run_publisher(endpoint: str, namespace: str, frames: int, rate_hz: float) -> None:
    bus = BusConfig(mode="peer", connect=[endpoint], namespace=namespace)
    template = make_frame(0)
    with Node("bench-pub", bus) as node:
        pub = node.publisher(K.FRAME, block=True)
        if not wait_until(lambda: pub.has_subscribers, timeout_s=20.0):
            raise SystemExit("no subscriber appeared")
        period = 1.0 / rate_hz
        next_t = time.monotonic()
        for i in range(frames):
            msg = m.Frame(frame_id=i, goal_id=0, stamp_s=time.time(), T_world_cam=template.T_world_cam,
                          intrinsics=template.intrinsics, rgb=template.rgb, depth=template.depth)
            pub.put(msg)
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
        time.sleep(0.5)


def codec_times_ms(iterations: int = 200) -> tuple[list[float], list[float]]:
    frame = make_frame(1)
    enc, dec = [], []
    for _ in range(iterations):
        t0 = time.perf_counter()
        payload = m.encode(frame)
        t1 = time.perf_counter()
        m.decode(m.Frame, payload)
        t2 = time.perf_counter()
        enc.append((t1 - t0) * 1e3)
        dec.append((t2 - t1) * 1e3)
    return enc, dec


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--rate-hz", type=float, default=30.0)
    p.add_argument("--role", choices=["bench", "pub"], default="bench")
    p.add_argument("--endpoint", default="")
    p.add_argument("--namespace", default="")
    args = p.parse_args()
    if args.role == "pub":
        run_publisher(args.endpoint, args.namespace, args.frames, args.rate_hz)
        return

    enc, dec = codec_times_ms()
    codec = np.array(enc) + np.array(dec)
    lb = LoopbackBus()
    latencies_ms: list[float] = []
    lock = threading.Lock()

    def on_frame(msg: m.Frame) -> None:
        dt_ms = (time.time() - msg.stamp_s) * 1e3
        with lock:
            latencies_ms.append(dt_ms)

    with RouterSession(lb), Node("bench-sub", lb.peer_config(), handle_signals=False) as node:
        node.subscribe(K.FRAME, on_frame)
        child = subprocess.Popen([sys.executable, __file__, "--role", "pub", "--endpoint", lb.endpoint,
                                  "--namespace", lb.namespace, "--frames", str(args.frames),
                                  "--rate-hz", str(args.rate_hz)])
        try:
            child.wait(timeout=60 + args.frames / args.rate_hz)
        finally:
            if child.poll() is None:
                child.kill()
    lat = np.array(latencies_ms[5:])  # the first frames include route set-up
    result = {
        "frame_bytes": len(m.encode(make_frame(0))),
        "frames_sent": args.frames,
        "frames_received": len(latencies_ms),
        "rate_hz": args.rate_hz,
        "latency_p50_ms": round(float(np.percentile(lat, 50)), 3),
        "latency_p99_ms": round(float(np.percentile(lat, 99)), 3),
        "encode_p50_ms": round(float(np.median(enc)), 3),
        "decode_p50_ms": round(float(np.median(dec)), 3),
        "codec_p50_ms": round(float(np.median(codec)), 3),
        "codec_p99_ms": round(float(np.percentile(codec, 99)), 3),
    }
    print(f"640x480 RGB-D frame, {result['frame_bytes'] / 1e6:.2f} MB, {args.rate_hz:.0f} Hz, "
          f"{result['frames_received']}/{args.frames} received")
    print(f"publisher -> subscriber latency: p50 {result['latency_p50_ms']} ms, p99 {result['latency_p99_ms']} ms")
    print(f"encode + decode: p50 {result['codec_p50_ms']} ms (encode {result['encode_p50_ms']}, "
          f"decode {result['decode_p50_ms']}), p99 {result['codec_p99_ms']} ms")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
