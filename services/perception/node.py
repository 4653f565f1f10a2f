"""Bus binding of the perception service: sim/frame in (newest wins), perception/observations out, and the
perception/vocabulary queryable."""

from __future__ import annotations

import logging
import threading
import time

from common import keys as K
from common.bus import Node
from common.log import kv
from common.messages import Frame, GroundTruth, Observations
from common.service import service_main

from .backends import build_perceiver
from .config import PerceptionConfig
from .core import Perceiver, validate_frame

GT_RETRY_S = 2.0


class PerceptionWorker:
    """Takes the newest frame, runs the pipeline, publishes one Observations per processed frame."""

    def __init__(self, node: Node, perceiver: Perceiver, cfg: PerceptionConfig) -> None:
        self.node, self.perceiver, self.cfg = node, perceiver, cfg
        self.box = node.subscribe_latest(K.FRAME)
        self.pub = node.publisher(K.OBSERVATIONS, block=True)
        self._last_gt_try = -1e9
        self.thread = threading.Thread(target=self._loop, name="perception-worker", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def _ensure_ground_truth(self) -> bool:
        sensor = self.perceiver.detector
        if getattr(sensor, "objects", None):
            return True
        now = time.monotonic()
        if now - self._last_gt_try < GT_RETRY_S:
            return False
        self._last_gt_try = now
        gt = self.node.get(K.GROUND_TRUTH, timeout_s=self.cfg.ground_truth_timeout_s)
        if isinstance(gt, GroundTruth):
            sensor.set_ground_truth(gt)  # type: ignore[attr-defined]
            self.node.log.info("ground truth received", extra=kv(scenario=gt.scenario, objects=len(gt.objects)))
            return True
        self.node.count("simulated.no_ground_truth")
        return False

    def handle(self, frame: Frame) -> Observations | None:
        """Process one frame: reject it (None) or return the Observations that were published."""
        reason = validate_frame(frame, max_depth_m=self.cfg.max_depth_m)
        if reason is not None:
            self.node.reject(K.FRAME, f"frame {frame.frame_id}: {reason}")
            return None
        if self.cfg.backend == "simulated":
            if frame.segmentation is None:
                self.node.count("simulated.no_segmentation")
                self.node.log.warning("simulated backend needs Frame.segmentation (sim publish_segmentation)",
                                      extra=kv(frame_id=frame.frame_id))
            self._ensure_ground_truth()
        obs = self.perceiver.process(frame)
        self.pub.put(obs)
        self.node.count("frames.processed")
        self.node.log.debug("observations published", extra=kv(frame_id=frame.frame_id, n=len(obs.observations),
                                                                 ms=round(obs.processing_s * 1000, 1)))
        return obs

    def _loop(self) -> None:
        while not self.node.stopping.is_set():
            frame = self.box.get(self.cfg.poll_s)
            if frame is None:
                continue
            try:
                self.handle(frame)
            except Exception:  # one bad frame must not stop the service; logged with traceback and counted
                self.node.count("errors.process")
                self.node.log.exception("frame processing failed", extra=kv(frame_id=frame.frame_id))


def run(cfg: PerceptionConfig) -> None:
    """Load the backend, then serve until SIGTERM/SIGINT."""
    log = logging.getLogger("scout.perception")
    t0 = time.monotonic()
    perceiver = build_perceiver(cfg)
    log.info("backend ready", extra=kv(backend=cfg.backend, model_id=perceiver.embedder.model_id,
                                       labels=len(perceiver.labels), vocabulary_id=perceiver.vocabulary_id,
                                       tau=perceiver.params.tau, load_s=round(time.monotonic() - t0, 2)))
    vocab = perceiver.vocabulary()
    with Node("perception", cfg.bus) as node:
        node.queryable(K.VOCABULARY, lambda _req: vocab)
        worker = PerceptionWorker(node, perceiver, cfg)
        worker.start()
        log.info("perception running", extra=kv(backend=cfg.backend))
        node.spin()
        worker.thread.join(timeout=5.0)


def main(argv: list[str] | None = None) -> None:
    """``python -m services.perception [--config PATH]``: exit code 2 on a bad configuration or input file."""
    service_main("perception", PerceptionConfig, run, argv=argv, description=__doc__)
