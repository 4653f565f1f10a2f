"""The real graph service process on a loopback bus: frames + observations in, graph/update, graph/state,
graph/query and the export out; a restart keeps the graph."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np

from common import keys as K
from common.bus import Node
from common.geometry import PinholeIntrinsics, camera_pose
from common.messages import Frame, GraphQuery, Observations, SceneGraph, ServiceStats, Vocabulary, encode
from common.samples import sample_messages
from common.testing import LoopbackBus, start_service, wait_until
from services.graph.export import node_link_to_scene_graph, scene_graph_to_node_link
from services.graph.node import FrameCache
from services.graph.synthetic import box_surface, observation, unit

LABELS = ["shelf", "mug", "clock"]
VOCAB = Vocabulary(vocabulary_id="v1", model_id="test-text", labels=LABELS, embeddings=np.eye(3, dtype=np.float32))
INTR = PinholeIntrinsics.from_fov(width=160, height=120, fov_y_rad=1.0)


def frame(frame_id: int, T: np.ndarray) -> Frame:
    return Frame(frame_id=frame_id, goal_id=0, stamp_s=float(frame_id), T_world_cam=T, intrinsics=INTR,
                 rgb=np.zeros((120, 160, 3), np.uint8), depth=np.full((120, 160), 1.5, np.float32))


def scene_observations(frame_id: int, T: np.ndarray, vocabulary_id: str = "v1") -> Observations:
    shelf = np.concatenate([box_surface((0, 0, 0.39), (1.0, 0.4, 0.4), faces=("z+",), step_m=0.02),
                            box_surface((0, 0, 0), (1.0, 0.4, 0.9), faces=("y-", "x-", "x+"), step_m=0.02)])
    obs = [observation(shelf, unit([1, 0.1, 0]), unit([1, 0, 0]), label="shelf"),
           observation(box_surface((0.2, 0.1, 0.4), (0.3, 0.2, 0.5)), unit([0.1, 1, 0.2]), unit([0, 1, 0]),
                       label="mug"),
           observation(box_surface((0.35, 0.1, 0.4), (0.45, 0.2, 0.52)), unit([0, 0.3, 1]), unit([0, 0, 1]),
                       label="clock")]
    return Observations(frame_id=frame_id, stamp_s=float(frame_id), backend="test", vocabulary_id=vocabulary_id,
                        T_world_cam=T, observations=obs)


def test_graph_service_end_to_end_and_restart(bus: LoopbackBus, client: Node, tmp_path) -> None:
    vocab_queries = []
    client.queryable(K.VOCABULARY, lambda req: vocab_queries.append(1) or VOCAB)
    updates: list[SceneGraph] = []
    got = threading.Condition()

    def on_update(msg: SceneGraph) -> None:
        with got:
            updates.append(msg)
            got.notify_all()

    client.subscribe(K.GRAPH_UPDATE, on_update)
    frames_pub = client.publisher(K.FRAME, block=True)
    obs_pub = client.publisher(K.OBSERVATIONS, block=True)
    env = {**bus.env(), "SCOUT_STATE_DIR": str(tmp_path / "state"), "SCOUT_FRAME_WAIT_S": "0.5",
           "SCOUT_PSGG__TAU": "3", "SCOUT_PSGG__BELIEF": "paper"}
    T1 = camera_pose(x_m=0.5, y_m=-1.5, yaw_rad=np.pi / 2, height_m=1.0, pitch_rad=0.3)
    T2 = camera_pose(x_m=1.5, y_m=-1.0, yaw_rad=2.4, height_m=1.0, pitch_rad=0.3)

    svc = start_service("services.graph", env=env, log_dir=tmp_path)
    try:
        assert svc.wait_for_log("graph service ready", timeout_s=30), svc.log_text()
        assert wait_until(lambda: obs_pub.has_subscribers and frames_pub.has_subscribers, timeout_s=10)

        frames_pub.put(frame(1, T1))
        obs_pub.put(scene_observations(1, T1))
        assert wait_until(lambda: any(u.frame_id == 1 for u in updates), timeout_s=15), svc.log_text()
        # frame 2's depth never comes: integrated anyway after frame_wait_s, and counted
        obs_pub.put(scene_observations(2, T2))
        assert wait_until(lambda: any(u.frame_id == 2 for u in updates), timeout_s=15), svc.log_text()
        # unknown vocabulary (perception answers with v1 only) and an already integrated frame: rejected
        obs_pub.put(scene_observations(3, T2, vocabulary_id="other"))
        obs_pub.put(scene_observations(1, T1))
        assert wait_until(lambda: (client.get_stats("graph") or _empty()).counters.get(
            "rejected.perception/observations", 0) >= 2, timeout_s=15), svc.log_text()
        stats = client.get_stats("graph")
        assert stats is not None and stats.counters.get("graph.frame_missing") == 1

        assert [u.version for u in updates] == [1, 2] and updates[1].frames_integrated == 2
        state = client.get(K.GRAPH_STATE, timeout_s=5)
        assert isinstance(state, SceneGraph) and state.version == 2 and state.labels == LABELS
        assert state.belief_model == "paper"  # the environment reached the core's parameters
        assert sorted(n.label for n in state.nodes) == ["clock", "mug", "shelf"]
        mug = next(n for n in state.nodes if n.label == "mug")
        assert mug.n_detections == 2 and len(mug.bearings_rad) == 2
        assert mug.entropy < 0.5 and abs(float(mug.belief.sum()) - 1) < 1e-9
        shelf_id = next(n.node_id for n in state.nodes if n.label == "shelf")
        assert any(e.relation == "on" and e.source == mug.node_id and e.target == shelf_id for e in state.edges)
        assert encode(node_link_to_scene_graph(scene_graph_to_node_link(state))) == encode(state)

        result = client.get(K.GRAPH_QUERY, timeout_s=5, request=GraphQuery(text="where is the mug?", top_k=2))
        assert result is not None and result.matches[0].node_id == mug.node_id
    finally:
        assert svc.stop() == 0, svc.log_text()

    svc2 = start_service("services.graph", env=env, log_dir=tmp_path, name="graph-restarted")
    try:
        assert svc2.wait_for_log("graph service ready", timeout_s=30), svc2.log_text()
        assert "graph state loaded" in svc2.log_text()
        again = client.get(K.GRAPH_STATE, timeout_s=5)
        assert again is not None and again.version == 2 and again.frames_integrated == 2
        assert scene_graph_to_node_link(again) == scene_graph_to_node_link(state)
        assert wait_until(lambda: obs_pub.has_subscribers, timeout_s=10)
        obs_pub.put(scene_observations(1, T1))  # still known as integrated after the restart
        obs_pub.put(scene_observations(5, T1))
        assert wait_until(lambda: any(u.frame_id == 5 for u in updates), timeout_s=15), svc2.log_text()
        assert "Traceback" not in svc.log_text() + svc2.log_text()
        last = next(u for u in updates if u.frame_id == 5)
        assert last.version == 3 and last.frames_integrated == 3 and len(last.nodes) == 3
        assert next(n for n in last.nodes if n.label == "mug").n_detections == 3  # node embeddings survived
        stats = client.get_stats("graph")
        assert stats is not None and stats.counters.get("rejected.perception/observations") == 1
    finally:
        assert svc2.stop() == 0, svc2.log_text()


def _empty() -> ServiceStats:
    return ServiceStats(service="graph", uptime_s=0.0, counters={})


def test_frame_cache_does_not_wait_for_an_evicted_frame() -> None:
    base = sample_messages()["sim/frame"]
    cache = FrameCache(2)
    for i in range(4):  # frames 0 and 1 are pushed out by 2 and 3
        cache.put(dataclasses.replace(base, frame_id=i))
    t0 = time.monotonic()
    assert cache.wait_for(1, timeout_s=5.0, stopping=threading.Event()) is None
    assert time.monotonic() - t0 < 0.5
    assert cache.wait_for(3, timeout_s=0.1, stopping=threading.Event()).frame_id == 3
    assert cache.wait_for(7, timeout_s=0.2, stopping=threading.Event()) is None  # a future id is waited for
