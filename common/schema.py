"""JSON Schemas of the wire messages, generated from their definitions in ``common.messages``.

One schema per top-level message (draft 2020-12), describing the decoded MessagePack map: the envelope (``schema``,
``type``), every field with its type, unit (``x-unit``), range (``minimum``/``maximum``) and meaning
(``description``, from ``common.fielddocs``), nested types under ``$defs``. MessagePack has types JSON lacks; the
schemas use JSON's and say so: a ``bin`` (an array's ``data``) is ``{"type": "string", "contentEncoding":
"base64", "x-msgpack": "bin"}``: a JSON view of a message carries it base64-encoded, a msgpack reader gets bytes.
The shipped files are ``common/schemas/<type>.json`` (``scout protocol --write`` rewrites them).
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from importlib import resources
from typing import Any, Union, get_args, get_origin

from common import messages as m
from common.fielddocs import FIELD_DOCS

SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"
SCHEMA_ID_PREFIX = "https://scout.invalid/schemas/"  # a name, not a location: the files ship in the package

#: The array encoding every numpy field uses.
NDARRAY_SCHEMA: dict[str, Any] = {
    "type": "object",
    "description": "a numpy array: raw C-order (row-major) little-endian bytes of `shape` elements of `dtype`",
    "properties": {
        "dtype": {"type": "string", "enum": sorted(m.ALLOWED_DTYPES)},
        "shape": {"type": "array", "items": {"type": "integer", "minimum": 0}, "maxItems": 8},
        "data": {"type": "string", "contentEncoding": "base64", "x-msgpack": "bin",
                 "description": "prod(shape) * itemsize(dtype) bytes"},
    },
    "required": ["dtype", "shape", "data"],
    "additionalProperties": False,
}


def _optional(tp: Any) -> tuple[bool, Any]:
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return True, args[0]
    return False, tp


def array_description(spec: m.ArraySpec) -> str:
    """``float32[N, 3]``-style text of an array field's dtype and shape (``N`` for any length)."""
    dims = ", ".join("N" if d is None else str(d) for d in spec.shape)
    extra = "" if spec.finite else ", may hold NaN/inf"
    if spec.min_value is not None:
        extra += f", values >= {spec.min_value:g}"
    return f"{' | '.join(spec.dtypes)}[{dims}]{extra}"


def _type_schema(tp: Any, defs: dict[str, Any]) -> dict[str, Any]:
    if tp is bool:
        return {"type": "boolean"}
    if tp is int:
        return {"type": "integer"}
    if tp is float:
        return {"type": "number"}
    if tp is str:
        return {"type": "string", "maxLength": m.MAX_STR_LEN}
    origin = get_origin(tp)
    if origin is list:
        (item,) = get_args(tp)
        return {"type": "array", "items": _type_schema(item, defs), "maxItems": m.MAX_LIST_LEN}
    if origin is dict:
        _key, value = get_args(tp)
        return {"type": "object", "additionalProperties": _type_schema(value, defs)}
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if tp.__name__ not in defs:
            defs[tp.__name__] = {}  # placeholder against recursion
            defs[tp.__name__] = _object_schema(tp, defs)
        return {"$ref": f"#/$defs/{tp.__name__}"}
    raise TypeError(f"unsupported field type {tp!r}")


def field_schema(cls: type, f: dataclasses.Field[Any], tp: Any, defs: dict[str, Any]) -> dict[str, Any]:
    """The schema of one field: its type, range, unit and meaning; null allowed where the field is optional."""
    optional, inner = _optional(tp)
    if "array" in f.metadata:
        defs["ndarray"] = NDARRAY_SCHEMA
        spec: m.ArraySpec = f.metadata["array"]
        out: dict[str, Any] = {"$ref": "#/$defs/ndarray", "x-array": array_description(spec)}
    else:
        out = _type_schema(inner, defs)
    if "range" in f.metadata:
        low, high = f.metadata["range"]
        out["minimum"], out["maximum"] = low, high
    unit, meaning = FIELD_DOCS.get(cls.__name__, {}).get(f.name, ("", ""))
    if meaning:
        out["description"] = meaning
    if unit:
        out["x-unit"] = unit
    if f.default is not dataclasses.MISSING and not isinstance(f.default, type(dataclasses.MISSING)):
        default = f.default
        if default is None or isinstance(default, (bool, int, float, str)):
            out["default"] = default
    elif f.default_factory is not dataclasses.MISSING:
        out["default"] = f.default_factory()
    if optional:
        out = {"anyOf": [out, {"type": "null"}], **{k: out.pop(k) for k in ("description", "x-unit", "default")
                                                     if k in out}}
    return out


def _object_schema(cls: type, defs: dict[str, Any]) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    props: dict[str, Any] = {}
    required: list[str] = []
    for f in dataclasses.fields(cls):
        props[f.name] = field_schema(cls, f, hints[f.name], defs)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            required.append(f.name)
    out: dict[str, Any] = {"type": "object", "properties": props, "required": required}
    doc = (cls.__doc__ or "").strip()
    if doc:
        out["description"] = " ".join(doc.split())
    return out


def _start_rule(cls: type[m.Message]) -> dict[str, Any]:
    """``MissionCommand._check_wire`` as JSON Schema: a ``start`` carries every field and no other."""
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    return {"if": {"properties": {"command": {"const": "start"}}, "required": ["command"]},
            "then": {"required": names, "propertyNames": {"enum": ["schema", "type", *names]}}}


#: Rules beyond the fields, per message (what the decoder's ``_check_wire`` enforces).
EXTRA_RULES = {m.MissionCommand: _start_rule}


def json_schema(cls: type[m.Message]) -> dict[str, Any]:
    """The JSON Schema of one top-level message, envelope included."""
    defs: dict[str, Any] = {}
    body = _object_schema(cls, defs)
    props = {"schema": {"const": m.SCHEMA_VERSION, "description": "wire schema version (an integer)"},
             "type": {"const": cls.TYPE, "description": "message type tag"}, **body["properties"]}
    out: dict[str, Any] = {"$schema": SCHEMA_DIALECT, "$id": f"{SCHEMA_ID_PREFIX}{cls.TYPE}.json",
                           "title": cls.__name__, **body, "properties": props,
                           "required": ["schema", "type", *body["required"]]}
    if cls in EXTRA_RULES:
        out.update(EXTRA_RULES[cls](cls))
    if defs:
        out["$defs"] = dict(sorted(defs.items()))
    return out


def all_schemas() -> dict[str, dict[str, Any]]:
    """Every message's schema by type tag."""
    return {cls.TYPE: json_schema(cls) for cls in m.ALL_MESSAGES}


def schema_text(schema: dict[str, Any]) -> str:
    """The canonical file text of a schema (sorted keys would scramble field order: insertion order is kept)."""
    return json.dumps(schema, indent=2, ensure_ascii=False) + "\n"


def load_shipped_schema(type_tag: str) -> dict[str, Any]:
    """The schema file of ``type_tag`` shipped in the package (``common/schemas/<type>.json``)."""
    text = resources.files("common").joinpath("schemas", f"{type_tag}.json").read_text()
    result: dict[str, Any] = json.loads(text)
    return result
