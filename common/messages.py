"""Every message SCOUT services exchange: frozen, keyword-only dataclasses with their ranges and cross-field
rules. The wire format, ``encode`` and ``decode`` are in ``common.codec`` (re-exported here).

Ranges (inclusive) shared by several messages:
- ids (``frame_id``, ``goal_id``): ``0 <= id <= MAX_ID`` (2^63 - 1, what msgpack's int64 carries); where a field
  documents ``-1`` as "none" (``GoalResult.frame_id``, ``SceneGraph.frame_id``, ``GraphNode.last_frame_id``),
  ``-1`` is allowed too.
- a ``BasePose`` (where a robot is: goal results, the robot's start pose, statuses): ``|x_m|, |y_m| <=
  MAX_COORDINATE_M``, ``|yaw_rad| <= MAX_ABS_YAW_RAD``. A ``Goal``'s coordinates are only required to be finite:
  the sim checks them against its map's bounds and answers an off-map goal with ``reached=False``.
- ``MissionCommand.max_observations``: ``1 ..= MAX_OBSERVATIONS``; ``MissionCommand.seed``: ``0 ..= MAX_SEED``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from common.codec import (  # re-exported: callers import the format and the messages from one place
    ALLOWED_DTYPES as ALLOWED_DTYPES,
)
from common.codec import ERROR_CODES as ERROR_CODES
from common.codec import MAX_ARRAY_BYTES as MAX_ARRAY_BYTES
from common.codec import MAX_LIST_LEN as MAX_LIST_LEN
from common.codec import MAX_STR_LEN as MAX_STR_LEN
from common.codec import SCHEMA_VERSION as SCHEMA_VERSION
from common.codec import ArraySpec as ArraySpec
from common.codec import DecodeError as DecodeError
from common.codec import Message as Message
from common.codec import array_field as array_field
from common.codec import bounded as bounded
from common.codec import decode as decode
from common.codec import encode as encode
from common.codec import field_of_reason as field_of_reason
from common.codec import validate as validate
from common.geometry import PinholeIntrinsics, is_rigid

#: Largest id (frame, goal): msgpack carries signed 64-bit ints, and numpy/JSON consumers must hold them exactly.
MAX_ID = 2**63 - 1
#: Largest observation cap of one mission; far above any real run (the paper's cap is 50, a patrol soak 480).
MAX_OBSERVATIONS = 10_000
#: Mission seeds are 32-bit (they seed numpy generators).
MAX_SEED = 2**32 - 1
#: Bound on any planar coordinate (100 km): keeps grid-index arithmetic finite; maps are checked by their users.
MAX_COORDINATE_M = 1e5
#: Bound on a yaw angle: wrapped angles are in [-pi, pi]; a few turns of slack, and cos/sin stay exact enough.
MAX_ABS_YAW_RAD = 100.0
#: Mission methods a start command may name (the planner's ``METHODS``).
MISSION_METHODS = ("scout", "lawnmower")
MAX_MISSION_ID_LEN = 128

RELATIONS = ("on", "inside", "belong", "next_to")
#: How the graph fuses label evidence (``PsggParams.belief``).
BELIEF_MODELS = ("paper", "dirichlet")



# ---------------------------------------------------------------------------------------------------------------
# Message definitions


@dataclass(frozen=True, kw_only=True)
class BasePose:
    """Planar robot base pose in the world frame. Ranges: ``|x_m|, |y_m| <= MAX_COORDINATE_M``,
    ``|yaw_rad| <= MAX_ABS_YAW_RAD``."""

    x_m: float = bounded(-MAX_COORDINATE_M, MAX_COORDINATE_M)
    y_m: float = bounded(-MAX_COORDINATE_M, MAX_COORDINATE_M)
    yaw_rad: float = bounded(-MAX_ABS_YAW_RAD, MAX_ABS_YAW_RAD)


@dataclass(frozen=True, kw_only=True)
class Frame(Message):
    """``sim/frame``: one posed RGB-D image. ``segmentation`` (object id per pixel, -1 = none) is privileged.

    Ranges: ``frame_id`` and ``goal_id`` (the goal this frame answers) in ``[0, MAX_ID]``."""

    TYPE: ClassVar[str] = "sim.frame"
    frame_id: int = bounded(0, MAX_ID)
    goal_id: int = bounded(0, MAX_ID)
    stamp_s: float
    T_world_cam: np.ndarray = array_field("float64", (4, 4))
    intrinsics: PinholeIntrinsics
    rgb: np.ndarray = array_field("uint8", (None, None, 3))
    depth: np.ndarray = array_field("float32", (None, None), min_value=0.0)
    segmentation: np.ndarray | None = array_field("int32", (None, None), optional=True)

    def _check(self) -> None:
        h, w = self.intrinsics.height, self.intrinsics.width
        if self.rgb.shape[:2] != (h, w) or self.depth.shape != (h, w):
            raise DecodeError(f"rgb {self.rgb.shape} / depth {self.depth.shape} do not match intrinsics {h}x{w}")
        if self.segmentation is not None and self.segmentation.shape != (h, w):
            raise DecodeError(f"segmentation {self.segmentation.shape} does not match intrinsics {h}x{w}")
        if not is_rigid(self.T_world_cam):
            raise DecodeError("T_world_cam is not a rigid transform")


@dataclass(frozen=True, kw_only=True)
class Goal(Message):
    """``planner/goal``: the next viewpoint and why it was chosen.

    Ranges: ``goal_id`` in ``[0, MAX_ID]``; ``x_m``, ``y_m``, ``yaw_rad`` any finite float: whether a goal lies on
    the map is the sim's to judge (it knows the map), and it answers a goal off its map's bounds with a
    ``GoalResult`` of ``reached=False`` and the reason, which a decode-time refusal could not give."""

    TYPE: ClassVar[str] = "planner.goal"
    goal_id: int = bounded(0, MAX_ID)
    x_m: float
    y_m: float
    yaw_rad: float
    kind: str = "geometric"  # semantic | geometric | lawnmower | manual
    reason: str = ""
    scores: dict[str, float] = field(default_factory=dict)
    stamp_s: float = 0.0


@dataclass(frozen=True, kw_only=True)
class GoalResult(Message):
    """``sim/goal_result``: whether the base reached a goal, and the pose it actually achieved.

    Ranges: ``goal_id`` in ``[0, MAX_ID]``; ``frame_id`` in ``[-1, MAX_ID]`` (-1: no frame was rendered)."""

    TYPE: ClassVar[str] = "sim.goal_result"
    goal_id: int = bounded(0, MAX_ID)
    reached: bool
    reason: str = ""
    frame_id: int = bounded(-1, MAX_ID, default=-1)  # the frame rendered at the achieved pose, -1 when none
    base_pose: BasePose
    T_world_cam: np.ndarray | None = array_field("float64", (4, 4), optional=True)
    path_length_m: float = 0.0
    stamp_s: float = 0.0

    def _check(self) -> None:
        if self.T_world_cam is not None and not is_rigid(self.T_world_cam):
            raise DecodeError("T_world_cam is not a rigid transform")


@dataclass(frozen=True, kw_only=True)
class RobotDescription(Message):
    """``sim/robot``: the robot's camera and footprint, what a planner needs to predict a view (robot_description)."""

    TYPE: ClassVar[str] = "sim.robot"
    intrinsics: PinholeIntrinsics
    camera_height_m: float
    camera_pitch_rad: float
    footprint_radius_m: float
    max_range_m: float
    start_pose: BasePose

    def _check(self) -> None:
        if self.footprint_radius_m <= 0 or self.max_range_m <= 0 or self.camera_height_m <= 0:
            raise DecodeError("footprint_radius_m, max_range_m and camera_height_m must be positive")


@dataclass(frozen=True, kw_only=True)
class OccupancyMap(Message):
    """``map/occupancy``: prior 2D map, ROS OccupancyGrid semantics.

    ``grid[row, col]`` is the cell whose lower-left corner is at ``origin + (col, row) * resolution``;
    values are -1 unknown, 0 free, 100 occupied (>= ``occupied_threshold`` counts as occupied).
    """

    TYPE: ClassVar[str] = "map.occupancy"
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    grid: np.ndarray = array_field("int8", (None, None), min_value=-1)
    occupied_threshold: int = 50
    stamp_s: float = 0.0

    def _check(self) -> None:
        if self.resolution_m <= 0:
            raise DecodeError(f"resolution_m must be positive, got {self.resolution_m}")
        if self.grid.size == 0:
            raise DecodeError("grid is empty")
        if self.grid.size and int(self.grid.max()) > 100:
            raise DecodeError("grid values must be in [-1, 100]")


@dataclass(frozen=True, kw_only=True)
class GroundTruthObject:
    object_id: int
    label: str
    kind: str = "object"  # object | furniture
    box_min: np.ndarray = array_field("float64", (3,))
    box_max: np.ndarray = array_field("float64", (3,))
    yaw_rad: float = 0.0

    def _check(self) -> None:
        if np.any(self.box_max < self.box_min):
            raise DecodeError(f"object {self.object_id}: box_max below box_min")


@dataclass(frozen=True, kw_only=True)
class Relation:
    """A relation ``subject --relation--> object``; ``next_to`` is undirected."""

    subject: int
    relation: str
    object: int

    def _check(self) -> None:
        if self.relation not in RELATIONS:
            raise DecodeError(f"relation {self.relation!r} not in {list(RELATIONS)}")


@dataclass(frozen=True, kw_only=True)
class GroundTruth(Message):
    """``sim/ground_truth``: the scene's objects and relations, for the evaluator only."""

    TYPE: ClassVar[str] = "sim.ground_truth"
    scenario: str
    objects: list[GroundTruthObject]
    relations: list[Relation]

    def _check(self) -> None:
        ids = {o.object_id for o in self.objects}
        if len(ids) != len(self.objects):
            raise DecodeError("duplicate object ids")
        for r in self.relations:
            if r.subject not in ids or r.object not in ids:
                raise DecodeError(f"relation {r.subject}-{r.relation}-{r.object} names an unknown object")


@dataclass(frozen=True, kw_only=True)
class Vocabulary(Message):
    """``perception/vocabulary``: the label set and the text embedding of each label, from one model."""

    TYPE: ClassVar[str] = "perception.vocabulary"
    vocabulary_id: str
    model_id: str
    labels: list[str]
    embeddings: np.ndarray = array_field("float32", (None, None))
    # The temperature tau of q(c) = softmax(tau cos(f_vis, e_c)) that fits this embedder (CLIP: its logit scale,
    # 100); a property of the model, like the embeddings. 0 = unknown: the graph uses its configured tau.
    logit_scale: float = 0.0
    # Prior adjustment (Saerens et al. 2002): per-label bias b_c added to tau cos(f_vis, e_c) before the softmax, so
    # q(c) = softmax(tau cos + b)_c; fitted on training scenes by the backend. None = no bias (all zeros).
    label_log_prior: np.ndarray | None = array_field("float32", (None,), optional=True)

    def _check(self) -> None:
        if self.label_log_prior is not None and self.label_log_prior.shape[0] != len(self.labels):
            raise DecodeError(f"label_log_prior has {self.label_log_prior.shape[0]} values for "
                              f"{len(self.labels)} labels")
        if self.logit_scale < 0:
            raise DecodeError(f"logit_scale must be >= 0, got {self.logit_scale}")
        if not self.labels:
            raise DecodeError("vocabulary is empty")
        if len(set(self.labels)) != len(self.labels):
            raise DecodeError("vocabulary labels are not unique")
        if self.embeddings.shape[0] != len(self.labels):
            raise DecodeError(f"{self.embeddings.shape[0]} embeddings for {len(self.labels)} labels")


@dataclass(frozen=True, kw_only=True)
class Observation:
    """One object seen in one frame (the paper's d_j^t).

    ``mask`` is cropped to ``bbox_xyxy`` = (x0, y0, x1, y1), pixel bounds with x1, y1 exclusive.
    ``points`` are world-frame support points (DBSCAN-denoised). ``label_scores`` follow the vocabulary order.
    """

    bbox_xyxy: np.ndarray = array_field("int32", (4,), min_value=0)
    mask: np.ndarray = array_field("bool", (None, None))
    points: np.ndarray = array_field("float32", (None, 3))
    f_vis: np.ndarray = array_field("float32", (None,))
    f_text: np.ndarray = array_field("float32", (None,))
    label: str
    confidence: float
    label_scores: np.ndarray | None = array_field("float32", (None,), optional=True)
    # How much of the object this view shows, in [0, 1] (mask cut by the image border, mask area, depth-edge
    # occlusion); the graph weights the view's label evidence by it. 1.0 = unknown (full weight).
    view_quality: float = bounded(0.0, 1.0, default=1.0)

    def _check(self) -> None:
        x0, y0, x1, y1 = (int(v) for v in self.bbox_xyxy)
        if x1 <= x0 or y1 <= y0:
            raise DecodeError(f"empty bbox {self.bbox_xyxy.tolist()}")
        if self.mask.shape != (y1 - y0, x1 - x0):
            raise DecodeError(f"mask shape {self.mask.shape} does not match bbox size {(y1 - y0, x1 - x0)}")
        if len(self.points) == 0:
            raise DecodeError("observation has no support points")
        if self.f_vis.size == 0 or self.f_text.size == 0:
            raise DecodeError("empty embedding")


@dataclass(frozen=True, kw_only=True)
class Observations(Message):
    """``perception/observations``: every object observation of one frame (the paper's D_t).

    Ranges: ``frame_id`` in ``[0, MAX_ID]``."""

    TYPE: ClassVar[str] = "perception.observations"
    frame_id: int = bounded(0, MAX_ID)
    stamp_s: float
    backend: str
    vocabulary_id: str
    T_world_cam: np.ndarray = array_field("float64", (4, 4))
    observations: list[Observation]
    processing_s: float = 0.0

    def _check(self) -> None:
        if not is_rigid(self.T_world_cam):
            raise DecodeError("T_world_cam is not a rigid transform")


@dataclass(frozen=True, kw_only=True)
class GraphNode:
    """One persistent object hypothesis o_i."""

    node_id: int
    label: str  # argmax of belief
    center: np.ndarray = array_field("float64", (3,))
    box_min: np.ndarray = array_field("float64", (3,))
    box_max: np.ndarray = array_field("float64", (3,))
    belief: np.ndarray = array_field("float64", (None,), min_value=0.0)
    entropy: float
    n_detections: int
    bearings_rad: np.ndarray = array_field("float64", (None,))
    last_frame_id: int = bounded(-1, MAX_ID, default=-1)  # -1: never seen in a frame (range [-1, MAX_ID])
    n_points: int = 0
    # Belief diagnostics (``belief: dirichlet``; with ``belief: paper`` concentration is None, the rest 0). With
    # the Dirichlet belief, ``belief`` is P(c is the object's label) = P(c = argmax pi), pi ~ Dir(concentration).
    existence: float = bounded(0.0, 1.0, default=1.0)  # probability that the node is a real object
    # Dirichlet alpha_c in vocabulary order (None with the paper's belief)
    concentration: np.ndarray | None = array_field("float64", (None,), min_value=0.0, optional=True)
    epistemic: float = bounded(0.0, 1e3, default=0.0)  # mutual information I(c; p) (nats): what views can change
    aleatoric: float = bounded(0.0, 1e3, default=0.0)  # expected entropy E_p[H(c | p)] (nats): what stays ambiguous
    ambiguous: bool = False  # confidently ambiguous: entropy high, epistemic part resolved


@dataclass(frozen=True, kw_only=True)
class GraphEdge:
    source: int
    target: int
    relation: str

    def _check(self) -> None:
        if self.relation not in RELATIONS:
            raise DecodeError(f"relation {self.relation!r} not in {list(RELATIONS)}")


@dataclass(frozen=True, kw_only=True)
class SceneGraph(Message):
    """``graph/update`` and ``graph/state``: the scene graph G_t after integrating ``frame_id``.

    Ranges: ``frame_id`` in ``[-1, MAX_ID]`` (-1: no frame integrated yet)."""

    TYPE: ClassVar[str] = "graph.scene_graph"
    version: int
    frame_id: int = bounded(-1, MAX_ID)
    stamp_s: float
    labels: list[str]
    nodes: list[GraphNode]
    edges: list[GraphEdge]
    frames_integrated: int = 0
    belief_model: str = "paper"  # "paper" (p <- p q) or "dirichlet" (novelty-weighted evidence)
    # Dirichlet concentration one new full-quality view adds (kappa): what the planner's expected gain assumes
    evidence_per_view: float = bounded(0.0, 1e6, default=0.0)
    n_hidden: int = 0  # nodes kept in the graph's state but left out here (existence below the threshold)

    def _check(self) -> None:
        if self.belief_model not in BELIEF_MODELS:
            raise DecodeError(f"belief_model: must be one of {list(BELIEF_MODELS)}, got {self.belief_model[:40]!r}")
        if self.n_hidden < 0:
            raise DecodeError(f"n_hidden: must be >= 0, got {self.n_hidden}")
        ids = {n.node_id for n in self.nodes}
        if len(ids) != len(self.nodes):
            raise DecodeError("duplicate node ids")
        for n in self.nodes:
            if len(n.belief) != len(self.labels):
                raise DecodeError(f"node {n.node_id}: belief has {len(n.belief)} entries for {len(self.labels)} labels")
            if n.concentration is not None and len(n.concentration) != len(self.labels):
                raise DecodeError(f"node {n.node_id}: concentration has {len(n.concentration)} entries for "
                                  f"{len(self.labels)} labels")
        for e in self.edges:
            if e.source not in ids or e.target not in ids:
                raise DecodeError(f"edge {e.source}-{e.relation}-{e.target} names an unknown node")


@dataclass(frozen=True, kw_only=True)
class GraphQuery(Message):
    """``graph/query`` request: find nodes matching a free-text description."""

    TYPE: ClassVar[str] = "graph.query"
    text: str
    top_k: int = bounded(1, 1000, default=5)
    # Optional text embedding of ``text`` from the perception service's text encoder (same space as the vocabulary).
    embedding: np.ndarray | None = array_field("float32", (None,), optional=True)

    def _check(self) -> None:
        if not self.text.strip():
            raise DecodeError("text: the query text is empty")


@dataclass(frozen=True, kw_only=True)
class QueryMatch:
    node_id: int
    label: str
    score: float
    center: np.ndarray = array_field("float64", (3,))


@dataclass(frozen=True, kw_only=True)
class GraphQueryResult(Message):
    """``graph/query`` reply."""

    TYPE: ClassVar[str] = "graph.query_result"
    text: str
    matches: list[QueryMatch]


@dataclass(frozen=True, kw_only=True)
class MissionCommand(Message):
    """``mission/command``: start or stop a mission on the planner.

    Ranges: ``command`` is ``start`` or ``stop``; ``mission_id`` 1 to ``MAX_MISSION_ID_LEN`` printable characters;
    ``method`` one of ``MISSION_METHODS``; ``max_observations`` in ``[1, MAX_OBSERVATIONS]``; ``seed`` in
    ``[0, MAX_SEED]``. A ``start`` must carry every field explicitly and nothing else (a command that relies on a
    default or carries an unknown field is refused: it would start a mission nobody asked for); a ``stop`` may omit
    the fields after ``mission_id``.
    """

    TYPE: ClassVar[str] = "mission.command"
    command: str  # start | stop
    mission_id: str
    method: str = "scout"  # scout | lawnmower
    max_observations: int = bounded(1, MAX_OBSERVATIONS, default=50)
    seed: int = bounded(0, MAX_SEED, default=0)

    @classmethod
    def _check_wire(cls, raw: dict[Any, Any]) -> None:
        if raw.get("command") != "start":
            return
        names = [f.name for f in dataclasses.fields(cls)]
        for name in names:
            if name not in raw:
                raise DecodeError(f"{name}: missing (a start command must set every field)")
        unknown = sorted(repr(k) for k in raw if k not in names and k not in ("schema", "type"))
        if unknown:
            raise DecodeError(f"{unknown[0]}: unknown field in a start command")

    def _check(self) -> None:
        if self.command not in ("start", "stop"):
            raise DecodeError(f"command: must be start or stop, got {self.command!r}")
        if not 1 <= len(self.mission_id) <= MAX_MISSION_ID_LEN or not self.mission_id.isprintable():
            raise DecodeError(f"mission_id: must be 1 to {MAX_MISSION_ID_LEN} printable characters, "
                              f"got {self.mission_id[:40]!r}")
        if self.method not in MISSION_METHODS:
            raise DecodeError(f"method: must be one of {list(MISSION_METHODS)}, got {self.method[:40]!r}")


@dataclass(frozen=True, kw_only=True)
class MissionStatus(Message):
    """``mission/status``: progress of the mission, published every step and once at the end."""

    TYPE: ClassVar[str] = "mission.status"
    mission_id: str
    method: str
    step: int
    max_steps: int
    coverage: float
    mean_entropy: float
    max_entropy: float
    n_nodes: int
    n_edges: int
    converged: bool
    done: bool
    reason: str = ""
    path_length_m: float = 0.0
    goal: Goal | None = None  # the goal of this step, with its score terms
    achieved_pose: BasePose | None = None  # where the robot actually ended up for this step
    events: list[str] = field(default_factory=list)
    stamp_s: float = 0.0
    n_ambiguous: int = 0  # nodes reported confidently ambiguous (they count as settled for convergence)
    refused_goals: int = 0  # goals the sim refused without a frame (they do not count as observations)
    repeated_poses: int = 0  # goals whose achieved pose repeats an earlier achieved pose (within the tolerance)


@dataclass(frozen=True, kw_only=True)
class ServiceStats(Message):
    """``diag/<service>`` reply: a service's counters (received, published, rejected per key and reason)."""

    TYPE: ClassVar[str] = "diag.stats"
    service: str
    uptime_s: float
    counters: dict[str, int]


@dataclass(frozen=True, kw_only=True)
class ErrorReply(Message):
    """The error reply of every queryable (Zenoh's ``reply_err`` payload): why a request got no answer.

    ``code`` is one of ``ERROR_CODES``; ``field`` the offending field path of the request (``""`` when the request
    as a whole is at fault or the error is the service's); ``reason`` one human-readable line."""

    TYPE: ClassVar[str] = "bus.error"
    key: str  # the robot-relative key the request went to (``graph/query``)
    code: str
    field: str = ""
    reason: str
    service: str = ""  # the service that answered
    stamp_s: float = 0.0

    def _check(self) -> None:
        if self.code not in ERROR_CODES:
            raise DecodeError(f"code: must be one of {list(ERROR_CODES)}, got {self.code[:40]!r}")


@dataclass(frozen=True, kw_only=True)
class CommandReply(Message):
    """The planner's answer to one ``mission/command``: accepted, or rejected with a code, a field and a reason.

    A query on ``mission/command`` gets it as its (ok) reply; a put on ``mission/command`` gets it published on
    ``mission/command_reply``. ``mission_id`` and ``command`` echo the command (``""`` when it could not be
    decoded); ``code`` is ``""`` when accepted, else one of ``ERROR_CODES``."""

    TYPE: ClassVar[str] = "mission.command_reply"
    mission_id: str
    command: str
    accepted: bool
    code: str = ""
    field: str = ""
    reason: str = ""
    stamp_s: float = 0.0

    def _check(self) -> None:
        if self.accepted != (self.code == ""):
            raise DecodeError(f"code: must be empty exactly when accepted, got {self.code[:40]!r}")
        if self.code and self.code not in ERROR_CODES:
            raise DecodeError(f"code: must be one of {list(ERROR_CODES)}, got {self.code[:40]!r}")


ALL_MESSAGES: tuple[type[Message], ...] = (
    ServiceStats,
    Frame,
    Goal,
    GoalResult,
    RobotDescription,
    OccupancyMap,
    GroundTruth,
    Vocabulary,
    Observations,
    SceneGraph,
    GraphQuery,
    GraphQueryResult,
    MissionCommand,
    MissionStatus,
    ErrorReply,
    CommandReply,
)
