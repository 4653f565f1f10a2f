"""A SCOUT client written from docs/protocol.md and the JSON Schemas alone: only ``eclipse-zenoh`` and ``msgpack``.

It joins a running stack (``scout up`` prints the endpoint, and writes it to ``<out>/endpoint.txt``), subscribes to
every key, starts a mission with a query on ``mission/command``, follows the graph until the mission ends, runs a
free-text query on ``graph/query``, asks every queryable, and provokes each error reply a client can cause. It
checks every message it receives against the required fields and constants of its JSON Schema, and prints one
JSON line with what it saw::

    python docs/examples/client.py --connect tcp/127.0.0.1:7447 --schemas common/schemas --max-observations 3

Exit code 0 when every step got the reply the protocol promises, 1 otherwise (the JSON says which).
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import msgpack
import zenoh

SCHEMA_VERSION = 2
DTYPE_FORMATS = {"bool": "?", "uint8": "B", "int8": "b", "uint16": "H", "int32": "i", "int64": "q",
                 "float32": "f", "float64": "d"}
QUERYABLES = ["map/occupancy", "sim/robot", "sim/ground_truth", "perception/vocabulary", "graph/state"]


def array_values(arr: dict[str, Any]) -> list[Any]:
    """The elements of a wire array ``{"dtype", "shape", "data"}`` in C order (raw little-endian bytes)."""
    n = 1
    for size in arr["shape"]:
        n *= size
    return list(struct.unpack(f"<{n}{DTYPE_FORMATS[arr['dtype']]}", arr["data"]))


def message(type_tag: str, **fields: Any) -> bytes:
    """A wire message: one msgpack map with the envelope and the fields."""
    return msgpack.packb({"schema": SCHEMA_VERSION, "type": type_tag, **fields}, use_bin_type=True)


def unpack(payload: bytes) -> dict[str, Any]:
    """A received message as a dict (strings as str, binary as bytes)."""
    out = msgpack.unpackb(payload, raw=False)
    if not isinstance(out, dict):
        raise ValueError(f"top level is {type(out).__name__}, not a map")
    return out


class SchemaCheck:
    """What this client checks of each message against its JSON Schema: the envelope constants and that every
    required field is present (a full validator such as ``jsonschema`` can use the same files)."""

    def __init__(self, folder: Path) -> None:
        self.schemas = {p.stem: json.loads(p.read_text()) for p in folder.glob("*.json")}

    def problems(self, msg: dict[str, Any]) -> list[str]:
        schema = self.schemas.get(msg.get("type", ""))
        if schema is None:
            return [f"no schema for type {msg.get('type')!r}"]
        out = [f"{msg['type']}: {name} missing" for name in schema["required"] if name not in msg]
        if msg.get("schema") != schema["properties"]["schema"]["const"]:
            out.append(f"{msg['type']}: schema {msg.get('schema')!r}")
        return out


class Client:
    """One Zenoh client session on a SCOUT robot's keys."""

    def __init__(self, connect: str, namespace: str, robot: str, schemas: SchemaCheck) -> None:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("client"))
        conf.insert_json5("connect/endpoints", json.dumps([connect]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        if namespace:
            conf.insert_json5("namespace", json.dumps(namespace))
        self.session = zenoh.open(conf)
        try:
            self._setup(robot, schemas)
        except BaseException:
            self.session.close()  # a constructor that raises must not leave its session open
            raise

    def _setup(self, robot: str, schemas: SchemaCheck) -> None:
        self.prefix = f"scout/{robot}/"
        self.schemas = schemas
        self.lock = threading.Lock()
        self.types_seen: dict[str, int] = {}
        self.problems: list[str] = []
        self.graphs: list[dict[str, Any]] = []
        self.statuses: list[dict[str, Any]] = []
        self.command_replies: list[dict[str, Any]] = []
        self.subscriber = self.session.declare_subscriber(self.prefix + "**", self._on_sample)

    def close(self) -> None:
        self.subscriber.undeclare()
        self.session.close()

    def _note(self, msg: dict[str, Any]) -> None:
        with self.lock:
            self.types_seen[msg.get("type", "?")] = self.types_seen.get(msg.get("type", "?"), 0) + 1
            self.problems.extend(self.schemas.problems(msg))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)[len(self.prefix):]
        if key == "mission/command":
            return  # commands: what this client (or another launcher) sends, junk included
        try:
            msg = unpack(sample.payload.to_bytes())
        except ValueError as exc:
            with self.lock:
                self.problems.append(f"{key}: {exc}")
            return
        self._note(msg)
        with self.lock:
            if key == "graph/update":
                self.graphs.append(msg)
            elif key == "mission/status":
                self.statuses.append(msg)
            elif key == "mission/command_reply":
                self.command_replies.append(msg)

    def query(self, key: str, payload: bytes | None = None, *, timeout_s: float = 5.0) -> tuple[str, dict[str, Any]]:
        """("ok", reply) or ("err", error reply); ("none", {}) when nothing answered in ``timeout_s``. A queryable
        not routed yet gives no reply or Zenoh's own "Timeout": asked again until the deadline."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for reply in self.session.get(self.prefix + key, payload=payload, timeout=min(3.0, timeout_s)):
                if reply.ok is not None:
                    msg = unpack(reply.ok.payload.to_bytes())
                    self._note(msg)
                    return "ok", msg
                raw = reply.err.payload.to_bytes() if reply.err is not None else b""
                if raw == b"Timeout":  # Zenoh's own error, not the service's
                    continue
                msg = unpack(raw)
                self._note(msg)
                return "err", msg
            time.sleep(0.2)
        return "none", {}

    def wait(self, predicate: Any, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if predicate():
                    return True
            time.sleep(0.1)
        return False


def run(args: argparse.Namespace) -> dict[str, Any]:
    client = Client(args.connect, args.namespace, args.robot, SchemaCheck(args.schemas))
    out: dict[str, Any] = {"errors": {}, "queryables": {}}
    try:
        for key in QUERYABLES:
            kind, msg = client.query(key, timeout_s=args.timeout)
            out["queryables"][key] = msg.get("type") if kind == "ok" else kind
        for service in ("sim", "perception", "graph", "planner"):
            kind, msg = client.query(f"diag/{service}", timeout_s=args.timeout)
            out["queryables"][f"diag/{service}"] = msg.get("type") if kind == "ok" else kind

        # Start a mission: a query on mission/command answers with mission.command_reply.
        mission_id = f"client-{uuid.uuid4().hex[:6]}"
        start = {"command": "start", "mission_id": mission_id, "method": "scout",
                 "max_observations": args.max_observations, "seed": 0}
        kind, reply = client.query("mission/command", message("mission.command", **start), timeout_s=args.timeout)
        out["start"] = {"kind": kind, "accepted": reply.get("accepted"), "mission_id": reply.get("mission_id")}
        done = client.wait(lambda: any(s["mission_id"] == mission_id and s["done"] for s in client.statuses),
                           args.mission_timeout)
        with client.lock:
            final = [s for s in client.statuses if s["mission_id"] == mission_id]
            graph = client.graphs[-1] if client.graphs else None
        out["mission"] = {"done": done, "steps": max((s["step"] for s in final), default=0),
                          "reason": final[-1]["reason"] if final else "", "graph_updates": len(client.graphs)}

        # A free-text query for the label of the first node of the last graph update.
        label = graph["nodes"][0]["label"] if graph and graph["nodes"] else "mug"
        kind, result = client.query("graph/query", message("graph.query", text=f"where is the {label}?", top_k=3),
                                    timeout_s=args.timeout)
        matches = result.get("matches", [])
        out["query"] = {"kind": kind, "text": result.get("text"), "matches": len(matches),
                        "first": ({"node_id": matches[0]["node_id"], "label": matches[0]["label"],
                                   "center_m": array_values(matches[0]["center"])} if matches else None)}

        # Each error a client can cause, and the structured reply it gets.
        good = {"text": "mug", "top_k": 3}
        dim = 3
        _kind, vocab = client.query("perception/vocabulary", timeout_s=args.timeout)
        if vocab:
            dim = vocab["embeddings"]["shape"][1] + 1  # one more than the vocabulary's: refused
        cases = {
            "malformed": b"\xc1 not msgpack",
            "unsupported_schema": msgpack.packb({"schema": 1, "type": "graph.query", **good}),
            "wrong_type": message("planner.goal", **good),
            "invalid_field": message("graph.query", text="mug", top_k=0),
            "too_large": b"\x00" * (1024 * 1024 + 1),
            "rejected": message("graph.query", text="mug", top_k=3, embedding={
                "dtype": "float32", "shape": [dim], "data": struct.pack(f"<{dim}f", *([0.1] * dim))}),
        }
        for code, payload in cases.items():
            kind, err = client.query("graph/query", payload, timeout_s=args.timeout)
            out["errors"][f"graph/query {code}"] = {"kind": kind, "type": err.get("type"), "code": err.get("code"),
                                                    "field": err.get("field"), "reason": err.get("reason")}
        no_seed = {k: v for k, v in start.items() if k != "seed"}
        kind, rej = client.query("mission/command", message("mission.command", **no_seed), timeout_s=args.timeout)
        out["errors"]["mission/command query invalid_field"] = {
            "kind": kind, "type": rej.get("type"), "accepted": rej.get("accepted"), "code": rej.get("code"),
            "field": rej.get("field"), "reason": rej.get("reason")}
        # A put gets its reply on mission/command_reply.
        client.session.put(client.prefix + "mission/command", b"\x00 junk")
        got = client.wait(lambda: any(r["code"] == "malformed" for r in client.command_replies), args.timeout)
        with client.lock:
            rej = next((r for r in client.command_replies if r["code"] == "malformed"), {})
        out["errors"]["mission/command put malformed"] = {
            "kind": "reply" if got else "none", "type": rej.get("type"), "accepted": rej.get("accepted"),
            "code": rej.get("code"), "field": rej.get("field"), "reason": rej.get("reason")}
    finally:
        client.close()
    out["types_seen"] = dict(sorted(client.types_seen.items()))
    out["schema_problems"] = client.problems[:20]
    return out


def verdict(out: dict[str, Any]) -> list[str]:
    """What did not go as the protocol says (empty: everything did)."""
    bad = [f"{k}: {v}" for k, v in out["queryables"].items() if v in ("none", "err")]
    if not (out["start"]["accepted"] and out["mission"]["done"]):
        bad.append(f"mission: {out['start']} {out['mission']}")
    if out["query"]["kind"] != "ok":
        bad.append(f"query: {out['query']}")
    for case, err in out["errors"].items():
        if err["code"] != case.rsplit(" ", 1)[-1]:
            bad.append(f"{case}: {err}")
    return bad + out["schema_problems"]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connect", default="tcp/127.0.0.1:7447", help="the hub's endpoint (default %(default)s)")
    p.add_argument("--namespace", default="", help="the stack's Zenoh namespace, if it has one")
    p.add_argument("--robot", default="robot0")
    p.add_argument("--schemas", type=Path, default=Path(__file__).resolve().parents[2] / "common" / "schemas",
                   help="folder of the JSON Schemas (default: this checkout's common/schemas)")
    p.add_argument("--max-observations", type=int, default=3)
    p.add_argument("--timeout", type=float, default=10.0, help="seconds per query (default %(default)s)")
    p.add_argument("--mission-timeout", type=float, default=180.0, help="seconds for the mission (default %(default)s)")
    args = p.parse_args()
    out = run(args)
    out["problems"] = verdict(out)
    print(json.dumps(out, default=str))
    return 0 if not out["problems"] else 1


if __name__ == "__main__":
    sys.exit(main())
