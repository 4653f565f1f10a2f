"""Key expressions of the SCOUT bus: which message travels where, and how big it may be.

Every key lives under ``scout/<robot>/``. ``KEYS`` maps the robot-relative key to its message type(s) and a size
limit that subscribers enforce before decoding.
"""

from __future__ import annotations

from dataclasses import dataclass

from common import messages as m

MiB = 1024 * 1024


@dataclass(frozen=True)
class KeySpec:
    """A key's payload type, whether it is a queryable (and its request type), and its size limit."""

    message: type[m.Message]
    max_bytes: int
    queryable: bool = False
    request: type[m.Message] | None = None


FRAME = "sim/frame"
GOAL_RESULT = "sim/goal_result"
GROUND_TRUTH = "sim/ground_truth"
ROBOT = "sim/robot"
OCCUPANCY = "map/occupancy"
VOCABULARY = "perception/vocabulary"
OBSERVATIONS = "perception/observations"
GRAPH_UPDATE = "graph/update"
GRAPH_STATE = "graph/state"
GRAPH_QUERY = "graph/query"
GOAL = "planner/goal"
MISSION_COMMAND = "mission/command"
MISSION_STATUS = "mission/status"
ALIVE = "alive"
DIAG = "diag"

KEYS: dict[str, KeySpec] = {
    FRAME: KeySpec(m.Frame, 64 * MiB),
    GOAL_RESULT: KeySpec(m.GoalResult, 64 * 1024),
    GROUND_TRUTH: KeySpec(m.GroundTruth, 4 * MiB, queryable=True),
    ROBOT: KeySpec(m.RobotDescription, 64 * 1024, queryable=True),
    OCCUPANCY: KeySpec(m.OccupancyMap, 16 * MiB, queryable=True),
    VOCABULARY: KeySpec(m.Vocabulary, 16 * MiB, queryable=True),
    OBSERVATIONS: KeySpec(m.Observations, 64 * MiB),
    GRAPH_UPDATE: KeySpec(m.SceneGraph, 32 * MiB),
    GRAPH_STATE: KeySpec(m.SceneGraph, 32 * MiB, queryable=True),
    GRAPH_QUERY: KeySpec(m.GraphQueryResult, 1 * MiB, queryable=True, request=m.GraphQuery),
    GOAL: KeySpec(m.Goal, 64 * 1024),
    MISSION_COMMAND: KeySpec(m.MissionCommand, 64 * 1024),
    MISSION_STATUS: KeySpec(m.MissionStatus, 1 * MiB),
}

SERVICES = ("sim", "perception", "graph", "planner")


def full_key(robot: str, key: str) -> str:
    """``scout/<robot>/<key>``."""
    if not robot or "/" in robot or any(c in robot for c in "*$?#"):
        raise ValueError(f"invalid robot name {robot!r}")
    return f"scout/{robot}/{key}"


def diag_key(robot: str, service: str) -> str:
    """Key of a service's ``ServiceStats`` queryable: ``scout/<robot>/diag/<service>``."""
    return full_key(robot, f"{DIAG}/{service}")


def alive_key(robot: str, service: str) -> str:
    """Liveliness token key of one service: ``scout/<robot>/alive/<service>``."""
    return full_key(robot, f"{ALIVE}/{service}")
