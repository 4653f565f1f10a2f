"""A team of robots in one scene, feeding one shared graph (``bench/team.py``, the team test).

Every robot has its own sim (the same static scene, so N sims render one world: each robot's camera from its own
pose), its own perception and its own planner, all under its own ``scout/<robot>/`` keys. One graph service runs as
the first robot's and integrates every robot's frames (``GraphConfig.team``); the sims hand out frame ids unique
across the team (robot k of n: k, k + n, k + 2n, ...). Each planner claims its teammates' pending views
(``PlannerConfig.team``, ``services/planner/team.py``). Teammates start spread over the free space (farthest-point
sampling of the planner's lattice, facing the room's centre), the first robot at the scene's start pose.
"""

from __future__ import annotations

import math
import queue
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common import keys as K
from common.bus import BusConfig, Node, free_port
from common.messages import Goal, GroundTruth, MissionCommand, MissionStatus, SceneGraph
from scout.launcher import ServiceSpec, Supervisor
from scout.stack import bus_limits_env, perception_profiles


def robot_names(n: int) -> list[str]:
    """``robot0`` .. ``robot{n-1}``."""
    return [f"robot{k}" for k in range(n)]


def spread_starts(free_xy: np.ndarray, first_xy: tuple[float, float], n: int) -> np.ndarray:
    """``n`` start positions for a team: the first robot's, then greedily the free point farthest from all chosen
    ones (farthest-point sampling), so that the robots begin in different parts of the scene. (n, 2) world xy."""
    pts = np.asarray(free_xy, dtype=float).reshape(-1, 2)
    chosen = [np.asarray(first_xy, dtype=float)]
    for _ in range(1, n):
        if not len(pts):
            raise ValueError("no free point to start a teammate at")
        d = np.min(np.linalg.norm(pts[:, None, :] - np.asarray(chosen)[None, :, :], axis=2), axis=1)
        chosen.append(pts[int(np.argmax(d))])
    return np.asarray(chosen)


def team_starts(scenario_path: Path, n: int, *, spacing_m: float = 0.5, margin_m: float = 0.15
                ) -> list[tuple[float, float, float]]:
    """Start poses (x_m, y_m, yaw_rad) for ``n`` robots: the scene's start, then points of a ``spacing_m`` lattice
    connected to it where the base fits with ``margin_m`` to spare (the planner's coarser grid agrees there),
    farthest from those already chosen, each facing the map's centre."""
    from scipy import ndimage

    from common.occupancy import footprint_blocked
    from services.sim.scenario import load_scenario
    from services.sim.world import World

    scen = load_scenario(str(scenario_path))
    world = World.from_scenario(scen, renderer="tiny", width=64, height=48)
    try:
        occ = world.occupancy_map(0.05)
        start = world.start_pose
    finally:
        world.close()
    first = (start.x_m, start.y_m, start.yaw_rad)
    if n == 1:
        return [first]
    res = occ.resolution_m
    free = ~footprint_blocked(occ, scen.robot.footprint_radius_m + margin_m)
    labels, _count = ndimage.label(free)
    s_row, s_col = int((start.y_m - occ.origin_y_m) / res), int((start.x_m - occ.origin_x_m) / res)
    region = labels == labels[s_row, s_col] if labels[s_row, s_col] else free
    step = max(1, round(spacing_m / res))
    rows, cols = np.nonzero(region[::step, ::step])
    xy = np.stack([occ.origin_x_m + (cols * step + 0.5) * res, occ.origin_y_m + (rows * step + 0.5) * res], axis=1)
    chosen = spread_starts(xy, (start.x_m, start.y_m), n)
    cx = occ.origin_x_m + 0.5 * occ.grid.shape[1] * res
    cy = occ.origin_y_m + 0.5 * occ.grid.shape[0] * res
    return [first] + [(float(x), float(y), math.atan2(cy - y, cx - x)) for x, y in chosen[1:]]


@dataclass(kw_only=True)
class TeamOptions:
    """One team run: the scene, how many robots, the perception setting and the mission cap."""

    scenario_path: Path
    vocabulary: list[str]
    robots: int = 2
    perception: str = "simulated"
    sensor_errors: str | None = None  # None: the perception service's default (correlated)
    belief: str | None = None  # None: the graph's default (dirichlet)
    seed: int = 0
    max_observations: int = 100
    namespace: str = ""
    out_dir: Path = Path("out/team")
    log_level: str = "WARNING"
    planner_env: dict[str, str] = field(default_factory=dict)  # extra planner settings (tests: short timeouts)


def team_specs(opts: TeamOptions, endpoint: str, starts: list[tuple[float, float, float]]) -> list[ServiceSpec]:
    """The processes of a team: per robot sim, perception and planner; one graph (the first robot's) for all."""
    names = robot_names(opts.robots)
    profiles = perception_profiles(opts.perception)  # the graph's and planner's parameters, as `scout run` gives them
    specs = []
    for k, robot in enumerate(names):
        mates = ",".join(r for r in names if r != robot)
        bus = {**bus_limits_env(opts.scenario_path), "SCOUT_BUS__MODE": "client", "SCOUT_BUS__CONNECT": endpoint,
               "SCOUT_BUS__ROBOT": robot, "SCOUT_BUS__NAMESPACE": opts.namespace, "SCOUT_LOG_LEVEL": opts.log_level,
               "OPENBLAS_NUM_THREADS": "1"}  # many processes on few cores: BLAS pools only contend
        x, y, yaw = starts[k]
        sim = {"SCOUT_SCENARIO": str(opts.scenario_path), "SCOUT_SEED": str(opts.seed),
               "SCOUT_PUBLISH_SEGMENTATION": "true", "SCOUT_FRAME_ID_OFFSET": str(k),
               "SCOUT_FRAME_ID_STRIDE": str(opts.robots),
               "SCOUT_START_X_M": repr(x), "SCOUT_START_Y_M": repr(y), "SCOUT_START_YAW_RAD": repr(yaw)}
        # One seed for every robot's sensor: its errors are a property of the (object, viewpoint) in the world.
        perception = {"SCOUT_BACKEND": opts.perception, "SCOUT_VOCABULARY": ",".join(opts.vocabulary),
                      "SCOUT_SEED": str(opts.seed)}
        if opts.sensor_errors:
            perception["SCOUT_SENSOR_ERRORS"] = opts.sensor_errors
        planner = {**profiles.get("planner", {}), "SCOUT_TEAM": mates, **opts.planner_env}
        specs.append(ServiceSpec(name=f"sim-{robot}", module="services.sim", env={**bus, **sim}))
        specs.append(ServiceSpec(name=f"perception-{robot}", module="services.perception", env={**bus, **perception}))
        specs.append(ServiceSpec(name=f"planner-{robot}", module="services.planner", env={**bus, **planner}))
        if k == 0:
            graph = {**profiles.get("graph", {}), "SCOUT_TEAM": mates}
            if opts.belief:
                graph["SCOUT_PSGG__BELIEF"] = opts.belief
            specs.append(ServiceSpec(name="graph", module="services.graph", env={**bus, **graph}))
    return specs


@dataclass
class TeamResult:
    """What the launcher saw: each robot's final status and goals, the final shared graph and the ground truth."""

    robots: list[str]
    final: dict[str, MissionStatus | None]
    goals: dict[str, list[Goal]]
    graph: SceneGraph | None
    truth: GroundTruth | None
    wall_s: float

    @property
    def converged(self) -> bool:
        """Every robot's mission ended converged (they share the graph and, through the team, the coverage)."""
        return all(st is not None and st.converged for st in self.final.values())

    def observations(self) -> dict[str, int]:
        """Observations (mission steps) per robot."""
        return {r: (st.step if st is not None else 0) for r, st in self.final.items()}


def run_team(opts: TeamOptions, *, start_timeout_s: float = 180.0, idle_timeout_s: float = 120.0) -> TeamResult:
    """Start the team's processes on loopback (this session is their hub), run one mission per robot at once,
    follow them to their ends, and read the final shared graph and the ground truth. Every process is stopped."""
    names = robot_names(opts.robots)
    starts = team_starts(opts.scenario_path, opts.robots)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(mode="router", listen=[endpoint], robot=names[0], namespace=opts.namespace)
    opts.out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    node = Node("launcher", bus, handle_signals=False)
    node.open()
    supervisor = Supervisor(team_specs(opts, endpoint, starts), log_dir=opts.out_dir / "logs",
                            on_event=lambda _msg: None)
    try:
        supervisor.start()
        statuses: queue.Queue[tuple[str, MissionStatus]] = queue.Queue()
        goals: dict[str, list[Goal]] = {r: [] for r in names}
        mission_id = uuid.uuid4().hex[:8]
        for r in names:
            node.subscribe(K.MISSION_STATUS, _tagged(statuses, r), robot=r)
            node.subscribe(K.GOAL, goals[r].append, robot=r)
        deadline = time.monotonic() + start_timeout_s
        for r in names:  # every robot's services alive (the graph declares a token under each robot)
            while not {"sim", "perception", "graph", "planner"} <= _alive(node, r):
                supervisor.poll()
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{r}: services not alive after {start_timeout_s:.0f} s "
                                       f"(logs in {opts.out_dir / 'logs'})")
        pubs = {r: node.publisher(K.MISSION_COMMAND, robot=r) for r in names}
        for r in names:
            while not pubs[r].has_subscribers and time.monotonic() < deadline:
                time.sleep(0.05)
        for r in names:  # all at once: the team starts together
            pubs[r].put(MissionCommand(command="start", mission_id=mission_id, method="scout",
                                       max_observations=opts.max_observations, seed=opts.seed))
        final: dict[str, MissionStatus | None] = {r: None for r in names}
        last = time.monotonic()
        while not all(st is not None and st.done for st in final.values()):
            supervisor.poll()
            try:
                r, st = statuses.get(timeout=0.2)
            except queue.Empty:
                if time.monotonic() - last > idle_timeout_s:
                    break
                continue
            last = time.monotonic()
            if st.mission_id == mission_id:
                final[r] = st
        graph = node.get(K.GRAPH_STATE, timeout_s=5.0)
        truth = node.get(K.GROUND_TRUTH, timeout_s=5.0)
        for r in names:
            if final[r] is None or not final[r].done:  # type: ignore[union-attr]
                pubs[r].put(MissionCommand(command="stop", mission_id=mission_id))
        return TeamResult(robots=names, final=final, goals=goals, graph=graph, truth=truth,
                          wall_s=time.monotonic() - t0)
    finally:
        supervisor.stop(timeout_s=8.0)
        node.close()


def _tagged(box: queue.Queue[tuple[str, MissionStatus]], robot: str) -> Callable[[MissionStatus], None]:
    return lambda st: box.put((robot, st))


def _alive(node: Node, robot: str) -> set[str]:
    prefix = K.alive_key(robot, "")
    found = set()
    for reply in node.session.liveliness().get(K.alive_key(robot, "*"), timeout=0.5):
        if reply.ok is not None:
            found.add(str(reply.ok.key_expr)[len(prefix):])
    return found


def repeated_views(goals: dict[str, list[Goal]], *, tol_xy_m: float = 0.1,
                   tol_yaw_rad: float = math.radians(6.0)) -> int:
    """How many goals repeat another robot's goal within the sim's pose tolerance (at any time in the run)."""
    robots = list(goals)
    n = 0
    for i, a in enumerate(robots):
        for g in goals[a]:
            n += any(math.hypot(g.x_m - o.x_m, g.y_m - o.y_m) <= tol_xy_m
                     and abs(math.remainder(g.yaw_rad - o.yaw_rad, math.tau)) <= tol_yaw_rad
                     for b in robots[:i] for o in goals[b])
    return n


def distinct_views(goals: list[Goal], others: list[Goal]) -> bool:
    """Whether no goal in ``goals`` repeats one in ``others`` within the sim's pose tolerance."""
    return repeated_views({"a": goals, "b": others}) == 0
