"""Candidate generation and the choice between semantic and geometric viewpoints."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.planner import synthetic as S
from services.planner.config import PlannerConfig
from services.planner.grid import CoverageModel, PlanningGrid
from services.planner.ugt import (
    KIND_GEO,
    KIND_SEM,
    Candidates,
    PlannerMemory,
    UGTPlanner,
    geometric_candidates,
    nodes_from_graph,
    ring_radius,
    semantic_candidates,
)


def make_planner(cfg: PlannerConfig, *, shelf: bool = False) -> UGTPlanner:
    return S.room_planner(cfg, robot_xy=(2.5, 1.0), shelf=(1.85, 3.45, 3.15, 3.85) if shelf else None)


def test_ring_viewpoints_face_the_node_and_scale_with_the_box() -> None:
    cfg = PlannerConfig(ring_radius_scale=2.0, ring_radius_min_m=0.3, ring_radius_max_m=3.0)
    nodes = nodes_from_graph(S.graph_of([S.node(7, (2.5, 2.0, 0.8), (0.3, 0.2, 0.6), 1.0)]))
    r = 2.0 * math.sqrt(0.6**2 + 0.4**2 + 1.2**2)  # scale * diagonal
    assert ring_radius(nodes.box_min[0], nodes.box_max[0], cfg) == pytest.approx(r)
    c = semantic_candidates(nodes, np.array([0]), cfg)
    assert len(c) == 8 and np.all(c.kind == KIND_SEM) and np.all(c.target == 0)
    np.testing.assert_allclose(np.hypot(c.xy[:, 0] - 2.5, c.xy[:, 1] - 2.0), r)
    np.testing.assert_allclose(np.sort(np.arctan2(c.xy[:, 1] - 2.0, c.xy[:, 0] - 2.5) % (2 * math.pi)),
                               np.arange(8) * math.pi / 4, atol=1e-12)
    # each faces the centre: heading = bearing from the viewpoint to the node
    np.testing.assert_allclose(np.cos(c.yaw), (2.5 - c.xy[:, 0]) / r, atol=1e-12)
    np.testing.assert_allclose(np.sin(c.yaw), (2.0 - c.xy[:, 1]) / r, atol=1e-12)
    # clamping
    small = nodes_from_graph(S.graph_of([S.node(1, (2.5, 2.0, 0.8), 0.01, 1.0)]))
    assert ring_radius(small.box_min[0], small.box_max[0], cfg) == pytest.approx(0.3)


def test_candidates_outside_free_space_are_dropped() -> None:
    cfg = PlannerConfig()
    planner = make_planner(cfg, shelf=True)
    # A node on the shelf by the back wall: the ring's northern half lies in the shelf or the wall.
    nodes = nodes_from_graph(S.graph_of([S.node(0, (2.5, 3.65, 0.9), 0.05, 1.0)]))
    travel = planner.grid.travel_field((2.5, 1.0))
    assert travel is not None
    cands, s_travel = planner.generate(nodes, travel, PlannerMemory())
    sem = cands.select(cands.kind == KIND_SEM)
    assert 0 < len(sem) < 8
    assert np.all(sem.xy[:, 1] < 3.45 - 0.25)  # south of the shelf, with the footprint
    assert np.all(planner.grid.is_traversable_xy(cands.xy)) and np.all(np.isfinite(s_travel))
    geo = cands.select(cands.kind == KIND_GEO)
    assert len(geo) == 8 * len(planner.lattice_xy)


def test_geometric_candidates_have_eight_headings_per_point() -> None:
    c = geometric_candidates(np.array([[1.0, 1.0], [2.0, 1.0]]), 8)
    assert len(c) == 16
    np.testing.assert_allclose(c.yaw[:8], np.arange(8) * math.pi / 4)
    assert np.all(c.target == -1)


def test_semantic_candidate_wins_when_a_node_is_uncertain_and_visible() -> None:
    cfg = PlannerConfig()
    planner = make_planner(cfg)
    planner.coverage.covered[:] = True  # isolate the certainty term
    travel = planner.grid.travel_field((2.5, 1.0))
    assert travel is not None
    # A ring viewpoint 0.7 m south of node 0, facing it; a geometric viewpoint at the same travel distance
    # looking west at node 1. Each sees only its own node.
    cands = Candidates(xy=np.array([[2.5, 1.8], [1.7, 1.0]]), yaw=np.array([math.pi / 2, math.pi]),
                       kind=np.array([KIND_SEM, KIND_GEO], np.int8), target=np.array([0, -1]))
    s_travel = travel.at(planner.grid, cands.xy)
    assert s_travel[0] == pytest.approx(s_travel[1])

    def scores(h0: float, h1: float):
        nodes = nodes_from_graph(S.graph_of([S.node(0, (2.5, 2.5, 0.8), 0.15, h0),
                                             S.node(1, (1.0, 1.0, 0.8), 0.15, h1)]))
        vis = planner.visibility_model(nodes).compute(cands.xy, cands.yaw)
        return vis, planner.score(nodes, cands, vis, s_travel)

    vis, sc = scores(1.5, 0.1)
    assert vis[0, 0] > 0.05 and vis[0, 1] == 0.0 and vis[1, 1] > 0.05 and vis[1, 0] == 0.0
    # S_cert = dH / (1.5 + 0.1) with dH = H (1 - exp(-alpha Vis)) (no history: Nov = 1)
    assert sc.s_cert[0] == pytest.approx(1.5 * (1 - math.exp(-cfg.alpha * vis[0, 0])) / 1.6)
    assert sc.s_final[0] > sc.s_final[1]
    # Make the other node the uncertain one and the geometric view wins.
    _, sc = scores(0.1, 1.5)
    assert sc.s_final[1] > sc.s_final[0]


def test_decide_picks_a_ring_view_once_the_room_is_covered() -> None:
    cfg = PlannerConfig(geo_spacing_m=1.0)
    planner = make_planner(cfg)
    planner.coverage.covered[:] = True
    nodes = nodes_from_graph(S.graph_of([S.node(3, (3.05, 2.3, 0.8), 0.1, 1.2)]))
    decision, why = planner.decide(nodes, (1.0, 1.0))
    assert decision is not None, why
    assert decision.kind == "semantic" and decision.target_node_id == 3 and decision.focus_node_id == 3
    assert decision.scores["S_cov"] == 0.0 and decision.scores["S_cert"] > 0
    assert set(decision.timings_s) >= {"travel", "candidates", "visibility", "scoring"}
    # With the node resolved from every side there is nothing left to gain anywhere.
    resolved = nodes_from_graph(S.graph_of([S.node(3, (3.05, 2.3, 0.8), 0.1, 0.0)]))
    decision, _ = planner.decide(resolved, (1.0, 1.0))
    assert decision is not None and decision.scores["S_final"] == 0.0


def test_novelty_steers_away_from_past_bearings() -> None:
    cfg = PlannerConfig(geo_spacing_m=1.0)
    planner = make_planner(cfg)
    planner.coverage.covered[:] = True
    # Seen many times from due south (bearing node->camera = -pi/2): the next view must come from elsewhere.
    nodes = nodes_from_graph(S.graph_of([S.node(3, (2.5, 2.0, 0.8), 0.1, 1.2, bearings=[-math.pi / 2])]))
    decision, _ = planner.decide(nodes, (2.5, 1.0))
    assert decision is not None
    bearing = math.atan2(decision.y_m - 2.0, decision.x_m - 2.5)
    assert abs((bearing + math.pi / 2 + math.pi) % (2 * math.pi) - math.pi) > math.radians(20)


def test_empty_graph_and_no_free_space() -> None:
    cfg = PlannerConfig()
    planner = make_planner(cfg)
    decision, _ = planner.decide(nodes_from_graph(None), (2.5, 1.0))
    assert decision is not None and decision.kind == "geometric" and decision.scores["S_cov"] > 0
    blocked = S.room_map(width_m=0.4, depth_m=0.4)  # smaller than the footprint allows
    grid = PlanningGrid(blocked, resolution_m=0.1, footprint_radius_m=0.25)
    p2 = UGTPlanner(cfg, grid, CoverageModel(grid, max_range_m=4.0, fov_x_rad=1.0), S.robot_description())
    decision, why = p2.decide(nodes_from_graph(None), (0.2, 0.2))
    assert decision is None and "traversable" in why


def _dirichlet_graph(belief: str) -> tuple[object, int, int]:
    """A graph built by the graph core itself: node 0 seen from six bearings 60 degrees apart with evidence that
    stays flat over all three labels (irreducibly ambiguous), node 1 seen once with clear evidence."""
    from services.graph.core import Psgg, Vocab
    from services.graph.params import PsggParams
    from services.graph.synthetic import box_surface, observation, unit

    vocab = Vocab.create(vocabulary_id="v", model_id="t", labels=["mug", "clock", "bowl"], embeddings=np.eye(3))
    g = Psgg(PsggParams(belief=belief, tau=5.0), vocab)
    ambiguous = box_surface((2.4, 1.9, 0.7), (2.6, 2.1, 0.9))
    clear = box_surface((0.9, 2.4, 0.7), (1.1, 2.6, 0.9))
    for k in range(6):
        b = k * math.pi / 3
        g.integrate([observation(ambiguous, unit([1, 1, 1]), unit([1, 0, 0]))], frame_id=k,
                    camera_xy=(2.5 + 1.0 * math.cos(b), 2.0 + 1.0 * math.sin(b)))
    g.integrate([observation(clear, unit([1, 0.3, 0]), unit([1, 0, 0]))], frame_id=6, camera_xy=(1.0, 1.5))
    return g.to_message(version=1, frame_id=6, stamp_s=0.0), 0, 1


def test_an_ambiguous_node_with_flat_evidence_from_six_bearings_attracts_no_views() -> None:
    planner = make_planner(PlannerConfig())
    graph, amb, clear = _dirichlet_graph("dirichlet")
    nodes = nodes_from_graph(graph)
    assert nodes.dirichlet and graph.nodes[amb].ambiguous and not graph.nodes[clear].ambiguous
    travel = planner.grid.travel_field((2.5, 1.0))
    assert travel is not None
    cands, s_travel = planner.generate(nodes, travel, PlannerMemory())
    vis = planner.visibility_model(nodes).compute(cands.xy, cands.yaw)
    dI = planner.score(nodes, cands, vis, s_travel).dH
    assert dI[:, amb].max() < 0.25 * dI[:, clear].max()  # a view of it is worth little next to the other node
    decision, _ = planner.decide(nodes, (2.5, 1.0))
    assert decision is not None and decision.focus_node_id != amb and decision.target_node_id != amb
    # the paper's gain H (1 - exp(-alpha Obs)) on the paper's belief: the same node draws views
    paper = nodes_from_graph(_dirichlet_graph("paper")[0])
    dH = planner.score(paper, cands, planner.visibility_model(paper).compute(cands.xy, cands.yaw), s_travel).dH
    assert dH[:, amb].max() > dH[:, clear].max()
