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
    """A key's payload type, whether it is a queryable (and its request type), and its size limit.

    ``answers``: a command key (put ``message`` on it) that also answers: a query carrying ``message`` gets an
    ``answers`` reply, and every put gets one published on ``reply_key(key)``."""

    message: type[m.Message]
    max_bytes: int
    queryable: bool = False
    request: type[m.Message] | None = None
    answers: type[m.Message] | None = None
    writer: str = ""  # the service that publishes it, or serves the queryable
    readers: tuple[str, ...] = ()  # who subscribes to it or queries it
    # Quality of service of its puts. ``block``: congestion control BLOCK (a full transmission queue waits) instead
    # of DROP. ``priority``: Zenoh's priority queue ("interactive_high" or "data"); each priority has its
    # own queue on every link, so a backlog of frames can neither delay nor (under DROP) lose a control message.
    # Frames and observations keep the default "data" (every priority queue holds 2 batches in Zenoh 1.x).
    # There is no order across priorities: a goal result can overtake its frame, and every reader allows for that.
    block: bool = False
    priority: str = "data"
    doc: str = ""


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
MISSION_COMMAND_REPLY = "mission/command_reply"
ALIVE = "alive"
DIAG = "diag"

KEYS: dict[str, KeySpec] = {
    FRAME: KeySpec(m.Frame, 64 * MiB, writer="sim", readers=("perception", "graph"), block=True,
                   doc="one posed RGB-D frame per goal reached"),
    GOAL_RESULT: KeySpec(m.GoalResult, 64 * 1024, writer="sim", readers=("planner", "perception", "graph"),
                         block=True, priority="interactive_high",
                         doc="the outcome of every goal, published after its frame (it may arrive first)"),
    GROUND_TRUTH: KeySpec(m.GroundTruth, 4 * MiB, queryable=True, writer="sim", readers=("launcher", "perception"),
                          doc="the scene's objects and relations (evaluation; the simulated sensor)"),
    ROBOT: KeySpec(m.RobotDescription, 64 * 1024, queryable=True, writer="sim", readers=("planner",),
                   doc="camera and footprint of the robot"),
    OCCUPANCY: KeySpec(m.OccupancyMap, 16 * MiB, queryable=True, writer="sim", readers=("planner", "launcher"),
                       doc="the prior 2D map"),
    VOCABULARY: KeySpec(m.Vocabulary, 16 * MiB, queryable=True, writer="perception", readers=("graph",),
                        doc="the label set and its text embeddings"),
    OBSERVATIONS: KeySpec(m.Observations, 64 * MiB, writer="perception", readers=("graph",), block=True,
                          doc="the object observations of one frame"),
    GRAPH_UPDATE: KeySpec(m.SceneGraph, 32 * MiB, writer="graph", readers=("planner", "launcher"),
                          doc="the scene graph after each integrated frame"),
    GRAPH_STATE: KeySpec(m.SceneGraph, 32 * MiB, queryable=True, writer="graph", readers=("planner", "launcher"),
                         doc="the current scene graph, on request"),
    GRAPH_QUERY: KeySpec(m.GraphQueryResult, 1 * MiB, queryable=True, request=m.GraphQuery, writer="graph",
                         readers=("any client",), doc="free-text lookup of nodes"),
    GOAL: KeySpec(m.Goal, 64 * 1024, writer="planner", readers=("sim", "perception", "graph"), block=True,
                  priority="interactive_high",
                  doc="the next viewpoint"),
    MISSION_COMMAND: KeySpec(m.MissionCommand, 64 * 1024, answers=m.CommandReply, writer="launcher",
                             readers=("planner",), block=True, priority="interactive_high",
                             doc="start or stop a mission (put, or query for the reply); served by the planner"),
    MISSION_COMMAND_REPLY: KeySpec(m.CommandReply, 64 * 1024, writer="planner", readers=("launcher",),
                                   block=True, priority="interactive_high",
                                   doc="the planner's accept/reject of every command put on mission/command"),
    MISSION_STATUS: KeySpec(m.MissionStatus, 1 * MiB, writer="planner", readers=("launcher",), block=True,
                            priority="interactive_high", doc="mission progress, every step and once at the end"),
}

PRIORITIES = ("interactive_high", "data")
assert all(spec.priority in PRIORITIES for spec in KEYS.values())

SERVICES = ("sim", "perception", "graph", "planner")


def full_key(robot: str, key: str) -> str:
    """``scout/<robot>/<key>``."""
    if not robot or "/" in robot or any(c in robot for c in "*$?#"):
        raise ValueError(f"invalid robot name {robot!r}")
    return f"scout/{robot}/{key}"


def reply_key(key: str) -> str:
    """Where the replies to puts on a command key are published: ``<key>_reply`` (``mission/command_reply``)."""
    return f"{key}_reply"


def diag_key(robot: str, service: str) -> str:
    """Key of a service's ``ServiceStats`` queryable: ``scout/<robot>/diag/<service>``."""
    return full_key(robot, f"{DIAG}/{service}")


def alive_key(robot: str, service: str) -> str:
    """Liveliness token key of one service: ``scout/<robot>/alive/<service>``."""
    return full_key(robot, f"{ALIVE}/{service}")
