"""Configuration of the simulator service (environment: ``SCOUT_<FIELD>``, e.g. ``SCOUT_SCENARIO=simple``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from common.bus import BusConfig


@dataclass(kw_only=True)
class SimConfig:
    """Simulator parameters. Tolerances follow a navigation stack's goal check (0 = the exact goal pose)."""

    bus: BusConfig = field(default_factory=BusConfig)
    log_level: str = "INFO"
    log_json: bool = False
    scenario: str = "challenging"  # a name under scenarios/ or a path to a scene file
    renderer: str = "auto"  # auto | egl | tiny
    width: int | None = None  # override the scene's camera resolution
    height: int | None = None
    publish_segmentation: bool = False  # privileged per-pixel object ids in every Frame
    tolerance_xy_m: float = 0.10
    tolerance_yaw_rad: float = math.radians(6.0)
    seed: int = 0
    map_file: str | None = None  # ROS map_server YAML to serve instead of the map computed from the world
    map_resolution_m: float = 0.05
    state_dir: str = ""  # where the robot pose and frame counter are kept, so that a restarted sim resumes there
    # Seconds every goal takes before the sim moves the base and renders: a stand-in for a real base's driving
    # (benchmarks pace a fleet with it, bench/fleet.py). 0 = teleport at once, as in the paper's simulation.
    drive_time_s: float = 0.0
    # A team of robots in one scene (one sim each, same world): robot k of n uses offset k and stride n, so that
    # the frame ids a shared graph receives are unique across the team.
    frame_id_offset: int = 0
    frame_id_stride: int = 1
    # Where this robot starts instead of the scene's start pose (all three, or none).
    start_x_m: float | None = None
    start_y_m: float | None = None
    start_yaw_rad: float | None = None

    def __post_init__(self) -> None:
        if self.renderer not in ("auto", "egl", "tiny"):
            raise ValueError(f"renderer must be auto, egl or tiny, got {self.renderer!r}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if value is not None and not 16 <= value <= 4096:
                raise ValueError(f"{name} must be within [16, 4096], got {value}")
        if self.tolerance_xy_m < 0 or self.tolerance_yaw_rad < 0:
            raise ValueError("tolerance_xy_m and tolerance_yaw_rad must be >= 0")
        if self.tolerance_yaw_rad > math.pi:
            raise ValueError(f"tolerance_yaw_rad must be <= pi, got {self.tolerance_yaw_rad}")
        if not 0.0 <= self.drive_time_s <= 600.0:  # also refuses NaN
            raise ValueError(f"drive_time_s must be within [0, 600], got {self.drive_time_s}")
        if not self.map_resolution_m > 0:
            raise ValueError(f"map_resolution_m must be positive, got {self.map_resolution_m}")
        if not self.scenario.strip():
            raise ValueError("scenario must name a scene or a file")
        if self.frame_id_stride < 1 or not 0 <= self.frame_id_offset < self.frame_id_stride:
            raise ValueError(f"frame ids need 0 <= frame_id_offset < frame_id_stride, got {self.frame_id_offset} "
                             f"and {self.frame_id_stride}")
        starts = (self.start_x_m, self.start_y_m, self.start_yaw_rad)
        if any(v is not None for v in starts) and not all(v is not None and math.isfinite(v) for v in starts):
            raise ValueError("start_x_m, start_y_m and start_yaw_rad go together and must be finite")
        if self.map_file is not None and not self.map_file.strip():
            self.map_file = None
