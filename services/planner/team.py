"""Several robots, one scene graph: how a planner leaves to its teammates the views they take (beyond the paper).

Robots mapping the same scene feed one graph service, so every frame any of them takes already enters the graph's
view histories H_i (``bearings_rad``) and so the novelty term of every planner. What the graph cannot know yet is
what a teammate is *about* to see (its pending goal), nor, for S_cov, which cells the teammates have covered (each
planner keeps its own C_t). The rule, in the paper's own terms:

* a teammate's pending view v' is treated as already taken: for every node o_i that v' sees (Vis(v',i) > 0 in this
  planner's ray casting), the bearing θ(v',i) joins H_i before scoring, so Nov(v,i) = 0 at that bearing and rises
  to its peak θ* away from it; and FOV(v') joins C_t, so S_cov counts only cells nobody is about to cover;
* a teammate's achieved view (its goal result with a frame) joins the repeat exclusion of poses already looked
  from at once (with the goal asked for), and C_t for good once the graph this planner holds has integrated its
  frame (until then it is scored as a claim): coverage must not run ahead of the graph the convergence rule is
  checked on (four robots' first views cover most of a room before the graph holds any of them);
* the team has converged when the shared graph meets the convergence rule: a teammate that declared convergence
  in the same mission (``mission/status`` done and converged) ends this robot's mission too.

A candidate equal to a teammate's pending view thus scores (close to) zero and loses to an otherwise equal one; a
view that only a teammate's goal made worthless is still taken when nothing else is left (idling would not help
the team finish). ``TeamBoard`` is what the planner node fills from the teammates' ``planner/goal`` and
``sim/goal_result`` keys; the functions below are pure.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace

import numpy as np

from services.planner.grid import CoverageModel
from services.planner.ugt import Decision, NodeSet, PlannerMemory, UGTPlanner

#: Goals remembered per teammate to pair a late goal result with the goal it answers.
RECENT_GOALS = 8
#: Integrated frame ids remembered (a teammate's result may arrive after the graph update of its frame).
INTEGRATED_MEMORY = 4096


@dataclass(frozen=True)
class View:
    """A base pose a robot looks from: position (m) and heading (rad)."""

    x_m: float
    y_m: float
    yaw_rad: float


class TeamBoard:
    """What one planner knows of its teammates: each one's pending goal and the views they have taken.

    Thread-safe: the node's bus callbacks write, the mission's worker thread reads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: dict[str, tuple[int, View]] = {}  # robot -> (goal id, goal view)
        # robot -> its recent goals by id: a result may arrive after the robot's next goal (they travel on different
        # keys from different processes), and the goal asked for still belongs to the view taken
        self._recent: dict[str, OrderedDict[int, View]] = {}
        # (frame id, achieved pose, goal pose asked for) of teammates' goals that produced a frame, in arrival order
        self._taken: list[tuple[int, View, View | None]] = []
        # frame id -> version of the graph update that integrated it (any robot's frame; bounded)
        self._integrated: OrderedDict[int, int] = OrderedDict()
        self._frames = 0  # how many teammate frames were announced (their goal results with a frame id)
        self._converged: dict[str, str] = {}  # mission id -> the teammate that declared it converged

    def on_goal(self, robot: str, goal_id: int, view: View) -> None:
        """A teammate published a goal: it will look from ``view`` next (replaces its previous pending goal)."""
        with self._lock:
            self._pending[robot] = (goal_id, view)
            recent = self._recent.setdefault(robot, OrderedDict())
            recent[goal_id] = view
            while len(recent) > RECENT_GOALS:
                recent.popitem(last=False)

    def on_result(self, robot: str, goal_id: int, *, frame_id: int, achieved: View) -> None:
        """A teammate's goal ended: no longer pending; a frame (``frame_id >= 0``) means ``achieved`` was looked
        from and the shared graph will integrate that frame."""
        with self._lock:
            if robot in self._pending and self._pending[robot][0] == goal_id:
                del self._pending[robot]
            goal = self._recent.get(robot, OrderedDict()).pop(goal_id, None)
            if frame_id >= 0:
                self._taken.append((frame_id, achieved, goal))
                self._frames += 1

    def on_status(self, robot: str, mission_id: str, *, done: bool, converged: bool) -> None:
        """A teammate's mission status: one that ended converged ends the team's mission of the same id."""
        if done and converged:
            with self._lock:
                self._converged.setdefault(mission_id, robot)

    def converged_by(self, mission_id: str) -> str | None:
        """The teammate that declared mission ``mission_id`` converged, if one did."""
        with self._lock:
            return self._converged.get(mission_id)

    def pending(self) -> list[View]:
        """The teammates' pending goal views."""
        with self._lock:
            return [v for _gid, v in self._pending.values()]

    def on_graph_update(self, frame_id: int, version: int) -> None:
        """The shared graph integrated frame ``frame_id`` in its update of version ``version``."""
        with self._lock:
            self._integrated[frame_id] = version
            while len(self._integrated) > INTEGRATED_MEMORY:
                self._integrated.popitem(last=False)

    def integrated_in(self, frame_id: int) -> int | None:
        """The graph version that integrated ``frame_id`` (None: not heard of yet)."""
        with self._lock:
            return self._integrated.get(frame_id)

    def taken_since(self, index: int) -> tuple[list[tuple[int, View, View | None]], int]:
        """Teammates' views taken after the first ``index`` ones, as (frame id, achieved pose, goal pose or None),
        and the index to ask from next time."""
        with self._lock:
            return list(self._taken[index:]), len(self._taken)

    @property
    def frames(self) -> int:
        """Teammate frames announced so far."""
        with self._lock:
            return self._frames


def claim_bearings(nodes: NodeSet, vis: np.ndarray, views_xy: np.ndarray) -> NodeSet:
    """``nodes`` with the node-to-camera bearing θ(v',i) of each claimed view v' added to the history H_i of every
    node it sees (``vis`` (V, N): Vis(v',i) > 0), so that novelty treats the claimed views as already taken."""
    vis = np.asarray(vis)
    views_xy = np.asarray(views_xy, dtype=float).reshape(-1, 2)
    if not nodes.n or not len(views_xy):
        return nodes
    sees = vis > 0  # (V, N)
    theta = np.arctan2(views_xy[:, None, 1] - nodes.centers[None, :, 1],
                       views_xy[:, None, 0] - nodes.centers[None, :, 0])  # (V, N)
    extra = np.where(sees, theta, np.nan).T  # (N, V): NaN where the view does not see the node
    return replace(nodes, history=np.concatenate([nodes.history, extra], axis=1))


@contextmanager
def claimed_coverage(coverage: CoverageModel, views: list[View]) -> Iterator[None]:
    """Within the block, the cells in FOV(v') of each claimed view count as covered (C_t); restored afterwards."""
    saved = coverage.covered.copy()
    try:
        for v in views:
            coverage.observe(v.x_m, v.y_m, v.yaw_rad)
        yield
    finally:
        coverage.covered[:] = saved


def decide_with_claims(planner: UGTPlanner, nodes: NodeSet, pose_xy: tuple[float, float], memory: PlannerMemory,
                       claims: list[View]) -> tuple[Decision | None, str]:
    """The planner's decision with the teammates' pending views ``claims`` counted as taken (module docstring).

    When the claims leave no candidate with any gain, the decision without them is returned: the remaining gain is
    all in views a teammate is about to take, and taking one as well is better than ending the mission."""
    if not claims:
        return planner.decide(nodes, pose_xy, memory)
    xy = np.array([[v.x_m, v.y_m] for v in claims], dtype=float)
    yaw = np.array([v.yaw_rad for v in claims], dtype=float)
    vis = planner.visibility_model(nodes).compute(xy, yaw) if nodes.n else np.zeros((len(claims), 0))
    claimed = claim_bearings(nodes, vis, xy)
    with claimed_coverage(planner.coverage, claims):
        decision, why = planner.decide(claimed, pose_xy, memory)
    if decision is not None and decision.scores["S_final"] <= 0.0:
        return planner.decide(nodes, pose_xy, memory)
    if decision is not None:
        decision.scores["team_claims"] = float(len(claims))
    return decision, why
