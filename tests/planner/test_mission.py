"""The mission loop core driven without a bus: convergence, cap, fallbacks, the lawnmower and the stall rule."""

from __future__ import annotations

import itertools
import math

import numpy as np

from common.messages import GoalResult, MissionStatus, SceneGraph
from services.planner import synthetic as S
from services.planner.config import PlannerConfig
from services.planner.mission import Mission, run_mission


class FakeIO:
    """MissionIO over a ToyWorld; knobs to drop results or graph updates."""

    def __init__(self, world: S.ToyWorld, *, drop_results: bool = False, drop_updates: bool = False,
                 stop_after: int | None = None) -> None:
        self.world = world
        self.goals: list = []
        self.statuses: list[MissionStatus] = []
        self._result: GoalResult | None = None
        self.drop_results, self.drop_updates, self.stop_after = drop_results, drop_updates, stop_after
        self.state_queries = 0

    def publish_goal(self, goal) -> None:
        self.goals.append(goal)
        self._result = self.world.go(goal.goal_id, goal.x_m, goal.y_m, goal.yaw_rad)

    def wait_goal_result(self, goal_id: int, timeout_s: float) -> GoalResult | None:
        return None if self.drop_results else self._result

    def wait_graph_update(self, frame_id: int, timeout_s: float) -> SceneGraph | None:
        return None if self.drop_updates else self.world.graph()

    def query_graph_state(self) -> SceneGraph | None:
        self.state_queries += 1
        return self.world.graph()

    def query_map_and_robot(self):
        return self.world.occupancy, self.world.robot

    def publish_status(self, status: MissionStatus) -> None:
        self.statuses.append(status)

    def should_stop(self) -> bool:
        return self.stop_after is not None and len(self.goals) >= self.stop_after

    def restarted(self) -> set[str]:
        return set()


def world(**kw) -> S.ToyWorld:
    return S.ToyWorld(robot=S.robot_description(), occupancy=S.room_map(), nodes=S.shelf_nodes(), **kw)


def mission(w: S.ToyWorld, cfg: PlannerConfig | None = None, *, method: str = "scout", max_steps: int = 50,
            graph: SceneGraph | None = None) -> Mission:
    return Mission(cfg or PlannerConfig(), mission_id="m1", method=method, max_steps=max_steps,
                   occupancy=w.occupancy, robot=w.robot, graph=graph if graph is not None else w.graph())


def events(io: FakeIO) -> list[str]:
    return [e for s in io.statuses for e in s.events]


def test_scout_converges_with_coverage_rising_and_entropy_falling() -> None:
    w = world(pose_noise_m=0.1, pose_noise_rad=math.radians(6), seed=1)
    io = FakeIO(w)
    final = run_mission(mission(w), io)
    assert final.done and final.converged and final.reason == "converged"
    cov = [s.coverage for s in io.statuses]
    ent = [s.mean_entropy for s in io.statuses]
    assert all(b >= a for a, b in itertools.pairwise(cov))  # coverage never falls
    assert cov[-1] >= 0.95 and final.max_entropy < 0.7
    assert ent[-1] < ent[0]
    assert [s.step for s in io.statuses] == list(range(len(io.statuses)))
    assert sum(s.done for s in io.statuses) == 1 and io.statuses[-1].done
    assert {g.kind for g in io.goals} == {"semantic", "geometric"}
    assert all({"S_cert", "S_cov", "S_travel", "S_final"} <= set(g.scores) for g in io.goals)
    assert len({g.goal_id for g in io.goals}) == len(io.goals)
    # Coverage follows the achieved pose, which is in the status
    assert io.statuses[1].achieved_pose is not None
    assert final.path_length_m > 0


def test_observation_cap_ends_the_mission() -> None:
    w = world()
    io = FakeIO(w)
    final = run_mission(mission(w, max_steps=3), io)
    assert final.done and not final.converged and "cap of 3" in final.reason
    assert len(io.goals) == 3 and final.step == 3


def test_goal_result_timeouts_end_the_mission_cleanly() -> None:
    w = world()
    io = FakeIO(w, drop_results=True)
    cfg = PlannerConfig(max_consecutive_failures=3)
    final = run_mission(mission(w, cfg), io)
    assert final.done and "3 goals in a row" in final.reason
    assert sum("result timeout" in e for e in events(io)) == 3


def test_graph_update_timeout_falls_back_to_graph_state() -> None:
    w = world()
    io = FakeIO(w, drop_updates=True)
    final = run_mission(mission(w, max_steps=4), io)
    assert final.done and io.state_queries == 4
    assert sum("graph update timeout" in e for e in events(io)) == 4
    assert final.mean_entropy < 1.2  # the fallback still delivered the new graph


def test_unreachable_goal_is_reported_and_avoided() -> None:
    w = world()
    first = mission(world()).next_goal()
    assert first is not None
    w.unreachable_xy, w.unreachable_radius_m = (first.x_m, first.y_m), 0.05
    io = FakeIO(w)
    final = run_mission(mission(w, max_steps=6), io)
    assert any(f"goal {io.goals[0].goal_id} unreachable" in e for e in events(io))
    later = [(g.x_m, g.y_m) for g in io.goals[1:]]
    assert all(math.hypot(x - first.x_m, y - first.y_m) > 0.3 for x, y in later)
    assert final.done


def test_empty_graph_runs_on_geometry_only() -> None:
    w = S.ToyWorld(robot=S.robot_description(), occupancy=S.room_map(), nodes=S.shelf_nodes(1))
    empty = S.graph_of([])
    m = mission(w, graph=empty, max_steps=4)
    io = FakeIO(w)
    io.wait_graph_update = lambda frame_id, timeout_s: empty  # the graph never finds anything
    final = run_mission(m, io)
    assert final.done and final.n_nodes == 0
    assert all(g.kind == "geometric" for g in io.goals)
    assert "graph is empty: geometric candidates only" in events(io)


def test_no_free_space_ends_with_a_reason() -> None:
    tiny = S.room_map(width_m=0.4, depth_m=0.4, shelf=None)
    robot = S.robot_description(x_m=0.2, y_m=0.2)
    w = S.ToyWorld(robot=robot, occupancy=tiny, nodes=S.shelf_nodes(1))
    io = FakeIO(w)
    final = run_mission(Mission(PlannerConfig(), mission_id="m", method="scout", max_steps=5, occupancy=tiny,
                                robot=robot, graph=None), io)
    assert final.done and not final.converged and "traversable" in final.reason and not io.goals


def test_stop_request_ends_the_mission() -> None:
    w = world()
    io = FakeIO(w, stop_after=2)
    final = run_mission(mission(w), io)
    assert final.done and final.reason == "stopped by command" and len(io.goals) == 2


def test_lawnmower_sweeps_in_order_without_looking_at_the_graph() -> None:
    w1, w2 = world(), world()
    io1, io2 = FakeIO(w1), FakeIO(w2)
    w2.H = {k: 0.0 for k in w2.H}  # a different graph must not change the sweep
    final = run_mission(mission(w1, method="lawnmower", max_steps=20), io1)
    run_mission(mission(w2, method="lawnmower", max_steps=20), io2)
    poses1 = [(g.x_m, g.y_m, g.yaw_rad) for g in io1.goals]
    assert poses1 == [(g.x_m, g.y_m, g.yaw_rad) for g in io2.goals]
    assert all(g.kind == "lawnmower" for g in io1.goals)
    assert 12 <= len(poses1) <= 20  # the finest sweep that fits the budget
    assert final.done and final.coverage > 0.8
    # serpentine: consecutive positions are lattice neighbours or the same point (turning in place)
    xy = np.array([p[:2] for p in poses1])
    steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    assert steps.max() <= 2.0 * np.median(steps[steps > 0]) + 1e-9


def test_stubborn_node_is_detected_and_the_pure_paper_mode_does_not() -> None:
    # Node 6 only responds to views from the east; from everywhere else its entropy stays put.
    def run(adaptive: bool) -> tuple[MissionStatus, list[str]]:
        w = world(hard={6: 0.0}, seed=2)
        io = FakeIO(w)
        final = run_mission(mission(w, PlannerConfig(adaptive=adaptive)), io)
        return final, events(io)

    final_a, ev_a = run(True)
    assert any("node 6 unresolved" in e for e in ev_a)
    final_p, ev_p = run(False)
    assert not any("unresolved" in e for e in ev_p)
    assert final_a.converged
    assert final_a.step <= final_p.step  # on this toy scene, adapting does not cost extra observations


def test_a_refused_goal_is_reported_and_does_not_count_as_an_observation() -> None:
    w = world()
    first = mission(world()).next_goal()
    assert first is not None
    w.unreachable_xy, w.unreachable_radius_m = (first.x_m, first.y_m), 0.05  # the sim refuses it, no frame
    io = FakeIO(w)
    final = run_mission(mission(w, max_steps=6), io)
    assert final.refused_goals == 1 and final.step == 6
    assert len(io.goals) == 7  # six observations plus the refused goal
    assert sum(1 for s in io.statuses if s.goal is not None) == 7


def test_runs_of_refusals_end_the_mission() -> None:
    w = world()
    w.unreachable_xy, w.unreachable_radius_m = (2.5, 2.0), 100.0  # every goal refused
    io = FakeIO(w)
    final = run_mission(mission(w, PlannerConfig(max_consecutive_failures=3), max_steps=10), io)
    assert final.done and final.step == 0 and final.refused_goals == 3 and "refused" in final.reason


class ForgetfulWorld(S.ToyWorld):
    """A toy graph that forgets where node 6 was seen from (as when a fragment is re-created under a new id) and
    never resolves it: the paper's planner then asks for the same best view again and again."""

    def go(self, goal_id: int, x_m: float, y_m: float, yaw_rad: float) -> GoalResult:
        result = super().go(goal_id, x_m, y_m, yaw_rad)
        self.bearings[6] = []
        return result


def _repeats(avoid: bool) -> tuple[int, MissionStatus]:
    w = ForgetfulWorld(robot=S.robot_description(), occupancy=S.room_map(), nodes=S.shelf_nodes(),
                       hard={6: 4.0}, hard_sector_rad=0.01)
    io = FakeIO(w)
    final = run_mission(mission(w, PlannerConfig(adaptive=False, avoid_repeated_poses=avoid), max_steps=25), io)
    poses = [(s.achieved_pose.x_m, s.achieved_pose.y_m, s.achieved_pose.yaw_rad) for s in io.statuses
             if s.achieved_pose is not None and s.goal is not None]
    repeats = sum(1 for k, g in enumerate(io.goals[1:], start=1)
                  if any(math.hypot(g.x_m - x, g.y_m - y) <= 0.10
                         and abs(math.remainder(g.yaw_rad - yaw, math.tau)) <= math.radians(6.0)
                         for x, y, yaw in poses[:k]))
    return repeats, final


def test_no_goal_repeats_a_pose_already_looked_from() -> None:
    assert _repeats(False)[0] >= 3  # the failure: one view asked for again and again
    repeats, final = _repeats(True)
    assert repeats == 0 and final.repeated_poses == 0
