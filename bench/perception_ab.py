"""Old against new code of the perception pipeline, interleaved frame by frame, with their outputs compared.

    PYTHONPATH=. OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/perception_ab.py --frames FRAMES --views 2 \
        --a /path/to/old/checkout --b . [--set-a key=value ...] [--set-b key=value ...]

Two worker processes, one per checkout (``--a``, ``--b``: the folder put first on its PYTHONPATH), build the
configured ``embedded`` Perceiver (``PerceptionConfig`` defaults plus ``--set-*`` overrides) for each cached scene
(``bench/perception.py --render-frames``) and time ``Perceiver.process`` on its first ``--views`` frames. The
driver hands each frame to both, one after the other (the first alternates), so a shared machine's load hits both
alike and neither runs while the other is timed (CPU time per frame, all threads, is reported too: on a busy
machine it is steadier than wall time). For every frame it compares the observations: same count, boxes
and masks; max abs difference of f_vis, label_scores, f_text, support points and view_quality. Prints the load
average before and after, median and p90 ms per frame of each, and one line of JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

FIELDS = ("f_vis", "label_scores", "f_text", "points")


def load_frames(folder: str, views: int) -> list[tuple[dict, list]]:
    """(meta, frames) per cached scene file, the first ``views`` frames of each (numpy only, no simulator)."""
    from common.geometry import PinholeIntrinsics
    from common.messages import Frame

    out = []
    for f in sorted(Path(folder).glob("*.npz")):
        with np.load(f, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            w, h, fx, fy, cx, cy = z["K"].tolist()
            k = PinholeIntrinsics(width=int(w), height=int(h), fx=fx, fy=fy, cx=cx, cy=cy)
            n = min(views, len(z["T"]))
            out.append((meta, [Frame(frame_id=i, goal_id=0, stamp_s=float(i), T_world_cam=z["T"][i], intrinsics=k,
                                     rgb=z["rgb"][i], depth=z["depth"][i]) for i in range(n)]))
    return out


def worker(folder: str, views: int, overrides: dict, fd: int) -> None:
    """Serve frames: read "scene frame" lines on stdin, write each frame's ``Observations`` (the bus's encoding,
    after its length and times) to ``fd``."""
    from common.messages import encode
    from services.perception.backends import build_perceiver
    from services.perception.config import PerceptionConfig
    from services.perception.text import MiniLMEncoder

    out = os.fdopen(fd, "wb")
    scenes = load_frames(folder, views)
    encoder = MiniLMEncoder()
    built: tuple[int, object] | None = None
    for line in sys.stdin:
        si, fi = (int(v) for v in line.split())
        meta, frames = scenes[si]
        if built is None or built[0] != si:
            p = build_perceiver(PerceptionConfig(vocabulary=meta["vocabulary"], **overrides), encoder=encoder)
            p.warm_up()
            built = (si, p)
        p = built[1]
        t0, c0 = time.perf_counter(), time.process_time()
        obs = p.process(frames[fi])  # type: ignore[attr-defined]
        ms, cpu_ms = 1000 * (time.perf_counter() - t0), 1000 * (time.process_time() - c0)
        blob = encode(obs)  # the bus's own codec (no pickle), which both checkouts share (schema 2)
        out.write(struct.pack("<Qdd", len(blob), ms, cpu_ms) + blob)
        out.flush()


def start(tree: str, args: argparse.Namespace, sets: list[str]) -> subprocess.Popen:
    """A worker process with ``tree`` first on its PYTHONPATH; its results come on a pipe of their own."""
    r, w = os.pipe()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(tree).resolve()), os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, __file__, "--worker", str(w), "--frames", args.frames, "--views", str(args.views)]
    for s in sets:
        cmd += ["--set", s]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, env=env, text=True, pass_fds=(w,))
    os.close(w)
    proc.result_pipe = os.fdopen(r, "rb")  # type: ignore[attr-defined]
    return proc


def ask(proc: subprocess.Popen, si: int, fi: int) -> dict:
    """One frame's outputs from a worker."""
    from common.messages import Observations, decode

    assert proc.stdin is not None
    proc.stdin.write(f"{si} {fi}\n")
    proc.stdin.flush()
    pipe = proc.result_pipe  # type: ignore[attr-defined]
    head = pipe.read(struct.calcsize("<Qdd"))
    if len(head) < struct.calcsize("<Qdd"):
        raise SystemExit(f"worker {proc.args} ended (rc {proc.wait()})")
    n, ms, cpu_ms = struct.unpack("<Qdd", head)
    obs = decode(Observations, pipe.read(n))
    return {"ms": ms, "cpu_ms": cpu_ms,
            "obs": [{"bbox": o.bbox_xyxy, "mask": o.mask, "label": o.label, "view_quality": o.view_quality,
                     **{k: getattr(o, k) for k in FIELDS}} for o in obs.observations]}


def compare(a: list[dict], b: list[dict], diff: dict) -> bool:
    """Update the max abs differences in ``diff``; False when the observations differ in count, boxes or masks."""
    if len(a) != len(b):
        return False
    same = True
    for oa, ob in zip(a, b, strict=True):
        if not (np.array_equal(oa["bbox"], ob["bbox"]) and np.array_equal(oa["mask"], ob["mask"])):
            same = False
            continue
        diff["label"] = max(diff.get("label", 0), int(oa["label"] != ob["label"]))
        diff["view_quality"] = max(diff.get("view_quality", 0.0), abs(oa["view_quality"] - ob["view_quality"]))
        for k in FIELDS:
            d = float(np.abs(oa[k].astype(np.float64) - ob[k]).max()) if oa[k].shape == ob[k].shape else np.inf
            diff[k] = max(diff.get(k, 0.0), d)
    return same


def load_average() -> str:
    """The 1/5/15-minute load averages."""
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", required=True, help="folder of cached frames (bench/perception.py --render-frames)")
    ap.add_argument("--views", type=int, default=2, help="first frames of each scene")
    ap.add_argument("--a", default=None, help="checkout of the old code")
    ap.add_argument("--b", default=".", help="checkout of the new code")
    ap.add_argument("--set-a", action="append", default=[], help="PerceptionConfig override of a (key=value)")
    ap.add_argument("--set-b", action="append", default=[], help="PerceptionConfig override of b (key=value)")
    ap.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)  # its result pipe's fd
    ap.add_argument("--set", action="append", default=[], help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        sys.stdout = sys.stderr  # library chatter must not mix with anything
        overrides = {}
        for item in args.set:
            key, _, val = item.partition("=")
            try:
                overrides[key] = json.loads(val)
            except json.JSONDecodeError:
                overrides[key] = val
        worker(args.frames, args.views, overrides, args.worker)
        return
    if args.a is None:
        raise SystemExit("--a (the old checkout) is required")
    n_per = [len(fr) for _, fr in load_frames(args.frames, args.views)]
    load0 = load_average()
    procs = {"a": start(args.a, args, args.set_a), "b": start(args.b, args, args.set_b)}
    times: dict[str, list[float]] = {"a": [], "b": []}
    cpu: dict[str, list[float]] = {"a": [], "b": []}
    diff: dict = {}
    mismatched = 0
    k = 0
    try:
        for si, n in enumerate(n_per):
            for fi in range(n):
                order = ("a", "b") if k % 2 == 0 else ("b", "a")
                res = {name: ask(procs[name], si, fi) for name in order}
                k += 1
                for name in ("a", "b"):
                    times[name].append(res[name]["ms"])
                    cpu[name].append(res[name]["cpu_ms"])
                mismatched += int(not compare(res["a"]["obs"], res["b"]["obs"], diff))
            print(f"scene {si}: a {np.median(times['a']):.0f} ms, b {np.median(times['b']):.0f} ms (medians so far)",
                  flush=True)
    finally:
        for p in procs.values():
            assert p.stdin is not None
            p.stdin.close()
            p.wait()
    summary = {name: {"median_ms": round(float(np.median(t)), 1), "p90_ms": round(float(np.percentile(t, 90)), 1),
                      "cpu_median_ms": round(float(np.median(cpu[name])), 1), "frames": len(t)}
               for name, t in times.items()}
    summary |= {"frames_with_different_observations": mismatched, "max_abs_diff": diff,
                "load_average_before": load0, "load_average_after": load_average(), "checkout_a": args.a,
                "checkout_b": args.b, "set_a": args.set_a, "set_b": args.set_b}
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
