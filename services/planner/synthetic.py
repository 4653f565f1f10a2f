"""Synthetic scenes for the planner's tests and benchmark: a room map, a robot, a shelf of object nodes, and a
``ToyWorld`` that closes the loop without the sim, perception or graph services.

``ToyWorld`` is deliberately simple and says so: a goal is reached with a seeded pose error; the "graph" lowers a
node's entropy by ``H <- H * exp(-gain * Vis)`` where Vis is this module's own ray-cast visibility from the
achieved pose, and records the node-to-camera bearing of every view that saw it. Nodes listed in ``hard`` only
respond to views from within ``hard_sector_rad`` of a given bearing (an object visible only from the side).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from common.geometry import PinholeIntrinsics
from common.messages import (
    BasePose,
    GoalResult,
    GraphEdge,
    GraphNode,
    OccupancyMap,
    RobotDescription,
    SceneGraph,
)
from services.planner.config import PlannerConfig
from services.planner.grid import CoverageModel, PlanningGrid
from services.planner.ugt import UGTPlanner
from services.planner.visibility import VisibilityModel


def room_map(*, width_m: float = 5.0, depth_m: float = 4.0, resolution_m: float = 0.05,
             shelf: tuple[float, float, float, float] | None = (1.85, 3.45, 3.15, 3.85)) -> OccupancyMap:
    """A walled room (origin at its lower-left corner) with an optional shelf footprint (x0, y0, x1, y1)."""
    cols, rows = round(width_m / resolution_m), round(depth_m / resolution_m)
    grid = np.zeros((rows, cols), dtype=np.int8)
    grid[0, :] = grid[-1, :] = 100
    grid[:, 0] = grid[:, -1] = 100
    if shelf is not None:
        x0, y0, x1, y1 = shelf
        grid[int(y0 / resolution_m) : math.ceil(y1 / resolution_m),
             int(x0 / resolution_m) : math.ceil(x1 / resolution_m)] = 100
    return OccupancyMap(resolution_m=resolution_m, origin_x_m=0.0, origin_y_m=0.0, grid=grid)


def robot_description(*, width: int = 640, height: int = 480, fov_y_deg: float = 45.0, x_m: float = 0.6,
                      y_m: float = 0.6, yaw_rad: float = 0.0, max_range_m: float = 4.0) -> RobotDescription:
    """A camera at 0.8 m pitched 0.2 rad down, 0.25 m footprint radius (a small base)."""
    intr = PinholeIntrinsics.from_fov(width=width, height=height, fov_y_rad=math.radians(fov_y_deg))
    return RobotDescription(intrinsics=intr, camera_height_m=0.8, camera_pitch_rad=0.2, footprint_radius_m=0.25,
                            max_range_m=max_range_m, start_pose=BasePose(x_m=x_m, y_m=y_m, yaw_rad=yaw_rad))


def room_planner(cfg: PlannerConfig, *, robot_xy: tuple[float, float] = (2.5, 1.0),
                 shelf: tuple[float, float, float, float] | None = None) -> UGTPlanner:
    """A UGT planner over ``room_map(shelf=shelf)`` for a robot at ``robot_xy``, its coverage targets set."""
    occ = room_map(shelf=shelf)
    robot = robot_description(x_m=robot_xy[0], y_m=robot_xy[1])
    grid = PlanningGrid(occ, resolution_m=cfg.planning_resolution_m, footprint_radius_m=robot.footprint_radius_m)
    cov = CoverageModel(grid, max_range_m=robot.max_range_m, fov_x_rad=robot.intrinsics.fov_x_rad)
    planner = UGTPlanner(cfg, grid, cov, robot)
    cov.set_targets(planner.lattice_xy)
    return planner


def node(node_id: int, center: tuple[float, float, float], half: float | tuple[float, float, float], entropy: float,
         bearings: list[float] | None = None, n_labels: int = 4) -> GraphNode:
    """A graph node with an axis-aligned box of half-extent ``half`` around ``center``."""
    c = np.asarray(center, dtype=float)
    h = np.broadcast_to(np.asarray(half, dtype=float), (3,))
    return GraphNode(node_id=node_id, label="thing", center=c, box_min=c - h, box_max=c + h,
                     belief=np.full(n_labels, 1.0 / n_labels), entropy=float(entropy), n_detections=1,
                     bearings_rad=np.asarray(bearings or [], dtype=float))


def shelf_nodes(n: int = 13, *, entropy: float = 1.2, y_m: float = 3.65, x0_m: float = 1.95,
                x1_m: float = 3.05) -> list[GraphNode]:
    """``n`` small objects on two shelf boards along a wall (the paper's scene has 13 objects)."""
    out = []
    per_row = math.ceil(n / 2)
    for i in range(n):
        row = i // per_row
        x = x0_m + (x1_m - x0_m) * ((i % per_row) + 0.5) / per_row
        out.append(node(i, (x, y_m, 0.5 + 0.4 * row), 0.05, entropy))
    return out


def graph_of(nodes: list[GraphNode], *, frame_id: int = -1, version: int = 0, n_labels: int = 4) -> SceneGraph:
    """A SceneGraph with ``next_to`` edges between consecutive nodes."""
    edges = [GraphEdge(source=a.node_id, target=b.node_id, relation="next_to") for a, b in itertools.pairwise(nodes)]
    return SceneGraph(version=version, frame_id=frame_id, stamp_s=0.0, labels=[f"l{k}" for k in range(n_labels)],
                      nodes=nodes, edges=edges, frames_integrated=max(0, frame_id + 1))


@dataclass
class ToyWorld:
    """Closed-loop stand-in for sim + perception + graph (see the module docstring)."""

    robot: RobotDescription
    occupancy: OccupancyMap
    nodes: list[GraphNode]
    gain: float = 8.0
    pose_noise_m: float = 0.0
    pose_noise_rad: float = 0.0
    hard: dict[int, float] = field(default_factory=dict)  # node id -> the only bearing it responds to
    hard_sector_rad: float = math.radians(30.0)
    seed: int = 0
    unreachable_radius_m: float = 0.0  # goals within this radius of ``unreachable_xy`` fail
    unreachable_xy: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.frame_id = -1
        self.H = {nd.node_id: nd.entropy for nd in self.nodes}
        self.bearings: dict[int, list[float]] = {nd.node_id: list(nd.bearings_rad) for nd in self.nodes}
        self.pose = self.robot.start_pose
        boxes_min = np.array([nd.box_min for nd in self.nodes])
        boxes_max = np.array([nd.box_max for nd in self.nodes])
        self.vis = VisibilityModel(boxes_min, boxes_max, intrinsics=self.robot.intrinsics,
                                   camera_height_m=self.robot.camera_height_m,
                                   camera_pitch_rad=self.robot.camera_pitch_rad, stride_px=8,
                                   max_range_m=self.robot.max_range_m)

    def graph(self) -> SceneGraph:
        """The toy graph now."""
        nodes = [GraphNode(node_id=nd.node_id, label=nd.label, center=nd.center, box_min=nd.box_min,
                           box_max=nd.box_max, belief=nd.belief, entropy=self.H[nd.node_id],
                           n_detections=1 + len(self.bearings[nd.node_id]),
                           bearings_rad=np.asarray(self.bearings[nd.node_id], dtype=float))
                 for nd in self.nodes]
        return graph_of(nodes, frame_id=self.frame_id, version=self.frame_id + 1)

    def go(self, goal_id: int, x_m: float, y_m: float, yaw_rad: float) -> GoalResult:
        """Move (with pose error), observe, update the toy graph; returns the goal result."""
        if self.unreachable_xy is not None and math.hypot(x_m - self.unreachable_xy[0],
                                                          y_m - self.unreachable_xy[1]) < self.unreachable_radius_m:
            return GoalResult(goal_id=goal_id, reached=False, reason="blocked", frame_id=-1, base_pose=self.pose)
        x = x_m + self.rng.uniform(-self.pose_noise_m, self.pose_noise_m)
        y = y_m + self.rng.uniform(-self.pose_noise_m, self.pose_noise_m)
        yaw = yaw_rad + self.rng.uniform(-self.pose_noise_rad, self.pose_noise_rad)
        length = math.hypot(x - self.pose.x_m, y - self.pose.y_m)
        self.pose = BasePose(x_m=x, y_m=y, yaw_rad=yaw)
        vis = self.vis.compute(np.array([[x, y]]), np.array([yaw]))[0]
        for k, nd in enumerate(self.nodes):
            if vis[k] <= 0:
                continue
            bearing = math.atan2(y - nd.center[1], x - nd.center[0])
            self.bearings[nd.node_id].append(bearing)
            if nd.node_id in self.hard:
                want = self.hard[nd.node_id]
                if abs((bearing - want + math.pi) % (2 * math.pi) - math.pi) > self.hard_sector_rad:
                    continue
            self.H[nd.node_id] *= math.exp(-self.gain * float(vis[k]))
        self.frame_id += 1
        return GoalResult(goal_id=goal_id, reached=True, frame_id=self.frame_id, base_pose=self.pose,
                          path_length_m=length)


def dirichlet_graph(nodes: list[GraphNode], *, n_labels: int = 30, seed: int = 0) -> SceneGraph:
    """``graph_of`` as the graph publishes it with the Dirichlet belief: every node gets seeded concentrations (a
    few views' worth of evidence, some of it split between two labels) over ``n_labels`` labels."""
    rng = np.random.default_rng(seed)
    out = []
    for nd in nodes:
        alpha = np.full(n_labels, 1.0 / n_labels) + rng.dirichlet(np.full(n_labels, 0.3)) * rng.uniform(0.5, 6.0)
        out.append(dataclasses.replace(nd, belief=alpha / alpha.sum(), concentration=alpha))
    g = graph_of(out, n_labels=n_labels)
    return dataclasses.replace(g, belief_model="dirichlet", evidence_per_view=1.0)
