"""Latency of a 640x480 RGB-D frame from a publisher process to a subscriber process, the codec's cost, and the
ratio to bare Zenoh sending the same bytes.

Topology as in ``scout run``: a hub (router session) in this process, the subscriber a peer here, the publisher
a peer in a child process, all on loopback. Latency is measured from just before ``encode`` in the publisher to
just after ``decode`` in the subscriber (one machine, one clock). The bare run sends the same encoded bytes with a
plain ``zenoh`` publisher (BLOCK congestion control, as SCOUT's frames) to a plain subscriber that takes the payload
as bytes, timed from just before ``put`` to the callback, with the send time in the attachment. All methods run in
alternating rounds on the same hub, so that machine load falls on all alike. A third method in the same rounds,
"bare + codec", is the bare pair with SCOUT's codec on both ends (``encode`` of each frame before ``put``,
``decode`` in the callback): it splits SCOUT's extra time into the codec's share and the ``Node``'s (size checks,
counters, the guarded callback). A fourth, "bare + copy", only joins the frame's arrays into one ``bytes`` before
each put: the one copy any encoder pays with zenoh-python, whose ``put`` takes ``bytes``/``bytearray``/``str``
only (no buffer protocol, no list of buffers; its SHM buffers too), so its ratio is a floor for any codec.
Targets: p50 < 10 ms, codec < 2 ms, SCOUT p50 within 1.2x of bare Zenoh's.

    python bench/transport.py [--frames 300] [--rate-hz 30] [--rounds 2]
"""

from __future__ import annotations

import argparse
import functools
import json
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import keys as K
from common import messages as m
from common.bus import BusConfig, Node
from common.geometry import PinholeIntrinsics, camera_pose
from common.testing import LoopbackBus, RouterSession, wait_until

#: scout: SCOUT's Node on both ends; bare: plain Zenoh sessions, pre-encoded bytes; codec: plain sessions + codec;
#: copy: plain sessions, the publisher joining the frame's two arrays into one bytes object before each put.
METHODS = ("scout", "bare", "codec", "copy")


def make_frame(frame_id: int, *, width: int = 640, height: int = 480) -> m.Frame:
    rng = np.random.default_rng(frame_id)
    return m.Frame(
        frame_id=frame_id, goal_id=0, stamp_s=time.time(),
        T_world_cam=camera_pose(x_m=0.0, y_m=0.0, yaw_rad=0.1, height_m=1.0, pitch_rad=0.2),
        intrinsics=PinholeIntrinsics.from_fov(width=width, height=height, fov_y_rad=1.0),
        rgb=rng.integers(0, 255, (height, width, 3), dtype=np.uint8),
        depth=rng.uniform(0.3, 4.0, (height, width)).astype(np.float32),
    )


def _paced(frames: int, rate_hz: float) -> Iterator[int]:
    """Frame indices at ``rate_hz``, sleeping between them."""
    period = 1.0 / rate_hz
    next_t = time.monotonic()
    for i in range(frames):
        yield i
        next_t += period
        time.sleep(max(0.0, next_t - time.monotonic()))


def run_bare_publisher(bus: BusConfig, frames: int, rate_hz: float, *, method: str = "bare") -> None:
    """The same encoded frame bytes with a plain Zenoh publisher; the send time travels in the attachment.
    ``codec``: each frame is encoded just before its put; ``copy``: its arrays joined (timed from before either)."""
    template = make_frame(0)
    payload = m.encode(template)
    head = payload[:len(payload) - template.rgb.nbytes - template.depth.nbytes]  # same size; never decoded
    with zenoh.open(bus.zenoh_config()) as session:
        pub = session.declare_publisher(K.full_key(bus.robot, K.FRAME),
                                        congestion_control=zenoh.CongestionControl.BLOCK)
        # The stub types matching_status as bool; at run time it is a MatchingStatus with .matching.
        if not wait_until(lambda: bool(pub.matching_status.matching), timeout_s=20.0):  # type: ignore[attr-defined]
            raise SystemExit("no bare subscriber appeared")
        for i in _paced(frames, rate_hz):
            sent_s = time.time()
            if method == "copy":
                payload = b"".join((head, template.rgb.data.cast("B"), template.depth.data.cast("B")))
            elif method == "codec":
                payload = m.encode(m.Frame(frame_id=i, goal_id=0, stamp_s=sent_s, T_world_cam=template.T_world_cam,
                                           intrinsics=template.intrinsics, rgb=template.rgb, depth=template.depth))
            pub.put(payload, attachment=struct.pack("<d", sent_s))
        time.sleep(0.5)
        pub.undeclare()


def run_publisher(endpoint: str, namespace: str, frames: int, rate_hz: float, *, method: str) -> None:
    bus = BusConfig(mode="peer", connect=[endpoint], namespace=namespace)
    if method != "scout":
        run_bare_publisher(bus, frames, rate_hz, method=method)
        return
    template = make_frame(0)
    with Node("bench-pub", bus) as node:
        pub = node.publisher(K.FRAME, block=True)
        if not wait_until(lambda: pub.has_subscribers, timeout_s=20.0):
            raise SystemExit("no subscriber appeared")
        for i in _paced(frames, rate_hz):
            msg = m.Frame(frame_id=i, goal_id=0, stamp_s=time.time(), T_world_cam=template.T_world_cam,
                          intrinsics=template.intrinsics, rgb=template.rgb, depth=template.depth)
            pub.put(msg)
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


def _run_child(lb: LoopbackBus, *, frames: int, rate_hz: float, method: str) -> None:
    cmd = [sys.executable, __file__, "--role", f"{method}-pub", "--endpoint", lb.endpoint,
           "--namespace", lb.namespace, "--frames", str(frames), "--rate-hz", str(rate_hz)]
    child = subprocess.Popen(cmd)
    try:
        child.wait(timeout=60 + frames / rate_hz)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(timeout=10)


def _p(values: list[float], q: float) -> float:
    return round(float(np.percentile(np.array(values), q)), 3)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=300, help="frames per method, split over the rounds")
    p.add_argument("--rate-hz", type=float, default=30.0)
    p.add_argument("--rounds", type=int, default=2, help="alternating SCOUT / bare rounds")
    p.add_argument("--role", choices=["bench", *(f"{x}-pub" for x in METHODS)], default="bench")
    p.add_argument("--endpoint", default="")
    p.add_argument("--namespace", default="")
    args = p.parse_args()
    if args.role != "bench":
        run_publisher(args.endpoint, args.namespace, args.frames, args.rate_hz, method=args.role.split("-")[0])
        return

    enc, dec = codec_times_ms()
    codec = np.array(enc) + np.array(dec)
    lb = LoopbackBus()
    per_round = max(10, args.frames // args.rounds)
    lock = threading.Lock()
    latencies: dict[str, list[float]] = {method: [] for method in METHODS}
    current: list[float] = []

    def on_frame(msg: m.Frame) -> None:
        dt_ms = (time.time() - msg.stamp_s) * 1e3
        with lock:
            current.append(dt_ms)

    def on_bare(sample: zenoh.Sample, *, codec: bool) -> None:
        payload = sample.payload.to_bytes()  # what a receiver needs before it can decode
        attachment = sample.attachment
        if attachment is None or not payload:
            return
        if codec:
            m.decode(m.Frame, payload)
        dt_ms = (time.time() - struct.unpack("<d", attachment.to_bytes())[0]) * 1e3
        with lock:
            current.append(dt_ms)

    bare_key = K.full_key(lb.robot, K.FRAME)
    with RouterSession(lb):
        for _ in range(args.rounds):
            for method in METHODS:
                with lock:
                    current.clear()
                # One receiving session per round, opened for it alone: the router never fans a frame out to
                # another method's subscriber.
                if method == "scout":
                    with Node("bench-sub", lb.peer_config(), handle_signals=False) as node:
                        node.subscribe(K.FRAME, on_frame)
                        _run_child(lb, frames=per_round, rate_hz=args.rate_hz, method=method)
                else:
                    with zenoh.open(lb.peer_config().zenoh_config()) as session:
                        sub = session.declare_subscriber(
                            bare_key, functools.partial(on_bare, codec=method == "codec"))
                        _run_child(lb, frames=per_round, rate_hz=args.rate_hz, method=method)
                        sub.undeclare()
                with lock:
                    latencies[method].extend(current[5:])  # the first frames of a round include route set-up
    scout_ms, bare_ms, codec_ms, copy_ms = (latencies[x] for x in METHODS)
    frames_received = len(scout_ms) + 5 * args.rounds
    scout_p50, bare_p50 = _p(scout_ms, 50), _p(bare_ms, 50)
    result = {
        "frame_bytes": len(m.encode(make_frame(0))),
        "frames_sent": per_round * args.rounds,
        "frames_received": frames_received,
        "rate_hz": args.rate_hz,
        "latency_p50_ms": scout_p50,
        "latency_p99_ms": _p(scout_ms, 99),
        "bare_zenoh_p50_ms": bare_p50,
        "bare_zenoh_p99_ms": _p(bare_ms, 99),
        "ratio_to_bare_p50": round(scout_p50 / bare_p50, 3),
        "bare_with_codec_p50_ms": _p(codec_ms, 50),
        "bare_with_codec_ratio_p50": round(_p(codec_ms, 50) / bare_p50, 3),
        "bare_with_copy_p50_ms": _p(copy_ms, 50),
        "bare_with_copy_ratio_p50": round(_p(copy_ms, 50) / bare_p50, 3),
        "encode_p50_ms": round(float(np.median(enc)), 3),
        "decode_p50_ms": round(float(np.median(dec)), 3),
        "codec_p50_ms": round(float(np.median(codec)), 3),
        "codec_p99_ms": round(float(np.percentile(codec, 99)), 3),
    }
    print(f"640x480 RGB-D frame, {result['frame_bytes'] / 1e6:.2f} MB, {args.rate_hz:.0f} Hz, "
          f"{frames_received}/{result['frames_sent']} received, {args.rounds} alternating rounds")
    print(f"SCOUT publisher -> subscriber: p50 {scout_p50} ms, p99 {result['latency_p99_ms']} ms "
          "(encode to decode)")
    print(f"bare Zenoh, same bytes:        p50 {bare_p50} ms, p99 {result['bare_zenoh_p99_ms']} ms (put to callback)")
    print(f"bare Zenoh + SCOUT's codec:    p50 {result['bare_with_codec_p50_ms']} ms (encode before put, decode in "
          f"the callback): ratio {result['bare_with_codec_ratio_p50']}")
    print(f"bare Zenoh + one copy:         p50 {result['bare_with_copy_p50_ms']} ms (the arrays joined before put, "
          f"the floor of any codec here): ratio {result['bare_with_copy_ratio_p50']}")
    print(f"ratio SCOUT / bare (p50): {result['ratio_to_bare_p50']} (target <= 1.2)")
    print(f"encode + decode: p50 {result['codec_p50_ms']} ms (encode {result['encode_p50_ms']}, "
          f"decode {result['decode_p50_ms']}), p99 {result['codec_p99_ms']} ms")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
