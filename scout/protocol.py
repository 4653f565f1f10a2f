"""``scout protocol``: docs/protocol.md and the JSON Schemas, generated from the message and key definitions.

``scout protocol --write`` rewrites ``docs/protocol.md`` and ``common/schemas/*.json``; ``scout protocol --check``
exits 1 naming every stale file (the test suite runs the same check); without flags the Markdown goes to stdout.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import types
import typing
from pathlib import Path
from typing import Any, Union, get_args, get_origin

from common import bus as B
from common import keys as K
from common import messages as m
from common.fielddocs import FIELD_DOCS
from common.schema import all_schemas, array_description, schema_text

REPO_ROOT = Path(__file__).resolve().parents[1]
DOC_PATH = Path("docs/protocol.md")
SCHEMA_DIR = Path("common/schemas")


def type_text(tp: Any, f: dataclasses.Field[Any] | None = None) -> str:
    """A field's type as the protocol doc writes it: ``int``, ``float32[N, 3]``, ``list[GraphNode]``, ``... | null``."""
    if get_origin(tp) in (Union, types.UnionType):
        inner = [a for a in get_args(tp) if a is not type(None)]
        return f"{type_text(inner[0], f)} \\| null"
    if f is not None and "array" in f.metadata:
        return f"array {array_description(f.metadata['array'])}"
    if tp in (bool, int, float, str):
        return {bool: "bool", int: "int", float: "float", str: "str"}[tp]
    origin = get_origin(tp)
    if origin is list:
        return f"list[{type_text(get_args(tp)[0])}]"
    if origin is dict:
        key, value = get_args(tp)
        return f"map[{type_text(key)}, {type_text(value)}]"
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return f"[{tp.__name__}](#{tp.__name__.lower()})"
    return str(tp)


def _range_text(f: dataclasses.Field[Any]) -> str:
    if "range" not in f.metadata:
        return ""
    low, high = f.metadata["range"]
    names = {m.MAX_ID: "MAX_ID", m.MAX_SEED: "MAX_SEED", m.MAX_OBSERVATIONS: "MAX_OBSERVATIONS"}
    hi = names.get(high, f"{high:g}" if isinstance(high, float) else str(high))
    return f"[{low:g}, {hi}]"


def _default_text(f: dataclasses.Field[Any]) -> str:
    if f.default is not dataclasses.MISSING:
        return "null" if f.default is None else repr(f.default)
    if f.default_factory is not dataclasses.MISSING:
        return repr(f.default_factory())
    return "required"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def field_table(cls: type) -> list[str]:
    """The Markdown table of a message's or nested type's fields."""
    hints = typing.get_type_hints(cls)
    docs = FIELD_DOCS.get(cls.__name__, {})
    rows = ["| field | type | unit | range | default | meaning |", "|---|---|---|---|---|---|"]
    for f in dataclasses.fields(cls):
        unit, meaning = docs.get(f.name, ("", ""))
        rows.append(f"| `{f.name}` | {type_text(hints[f.name], f)} | {unit} | {_range_text(f)} | "
                    f"{_cell(_default_text(f))} | {_cell(meaning)} |")
    return rows


def _nested_types() -> list[type]:
    seen: list[type] = []

    def walk(cls: type) -> None:
        for tp in typing.get_type_hints(cls).values():
            for arg in (tp, *get_args(tp), *(a for t in get_args(tp) for a in get_args(t))):
                if dataclasses.is_dataclass(arg) and isinstance(arg, type) and arg not in seen \
                        and not issubclass(arg, m.Message):
                    seen.append(arg)
                    walk(arg)

    for cls in m.ALL_MESSAGES:
        walk(cls)
    return seen


def _keys_for(cls: type[m.Message]) -> list[str]:
    out = [k for k, s in K.KEYS.items() if s.message is cls or s.request is cls]
    if cls is m.ErrorReply:
        out = ["error replies of every queryable and of `diag/*`"]
    if cls is m.ServiceStats:
        out = [f"{K.DIAG}/<service>"]
    return out


def _doc(cls: type) -> str:
    return " ".join((cls.__doc__ or "").split()).replace("``", "`")


def keys_section() -> list[str]:
    rows = ["| key | message | kind | from -> to | QoS | max bytes | what |", "|---|---|---|---|---|---|---|"]
    for key, spec in K.KEYS.items():
        if spec.queryable:
            kind = "queryable"
            message = (f"request `{spec.request.TYPE}`, reply `{spec.message.TYPE}`" if spec.request
                       else f"reply `{spec.message.TYPE}` (request payload ignored)")
            qos = "query/reply; errors: `bus.error`"
        elif spec.answers is not None:
            kind = "command"
            message = f"`{spec.message.TYPE}`; answer `{spec.answers.TYPE}`"
            qos = (f"put: reliable, {'BLOCK' if spec.block else 'DROP'}, priority {spec.priority}; "
                   "or query/reply")
        else:
            kind = "pub/sub"
            message = f"`{spec.message.TYPE}`"
            qos = f"reliable, {'BLOCK' if spec.block else 'DROP'}, priority {spec.priority}"
        rows.append(f"| `{key}` | {message} | {kind} | {spec.writer} -> {', '.join(spec.readers)} | {qos} | "
                    f"{spec.max_bytes} | {spec.doc} |")
    rows.append(f"| `{K.ALIVE}/<service>` | liveliness token (no payload) | liveliness | every service -> any | "
                "token, lease ~10 s | 0 | present while the service is up |")
    rows.append(f"| `{K.DIAG}/<service>` | reply `{m.ServiceStats.TYPE}` (request payload ignored) | queryable | "
                "every service -> any | query/reply | - | the service's counters |")
    return rows


def render() -> str:
    """The whole of docs/protocol.md."""
    lines: list[str] = [
        "# SCOUT wire protocol",
        "",
        "<!-- Generated by `scout protocol --write` from common/messages.py, common/keys.py and "
        "common/fielddocs.py; do not edit by hand (a test fails when this file is stale). -->",
        "",
        f"Schema version **{m.SCHEMA_VERSION}**. Every message is one MessagePack map published over "
        "[Eclipse Zenoh](https://zenoh.io) on a key under `scout/<robot>/` (`robot0` by default); with a Zenoh "
        "`namespace` configured, the namespace prefixes every key on the wire (`<namespace>/scout/<robot>/...`). "
        "A client needs only `eclipse-zenoh` and `msgpack`: `docs/examples/client.py` is one, tested against the "
        "running services. A JSON Schema per message ships in the package (`common/schemas/<type>.json`, "
        "`common.schema.load_shipped_schema`).",
        "",
        "## Envelope",
        "",
        "- A msgpack **map** with string keys: `schema` (int, exactly "
        f"{m.SCHEMA_VERSION}; `{m.SCHEMA_VERSION}.0` and `true` are refused), `type` (str, the message's type tag, "
        "below) and one entry per field. Nested types are maps, lists are msgpack arrays, `map[str, ...]` fields "
        "are maps. Strings are UTF-8 (`str` type), binary is `bin`.",
        "- No msgpack extension types and no pickle: a payload carrying one is refused.",
        "- A field with a default may be left out (the default applies), except in a `start` "
        "`mission.command`, which must carry every field and nothing else. Unknown fields are otherwise ignored.",
        "- A receiver checks everything: the type of every field, every documented range, every array's dtype, "
        "shape, byte length and finiteness (NaN and infinity are refused unless documented), cross-field rules. "
        "An invalid message is dropped, logged and counted (`rejected.<key>` in `diag/<service>`); a queryable "
        "request or a command gets a structured error (below).",
        "",
        "### Arrays",
        "",
        "A numpy array travels as a map `{\"dtype\": str, \"shape\": [int, ...], \"data\": bin}`: `data` holds the "
        "raw **C-order (row-major), little-endian** bytes of `prod(shape)` elements, so `len(data) == prod(shape) "
        f"* itemsize(dtype)`. dtypes: {', '.join(f'`{d}`' for d in sorted(m.ALLOWED_DTYPES))} (`bool` is one "
        "byte, 0 or 1). In the field tables `float32[N, 3]` means dtype float32, 2 axes, the second of size 3, the "
        "first of any size. Decoding in Python: `np.frombuffer(data, dtype).reshape(shape)`.",
        "",
        "## Size limits",
        "",
        "- Per key, the payload's length (`max bytes` in the key table); checked before the payload is decoded.",
        f"- One array at most {m.MAX_ARRAY_BYTES} bytes; a string at most {m.MAX_STR_LEN} characters; a list or map "
        f"at most {m.MAX_LIST_LEN} items; ids (`frame_id`, `goal_id`) at most `MAX_ID` = 2^63 - 1.",
        "- From the deployment's configuration (`bus.max_image_width`, `max_image_height`, `max_labels`, "
        f"`max_embedding_dim`, defaults {B.BusConfig().max_image_width}, {B.BusConfig().max_image_height}, "
        f"{B.BusConfig().max_labels}, {B.BusConfig().max_embedding_dim}): frames, observation masks and embeddings "
        "may not declare a larger shape; checked on the msgpack headers before anything is allocated.",
        "- A payload over a limit is refused with code `too_large`.",
        f"- Constants the ranges name: `MAX_ID` = {m.MAX_ID}, `MAX_SEED` = {m.MAX_SEED}, `MAX_OBSERVATIONS` = "
        f"{m.MAX_OBSERVATIONS}, `MAX_COORDINATE_M` = {m.MAX_COORDINATE_M:g}, `MAX_ABS_YAW_RAD` = "
        f"{m.MAX_ABS_YAW_RAD:g}, `MAX_MISSION_ID_LEN` = {m.MAX_MISSION_ID_LEN}, `MISSION_METHODS` = "
        f"{', '.join(m.MISSION_METHODS)}; relations: {', '.join(m.RELATIONS)}.",
        "",
        "## Keys",
        "",
        "QoS: every publication is reliable; `BLOCK` publishers wait rather than drop under congestion, `DROP` ones "
        "(the scene graph updates: a planner that misses one asks `graph/state`) may lose a message when a link is "
        "congested. Each Zenoh priority has its own queue on every link: control messages (goals, goal results, "
        "commands, replies, status) go at `interactive_high`, frames, observations and graph updates at `data`, so a "
        "backlog of frames neither delays nor drops a control message. There is no order across priorities: a "
        "goal result can arrive before the frame it names, and a client must allow for that. "
        "Queries use Zenoh's default target "
        "and consolidation; a query with no queryable returns no reply at once, one not answered in time returns "
        "Zenoh's own error reply with the text `Timeout`.",
        "",
        *keys_section(),
        "",
        "## Queryables: requests and replies",
        "",
        "Queryables without a request type (`map/occupancy`, `sim/robot`, `sim/ground_truth`, "
        "`perception/vocabulary`, `graph/state`, `diag/<service>`) ignore the query's payload and parameters and "
        "answer with one ok reply holding the message.",
        "",
        "`graph/query` takes its request as the query's **payload**: a whole `graph.query` message (envelope "
        "included). Selector parameters (`graph/query?text=mug`) are not read, and a payload that is not a valid "
        "`graph.query` (a bare `{\"text\": ...}` map without `schema` and `type`, for one) is answered with an "
        "error. Example request (Python):",
        "",
        "```python",
        f"payload = msgpack.packb({{\"schema\": {m.SCHEMA_VERSION}, \"type\": \"graph.query\", "
        "\"text\": \"where is the mug?\", \"top_k\": 3})",
        "replies = session.get(\"scout/robot0/graph/query\", payload=payload, timeout=5.0)",
        "```",
        "",
        "The ok reply is a `graph.query_result`: the matches best first, at most `top_k`, only nodes scoring above "
        "0 (an empty graph or no vocabulary yet: no matches). With `embedding` (a text embedding of `text` in the "
        "vocabulary's space) the score blends the belief mass with the cosine; an embedding of another dimension "
        "than the vocabulary's is refused with code `rejected`, field `embedding`.",
        "",
        "**Errors.** Every queryable answers a failed request with one Zenoh *error reply* "
        "(`reply.err`) whose payload is a msgpack `bus.error` message: `code`, `field` (the request's offending "
        "field path, `\"\"` when none), `reason`, plus `key` and `service`.",
        "",
        "## Commands: `mission/command`",
        "",
        "The planner takes a `mission.command` two ways and answers every one with a `mission.command_reply` "
        "(`accepted`, and when not: `code`, `field`, `reason`; `mission_id` and `command` echo the command, "
        "`\"\"` when it did not decode):",
        "",
        "- **query** `scout/<robot>/mission/command` with the command as payload: the reply is the "
        "`mission.command_reply` as an ok reply, rejected commands included;",
        "- **put** on `scout/<robot>/mission/command`: the reply is published on `scout/<robot>/"
        f"{K.reply_key(K.MISSION_COMMAND)}` (subscribe before putting; match on `mission_id`).",
        "",
        "A `start` must carry every field (`command`, `mission_id`, `method`, `max_observations`, `seed`) and no "
        "other; a `stop` needs `command` and `mission_id`. An accepted start ends the running mission; its "
        "progress follows on `mission/status`.",
        "",
        "## Error codes",
        "",
        "| code | meaning |",
        "|---|---|",
        *[f"| `{code}` | {meaning} |" for code, meaning in m.ERROR_CODES.items()],
        "",
        "## Files with the same names",
        "",
        "A mission's `graph.json` (networkx node-link: `nodes`, `edges`, `graph`) and its Spark-DSG export "
        "`graph.sparkdsg.json` (`spark_dsg.DynamicSceneGraph.load`; objects layer, node `O(node_id)`) carry the "
        "`GraphNode` and `GraphEdge` fields under the names of the tables below (`node_id`, `center`, `box_min`, "
        "`box_max`, `belief` as {label: p}, `entropy`, `relation`, ...); Spark-DSG keeps `center` and the box in its "
        "own `position` and `bounding_box`, the label in `name` and its index in `labels` in `semantic_label`, the "
        "rest in each node's `metadata`. MCAP recordings (`scout run --record`) store each payload as it travelled, "
        "on one channel per key and type whose schema is the message's JSON Schema (schema encoding `jsonschema`, "
        "message encoding `msgpack`).",
        "",
        "## Versioning",
        "",
        f"- `schema` is the wire version ({m.SCHEMA_VERSION}); a receiver refuses any other with code "
        "`unsupported_schema` (run one SCOUT release on every service).",
        "- The version is bumped when an existing message's fields change (a field added, removed, renamed, "
        "retyped, or its range or meaning changed), together with the golden files in `tests/data/golden` "
        "(`python -m common.samples --write-golden tests/data/golden`).",
        "- A new message type, or a new key, does not bump the version: old receivers never see it.",
        "- Golden files pin the encoding byte for byte; a test fails when an encoding changes without them.",
        "",
        "## Messages",
        "",
    ]
    for cls in m.ALL_MESSAGES:
        keys = ", ".join(k if k.startswith("error") else f"`{k}`" for k in _keys_for(cls))
        lines += [f"### {cls.__name__}", "", f"Type tag `{cls.TYPE}`; on {keys or '-'}. {_doc(cls)}", "",
                  f"JSON Schema: `common/schemas/{cls.TYPE}.json`.", "", *field_table(cls), ""]
    lines += ["## Nested types", ""]
    for cls in _nested_types():
        lines += [f"### {cls.__name__}", "", _doc(cls) or "-", "", *field_table(cls), ""]
    return "\n".join(lines)


def generated_files() -> dict[Path, str]:
    """Every generated file (repository-relative) and its text."""
    out = {DOC_PATH: render()}
    for tag, schema in all_schemas().items():
        out[SCHEMA_DIR / f"{tag}.json"] = schema_text(schema)
    return out


def stale_files(root: Path = REPO_ROOT) -> list[str]:
    """Generated files missing or different under ``root``, and schema files no message generates."""
    files = generated_files()
    stale = [str(p) for p, text in files.items() if not (root / p).is_file() or (root / p).read_text() != text]
    extra = [str(p.relative_to(root)) for p in (root / SCHEMA_DIR).glob("*.json") if p.relative_to(root) not in files]
    return sorted(stale + extra)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="scout protocol", description=__doc__)
    p.add_argument("--write", action="store_true", help="rewrite docs/protocol.md and common/schemas/*.json")
    p.add_argument("--check", action="store_true", help="exit 1 when a generated file is stale")
    p.add_argument("--root", type=Path, default=REPO_ROOT, help="repository root (default: this checkout)")
    args = p.parse_args(argv)
    if args.write:
        for path in (args.root / SCHEMA_DIR).glob("*.json"):
            path.unlink()
        for rel, text in generated_files().items():
            (args.root / rel).parent.mkdir(parents=True, exist_ok=True)
            (args.root / rel).write_text(text)
        print(f"scout protocol: wrote {DOC_PATH} and {len(m.ALL_MESSAGES)} schemas in {SCHEMA_DIR}")
        return 0
    if args.check:
        stale = stale_files(args.root)
        if stale:
            print("scout protocol: stale, run `scout protocol --write`: " + ", ".join(stale), file=sys.stderr)
            return 1
        print("scout protocol: docs/protocol.md and the schemas are current")
        return 0
    sys.stdout.write(render())
    return 0


if __name__ == "__main__":
    sys.exit(main())
