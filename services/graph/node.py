"""Bus binding of the graph service: joins ``sim/frame`` and ``perception/observations`` by frame id, integrates
each frame into the PSGG core on a worker thread, publishes ``graph/update``, answers ``graph/state`` and
``graph/query``, and persists the graph after every integrated frame."""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import OrderedDict

from common import keys as K
from common.bus import Node
from common.log import kv
from common.messages import Frame, GraphQuery, GraphQueryResult, Observations, SceneGraph, Vocabulary
from common.service import service_main
from services.graph.config import GraphConfig
from services.graph.core import Psgg, Vocab
from services.graph.persist import StateFormatError, dump_state, load_state, read_state, state_path, write_atomic
from services.graph.tsdf import TsdfMap

log = logging.getLogger("scout.graph")


class FrameCache:
    """The most recent frames by frame id (bounded; the oldest ids are evicted), with a wait for one id."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._frames: OrderedDict[int, Frame] = OrderedDict()
        self._cond = threading.Condition()
        self.evicted = 0
        self._evicted_up_to = -1  # highest frame id evicted unused: waiting for it or older ones is pointless

    def put(self, frame: Frame) -> None:
        with self._cond:
            self._frames[frame.frame_id] = frame
            while len(self._frames) > self.capacity:
                oldest = min(self._frames)
                del self._frames[oldest]
                self._evicted_up_to = max(self._evicted_up_to, oldest)
                self.evicted += 1
            self._cond.notify_all()

    def wait_for(self, frame_id: int, *, timeout_s: float, stopping: threading.Event) -> Frame | None:
        """Take frame ``frame_id``, waiting up to ``timeout_s`` for it; None when it did not come."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while frame_id not in self._frames:
                if frame_id <= self._evicted_up_to and self._frames and frame_id < min(self._frames):
                    return None  # it was here and was pushed out by newer frames (a flood): it will not come back
                left = deadline - time.monotonic()
                if left <= 0 or stopping.is_set():
                    return None
                self._cond.wait(min(left, 0.1))
            return self._frames.pop(frame_id)


def vocab_from_message(msg: Vocabulary) -> Vocab:
    """Core vocabulary from the perception service's message."""
    return Vocab.create(vocabulary_id=msg.vocabulary_id, model_id=msg.model_id, labels=list(msg.labels),
                        embeddings=msg.embeddings, logit_scale=msg.logit_scale)


class GraphService:
    """The worker side of the service: owns the core, the TSDF, the persisted state and the latest graph."""

    def __init__(self, cfg: GraphConfig, node: Node) -> None:
        self.cfg = cfg
        self.node = node
        self.lock = threading.Lock()
        self.core = Psgg(cfg.psgg)
        self.version = 0
        self.stamp_s = 0.0
        self.tsdf = TsdfMap(cfg.tsdf) if cfg.tsdf.enabled else None
        self.vocabs: dict[str, Vocab] = {}
        self.frames = FrameCache(cfg.max_frames)
        self.pending: queue.Queue[Observations] = queue.Queue(maxsize=cfg.max_pending_observations)
        self.state_file = state_path(cfg.state_dir) if cfg.state_dir else None
        if self.state_file is not None:
            data = read_state(self.state_file)
            if data is not None:
                self.core, self.version, self.stamp_s = load_state(data, cfg.psgg, source=str(self.state_file))
                if self.core.vocab is not None:
                    self.vocabs[self.core.vocab.vocabulary_id] = self.core.vocab
                log.info("graph state loaded", extra=kv(path=str(self.state_file), nodes=len(self.core.nodes),
                                                        frames_integrated=self.core.frames_integrated,
                                                        version=self.version))
        self.latest = self._snapshot(frame_id=self.core.last_frame_id)
        self.publisher = node.publisher(K.GRAPH_UPDATE)

    # -- bus callbacks (zenoh threads: keep short) --------------------------------------------------------------
    def on_frame(self, frame: Frame) -> None:
        self.frames.put(frame)

    def on_observations(self, msg: Observations) -> None:
        try:
            self.pending.put_nowait(msg)
        except queue.Full:
            self.node.reject(K.OBSERVATIONS, f"frame {msg.frame_id}: worker queue full "
                                             f"({self.cfg.max_pending_observations} pending)")

    def on_state(self, _request: object) -> SceneGraph:
        with self.lock:
            return self.latest

    def on_query(self, request: GraphQuery) -> GraphQueryResult | None:
        with self.lock:
            try:
                matches = self.core.query(request.text, top_k=request.top_k, embedding=request.embedding)
            except ValueError as exc:
                self.node.reject(K.GRAPH_QUERY, str(exc))
                return None
        return GraphQueryResult(text=request.text, matches=matches)

    # -- worker -------------------------------------------------------------------------------------------------
    def run_worker(self) -> None:
        while not self.node.stopping.is_set():
            try:
                msg = self.pending.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                self.handle(msg)
            except Exception:  # one bad frame must not stop the worker; logged with traceback and counted
                self.node.count("errors.integrate")
                log.exception("integration failed", extra=kv(frame_id=msg.frame_id))

    def _vocabulary(self, vocabulary_id: str) -> Vocab | None:
        if vocabulary_id in self.vocabs:
            return self.vocabs[vocabulary_id]
        reply = self.node.get(K.VOCABULARY, timeout_s=self.cfg.vocabulary_timeout_s)
        if reply is not None:
            try:
                self.vocabs[reply.vocabulary_id] = vocab_from_message(reply)
                log.info("vocabulary received", extra=kv(vocabulary_id=reply.vocabulary_id, model_id=reply.model_id,
                                                         labels=len(reply.labels)))
            except ValueError as exc:
                self.node.reject(K.VOCABULARY, str(exc))
        return self.vocabs.get(vocabulary_id)

    def handle(self, msg: Observations) -> None:
        """Integrate one frame's observations (waiting a bounded time for its frame) and publish the update."""
        if msg.frame_id in self.core.integrated_frame_ids:
            self.node.reject(K.OBSERVATIONS, f"frame {msg.frame_id} is already integrated")
            return
        vocab = self._vocabulary(msg.vocabulary_id)
        if vocab is None:
            self.node.reject(K.OBSERVATIONS, f"frame {msg.frame_id}: vocabulary {msg.vocabulary_id!r} is unknown and "
                                             "the perception service did not provide it")
            return
        frame = self.frames.wait_for(msg.frame_id, timeout_s=self.cfg.frame_wait_s, stopping=self.node.stopping)
        tsdf_s = 0.0
        if frame is None:
            self.node.count("graph.frame_missing")
            log.info("frame did not arrive, integrating observations without depth",
                     extra=kv(frame_id=msg.frame_id, wait_s=self.cfg.frame_wait_s))
        elif self.tsdf is not None:
            t0 = time.perf_counter()
            self.tsdf.integrate(frame.depth, frame.intrinsics, frame.T_world_cam)
            tsdf_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        with self.lock:
            if self.core.vocab is None or self.core.vocab.vocabulary_id != vocab.vocabulary_id:
                self.core.set_vocabulary(vocab)
            cam = msg.T_world_cam[:3, 3]
            report = self.core.integrate(msg.observations, frame_id=msg.frame_id,
                                         camera_xy=(float(cam[0]), float(cam[1])))
            self.version += 1
            self.stamp_s = msg.stamp_s
            graph = self._snapshot(frame_id=msg.frame_id)
            state = dump_state(self.core, version=self.version, stamp_s=self.stamp_s) if self.state_file else None
        integrate_s = time.perf_counter() - t0
        for j, reason in report.rejected:
            self.node.reject(K.OBSERVATIONS, f"frame {msg.frame_id} observation {j}: {reason}")
        if state is not None and self.state_file is not None:
            write_atomic(self.state_file, state)  # before publishing: an announced frame is never lost
        with self.lock:
            self.latest = graph
        self.publisher.put(graph)
        self.node.count("graph.frames_integrated")
        log.info("frame integrated", extra=kv(
            frame_id=msg.frame_id, version=graph.version, observations=len(msg.observations), nodes=len(graph.nodes),
            edges=len(graph.edges), created=len(report.created), updated=len(report.updated),
            merged=len(report.merged), rejected=len(report.rejected), integrate_ms=round(integrate_s * 1e3, 2),
            tsdf_ms=round(tsdf_s * 1e3, 2)))

    def _snapshot(self, *, frame_id: int) -> SceneGraph:
        return self.core.to_message(version=self.version, frame_id=frame_id, stamp_s=self.stamp_s)


def run(cfg: GraphConfig) -> None:
    """Run the graph service until SIGTERM/SIGINT."""
    with Node("graph", cfg.bus) as node:
        service = GraphService(cfg, node)
        node.subscribe(K.FRAME, service.on_frame)
        node.subscribe(K.OBSERVATIONS, service.on_observations)
        node.queryable(K.GRAPH_STATE, service.on_state)
        node.queryable(K.GRAPH_QUERY, service.on_query)
        worker = threading.Thread(target=service.run_worker, name="graph-worker", daemon=True)
        worker.start()
        log.info("graph service ready", extra=kv(nodes=len(service.core.nodes), version=service.version,
                                                 tsdf=cfg.tsdf.enabled, state_dir=cfg.state_dir or None))
        node.spin()
        worker.join(timeout=5.0)


def main(argv: list[str] | None = None) -> None:
    """``python -m services.graph [--config PATH]``: exit code 2 on a bad configuration or input file."""
    service_main("graph", GraphConfig, run, argv=argv, description=__doc__, fatal=(StateFormatError,))
