"""Configuration of the planner service (UGT, the lawnmower baseline and the mission loop).

Defaults follow the paper where it gives a value (theta* = pi/4, 8 ring views, 8 headings, 95% coverage, entropy
below 0.7, a cap of 50 observations); every other default is ours and is documented in docs/planner.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from common import keys as K
from common.bus import BusConfig

METHODS = ("scout", "lawnmower")


@dataclass(kw_only=True)
class PlannerConfig:
    """Planner parameters. Environment: ``SCOUT_<FIELD>`` (e.g. ``SCOUT_W_CERT=0.6``)."""

    bus: BusConfig = field(default_factory=BusConfig)
    log_level: str = "INFO"
    log_json: bool = False

    # -- mission --------------------------------------------------------------------------------------------------
    autostart: bool = False  # start a mission at start-up, without waiting for a mission/command
    method: str = "scout"  # method of an autostarted mission
    max_observations: int = 50  # the paper's cap; a start command carries its own
    mission_id: str = "auto"  # id of an autostarted mission
    state_dir: str = ""  # where the running mission is persisted, so that a restarted planner resumes it

    # -- UGT: candidate generation (paper: Viewpoint Generation) ----------------------------------------------------
    top_k: int = 5  # V_sem is built for the top-k most uncertain nodes
    ring_views: int = 8  # viewpoints per ring (paper: eight)
    ring_radius_scale: float = 2.0  # ring radius = scale * 3D box diagonal, clamped below
    ring_radius_min_m: float = 0.6
    ring_radius_max_m: float = 2.0
    geo_spacing_m: float = 0.5  # V_geo lattice spacing over reachable free space
    geo_headings: int = 8  # headings per lattice point over [0, 2pi) (paper: eight)
    planning_resolution_m: float = 0.1  # grid for footprint inflation, A* travel and coverage cells
    unknown_is_free: bool = False  # treat -1 map cells as free space

    # -- UGT: scoring (paper: Viewpoint Scoring) ------------------------------------------------------------------
    ray_stride_px: int = 16  # image-plane subsampling of R(v)
    theta_star_rad: float = math.pi / 4  # peak novelty angle theta*
    alpha: float = 10.0  # saturation rate of dH = H (1 - exp(-alpha Obs)); the paper gives no value
    w_cert: float = 0.5
    w_cov: float = 0.5
    travel_floor_m: float = 0.5  # S_travel is max(path length, floor) so a view next to the robot is not infinite
    vis_max_range: bool = True  # a ray hit beyond the robot's max_range_m does not count as seeing the node
    enclosing_boxes_occlude: bool = False  # True = paper: a shelf's box hides the objects standing inside it
    coverage_rays: int = 360  # angular resolution of the 2D line-of-sight test used for FOV(v)
    # range of FOV(v) for coverage (S_cov and the 95% test); 0 = the camera's max range (the paper's). 2.5 m: the
    # default `embedded` perception finds 42% of the objects in view at 2-2.5 m median depth and 26% at 2.5-3 m (train
    # views, bench/perception.py object_recall_by_depth_m), so floor further away is not "covered"; on the 10 train
    # scenes in closed loop SCOUT's node F1 0.661 against 0.579 with the camera's range, where 2 of 10 missions
    # converged early (docs/results.md). The simulated sensor keeps the paper's (services/planner/profiles/).
    coverage_range_m: float = 2.5

    # -- convergence ----------------------------------------------------------------------------------------------
    coverage_threshold: float = 0.95
    entropy_threshold: float = 0.7

    # -- beyond the paper: achieved pose and stubborn targets -------------------------------------------------------
    adaptive: bool = True  # False = pure paper behaviour (no stall detection, no widening, no exclusion)
    reach_vis_fraction: float = 0.5  # achieved view predicted below this share of the planned Vis = a pose miss
    stall_min_gain_fraction: float = 0.25  # observed entropy drop below this share of the predicted dH = no progress
    stall_patience: int = 2  # views without progress before a node is treated as stubborn
    stall_give_up: int = 5  # views without progress before a node is dropped from planning
    stall_exclusion_rad: float = math.pi / 8  # around failed bearings, a stubborn node's Obs counts as zero
    unreachable_radius_m: float = 0.3  # candidates this close to a goal the sim could not reach are dropped

    # -- beyond the paper: planning on the Dirichlet belief (when the graph publishes belief_model "dirichlet") ----
    # a node below this epistemic part (nats) is settled: certain or ambiguous (the graph's ambiguous_epistemic_nats,
    # fitted on train missions: services/graph/params.py)
    epistemic_threshold: float = 0.5
    avoid_repeated_poses: bool = True  # no candidate within the tolerance of a pose already looked from
    repeat_tolerance_xy_m: float = 0.10  # the simulator's pose tolerance
    repeat_tolerance_yaw_rad: float = math.radians(6.0)
    check_sim_clearance: bool = True  # candidates pass the simulator's footprint test at the map's resolution

    # -- beyond the paper: a team sharing one graph (services/planner/team.py) ---------------------------------------
    team: list[str] = field(default_factory=list)  # the teammates' robot names: their pending goals are claimed

    # -- lawnmower baseline ---------------------------------------------------------------------------------------
    lawnmower_headings: int = 4  # headings per sweep position (some get fewer or more so the sweep fits the budget)
    lawnmower_spacing_m: float = 0.0  # lattice pitch, swept to exactly the budget; 0 = auto-fitted to the budget
    lawnmower_stop_on_convergence: bool = False  # the paper's baseline runs its whole sweep

    # -- timeouts -------------------------------------------------------------------------------------------------
    fetch_timeout_s: float = 3.0  # one map / robot / graph-state query
    startup_wait_s: float = 30.0  # how long a mission start keeps retrying the map and robot queries
    goal_timeout_s: float = 60.0  # wait for the sim's goal result
    graph_timeout_s: float = 15.0  # wait for the graph update of the resulting frame
    max_consecutive_failures: int = 5  # goals in a row without a result before the mission ends

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {list(METHODS)}, got {self.method!r}")
        if abs(self.w_cert + self.w_cov - 1.0) > 1e-6:
            raise ValueError(f"w_cert + w_cov must be 1 (paper), got {self.w_cert} + {self.w_cov}")
        if not (0.0 <= self.w_cert <= 1.0):
            raise ValueError(f"w_cert must be in [0, 1], got {self.w_cert}")
        if not (0.0 < self.theta_star_rad <= math.pi):
            raise ValueError(f"theta_star_rad must be in (0, pi], got {self.theta_star_rad}")
        positive = ("ring_radius_scale", "ring_radius_min_m", "ring_radius_max_m", "geo_spacing_m",
                    "planning_resolution_m", "alpha", "travel_floor_m", "fetch_timeout_s", "goal_timeout_s",
                    "graph_timeout_s")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.coverage_range_m < 0:
            raise ValueError(f"coverage_range_m must be >= 0 (0: the camera's range), got {self.coverage_range_m}")
        if self.ring_radius_min_m > self.ring_radius_max_m:
            raise ValueError("ring_radius_min_m must not exceed ring_radius_max_m")
        for name in ("top_k", "ring_views", "geo_headings", "ray_stride_px", "max_observations", "lawnmower_headings",
                     "stall_patience", "stall_give_up", "max_consecutive_failures"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.coverage_rays < 8:
            raise ValueError(f"coverage_rays must be >= 8, got {self.coverage_rays}")
        if self.stall_give_up < self.stall_patience:
            raise ValueError("stall_give_up must be >= stall_patience")
        for name in ("coverage_threshold", "reach_vis_fraction", "stall_min_gain_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.entropy_threshold <= 0:
            raise ValueError(f"entropy_threshold must be positive, got {self.entropy_threshold}")
        if self.lawnmower_spacing_m < 0 or self.startup_wait_s < 0 or self.unreachable_radius_m < 0:
            raise ValueError("lawnmower_spacing_m, startup_wait_s and unreachable_radius_m must be >= 0")
        if self.epistemic_threshold < 0 or self.repeat_tolerance_xy_m < 0 or self.repeat_tolerance_yaw_rad < 0:
            raise ValueError("epistemic_threshold, repeat_tolerance_xy_m and repeat_tolerance_yaw_rad must be >= 0")
        for robot in self.team:
            K.full_key(robot, "x")  # validates the name
        if self.bus.robot in self.team or len(set(self.team)) != len(self.team):
            raise ValueError(f"team must list other robots than {self.bus.robot!r}, each once, got {self.team}")
        if self.stall_exclusion_rad < 0 or self.stall_exclusion_rad > math.pi:
            raise ValueError("stall_exclusion_rad must be in [0, pi]")
