"""A team sharing one graph: a teammate's pending view counts as taken (services/planner/team.py)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from services.planner import synthetic as S
from services.planner.config import PlannerConfig
from services.planner.mission import Mission
from services.planner.team import TeamBoard, View, claim_bearings, claimed_coverage, decide_with_claims
from services.planner.ugt import KIND_GEO, Candidates, PlannerMemory, UGTPlanner, nodes_from_graph

ROBOT_XY = (2.5, 1.0)  # on the room's mirror axis x = 2.5
NODE = (2.5, 2.5, 0.8)
# Two views mirrored about x = 2.5, both facing the node from 1 m: equal travel, equal Vis, equal coverage.
A = View(1.8, 1.8, math.atan2(0.7, 0.7))
B = View(3.2, 1.8, math.atan2(0.7, -0.7))


def make_planner(cfg: PlannerConfig) -> UGTPlanner:
    return S.room_planner(cfg, robot_xy=ROBOT_XY)


def two_candidates() -> Candidates:
    return Candidates(xy=np.array([[A.x_m, A.y_m], [B.x_m, B.y_m]]), yaw=np.array([A.yaw_rad, B.yaw_rad]),
                      kind=np.array([KIND_GEO, KIND_GEO], np.int8), target=np.array([-1, -1]))


def score_pair(planner: UGTPlanner, claims: list[View]) -> np.ndarray:
    """S_final of A and B, scored the way ``decide_with_claims`` scores (claims in H_i and in C_t)."""
    nodes = nodes_from_graph(S.graph_of([S.node(0, NODE, 0.15, 1.2)]))
    cands = two_candidates()
    travel = planner.grid.travel_field(ROBOT_XY)
    assert travel is not None
    s_travel = travel.at(planner.grid, cands.xy)
    if claims:
        xy, yaw = np.array([[v.x_m, v.y_m] for v in claims]), np.array([v.yaw_rad for v in claims])
        nodes = claim_bearings(nodes, planner.visibility_model(nodes).compute(xy, yaw), xy)
    with claimed_coverage(planner.coverage, claims):
        vis = planner.visibility_model(nodes).compute(cands.xy, cands.yaw)
        assert vis[0, 0] > 0.05 and vis[0, 0] == pytest.approx(vis[1, 0], rel=0.05)
        return planner.score(nodes, cands, vis, s_travel, PlannerMemory()).s_final


def test_a_candidate_equal_to_a_teammates_pending_view_loses_to_an_otherwise_equal_one() -> None:
    planner = make_planner(PlannerConfig())
    alone = score_pair(planner, [])
    assert alone[0] > 0 and alone[0] == pytest.approx(alone[1], rel=0.1)  # mirrored: a tie without the team
    claimed_a = score_pair(planner, [A])
    assert claimed_a[1] > 2 * claimed_a[0]  # the teammate is about to take A: B wins
    assert claimed_a[1] == pytest.approx(alone[1], rel=0.35)  # and B is worth about what it was
    claimed_b = score_pair(planner, [B])
    assert claimed_b[0] > 2 * claimed_b[1]  # the rule does not depend on which side
    assert not planner.coverage.covered.any()  # the claims' coverage is undone after scoring


def test_each_term_on_its_own() -> None:
    planner = make_planner(PlannerConfig())
    cands = two_candidates()
    # S_cov: FOV(A) is claimed, B's cells are still new
    with claimed_coverage(planner.coverage, [A]):
        new = planner.coverage.new_cells(cands.xy, cands.yaw)
    assert new[0] == 0 and new[1] > 0
    # Nov: A's bearing joins the history of the node it sees, and of no node it does not see
    nodes = nodes_from_graph(S.graph_of([S.node(0, NODE, 0.15, 1.2), S.node(1, (0.5, 3.5, 0.8), 0.15, 1.2)]))
    vis = np.array([[0.2, 0.0]])
    out = claim_bearings(nodes, vis, np.array([[A.x_m, A.y_m]]))
    assert out.history.shape == (2, 1)
    assert out.history[0, 0] == pytest.approx(math.atan2(A.y_m - NODE[1], A.x_m - NODE[0]))
    assert np.isnan(out.history[1, 0])


def test_decisions_of_two_planners_differ_once_the_first_is_claimed() -> None:
    cfg = PlannerConfig(geo_spacing_m=0.5)
    planner = make_planner(cfg)
    planner.coverage.covered[:] = True  # only the node is left to look at
    nodes = nodes_from_graph(S.graph_of([S.node(0, NODE, 0.15, 1.2)]))
    first, why = planner.decide(nodes, ROBOT_XY, PlannerMemory())
    assert first is not None, why
    mate = View(first.x_m, first.y_m, first.yaw_rad)
    second, why = decide_with_claims(planner, nodes, ROBOT_XY, PlannerMemory(), [mate])
    assert second is not None, why
    assert second.scores["team_claims"] == 1.0
    b1 = math.atan2(first.y_m - NODE[1], first.x_m - NODE[0])
    b2 = math.atan2(second.y_m - NODE[1], second.x_m - NODE[0])
    # another bearing on the node, beyond the sim's pose tolerance (novelty there is sin(pi/2 * 10/45) = 0.34 at
    # least; the nearer views at a small angle still win on travel)
    assert abs(math.remainder(b1 - b2, math.tau)) > math.radians(10)


def test_a_fully_claimed_scene_still_yields_a_view() -> None:
    planner = make_planner(PlannerConfig(geo_spacing_m=1.0))
    planner.coverage.covered[:] = True
    nodes = nodes_from_graph(S.graph_of([S.node(0, NODE, 0.15, 0.0)]))  # nothing to gain anywhere
    decision, _ = decide_with_claims(planner, nodes, ROBOT_XY, PlannerMemory(), [A])
    assert decision is not None and decision.scores["S_final"] == 0.0  # the mission then ends as it would alone


def test_board_keeps_pending_goals_until_their_result() -> None:
    board = TeamBoard()
    board.on_goal("robot1", 7, A)
    board.on_goal("robot2", 3, B)
    assert board.pending() == [A, B]
    board.on_result("robot1", 6, frame_id=4, achieved=A)  # an older goal's result: goal 7 is still pending
    assert board.pending() == [A, B]
    assert board.taken_since(0) == ([(4, A, None)], 1)  # goal 6 was never heard of: the achieved pose only
    board.on_result("robot1", 7, frame_id=-1, achieved=A)  # refused: nothing was looked from
    assert board.pending() == [B] and board.frames == 1
    board.on_goal("robot2", 4, A)  # robot2's next goal came before the result of goal 3
    board.on_result("robot2", 3, frame_id=9, achieved=B)
    assert board.pending() == [A] and board.frames == 2
    views, index = board.taken_since(0)
    assert views == [(4, A, None), (9, B, B)] and index == 2 and board.taken_since(index) == ([], 2)
    assert board.integrated_in(9) is None
    board.on_graph_update(9, 12)
    assert board.integrated_in(9) == 12
    board.on_status("robot2", "m", done=True, converged=False)
    assert board.converged_by("m") is None
    board.on_status("robot2", "m", done=True, converged=True)
    assert board.converged_by("m") == "robot2" and board.converged_by("other") is None


def test_teammates_frames_are_accounted_for_and_their_views_cover() -> None:
    w = S.ToyWorld(robot=S.robot_description(), occupancy=S.room_map(), nodes=S.shelf_nodes())
    graph = w.graph()

    def make(team: TeamBoard | None) -> Mission:
        return Mission(PlannerConfig(), mission_id="m", method="scout", max_steps=10, occupancy=w.occupancy,
                       robot=w.robot, graph=graph, team=team)

    board = TeamBoard()
    alone, with_team = make(None), make(board)
    board.on_result("robot1", 1, frame_id=1, achieved=View(2.5, 1.5, math.pi / 2))
    board.on_result("robot1", 2, frame_id=3, achieved=View(1.0, 1.0, 0.0))
    # the graph integrated the teammate's frame 1 in version v + 1 and frame 3 in v + 2; the missions hold v + 1
    board.on_graph_update(1, graph.version + 1)
    board.on_graph_update(3, graph.version + 2)
    later = dataclasses.replace(graph, frames_integrated=graph.frames_integrated + 1, version=graph.version + 1)
    for m in (alone, with_team):
        m.on_graph(later)
        m.end_step()
    assert alone.foreign_frames == 1 and with_team.foreign_frames == 0
    assert len(with_team.memory.looked_from) == 2  # both poses are excluded from repeats at once
    one_view = with_team.coverage.coverage
    assert one_view > 0 and alone.coverage.coverage == 0  # only frame 1's view covers: frame 3 is not in v + 1
    assert [v.x_m for _f, v in with_team._team_waiting] == [1.0]
    with_team.on_graph(dataclasses.replace(later, frames_integrated=later.frames_integrated + 1,
                                           version=graph.version + 2))
    with_team.end_step()
    assert with_team.coverage.coverage > one_view and not with_team._team_waiting
    # a teammate declared this mission converged on the shared graph: this robot's mission ends, converged
    board.on_status("robot1", "m", done=True, converged=True)
    assert with_team.next_goal() is None and with_team.done and with_team.converged
    assert "robot1 declared convergence" in with_team.reason


@pytest.mark.parametrize("team", [["robot0"], ["robot1", "robot1"], ["bad/name"]])
def test_a_team_lists_other_robots_each_once(team: list[str]) -> None:
    from services.graph.config import GraphConfig

    with pytest.raises(ValueError):
        GraphConfig(team=team)
    with pytest.raises(ValueError):
        PlannerConfig(team=team)
