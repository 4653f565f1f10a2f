"""The mission loop as a pure core: choose a viewpoint, wait for the robot and the graph, account, repeat.

``Mission`` holds one mission's state (pose, coverage, graph, budget, events) and makes every decision; it does no
I/O. ``run_mission`` drives it through a ``MissionIO`` (the node implements it on the bus; tests implement it with
plain Python), so the whole loop, its timeouts and fallbacks can be exercised without a bus.

Beyond the paper (``adaptive``): after each view the planner checks the node it mainly meant to resolve (the
largest predicted ΔH at the chosen view, the "focus"):
1. it predicts Vis of the focus from the ACHIEVED pose; below ``reach_vis_fraction`` of the planned Vis the view
   is a pose miss (the navigation tolerance, not the object, is to blame): logged, not held against the node;
2. otherwise, an observed entropy drop below ``stall_min_gain_fraction`` of the predicted ΔH is a failed view;
   after ``stall_patience`` failed views in a row the node is stubborn: its ring is widened (three radii, twice the
   views) and Obs counts zero within ``stall_exclusion_rad`` of the bearings that failed; after ``stall_give_up``
   failed views it is dropped from V_sem and S_cert (it still has to fall below the threshold to converge).

Frames that answer no goal of the mission (another peer publishing on ``sim/frame``) are not its observations: the
mission counts the frames its own goals produced against the graph's ``frames_integrated`` since the mission
started; a surplus means the graph holds views the mission did not ask for, and the mission then does not declare
convergence on that graph (it runs to its cap or another end) and says so in a status event. A team mission
(``team``: robots sharing one graph, ``services/planner/team.py``) counts its teammates' announced frames as
accounted for too, and scores with their pending views claimed.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from common.log import kv
from common.messages import BasePose, Goal, GoalResult, MissionStatus, OccupancyMap, RobotDescription, SceneGraph
from services.planner.config import PlannerConfig
from services.planner.grid import CoverageModel, PlanningGrid
from services.planner.lawnmower import plan_sweep
from services.planner.team import TeamBoard, View, decide_with_claims
from services.planner.ugt import Decision, NodeSet, PlannerMemory, UGTPlanner, nodes_from_graph

log = logging.getLogger("scout.planner.mission")


@dataclass
class _Pending:
    goal: Goal
    decision: Decision | None
    nodes_before: NodeSet
    result: GoalResult | None = None


class Mission:
    """State and decisions of one mission (SCOUT or lawnmower) over a fixed prior map."""

    def __init__(
        self,
        cfg: PlannerConfig,
        *,
        mission_id: str,
        method: str,
        max_steps: int,
        occupancy: OccupancyMap,
        robot: RobotDescription,
        graph: SceneGraph | None,
        first_goal_id: int = 1,
        clock: Callable[[], float] = time.time,
        team: TeamBoard | None = None,
    ) -> None:
        if method not in ("scout", "lawnmower"):
            raise ValueError(f"unknown method {method!r}")
        self.cfg = cfg
        self.mission_id = mission_id
        self.method = method
        self.max_steps = max_steps
        self.clock = clock
        self.robot = robot
        self.pose = (robot.start_pose.x_m, robot.start_pose.y_m, robot.start_pose.yaw_rad)
        self.step = 0
        self.path_length_m = 0.0
        self.done = False
        self.converged = False
        self.reason = ""
        self.events: list[str] = []
        self.memory = PlannerMemory()
        self.fail_count: dict[int, int] = {}
        self.consecutive_failures = 0
        self.refused_goals = 0  # refused by the sim without a frame: not observations (the step is given back)
        self.repeated_poses = 0  # achieved poses that repeat an earlier one within the repeat tolerance
        self.graph = graph
        self.nodes = nodes_from_graph(graph)
        self._next_goal_id = first_goal_id
        self._pending: _Pending | None = None
        self._last_goal: Goal | None = None
        self._last_achieved: BasePose | None = None
        self.sweep = np.zeros((0, 3))
        self.sweep_spacing_m = 0.0
        self._sweep_index = 0
        self.resumed = False  # True after restore(): a restarted planner took the mission over
        # Frame accounting (see the module docstring): the graph's frame count when the mission started (None: no
        # graph yet, taken from the first one), the frames this mission's goal results announced, and how many extra
        # frames its own goals may legitimately have produced (a goal re-sent after a sim outage, the goal in flight
        # when a previous planner process died).
        self._frames_at_start: int | None = graph.frames_integrated if graph is not None else None
        self._own_frames = 0
        self._extra_frames_allowed = 0
        self.foreign_frames = 0  # frames in the graph that answer no goal of this mission (the largest count seen)
        # Teammates sharing the graph: their frames since this mission started are accounted for, their achieved
        # views join C_t and the poses looked from (``_sync_team``).
        self.team = team
        self._team_frames_at_start = team.frames if team is not None else 0
        self._team_taken = 0
        self._team_waiting: list[tuple[int, View]] = []  # teammates' views whose frame the held graph lacks yet
        self._build_map(occupancy)

    # -- map ------------------------------------------------------------------------------------------------------
    def _build_map(self, occupancy: OccupancyMap) -> None:
        self.occupancy = occupancy
        self.grid = PlanningGrid(occupancy, resolution_m=self.cfg.planning_resolution_m,
                                 footprint_radius_m=self.robot.footprint_radius_m,
                                 unknown_is_free=self.cfg.unknown_is_free)
        coverage_range_m = min(self.cfg.coverage_range_m or self.robot.max_range_m, self.robot.max_range_m)
        self.coverage = CoverageModel(self.grid, max_range_m=coverage_range_m,
                                      fov_x_rad=self.robot.intrinsics.fov_x_rad, n_rays=self.cfg.coverage_rays)
        self.planner = UGTPlanner(self.cfg, self.grid, self.coverage, self.robot, occupancy)
        travel = self.grid.travel_field(self.pose[:2])
        if travel is None:
            self.event("map has no free space for the robot footprint")
            return
        lattice = self.planner.lattice_xy
        reachable = lattice[np.isfinite(travel.at(self.grid, lattice))] if len(lattice) else lattice
        n_targets = self.coverage.set_targets(reachable)
        log.info("map ready", extra=kv(cells=self.grid.shape, resolution_m=self.grid.resolution_m,
                                       traversable=int(self.grid.traversable.sum()), targets=n_targets,
                                       lattice=len(lattice), reachable=len(reachable)))
        if self.method == "lawnmower":
            self.sweep, self.sweep_spacing_m = plan_sweep(self.grid, travel, budget=self.max_steps,
                                                          headings=self.cfg.lawnmower_headings,
                                                          spacing_m=self.cfg.lawnmower_spacing_m,
                                                          fits=self.planner.base_fits)
            self._sweep_index = 0
            self.event(f"lawnmower sweep of {len(self.sweep)} viewpoints at {self.sweep_spacing_m:.2f} m spacing")

    def on_sim_restart(self, occupancy: OccupancyMap | None, robot: RobotDescription | None) -> None:
        """The sim came back: take its robot description and map; the robot is back at its start pose."""
        if robot is not None:
            self.robot = robot
            if self._last_achieved is None and not self.resumed:
                self.pose = (robot.start_pose.x_m, robot.start_pose.y_m, robot.start_pose.yaw_rad)
            # else: a sim with a state_dir resumes at its last pose; the next goal result reports the true pose
        changed = occupancy is not None and (
            occupancy.grid.shape != self.occupancy.grid.shape
            or occupancy.resolution_m != self.occupancy.resolution_m
            or not np.array_equal(occupancy.grid, self.occupancy.grid)
        )
        if changed and occupancy is not None:
            covered = self.coverage.covered.copy()
            self._build_map(occupancy)
            if covered.shape == self.coverage.covered.shape:
                self.coverage.covered[:] = covered
            self.event("sim back after an outage with a different map: planning grid rebuilt")
        else:
            self.event("sim back after an outage (restart or freeze): map unchanged, re-read map and robot")

    # -- persistence (what a restarted planner needs to resume the same mission) ---------------------------------
    def snapshot(self) -> dict[str, object]:
        """The mission's resumable state as JSON-ready data: id, method, cap, step, pose, path length, covered
        cells C_t (flat indices into the planning grid), the planner memory (history) and the goal counter."""
        mem = self.memory
        return {
            "format": "scout-mission", "version": 1,
            "mission_id": self.mission_id, "method": self.method, "max_steps": self.max_steps, "step": self.step,
            "pose": list(self.pose), "path_length_m": self.path_length_m, "done": self.done,
            "grid_shape": list(self.coverage.covered.shape),
            "covered": np.flatnonzero(self.coverage.covered).tolist(),
            "failed_bearings": {str(k): v for k, v in mem.failed_bearings.items()},
            "stubborn": sorted(mem.stubborn), "given_up": sorted(mem.given_up),
            "unreachable_xy": [list(p) for p in mem.unreachable_xy],
            "looked_from": [list(p) for p in mem.looked_from],
            "refused_goals": self.refused_goals, "repeated_poses": self.repeated_poses,
            "fail_count": {str(k): v for k, v in self.fail_count.items()},
            "consecutive_failures": self.consecutive_failures, "sweep_index": self._sweep_index,
            "next_goal_id": self._next_goal_id,
        }

    def restore(self, state: dict[str, object]) -> None:
        """Resume from ``snapshot()`` taken by an earlier planner process on the same map. Raises ValueError when
        the state belongs to another mission or map, or is malformed."""
        try:
            if state.get("format") != "scout-mission" or state.get("version") != 1:
                raise ValueError(f"unknown format {state.get('format')!r} version {state.get('version')!r}")
            if state["mission_id"] != self.mission_id or state["method"] != self.method:
                raise ValueError(f"state is for mission {state['mission_id']!r} ({state['method']})")
            shape = tuple(int(v) for v in state["grid_shape"])  # type: ignore[attr-defined]
            if shape != self.coverage.covered.shape:
                raise ValueError(f"planning grid {shape} differs from the map's {self.coverage.covered.shape}")
            covered = np.asarray(state["covered"], dtype=np.int64)
            if covered.size and (covered.min() < 0 or covered.max() >= self.coverage.covered.size):
                raise ValueError("covered cell index out of range")
            pose = tuple(float(v) for v in state["pose"])  # type: ignore[attr-defined]
            if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
                raise ValueError(f"bad pose {pose}")
            step, goal_id = int(state["step"]), int(state["next_goal_id"])  # type: ignore[call-overload]
            memory = PlannerMemory(
                failed_bearings={int(k): [float(b) for b in v]
                                 for k, v in state["failed_bearings"].items()},  # type: ignore[attr-defined]
                stubborn={int(v) for v in state["stubborn"]},  # type: ignore[attr-defined]
                given_up={int(v) for v in state["given_up"]},  # type: ignore[attr-defined]
                unreachable_xy=[(float(p[0]), float(p[1])) for p in state["unreachable_xy"]],  # type: ignore[attr-defined]
                looked_from=[(float(p[0]), float(p[1]), float(p[2]))
                             for p in state.get("looked_from", [])],  # type: ignore[attr-defined]
            )
            refused = int(state.get("refused_goals", 0))  # type: ignore[call-overload]
            repeated = int(state.get("repeated_poses", 0))  # type: ignore[call-overload]
            fail_count = {int(k): int(v) for k, v in state["fail_count"].items()}  # type: ignore[attr-defined]
            consecutive = int(state["consecutive_failures"])  # type: ignore[call-overload]
            sweep_index = int(state["sweep_index"])  # type: ignore[call-overload]
            path_length_m = float(state["path_length_m"])  # type: ignore[arg-type]
        except (KeyError, TypeError, AttributeError, IndexError) as exc:
            raise ValueError(f"malformed mission state: {exc!r}") from exc
        if not 0 <= step <= self.max_steps:
            raise ValueError(f"step {step} outside [0, {self.max_steps}]")
        self.coverage.covered.reshape(-1)[covered] = True
        self.pose = pose  # type: ignore[assignment]
        self.step, self.path_length_m = step, path_length_m
        self.memory, self.fail_count, self.consecutive_failures = memory, fail_count, consecutive
        self.refused_goals, self.repeated_poses = refused, repeated
        self._sweep_index = sweep_index
        self._next_goal_id = max(self._next_goal_id, goal_id)
        self.resumed = True
        self.allow_extra_frame()  # the goal in flight when the previous planner died may still deliver its frame

    # -- helpers --------------------------------------------------------------------------------------------------
    def event(self, text: str) -> None:
        """Record a short event for the next status (and log it)."""
        self.events.append(text)
        log.info("event", extra=kv(mission=self.mission_id, step=self.step, event=text))

    def finish(self, reason: str, *, converged: bool = False) -> None:
        if not self.done:
            self.done, self.converged, self.reason = True, converged, reason
            self.event(f"mission done: {reason}")

    def allow_extra_frame(self) -> None:
        """One more frame may arrive for a goal of this mission than its results announce (a re-sent goal)."""
        self._extra_frames_allowed += 1

    def _account_frames(self, graph: SceneGraph) -> None:
        """Compare the graph's integrated frames with the frames this mission's goals produced."""
        if self._frames_at_start is None:
            self._frames_at_start = graph.frames_integrated - self._own_frames  # lenient: all of it is ours
            return
        foreign = graph.frames_integrated - self._frames_at_start - self._own_frames - self._extra_frames_allowed
        if self.team is not None:
            # A teammate's goal result and the graph update of its frame travel separately: the update may come
            # first, so a surplus is taken as it stands now instead of the largest ever seen.
            foreign -= self.team.frames - self._team_frames_at_start
            self.foreign_frames = min(self.foreign_frames, max(0, foreign))
        if foreign > self.foreign_frames:
            first = self.foreign_frames == 0
            self.foreign_frames = foreign
            if first:  # one status event; later growth is logged only (a flood would repeat it every step)
                self.event(f"graph integrated {foreign} frame(s) that answer no goal of mission {self.mission_id} "
                           "(e.g. injected on sim/frame): they are not observations of it, and convergence is not "
                           "declared on this graph")
            else:
                log.info("more foreign frames in the graph", extra=kv(mission=self.mission_id, foreign=foreign))

    def _sync_team(self) -> list[View]:
        """Take the teammates' views taken since the last call: their poses join the poses already looked from; a
        view's FOV joins C_t once the graph this mission holds integrated its frame. Returns the views still
        waiting for that (scored as claims meanwhile)."""
        if self.team is None:
            return []
        views, self._team_taken = self.team.taken_since(self._team_taken)
        for frame_id, achieved, goal in views:
            self._team_waiting.append((frame_id, achieved))
            for v in (achieved, goal):
                if v is not None:
                    self.memory.looked_from.append((v.x_m, v.y_m, v.yaw_rad))
        held = self.graph.version if self.graph is not None else -1
        waiting = []
        for frame_id, v in self._team_waiting:
            version = self.team.integrated_in(frame_id)
            if version is not None and version <= held:
                self.coverage.observe(v.x_m, v.y_m, v.yaw_rad)
            else:
                waiting.append((frame_id, v))
        self._team_waiting = waiting
        return [v for _f, v in waiting]

    def entropy_stats(self) -> tuple[float, float]:
        H = self.nodes.entropy
        return (float(H.mean()), float(H.max())) if len(H) else (0.0, 0.0)

    def is_converged(self) -> bool:
        """Paper: coverage >= 95% and every node's entropy below 0.7 (both configurable); with the Dirichlet belief a
        node also counts as settled when its epistemic part is below ``epistemic_threshold`` (confidently
        ambiguous: no view would change it). Never on a graph that integrated frames answering no goal of this
        mission (their views would count as if the robot made them)."""
        settled = self.nodes.entropy < self.cfg.entropy_threshold
        if self.nodes.epistemic is not None:
            settled |= self.nodes.epistemic < self.cfg.epistemic_threshold
        semantic_ok = bool(np.all(settled))  # vacuous for an empty graph
        return self.coverage.coverage >= self.cfg.coverage_threshold and semantic_ok and self.foreign_frames == 0

    # -- one step -------------------------------------------------------------------------------------------------
    def next_goal(self) -> Goal | None:
        """The next viewpoint as a Goal, or None when the mission is over (then ``done`` and ``reason`` are set)."""
        if self.done:
            return None
        if self.step >= self.max_steps:
            self.finish(f"observation cap of {self.max_steps} reached")
            return None
        decision: Decision | None = None
        if self.method == "lawnmower":
            if self._sweep_index >= len(self.sweep):
                self.finish("lawnmower sweep complete" if len(self.sweep) else "no reachable sweep viewpoint")
                return None
            x, y, yaw = (float(v) for v in self.sweep[self._sweep_index])
            kind, reason = "lawnmower", f"sweep viewpoint {self._sweep_index + 1}/{len(self.sweep)}"
            scores = {"sweep_index": float(self._sweep_index)}
            self._sweep_index += 1
        else:
            if self.nodes.n == 0 and self.step == 0:
                self.event("graph is empty: geometric candidates only")
            if self.team is not None:
                mate = self.team.converged_by(self.mission_id)
                if mate is not None:
                    self.finish(f"converged: {mate} declared convergence on the shared graph", converged=True)
                    return None
                not_in_graph = self._sync_team()
                decision, why = decide_with_claims(self.planner, self.nodes, self.pose[:2], self.memory,
                                                   self.team.pending() + not_in_graph)
            else:
                decision, why = self.planner.decide(self.nodes, self.pose[:2], self.memory)
            if decision is None:
                self.finish(why)
                return None
            if decision.scores["S_final"] <= 0.0:
                self.finish("no candidate with any certainty or coverage gain left")
                return None
            x, y, yaw, kind, scores = decision.x_m, decision.y_m, decision.yaw_rad, decision.kind, decision.scores
            reason = (f"ring of node {decision.target_node_id}" if decision.target_node_id is not None
                      else "geometric coverage")
            if decision.focus_node_id is not None:
                reason += f"; mainly resolves node {decision.focus_node_id}"
            scores = {**scores, **{f"t_{k}_ms": 1000.0 * v for k, v in decision.timings_s.items()}}
            if self.team is not None:
                scores["team_views_taken"] = float(self._team_taken)  # teammates' views heard of so far
        goal = Goal(goal_id=self._next_goal_id, x_m=x, y_m=y, yaw_rad=yaw, kind=kind, reason=reason,
                    scores=scores, stamp_s=self.clock())
        self._next_goal_id += 1
        self._pending = _Pending(goal=goal, decision=decision, nodes_before=self.nodes)
        self._last_goal = goal
        self.step += 1
        return goal

    def on_result(self, result: GoalResult | None) -> None:
        """Account for the sim's answer to the pending goal (None: it timed out)."""
        pending = self._pending
        if pending is None:
            return
        gid = pending.goal.goal_id
        if result is None:
            self.consecutive_failures += 1
            self.event(f"goal {gid} result timeout after {self.cfg.goal_timeout_s:.0f} s")
            if self.consecutive_failures >= self.cfg.max_consecutive_failures:
                self.finish(f"{self.consecutive_failures} goals in a row without a result")
            return
        if result.reached or result.frame_id >= 0:
            self.consecutive_failures = 0
        pending.result = result
        prev = self.pose
        self.pose = (result.base_pose.x_m, result.base_pose.y_m, result.base_pose.yaw_rad)
        self._last_achieved = result.base_pose
        moved = math.hypot(self.pose[0] - prev[0], self.pose[1] - prev[1])
        self.path_length_m += result.path_length_m if result.path_length_m > 0 else moved
        if not result.reached:
            self.event(f"goal {gid} unreachable: {result.reason or 'no reason given'}")
            self.memory.unreachable_xy.append((pending.goal.x_m, pending.goal.y_m))
            if result.frame_id < 0:
                # refused without a view: not an observation, the step is given back (a run of refusals still ends
                # the mission through max_consecutive_failures)
                self.step -= 1
                self.refused_goals += 1
                self.consecutive_failures += 1
                if self.consecutive_failures >= self.cfg.max_consecutive_failures:
                    self.finish(f"{self.consecutive_failures} goals in a row refused or without a result")
        if result.frame_id >= 0:
            looked = self.memory.looked_from
            tol_xy, tol_yaw = self.cfg.repeat_tolerance_xy_m, self.cfg.repeat_tolerance_yaw_rad
            if any(math.hypot(self.pose[0] - x, self.pose[1] - y) <= tol_xy
                   and abs(math.remainder(self.pose[2] - yaw, math.tau)) <= tol_yaw for x, y, yaw in looked):
                self.repeated_poses += 1
            looked.append(self.pose)
            looked.append((pending.goal.x_m, pending.goal.y_m, pending.goal.yaw_rad))
        offset = math.hypot(self.pose[0] - pending.goal.x_m, self.pose[1] - pending.goal.y_m)
        if result.reached and offset > 0.05:
            log.info("achieved pose differs", extra=kv(goal_id=gid, offset_m=round(offset, 3)))
        if result.frame_id >= 0:
            self._own_frames += 1
            # Covered cells follow the pose actually achieved, not the one requested.
            self.coverage.observe(*self.pose)

    def on_graph(self, graph: SceneGraph | None, *, source: str = "update") -> None:
        """Take the graph after the step's frame (None: neither the update nor graph/state arrived)."""
        if graph is None:
            self.event("graph unavailable: keeping the previous graph")
            return
        self.graph = graph
        self.nodes = nodes_from_graph(graph)
        self._account_frames(graph)
        if source != "update":
            log.info("graph taken from graph/state", extra=kv(source=source, frame_id=graph.frame_id))
        self._review_focus()

    def _review_focus(self) -> None:
        pending = self._pending
        if (not self.cfg.adaptive or self.method != "scout" or self.nodes.dirichlet or pending is None
                or pending.decision is None
                or pending.result is None or pending.result.frame_id < 0):
            return
        dec = pending.decision
        node_id = dec.focus_node_id
        if node_id is None:
            return
        before = pending.nodes_before.index_of(node_id)
        after = self.nodes.index_of(node_id)
        if before is None or after is None:
            self.fail_count.pop(node_id, None)
            return
        x, y, yaw = self.pose
        vis_achieved = self.planner.predicted_vis(self.nodes, node_id, x, y, yaw)
        gid = pending.goal.goal_id
        if vis_achieved < self.cfg.reach_vis_fraction * dec.focus_vis:
            self.event(f"goal {gid}: achieved pose sees node {node_id} at Vis {vis_achieved:.3f} "
                       f"vs {dec.focus_vis:.3f} planned (pose miss)")
            return
        drop = float(pending.nodes_before.entropy[before] - self.nodes.entropy[after])
        if drop >= self.cfg.stall_min_gain_fraction * dec.focus_dH:
            self.fail_count[node_id] = 0
            if node_id in self.memory.stubborn:
                self.memory.stubborn.discard(node_id)
                self.memory.failed_bearings.pop(node_id, None)
                self.event(f"node {node_id} progressing again")
            return
        n = self.fail_count.get(node_id, 0) + 1
        self.fail_count[node_id] = n
        c = self.nodes.centers[after]
        self.memory.failed_bearings.setdefault(node_id, []).append(math.atan2(y - c[1], x - c[0]))
        if n >= self.cfg.stall_give_up and node_id not in self.memory.given_up:
            self.memory.given_up.add(node_id)
            self.memory.stubborn.discard(node_id)
            self.event(f"node {node_id} unresolved after {n} views: dropped from planning")
        elif n >= self.cfg.stall_patience and node_id not in self.memory.stubborn and (
                node_id not in self.memory.given_up):
            self.memory.stubborn.add(node_id)
            self.event(f"node {node_id} unresolved after {n} views: widening its ring, avoiding failed bearings")

    def end_step(self) -> MissionStatus:
        """Close the step: convergence and cap checks, then the step's status (done=True on the last one)."""
        self._sync_team()
        converged = self.is_converged()
        stop_on_conv = self.method == "scout" or self.cfg.lawnmower_stop_on_convergence
        if converged and stop_on_conv:
            self.finish("converged", converged=True)
        elif self.step >= self.max_steps and not self.done:
            self.finish(f"observation cap of {self.max_steps} reached")
        self.converged = converged
        self._pending = None
        return self.status()

    def status(self) -> MissionStatus:
        """The current status; takes (and clears) the events recorded since the last one."""
        mean_h, max_h = self.entropy_stats()
        events, self.events = self.events, []
        return MissionStatus(
            mission_id=self.mission_id, method=self.method, step=self.step, max_steps=self.max_steps,
            coverage=float(self.coverage.coverage), mean_entropy=mean_h, max_entropy=max_h, n_nodes=self.nodes.n,
            n_edges=len(self.graph.edges) if self.graph is not None else 0, converged=self.converged,
            done=self.done, reason=self.reason, path_length_m=self.path_length_m, goal=self._last_goal,
            achieved_pose=self._last_achieved, events=events[-50:], stamp_s=self.clock(),
            n_ambiguous=int(self.nodes.ambiguous.sum()) if self.nodes.ambiguous is not None else 0,
            refused_goals=self.refused_goals, repeated_poses=self.repeated_poses,
        )


class MissionIO(Protocol):
    """What the mission loop needs from the outside world (the bus, or a test double)."""

    def publish_goal(self, goal: Goal) -> None: ...
    def wait_goal_result(self, goal_id: int, timeout_s: float) -> GoalResult | None: ...
    def wait_graph_update(self, frame_id: int, timeout_s: float) -> SceneGraph | None: ...
    def query_graph_state(self) -> SceneGraph | None: ...
    def query_map_and_robot(self) -> tuple[OccupancyMap | None, RobotDescription | None]: ...
    def publish_status(self, status: MissionStatus) -> None: ...
    def should_stop(self) -> bool: ...
    def restarted(self) -> set[str]: ...


def run_mission(mission: Mission, io: MissionIO) -> MissionStatus:
    """Drive a mission to its end; every wait is bounded, every fallback is logged as a status event."""
    cfg = mission.cfg
    if mission.resumed:
        mission.event(f"planner restarted: mission {mission.mission_id} resumed at step {mission.step}/"
                      f"{mission.max_steps}; map and graph re-read ({mission.nodes.n} nodes)")
    else:
        mission.event(f"mission {mission.mission_id} started ({mission.method}, {mission.max_steps} observations)")
    io.publish_status(mission.status())
    last: MissionStatus | None = None
    while not mission.done:
        if io.should_stop():
            mission.finish("stopped by command")
            break
        back = io.restarted()
        if "sim" in back:
            occ, robot = io.query_map_and_robot()
            mission.on_sim_restart(occ, robot)
        if "graph" in back:
            mission.event("graph service back after an outage (restart or freeze): re-read graph/state")
            mission.on_graph(io.query_graph_state(), source="state after graph restart")
        if "perception" in back:
            mission.event("perception service back after an outage (restart or freeze)")
        goal = mission.next_goal()
        if goal is None:
            break
        io.publish_goal(goal)
        result = io.wait_goal_result(goal.goal_id, cfg.goal_timeout_s)
        if result is None and io.should_stop():
            mission.finish("stopped by command")
            break
        mission.on_result(result)
        if result is not None and result.frame_id >= 0:
            graph = io.wait_graph_update(result.frame_id, cfg.graph_timeout_s)
            if graph is not None:
                mission.on_graph(graph)
            elif io.should_stop():
                mission.finish("stopped by command")
                break
            else:
                mission.event(f"graph update timeout for frame {result.frame_id}: queried graph/state")
                mission.on_graph(io.query_graph_state(), source="state")
        last = mission.end_step()
        io.publish_status(last)
    if last is None or not last.done:
        last = mission.status()
        io.publish_status(last)
    return last
