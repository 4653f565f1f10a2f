"""Every message SCOUT services exchange, and its MessagePack wire format.

Wire format (schema version ``SCHEMA_VERSION``): a msgpack map with ``schema`` (int), ``type`` (str) and one entry
per dataclass field. Nested messages are maps, lists are arrays, and numpy arrays are maps
``{"dtype": str, "shape": [int, ...], "data": bin}`` holding the raw C-order bytes. No pickle and no msgpack
extension types are used or accepted.

``decode`` checks everything a subscriber must not trust: the schema version (exactly the int
``SCHEMA_VERSION``: 1.0 and True are refused), the type tag, every field's type, every numeric field's documented
range (``bounded``: ids, counts, caps, coordinates), every array's dtype, shape, byte length and finiteness, and
each message's own cross-field rules (``_check``, ``_check_wire``). It raises ``DecodeError`` whose reason starts
with the offending field path; it never returns a half-valid message. ``encode`` runs the same checks, so a sender
cannot put an out-of-range value on the bus either.
Decoded arrays are read-only views of the payload (``np.frombuffer``): copy before writing.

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
import math
import re
import types
import typing
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar, Union, get_args, get_origin

import msgpack
import numpy as np

from common import msgscan
from common.geometry import PinholeIntrinsics, is_rigid

SCHEMA_VERSION = 2  # 2: belief/existence fields on graph nodes, view quality, label priors

#: Upper bound on one decoded array; a bigger declared size is refused before any allocation.
MAX_ARRAY_BYTES = 64 * 1024 * 1024
MAX_STR_LEN = 64 * 1024
MAX_LIST_LEN = 100_000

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

ALLOWED_DTYPES = frozenset({"bool", "uint8", "uint16", "int8", "int32", "int64", "float32", "float64"})

RELATIONS = ("on", "inside", "belong", "next_to")
#: How the graph fuses label evidence (``PsggParams.belief``).
BELIEF_MODELS = ("paper", "dirichlet")


#: Codes of a structured error (``ErrorReply.code``, a rejected ``CommandReply.code``), what a client may branch on.
ERROR_CODES: dict[str, str] = {
    "malformed": "the payload is not a msgpack map (garbage, truncated, an extension type)",
    "unsupported_schema": "the envelope's schema is not this build's SCHEMA_VERSION",
    "wrong_type": "the envelope's type tag is not the message this key carries",
    "invalid_field": "a field is missing, of the wrong type, out of its range or breaks a cross-field rule",
    "too_large": "the payload, or an array's or list's declared size, exceeds the key's limit",
    "rejected": "a valid request the service refuses in its current state (e.g. an embedding of the wrong size)",
    "unavailable": "the service has nothing to answer yet (e.g. no graph, no vocabulary)",
    "internal": "the service failed while answering (a bug: its log has the traceback)",
}

# A reason that starts with a field path ("goal_id: ...", "observations[0].mask: ...", "'junk': ...") names it.
_FIELD_PATH = re.compile(r"^'?([A-Za-z_][A-Za-z0-9_]*(?:\[\d*\]|\.[A-Za-z_][A-Za-z0-9_]*)*)'?: ")


def field_of_reason(reason: str) -> str:
    """The field path a rejection reason starts with (``"goal_id: expected int"`` -> ``"goal_id"``), or ``""``."""
    found = _FIELD_PATH.match(reason)
    return found.group(1) if found else ""


class DecodeError(ValueError):
    """A payload that is not a valid message; ``reason`` says why in one line, ``code`` is one of ``ERROR_CODES``
    and ``field`` the offending field path (``""`` when the payload as a whole is at fault)."""

    def __init__(self, reason: str, *, code: str = "invalid_field", field: str | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.code = code
        self.field = field_of_reason(reason) if field is None else field


@dataclass(frozen=True)
class ArraySpec:
    """What a numpy field may hold: dtypes, shape (None = any length), finiteness and a lower bound."""

    dtypes: tuple[str, ...]
    shape: tuple[int | None, ...]
    finite: bool = True
    min_value: float | None = None


def array_field(
    dtypes: str | tuple[str, ...],
    shape: tuple[int | None, ...],
    *,
    finite: bool = True,
    min_value: float | None = None,
    optional: bool = False,
) -> Any:
    """Declare a numpy-array dataclass field with its validation spec."""
    spec = ArraySpec((dtypes,) if isinstance(dtypes, str) else dtypes, shape, finite, min_value)
    if optional:
        return field(default=None, metadata={"array": spec})
    return field(metadata={"array": spec})


def bounded(low: float, high: float, *, default: Any = dataclasses.MISSING) -> Any:
    """Declare an int or float dataclass field whose value must lie in ``[low, high]`` (checked by ``validate``,
    so at decode and at encode; the rejection names the field)."""
    meta = {"range": (low, high)}
    if default is dataclasses.MISSING:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


class Message:
    """Base of every top-level message: a frozen, keyword-only dataclass with a ``TYPE`` tag."""

    TYPE: ClassVar[str] = ""

    def _check(self) -> None:
        """Cross-field rules; raise ``DecodeError`` on violation. Overridden per message."""

    @classmethod
    def _check_wire(cls, raw: dict[Any, Any]) -> None:
        """Rules on the raw decoded map, before defaults are filled in (e.g. fields a message must carry
        explicitly); raise ``DecodeError``. Overridden per message."""


M = TypeVar("M")

# ---------------------------------------------------------------------------------------------------------------
# Encoding


def _to_wire(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        arr = np.ascontiguousarray(value)
        return {"dtype": arr.dtype.name, "shape": list(arr.shape), "data": arr.data.cast("B")}  # no copy
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _to_wire(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [_to_wire(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _to_wire(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    return value


# Top-level arrays at least this large are joined into the payload as they are: ``packb`` would copy them into its
# growing buffer and then into the bytes it returns (a 640x480 RGB-D frame: 0.8 ms instead of 0.2 ms).
_JOIN_BIN_BYTES = 64 * 1024
# Items the decoder's walk reads (outside the large arrays) before it gives up and copies: it is pure Python.
_CUT_SCAN_ITEMS = 256


def _bin_header(nbytes: int) -> bytes:
    """MessagePack's bin 8/16/32 header, the smallest that fits (as ``packb`` writes it)."""
    if nbytes < 1 << 8:
        return b"\xc4" + nbytes.to_bytes(1, "big")
    if nbytes < 1 << 16:
        return b"\xc5" + nbytes.to_bytes(2, "big")
    return b"\xc6" + nbytes.to_bytes(4, "big")


def _is_big_array(value: Any) -> bool:
    return isinstance(value, dict) and isinstance(value.get("data"), memoryview) and \
        value["data"].nbytes >= _JOIN_BIN_BYTES


def encode(msg: Message) -> bytes:
    """Serialise a message to MessagePack bytes (validating it first, so senders fail loudly).

    The bytes are exactly ``msgpack.packb(wire, use_bin_type=True)``'s; large top-level arrays are copied once."""
    validate(msg)
    wire = _to_wire(msg)
    wire["schema"] = SCHEMA_VERSION
    wire["type"] = type(msg).TYPE
    big = [_is_big_array(v) for v in wire.values()]
    if not any(big):
        return msgpack.packb(wire, use_bin_type=True)
    packer = msgpack.Packer(use_bin_type=True)
    chunks: list[bytes | memoryview] = [packer.pack_map_header(len(wire))]
    for (key, value), is_big in zip(wire.items(), big, strict=True):
        chunks.append(packer.pack(key))
        if not is_big:
            chunks.append(packer.pack(value))
            continue
        chunks.append(packer.pack_map_header(len(value)))
        for k, v in value.items():  # the array map's own key order: dtype, shape, data
            chunks.append(packer.pack(k))
            chunks.extend((_bin_header(v.nbytes), v) if k == "data" else (packer.pack(v),))
    return b"".join(chunks)


# ---------------------------------------------------------------------------------------------------------------
# Decoding and validation


def _refuse_ext(code: int, data: bytes) -> Any:
    raise DecodeError(f"msgpack extension type {code} is not accepted", code="malformed", field="")


def _check_array(arr: np.ndarray, spec: ArraySpec, path: str) -> None:
    if arr.dtype.name not in spec.dtypes:
        raise DecodeError(f"{path}: dtype {arr.dtype.name} not in {list(spec.dtypes)}")
    if arr.ndim != len(spec.shape):
        raise DecodeError(f"{path}: expected {len(spec.shape)} dimensions, got shape {arr.shape}")
    for axis, (got, want) in enumerate(zip(arr.shape, spec.shape, strict=True)):
        if want is not None and got != want:
            raise DecodeError(f"{path}: axis {axis} has size {got}, expected {want}")
    check_finite = arr.dtype.kind == "f" and spec.finite
    if not arr.size or arr.dtype.kind not in "fiu" or not (check_finite or spec.min_value is not None):
        return
    # Reductions rather than an elementwise mask (no temporary the size of a depth image): NaN propagates through
    # min and max, and an infinity is an extreme.
    lowest = arr.min()
    if check_finite and not (np.isfinite(lowest) and np.isfinite(arr.max())):
        raise DecodeError(f"{path}: contains NaN or infinite values")
    if spec.min_value is not None and lowest < spec.min_value:
        raise DecodeError(f"{path}: values below {spec.min_value}")


def _array_from_wire(raw: Any, spec: ArraySpec, path: str) -> np.ndarray:
    if not isinstance(raw, dict) or set(raw) != {"dtype", "shape", "data"}:
        raise DecodeError(f"{path}: expected an array map with dtype, shape and data")
    dtype_name, shape, data = raw["dtype"], raw["shape"], raw["data"]
    if not isinstance(dtype_name, str) or dtype_name not in ALLOWED_DTYPES:
        raise DecodeError(f"{path}: dtype {dtype_name!r} is not allowed")
    if not isinstance(shape, list) or not all(type(s) is int and s >= 0 for s in shape) or len(shape) > 8:
        raise DecodeError(f"{path}: shape must be a list of non-negative ints, got {shape!r}")
    if not isinstance(data, (bytes, memoryview)):  # a memoryview: a body decode cut out of the payload
        raise DecodeError(f"{path}: data must be binary")
    dtype = np.dtype(dtype_name)
    count = math.prod(shape)
    nbytes = count * dtype.itemsize
    if nbytes > MAX_ARRAY_BYTES:
        raise DecodeError(f"{path}: declared size {nbytes} bytes exceeds the limit of {MAX_ARRAY_BYTES}")
    if len(data) != nbytes:
        raise DecodeError(f"{path}: shape {shape} of {dtype_name} needs {nbytes} bytes, got {len(data)}")
    arr = np.frombuffer(data, dtype=dtype).reshape(shape)
    arr.flags.writeable = False  # a view of the payload (of a caller's bytearray, too): never written through
    _check_array(arr, spec, path)
    return arr


def _is_optional(tp: Any) -> tuple[bool, Any]:
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(get_args(tp)) == 2:
            return True, args[0]
    return False, tp


def _value_from_wire(raw: Any, tp: Any, meta: dict[str, Any], path: str) -> Any:
    optional, tp = _is_optional(tp)
    if raw is None:
        if optional:
            return None
        raise DecodeError(f"{path}: must not be null")
    if "array" in meta:
        return _array_from_wire(raw, meta["array"], path)
    if tp is bool:
        if type(raw) is not bool:
            raise DecodeError(f"{path}: expected bool, got {type(raw).__name__}")
        return raw
    if tp is int:
        if type(raw) is not int:
            raise DecodeError(f"{path}: expected int, got {type(raw).__name__}")
        return raw
    if tp is float:
        if type(raw) not in (int, float):
            raise DecodeError(f"{path}: expected a number, got {type(raw).__name__}")
        value = float(raw)
        if not math.isfinite(value):
            raise DecodeError(f"{path}: must be finite, got {value}")
        return value
    if tp is str:
        if not isinstance(raw, str):
            raise DecodeError(f"{path}: expected str, got {type(raw).__name__}")
        if len(raw) > MAX_STR_LEN:
            raise DecodeError(f"{path}: string longer than {MAX_STR_LEN}")
        return raw
    origin = get_origin(tp)
    if origin is list:
        (item_tp,) = get_args(tp)
        if not isinstance(raw, list):
            raise DecodeError(f"{path}: expected a list, got {type(raw).__name__}")
        if len(raw) > MAX_LIST_LEN:
            raise DecodeError(f"{path}: list longer than {MAX_LIST_LEN}")
        return [_value_from_wire(v, item_tp, {}, f"{path}[{i}]") for i, v in enumerate(raw)]
    if origin is dict:
        key_tp, val_tp = get_args(tp)
        if not isinstance(raw, dict):
            raise DecodeError(f"{path}: expected a map, got {type(raw).__name__}")
        return {
            _value_from_wire(k, key_tp, {}, f"{path}.<key>"): _value_from_wire(v, val_tp, {}, f"{path}.{k}")
            for k, v in raw.items()
        }
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _dataclass_from_wire(raw, tp, path)
    raise TypeError(f"{path}: unsupported field type {tp!r} in message definition")


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    if cls not in _HINTS:
        _HINTS[cls] = typing.get_type_hints(cls)
    return _HINTS[cls]


def _dataclass_from_wire(raw: Any, cls: type[M], path: str) -> M:
    if not isinstance(raw, dict):
        raise DecodeError(f"{path or cls.__name__}: expected a map, got {type(raw).__name__}")
    hints = _hints(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        sub = f"{path}.{f.name}" if path else f.name
        if f.name not in raw:
            if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
                continue
            raise DecodeError(f"{sub}: missing")
        kwargs[f.name] = _value_from_wire(raw[f.name], hints[f.name], dict(f.metadata), sub)
    try:
        obj = cls(**kwargs)
    except (TypeError, ValueError) as exc:  # __post_init__ of nested types (e.g. PinholeIntrinsics)
        raise DecodeError(f"{path or cls.__name__}: {exc}") from exc
    return obj


def validate(msg: Any, path: str = "", *, arrays: bool = True) -> None:
    """Run array specs and ``_check`` rules on a message built in code (decode does the same on the wire);
    ``arrays=False`` leaves out the array specs (decode has checked them while building the arrays)."""
    for f in dataclasses.fields(msg):
        value = getattr(msg, f.name)
        sub = f"{path}.{f.name}" if path else f.name
        if "range" in f.metadata and value is not None:
            low, high = f.metadata["range"]
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise DecodeError(f"{sub}: expected a number, got {type(value).__name__}")
            if not low <= value <= high:
                raise DecodeError(f"{sub}: {value!r} is outside the allowed range [{low}, {high}]")
        if "array" in f.metadata and value is not None:
            if not isinstance(value, np.ndarray):
                raise DecodeError(f"{sub}: expected a numpy array, got {type(value).__name__}")
            if arrays:
                _check_array(value, f.metadata["array"], sub)
        elif dataclasses.is_dataclass(value):
            validate(value, sub, arrays=arrays)
        elif isinstance(value, list):
            for i, item in enumerate(value):
                if dataclasses.is_dataclass(item):
                    validate(item, f"{sub}[{i}]", arrays=arrays)
    if isinstance(msg, Message) or hasattr(msg, "_check"):
        msg._check()


def _cut_large_bins(buf: memoryview) -> tuple[bytes, dict[str, memoryview]] | None:
    """The payload with the bodies of its large top-level arrays cut out (each ``data`` bin replaced by an empty
    one), and those bodies as views of ``buf``: ``unpackb`` would copy them. None when there is none, or when the
    top level is not a plain map the walk can read within its budget (the ordinary decode then names any fault)."""
    try:
        kind, entries, pos = msgscan.header(buf, 0)
        if kind != "map" or entries > 64:
            return None
        budget = _CUT_SCAN_ITEMS
        kept: list[memoryview | bytes] = []
        cuts: dict[str, memoryview] = {}
        seen: set[str] = set()
        start = 0
        for _ in range(entries):
            key, pos = msgscan.short_str(buf, pos)
            if key in seen:
                return None  # a repeated key: the last one wins in unpackb, which a cut must not second-guess
            kind, n, inner = msgscan.header(buf, pos)
            if key is not None:
                seen.add(key)
            if key is None or kind != "map" or n != 3:
                pos, budget = msgscan.skip(buf, pos, budget=budget)
                continue
            pos = inner
            for _ in range(3):  # the array map: dtype, shape, data in any order
                sub, pos = msgscan.short_str(buf, pos)
                kind, n, body = msgscan.header(buf, pos)
                if sub == "data" and kind == "bin" and buf[pos] in (0xC5, 0xC6) and n >= _JOIN_BIN_BYTES:
                    if body + n > len(buf):
                        return None
                    kept += (buf[start:pos], b"\xc4\x00")
                    cuts[key] = buf[body:body + n]
                    start = pos = body + n
                else:
                    pos, budget = msgscan.skip(buf, pos, budget=budget)
    except msgscan.ScanError:
        return None
    if not cuts:
        return None
    kept.append(buf[start:])
    return b"".join(kept), cuts


def decode(cls: type[M], payload: bytes | bytearray | memoryview) -> M:
    """Parse and validate a payload as ``cls``; raises ``DecodeError`` with a one-line reason.

    Large top-level arrays (a frame's images) are not copied: their arrays are read-only views of ``payload``."""
    view = memoryview(payload).cast("B") if not isinstance(payload, bytes) else memoryview(payload)
    cut = _cut_large_bins(view) if len(view) >= _JOIN_BIN_BYTES else None
    try:
        raw = msgpack.unpackb(
            cut[0] if cut is not None else view,
            raw=False,
            ext_hook=_refuse_ext,
            strict_map_key=True,
            max_str_len=MAX_STR_LEN,
            max_bin_len=MAX_ARRAY_BYTES,
            max_array_len=MAX_LIST_LEN,
            max_map_len=MAX_LIST_LEN,
        )
    except DecodeError:
        raise
    except (msgpack.exceptions.ExtraData, msgpack.exceptions.UnpackException, ValueError, TypeError) as exc:
        raise DecodeError(f"not valid msgpack: {type(exc).__name__}: {exc}", code="malformed", field="") from exc
    if not isinstance(raw, dict):
        raise DecodeError(f"top level must be a map, got {type(raw).__name__}", code="malformed", field="")
    for key, body in (cut[1] if cut is not None else {}).items():
        raw[key]["data"] = body  # the walk saw raw[key] as an array map with an (emptied) data bin
    schema = raw.get("schema")
    if type(schema) is not int:  # 1.0 == 1 and True == 1 in Python: neither is the version number 1
        raise DecodeError(f"schema: must be the integer {SCHEMA_VERSION}, got {schema!r} ({type(schema).__name__})",
                          code="unsupported_schema")
    if schema != SCHEMA_VERSION:
        raise DecodeError(
            f"schema version {schema!r} is not supported (this build reads version {SCHEMA_VERSION}); "
            "run the same SCOUT release on every service", code="unsupported_schema", field="schema"
        )
    tag = raw.get("type")
    if tag != cls.TYPE:  # type: ignore[attr-defined]
        raise DecodeError(f"expected message type {cls.TYPE!r}, got {tag!r}",  # type: ignore[attr-defined]
                          code="wrong_type", field="type")
    cls._check_wire(raw)  # type: ignore[attr-defined]
    msg = _dataclass_from_wire(raw, cls, "")
    validate(msg, arrays=False)  # _array_from_wire checked every array already
    return msg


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
