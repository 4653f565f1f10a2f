"""Bus binding of the perception service: sim/frame in (newest wins, except that frames the sim's goal results name
go first), perception/observations out, and the perception/vocabulary queryable."""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict, deque

from common import keys as K
from common.bus import Node
from common.log import kv
from common.memory import node_trimmer
from common.messages import Frame, GoalResult, GroundTruth, Observations
from common.service import service_main

from .backends import build_perceiver
from .config import PerceptionConfig
from .core import Perceiver, validate_frame

GT_RETRY_S = 2.0
#: Frames kept (by reference, unprocessed) for a goal result that may still name them, and goal results remembered.
RECENT_FRAMES = 8
RECENT_RESULTS = 16


class GoalFirstMailbox:
    """Between the frame subscriber and the worker: newest wins, except for the frames the sim rendered for a goal.

    The sim publishes a goal's frame and then, a moment later, its ``GoalResult`` naming that frame. Frames named by
    a result are "wanted" and are handed out first, in arrival order; every other frame goes to one newest-wins slot
    (overwriting counts as ``dropped``). So frames from elsewhere on ``sim/frame`` (a replay, a broken or hostile
    peer, a flood) overwrite each other but not the frame the running mission waits for: the last ``RECENT_FRAMES``
    arrivals are remembered, and one that a result names later is taken back even if it was overwritten meanwhile.
    Without a sim on the bus nothing is wanted: plain newest-wins, as before."""

    def __init__(self, *, recent_frames: int = RECENT_FRAMES, recent_results: int = RECENT_RESULTS) -> None:
        self._cond = threading.Condition()
        self._recent: OrderedDict[int, Frame] = OrderedDict()  # unprocessed arrivals, oldest first
        self._recent_max = recent_frames
        self._named: deque[int] = deque(maxlen=recent_results)  # frame ids named by goal results
        # ids of the planner's recent goals: a frame rendered for one (Frame.goal_id) is wanted on arrival, even when
        # its result comes late (queued behind a flood in the router) and the frame has left ``_recent`` by then
        self._goals: deque[int] = deque(maxlen=recent_results)
        self._wanted: OrderedDict[int, Frame] = OrderedDict()
        self._latest: Frame | None = None
        self.dropped = 0
        self.promoted = 0  # frames taken back for a goal result after they had been overwritten

    def note_goal(self, goal_id: int) -> None:
        """Remember a goal the planner sent: its frame will be wanted."""
        with self._cond:
            self._goals.append(goal_id)

    def note_result(self, result: GoalResult) -> None:
        if result.frame_id < 0:
            return
        with self._cond:
            self._named.append(result.frame_id)
            frame = self._recent.get(result.frame_id)
            if frame is None or result.frame_id in self._wanted:
                return
            if self._latest is not None and self._latest.frame_id == result.frame_id:
                self._latest = None
            else:
                self.promoted += 1
            self._wanted[result.frame_id] = frame
            self._cond.notify_all()

    def put(self, frame: Frame) -> bool:
        """File a frame; True when it overwrote an unprocessed one (counted in ``dropped``)."""
        with self._cond:
            self._recent[frame.frame_id] = frame
            self._recent.move_to_end(frame.frame_id)
            while len(self._recent) > self._recent_max:
                self._recent.popitem(last=False)
            overwrote = False
            # Its result came first, or it is the first frame for a recent goal: a goal is answered by one frame, so
            # the goal id is used up (frames from elsewhere that repeat it stay newest-wins, and the wanted queue
            # stays bounded by the goals remembered).
            if frame.goal_id in self._goals:
                self._goals.remove(frame.goal_id)
                self._wanted[frame.frame_id] = frame
            elif frame.frame_id in self._named:
                self._wanted[frame.frame_id] = frame
            else:
                overwrote = self._latest is not None
                self._latest = frame
            if overwrote:
                self.dropped += 1
            self._cond.notify_all()
            return overwrote

    def get(self, timeout_s: float) -> Frame | None:
        """The oldest wanted frame if one is waiting, else the newest other frame; None after ``timeout_s``."""
        with self._cond:
            if not self._wanted and self._latest is None:
                self._cond.wait(timeout_s)
            frame: Frame | None
            if self._wanted:
                _frame_id, frame = self._wanted.popitem(last=False)
            else:
                frame, self._latest = self._latest, None
            if frame is not None:
                self._recent.pop(frame.frame_id, None)  # taken: never handed out again
            return frame


class PerceptionWorker:
    """Takes the newest frame, runs the pipeline, publishes one Observations per processed frame."""

    def __init__(self, node: Node, perceiver: Perceiver, cfg: PerceptionConfig) -> None:
        self.node, self.perceiver, self.cfg = node, perceiver, cfg
        self.box = GoalFirstMailbox()
        node.subscribe(K.FRAME, self._on_frame)
        node.subscribe(K.GOAL_RESULT, self._on_result)
        node.subscribe(K.GOAL, lambda goal: self.box.note_goal(goal.goal_id))
        self.pub = node.publisher(K.OBSERVATIONS, block=True)
        self._last_gt_try = -1e9
        self.thread = threading.Thread(target=self._loop, name="perception-worker", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def _on_frame(self, frame: Frame) -> None:
        if self.box.put(frame):
            self.node.count(f"dropped.{K.FRAME}")  # newest wins: an unprocessed frame was overwritten

    def _on_result(self, result: GoalResult) -> None:
        promoted = self.box.promoted
        self.box.note_result(result)
        if self.box.promoted != promoted:
            self.node.count(f"promoted.{K.FRAME}")  # a goal's frame taken back after another had overwritten it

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
        # the vocabulary is served and frames are received (into the mailbox) from here on; the models run once
        # before the worker takes the first frame
        worker = PerceptionWorker(node, perceiver, cfg)
        perceiver.warm_up()
        worker.start()
        log.info("perception running", extra=kv(backend=cfg.backend))
        # After a burst (a flood, an oversized payload) the freed receive buffers go back to the OS (common/memory.py).
        node.spin(tick=node_trimmer(node).tick)
        worker.thread.join(timeout=5.0)


def main(argv: list[str] | None = None) -> None:
    """``python -m services.perception [--config PATH]``: exit code 2 on a bad configuration or input file."""
    service_main("perception", PerceptionConfig, run, argv=argv, description=__doc__)
