"""Bus binding of the graph service: joins ``sim/frame`` and ``perception/observations`` by frame id, integrates
each frame into the PSGG core on a worker thread, publishes ``graph/update``, answers ``graph/state`` and
``graph/query``, and persists the graph after every integrated frame."""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable

from common import keys as K
from common.bus import Node, RequestError
from common.log import kv
from common.memory import node_trimmer
from common.messages import Frame, Goal, GoalResult, GraphQuery, GraphQueryResult, Observations, SceneGraph, Vocabulary
from common.service import service_main
from services.graph.config import GraphConfig
from services.graph.core import CameraView, Psgg, Vocab
from services.graph.persist import StateFormatError, dump_state, load_state, read_state, state_path, write_atomic
from services.graph.tsdf import TsdfMap

log = logging.getLogger("scout.graph")


#: A frame waits at most this long in the cache for its observations. Perception answers a frame within a second or
#: two (the embedded backend takes ~0.4 s, a backlog a few frames more); a frame older than this will never be joined
#: and only takes a slot a real frame needs (a peer publishing frames whose observations never come).
FRAME_MAX_AGE_S = 30.0
#: How many evicted frame ids are remembered, so that observations of an evicted frame do not wait for it: more than
#: a flood evicts while the worker works through its queue (200 frames/s for ~20 s), at ~100 bytes an id.
EVICTED_MEMORY = 4096
#: Frame ids named by the sim's most recent goal results: the frames the mission asked for.
RECENT_RESULTS = 16


class FrameCache:
    """Frames waiting for their observations, by frame id, with a wait for one id.

    Bounded three ways, so that no sender can pin it: at most ``capacity`` frames (the longest-waiting one is evicted
    first, whatever its id: a high id no longer outlives real frames), at most ``max_age_s`` seconds per frame, and
    never a frame that is already integrated (``is_integrated``; such a frame is refused at ``put`` and dropped when
    its observations are refused). Frames the mission asked for (``is_wanted``: the sim's goal results name them)
    are evicted for capacity only when no other frame is left to evict, so a flood of frames from elsewhere cannot
    push them out. A frame leaves the cache when ``wait_for`` takes it, or by those bounds.
    """

    def __init__(self, capacity: int, *, max_age_s: float = FRAME_MAX_AGE_S,
                 is_integrated: Callable[[int], bool] = lambda _frame_id: False,
                 is_wanted: Callable[[Frame], bool] = lambda _frame: False,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.capacity = capacity
        self.max_age_s = max_age_s
        self.is_integrated = is_integrated
        self.is_wanted = is_wanted
        self.clock = clock
        self._frames: OrderedDict[int, tuple[float, Frame]] = OrderedDict()  # arrival order, with arrival time
        self._cond = threading.Condition()
        self.evicted = 0  # pushed out by capacity or age before anyone took them
        self._evicted_ids: OrderedDict[int, None] = OrderedDict()  # the most recent EVICTED_MEMORY of them
        self._evicted_max_id = -1  # highest evicted id: with increasing ids, older ones cannot come back either

    def __len__(self) -> int:
        with self._cond:
            return len(self._frames)

    def ids(self) -> list[int]:
        """Cached frame ids, longest-waiting first."""
        with self._cond:
            return list(self._frames)

    def _evict(self, frame_id: int) -> None:
        del self._frames[frame_id]
        self.evicted += 1
        self._evicted_max_id = max(self._evicted_max_id, frame_id)
        self._evicted_ids[frame_id] = None
        self._evicted_ids.move_to_end(frame_id)
        while len(self._evicted_ids) > EVICTED_MEMORY:
            self._evicted_ids.popitem(last=False)

    def _expire(self, now: float) -> None:
        while self._frames:
            oldest_id, (arrived, _frame) = next(iter(self._frames.items()))
            if now - arrived <= self.max_age_s:
                break
            self._evict(oldest_id)

    def put(self, frame: Frame) -> bool:
        """Cache a frame; False (not cached) when its id is already integrated."""
        if self.is_integrated(frame.frame_id):
            return False  # its observations would be refused: caching it would only push out a frame that counts
        with self._cond:
            now = self.clock()
            self._frames.pop(frame.frame_id, None)  # a repeated id counts from its latest arrival
            self._frames[frame.frame_id] = (now, frame)
            self._evicted_ids.pop(frame.frame_id, None)
            self._expire(now)
            while len(self._frames) > self.capacity:
                unwanted = (fid for fid, (_t, f) in self._frames.items() if not self.is_wanted(f))
                self._evict(next(unwanted, next(iter(self._frames))))
            self._cond.notify_all()
        return True

    def discard(self, frame_id: int) -> None:
        """Drop a frame nobody will take (its observations were refused)."""
        with self._cond:
            self._frames.pop(frame_id, None)

    def wait_for(self, frame_id: int, *, timeout_s: float, stopping: threading.Event) -> Frame | None:
        """Take frame ``frame_id``, waiting up to ``timeout_s`` for it; None when it did not come."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                self._expire(self.clock())
                if frame_id in self._frames:
                    return self._frames.pop(frame_id)[1]
                if frame_id in self._evicted_ids:
                    return None  # it was here and was pushed out (a flood, or too old): it will not come back
                if frame_id <= self._evicted_max_id and self._frames and frame_id < min(self._frames):
                    return None  # older than every cached frame and than one evicted: pushed out long ago
                left = deadline - time.monotonic()
                if left <= 0 or stopping.is_set():
                    return None
                self._cond.wait(min(left, 0.1))


def vocab_from_message(msg: Vocabulary) -> Vocab:
    """Core vocabulary from the perception service's message."""
    return Vocab.create(vocabulary_id=msg.vocabulary_id, model_id=msg.model_id, labels=list(msg.labels),
                        embeddings=msg.embeddings, logit_scale=msg.logit_scale, log_prior=msg.label_log_prior)


class TsdfWorker:
    """Integrates frames into the TSDF on its own thread, newest first: a frame waiting when a newer one arrives is
    dropped and counted (``graph.tsdf_dropped``), so a slow TSDF never delays the graph nor grows a queue."""

    def __init__(self, tsdf: TsdfMap, node: Node) -> None:
        self.tsdf = tsdf
        self.node = node
        self._slot: queue.Queue[Frame] = queue.Queue(maxsize=1)
        self._thread = threading.Thread(target=self._run, name="graph-tsdf", daemon=True)
        self._thread.start()

    def submit(self, frame: Frame) -> None:
        """Queue ``frame`` for integration, replacing a frame still waiting."""
        try:
            self._slot.put_nowait(frame)
        except queue.Full:
            try:
                self._slot.get_nowait()
                self.node.count("graph.tsdf_dropped")
            except queue.Empty:
                pass  # the worker took it in between
            self._slot.put_nowait(frame)  # only this (the graph worker's) thread puts

    def _run(self) -> None:
        while not self.node.stopping.is_set():
            try:
                frame = self._slot.get(timeout=0.2)
            except queue.Empty:
                continue
            t0 = time.perf_counter()
            try:
                self.tsdf.integrate(frame.depth, frame.intrinsics, frame.T_world_cam)
            except Exception:  # a bad frame must not stop the TSDF thread; logged with traceback and counted
                self.node.count("errors.tsdf")
                log.exception("TSDF integration failed", extra=kv(frame_id=frame.frame_id))
                continue
            self.node.count("graph.tsdf_integrated")
            log.debug("frame in the TSDF", extra=kv(frame_id=frame.frame_id,
                                                    tsdf_ms=round((time.perf_counter() - t0) * 1e3, 2)))

    def join(self, timeout_s: float) -> None:
        """Wait for the thread to end (it ends once the node is stopping)."""
        self._thread.join(timeout=timeout_s)


class GraphService:
    """The worker side of the service: owns the core, the TSDF, the persisted state and the latest graph."""

    def __init__(self, cfg: GraphConfig, node: Node) -> None:
        self.cfg = cfg
        self.node = node
        self.lock = threading.Lock()
        self.core = Psgg(cfg.psgg)
        self.version = 0
        self.stamp_s = 0.0
        self.tsdf = TsdfWorker(TsdfMap(cfg.tsdf), node) if cfg.tsdf.enabled else None
        self.vocabs: dict[str, Vocab] = {}
        # Frame ids named by recent goal results; the tuple is replaced whole, so the cache reads it without a lock.
        # Membership in the core's set of integrated ids is read from the frame subscriber's thread without
        # self.lock (held for a whole integration): a set lookup is atomic in CPython, and a frame that races its own
        # integration is at worst cached once and then aged out.
        self._result_frame_ids: tuple[int, ...] = ()
        # The planner's recent goal ids, and the frames rendered for them (Frame.goal_id): wanted like the frames a
        # goal result names, for when that result arrives late (queued behind a flood in the router).
        self._goal_ids: tuple[int, ...] = ()
        self._goal_frame_ids: tuple[int, ...] = ()
        self.frames = FrameCache(cfg.max_frames, is_integrated=lambda frame_id: frame_id in
                                 self.core.integrated_frame_ids,
                                 is_wanted=lambda f: self._is_wanted(f.frame_id))
        self.pending: queue.Queue[Observations] = queue.Queue(maxsize=cfg.max_pending_observations)
        # Observations of frames a goal result named (the mission's own views) skip the queue: behind a flood of other
        # frames' observations they would wait out the planner's graph timeout, or find the queue full.
        self.pending_wanted: queue.Queue[Observations] = queue.Queue(maxsize=RECENT_RESULTS)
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
        # One publisher per robot the graph serves: a teammate's planner reads graph/update on its own keys.
        self.publishers = [node.publisher(K.GRAPH_UPDATE)] + [node.publisher(K.GRAPH_UPDATE, robot=r)
                                                              for r in cfg.team]

    # -- bus callbacks (zenoh threads: keep short) --------------------------------------------------------------
    def on_goal_result(self, result: GoalResult) -> None:
        if result.frame_id >= 0:
            self._result_frame_ids = (*self._result_frame_ids[-(RECENT_RESULTS - 1):], result.frame_id)

    def on_goal(self, goal: Goal) -> None:
        self._goal_ids = (*self._goal_ids[-(RECENT_RESULTS - 1):], goal.goal_id)

    def _is_wanted(self, frame_id: int) -> bool:
        """A frame the mission asked for: named by a goal result, or rendered for one of the planner's goals."""
        return frame_id in self._result_frame_ids or frame_id in self._goal_frame_ids

    def on_frame(self, frame: Frame) -> None:
        if frame.goal_id in self._goal_ids:  # the first frame for a recent goal; the goal id is used up
            self._goal_ids = tuple(g for g in self._goal_ids if g != frame.goal_id)
            self._goal_frame_ids = (*self._goal_frame_ids[-(RECENT_RESULTS - 1):], frame.frame_id)
        if not self.frames.put(frame):
            self.node.reject(K.FRAME, f"frame {frame.frame_id} is already integrated: not cached")

    def on_observations(self, msg: Observations) -> None:
        if self._is_wanted(msg.frame_id):
            try:
                self.pending_wanted.put_nowait(msg)
                return
            except queue.Full:
                pass  # more than RECENT_RESULTS of them waiting: queue it like any other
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
            except ValueError as exc:  # e.g. an embedding of another size than the vocabulary's
                field = "embedding" if request.embedding is not None else ""
                raise RequestError("rejected", str(exc), field=field) from exc
        return GraphQueryResult(text=request.text, matches=matches)

    # -- worker -------------------------------------------------------------------------------------------------
    def _next_observations(self) -> Observations | None:
        """The oldest observations of a frame the mission asked for, else the oldest others (a short wait)."""
        try:
            return self.pending_wanted.get_nowait()
        except queue.Empty:
            pass
        try:
            return self.pending.get(timeout=0.05)  # short: a wanted set arriving meanwhile waits at most this long
        except queue.Empty:
            return None

    def run_worker(self) -> None:
        while not self.node.stopping.is_set():
            msg = self._next_observations()
            if msg is None:
                continue
            try:
                self.handle(msg)
            except Exception:  # one bad frame must not stop the worker; logged with traceback and counted
                self.node.count("errors.integrate")
                log.exception("integration failed", extra=kv(frame_id=msg.frame_id))

    def _vocabulary(self, vocabulary_id: str) -> Vocab | None:
        if vocabulary_id in self.vocabs:
            return self.vocabs[vocabulary_id]
        reply = None
        for robot in (None, *self.cfg.team):  # own perception first; a teammate's may know the vocabulary instead
            reply = self.node.get(K.VOCABULARY, timeout_s=self.cfg.vocabulary_timeout_s, robot=robot)
            if reply is not None and reply.vocabulary_id == vocabulary_id:
                break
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
            self.frames.discard(msg.frame_id)  # nobody will take it: left in the cache it would evict real frames
            self.node.reject(K.OBSERVATIONS, f"frame {msg.frame_id} is already integrated")
            return
        vocab = self._vocabulary(msg.vocabulary_id)
        if vocab is None:
            self.node.reject(K.OBSERVATIONS, f"frame {msg.frame_id}: vocabulary {msg.vocabulary_id!r} is unknown and "
                                             "the perception service did not provide it")
            return
        frame = self.frames.wait_for(msg.frame_id, timeout_s=self.cfg.frame_wait_s, stopping=self.node.stopping)
        if frame is None:
            self.node.count("graph.frame_missing")
            log.info("frame did not arrive, integrating observations without depth",
                     extra=kv(frame_id=msg.frame_id, wait_s=self.cfg.frame_wait_s))
        elif self.tsdf is not None:
            self.tsdf.submit(frame)  # on its own thread: the graph update never waits for the TSDF
        t0 = time.perf_counter()
        with self.lock:
            if self.core.vocab is None or self.core.vocab.vocabulary_id != vocab.vocabulary_id:
                self.core.set_vocabulary(vocab)
            cam = msg.T_world_cam[:3, 3]
            camera = None if frame is None else CameraView(depth=frame.depth, intrinsics=frame.intrinsics,
                                                           T_world_cam=frame.T_world_cam)
            report = self.core.integrate(msg.observations, frame_id=msg.frame_id,
                                         camera_xy=(float(cam[0]), float(cam[1])), camera=camera)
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
        for pub in self.publishers:
            pub.put(graph)
        self.node.count("graph.frames_integrated")
        log.info("frame integrated", extra=kv(
            frame_id=msg.frame_id, version=graph.version, observations=len(msg.observations), nodes=len(graph.nodes),
            edges=len(graph.edges), created=len(report.created), updated=len(report.updated),
            merged=len(report.merged), rejected=len(report.rejected), missed=len(report.missed),
            hidden=graph.n_hidden, integrate_ms=round(integrate_s * 1e3, 2)))

    def _snapshot(self, *, frame_id: int) -> SceneGraph:
        return self.core.to_message(version=self.version, frame_id=frame_id, stamp_s=self.stamp_s)


def run(cfg: GraphConfig) -> None:
    """Run the graph service until SIGTERM/SIGINT."""
    with Node("graph", cfg.bus) as node:
        service = GraphService(cfg, node)
        for robot in (None, *cfg.team):  # a shared graph: every robot's inputs, every robot served
            node.subscribe(K.GOAL_RESULT, service.on_goal_result, robot=robot)
            node.subscribe(K.GOAL, service.on_goal, robot=robot)
            node.subscribe(K.FRAME, service.on_frame, robot=robot)
            node.subscribe(K.OBSERVATIONS, service.on_observations, robot=robot)
            node.queryable(K.GRAPH_STATE, service.on_state, robot=robot)
            node.queryable(K.GRAPH_QUERY, service.on_query, robot=robot)
            if robot is not None:
                node.declare_alive_for(robot)
        worker = threading.Thread(target=service.run_worker, name="graph-worker", daemon=True)
        worker.start()
        log.info("graph service ready", extra=kv(nodes=len(service.core.nodes), version=service.version, team=cfg.team,
                                                 tsdf=cfg.tsdf.enabled, state_dir=cfg.state_dir or None))
        # After a burst (a flood, an oversized payload) the freed receive buffers go back to the OS (common/memory.py).
        node.spin(tick=node_trimmer(node).tick)
        worker.join(timeout=5.0)
        if service.tsdf is not None:
            service.tsdf.join(timeout_s=5.0)


def main(argv: list[str] | None = None) -> None:
    """``python -m services.graph [--config PATH]``: exit code 2 on a bad configuration or input file."""
    service_main("graph", GraphConfig, run, argv=argv, description=__doc__, fatal=(StateFormatError,))
