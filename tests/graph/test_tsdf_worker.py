"""The graph's TSDF runs beside the graph, never in its way: submitting returns at once, and frames that arrive
while the TSDF is busy replace each other (newest wins) instead of queueing."""

from __future__ import annotations

import threading
import time
from collections import Counter

import numpy as np

from common.geometry import PinholeIntrinsics
from common.messages import Frame
from services.graph.node import TsdfWorker


class SlowTsdf:
    """Blocks in integrate until released; records the frames it integrated (by the depth's fill value)."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.started = threading.Event()
        self.seen: list[float] = []

    def integrate(self, depth: np.ndarray, intrinsics: PinholeIntrinsics, T_world_cam: np.ndarray) -> None:
        self.started.set()
        assert self.release.wait(timeout=10.0)
        self.seen.append(float(depth[0, 0]))


class FakeNode:
    def __init__(self) -> None:
        self.stopping = threading.Event()
        self.counts: Counter[str] = Counter()

    def count(self, name: str) -> None:
        self.counts[name] += 1


def frame(k: int) -> Frame:
    intr = PinholeIntrinsics.from_fov(width=8, height=6, fov_y_rad=1.0)
    return Frame(frame_id=k, goal_id=k, stamp_s=float(k), T_world_cam=np.eye(4), intrinsics=intr,
                 rgb=np.zeros((6, 8, 3), np.uint8), depth=np.full((6, 8), float(k), np.float32))


def test_a_busy_tsdf_neither_blocks_the_graph_nor_queues_frames() -> None:
    tsdf, node = SlowTsdf(), FakeNode()
    worker = TsdfWorker(tsdf, node)  # type: ignore[arg-type]
    try:
        worker.submit(frame(1))
        assert tsdf.started.wait(timeout=10.0)  # frame 1 is being integrated, and blocks
        t0 = time.perf_counter()
        for k in (2, 3, 4):
            worker.submit(frame(k))
        assert time.perf_counter() - t0 < 1.0  # returned at once although the TSDF is stuck
        tsdf.release.set()
        deadline = time.monotonic() + 10.0
        while node.counts["graph.tsdf_integrated"] < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert tsdf.seen == [1.0, 4.0]  # 2 and 3 were replaced by newer frames while waiting
        assert node.counts["graph.tsdf_dropped"] == 2
    finally:
        node.stopping.set()
        tsdf.release.set()
        worker.join(timeout_s=5.0)
