"""The MessagePack wire format of every SCOUT message: the envelope, the field declarations (``bounded``,
``array_field``), ``encode``, ``decode`` and ``validate``. The messages themselves are in ``common.messages``.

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
Decoded arrays are read-only views of the payload (``np.frombuffer``; large top-level arrays, a frame's images,
are not even copied out of it): copy before writing.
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

SCHEMA_VERSION = 2  # 2: belief/existence fields on graph nodes, view quality, label priors

#: Upper bound on one decoded array; a bigger declared size is refused before any allocation.
MAX_ARRAY_BYTES = 64 * 1024 * 1024
MAX_STR_LEN = 64 * 1024
MAX_LIST_LEN = 100_000

ALLOWED_DTYPES = frozenset({"bool", "uint8", "uint16", "int8", "int32", "int64", "float32", "float64"})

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
    if not arr.flags.aligned:  # a body cut out of the payload at an odd offset: Open3D refuses those, numpy is slow
        arr = arr.copy()
    arr.flags.writeable = False  # a view of the payload: never written through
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

    Large top-level arrays (a frame's images) of ``bytes`` are not copied where their offset leaves them aligned:
    they are read-only views of ``payload``. Other buffers are copied once first (the caller may change them)."""
    view = memoryview(payload if isinstance(payload, bytes) else bytes(payload))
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


