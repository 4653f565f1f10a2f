"""Persistence (versioned msgpack, atomic) and the node-link export round trip."""

from __future__ import annotations

import json

import msgpack
import networkx as nx
import numpy as np
import pytest

from common.messages import decode, encode
from services.graph.core import Psgg, Vocab
from services.graph.export import node_link_to_scene_graph, scene_graph_to_node_link
from services.graph.params import PsggParams
from services.graph.persist import StateFormatError, dump_state, load_state, read_state, state_path, write_atomic
from services.graph.synthetic import box_surface, observation, unit


def small_graph() -> Psgg:
    vocab = Vocab.create(vocabulary_id="v1", model_id="m", labels=["shelf", "mug", "clock"],
                         embeddings=np.eye(3))
    g = Psgg(PsggParams(tau=3.0), vocab)
    shelf = np.concatenate([box_surface((0, 0, 0.39), (1.0, 0.4, 0.4), faces=("z+",)),
                            box_surface((0, 0, 0), (1.0, 0.4, 0.9), faces=("y+", "x-", "x+"))])
    obs = [observation(shelf, unit([1, 0.1, 0]), unit([1, 0, 0])),
           observation(box_surface((0.2, 0.1, 0.4), (0.3, 0.2, 0.5)), unit([0.1, 1, 0.2]), unit([0, 1, 0])),
           observation(box_surface((0.35, 0.1, 0.4), (0.45, 0.2, 0.52)), unit([0, 0.3, 1]), unit([0, 0, 1]))]
    g.integrate(obs, frame_id=4, camera_xy=(0.5, -1.5))
    g.integrate(obs[1:], frame_id=7, camera_xy=(1.5, -1.0))
    return g


def test_state_round_trip_keeps_node_local_state() -> None:
    g = small_graph()
    data = dump_state(g, version=2, stamp_s=12.5)
    h, version, stamp = load_state(data, PsggParams(tau=3.0))
    assert (version, stamp) == (2, 12.5)
    assert h.frames_integrated == 2 and h.integrated_frame_ids == {4, 7} and h.next_node_id == g.next_node_id
    assert h.vocab is not None and h.vocab.labels == ["shelf", "mug", "clock"]
    for nid, a in g.nodes.items():
        b = h.nodes[nid]
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.f_vis, b.f_vis)
        np.testing.assert_array_equal(a.f_text, b.f_text)
        np.testing.assert_array_equal(a.log_belief, b.log_belief)
        assert a.n_detections == b.n_detections and a.existence_log_odds == b.existence_log_odds
        assert [(e.frame_id, e.camera_x_m, e.camera_y_m, e.weight) for e in a.evidence] == [
            (e.frame_id, e.camera_x_m, e.camera_y_m, e.weight) for e in b.evidence]
        np.testing.assert_array_equal([e.log_q for e in a.evidence], [e.log_q for e in b.evidence])
    assert sorted(h.edges) == sorted(g.edges) and g.edges
    # the restored generator keeps associating: re-observing the mug updates node 1
    report = h.integrate([observation(box_surface((0.2, 0.1, 0.4), (0.3, 0.2, 0.5)), unit([0.1, 1, 0.2]),
                                      unit([0, 1, 0]))], frame_id=9, camera_xy=(0, -1))
    assert report.updated == [1] and report.created == []


def test_other_versions_are_refused_with_advice() -> None:
    data = msgpack.packb({"header": {"format": "scout-graph", "version": 1}, "graph": {}})
    with pytest.raises(StateFormatError, match=r"version 1.*reads version 2.*move the file away.*per-frame evidence"):
        load_state(data, PsggParams())
    with pytest.raises(StateFormatError, match="not a scout-graph file"):
        load_state(msgpack.packb({"header": {"format": "other"}}), PsggParams())
    with pytest.raises(StateFormatError, match="not a valid msgpack"):
        load_state(b"\xc1garbage", PsggParams())
    good = msgpack.unpackb(dump_state(small_graph(), version=1, stamp_s=0.0))
    del good["graph"]["nodes"][0]["points"]
    with pytest.raises(StateFormatError, match="damaged"):
        load_state(msgpack.packb(good), PsggParams())


def test_atomic_write(tmp_path) -> None:
    path = state_path(tmp_path / "state")
    assert read_state(path) is None
    write_atomic(path, b"one")
    write_atomic(path, b"two")
    assert read_state(path) == b"two"
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temp file left behind


def test_node_link_round_trip_and_networkx() -> None:
    g = small_graph()
    msg = g.to_message(version=2, frame_id=7, stamp_s=3.0)
    d = scene_graph_to_node_link(msg)
    d = json.loads(json.dumps(d))  # JSON-clean
    back = node_link_to_scene_graph(d)
    assert encode(back) == encode(msg)  # exact round trip
    node = d["nodes"][1]
    assert set(node["belief"]) == {"shelf", "mug", "clock"} and node["label"] == "mug"
    assert len(node["bearings_rad"]) == 2 and node["box_min"] == [float(v) for v in msg.nodes[1].box_min]
    G = nx.node_link_graph(d, directed=True, multigraph=False, edges="edges")
    assert G.number_of_nodes() == 3 and G.number_of_edges() == len(msg.edges)
    assert G.edges[1, 0]["relation"] == "on" and G.nodes[1]["entropy"] == pytest.approx(msg.nodes[1].entropy)
    # networkx's own dump of that graph loads back too
    again = node_link_to_scene_graph(nx.node_link_data(G, edges="edges"))
    assert decode(type(msg), encode(again)).nodes[2].label == msg.nodes[2].label
    with pytest.raises(ValueError, match="not a SCOUT node-link graph"):
        node_link_to_scene_graph({"nodes": []})
