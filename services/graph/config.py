"""Configuration of the graph service (the paper's PSGG): bus, logging, the core's parameters (``psgg``), the TSDF
(``tsdf``) and the service's own settings. Environment: ``SCOUT_PSGG__TAU=20``, ``SCOUT_STATE_DIR=/var/scout``..."""

from __future__ import annotations

from dataclasses import dataclass, field

from common import keys as K
from common.bus import BusConfig
from services.graph.params import PsggParams, TsdfParams


@dataclass(kw_only=True)
class GraphConfig:
    """Every parameter of the graph service; validated on construction (ValueError naming the field)."""

    bus: BusConfig = field(default_factory=BusConfig)
    log_level: str = "INFO"
    log_json: bool = False
    psgg: PsggParams = field(default_factory=PsggParams)
    tsdf: TsdfParams = field(default_factory=TsdfParams)
    max_frames: int = 8  # recent frames kept for the frame/observations join (newest frame ids win)
    frame_wait_s: float = 2.0  # observations wait this long for their frame, then integrate without it
    vocabulary_timeout_s: float = 3.0  # graph -> perception vocabulary query
    max_pending_observations: int = 64  # queue between the subscriber and the worker
    state_dir: str = ""  # "" = no persistence; else the graph is saved there after every integrated frame
    # Other robots mapping the same scene into this one graph (a shared graph): their frames, observations and goal
    # results are integrated like this robot's, and the graph is published and served on their keys too. Their
    # sims must hand out frame ids unique across the team (sim frame_id_offset / frame_id_stride).
    team: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.max_frames < 1 or self.max_pending_observations < 1:
            raise ValueError("max_frames and max_pending_observations must be >= 1")
        if self.frame_wait_s < 0 or self.vocabulary_timeout_s <= 0:
            raise ValueError("frame_wait_s must be >= 0 and vocabulary_timeout_s > 0")
        for robot in self.team:
            K.full_key(robot, "x")  # validates the name
        if self.bus.robot in self.team or len(set(self.team)) != len(self.team):
            raise ValueError(f"team must list other robots than {self.bus.robot!r}, each once, got {self.team}")
        if self.log_level.upper() not in ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"):
            raise ValueError(f"log_level {self.log_level!r} is not a logging level")
