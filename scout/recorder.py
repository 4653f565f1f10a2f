"""Record every bus message of a mission to an MCAP file, and replay it onto the bus later.

MCAP is the ROS 2 bag format (Foxglove and Rerun read it). Each robot-relative key is a channel (topic
``planner/goal``...), message encoding ``msgpack``; its schema is named after the SCOUT message type
(``planner.goal``) and carries that message's JSON Schema (schema encoding ``jsonschema``, the files of
``common/schemas``), so a reader needs only ``mcap``, ``msgpack`` and the recording itself (a ``bin`` field is bytes
where the schema's JSON view says base64 text). A payload that is not a SCOUT message is stored on a channel
of the same topic without a schema. Payloads are stored exactly as they travelled, so a replay is byte-identical.

Replaying only the sensor side (``--keys sim/frame sim/goal_result``) onto a bus where perception and graph run
re-processes a mission with another perception backend or graph setting, without the simulator: this is also how
the lawnmower's decoupled pipeline runs offline.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import msgpack
from mcap.reader import make_reader
from mcap.writer import Writer

from common import keys as K
from common.bus import Node
from common.log import kv
from common.messages import ALL_MESSAGES, SCHEMA_VERSION
from common.schema import json_schema, schema_text

log = logging.getLogger("scout.recorder")
ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"


def _type_tag(payload: bytes) -> str:
    """The SCOUT ``type`` of a payload, without decoding its arrays ('unknown' for foreign or bad bytes)."""
    try:
        head = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except (ValueError, msgpack.exceptions.UnpackException):
        return "unknown"
    tag = head.get("type") if isinstance(head, dict) else None
    return tag if isinstance(tag, str) else "unknown"


class Recorder:
    """Taps ``scout/<robot>/**`` and appends every sample to an MCAP file. Use as a context manager."""

    def __init__(self, node: Node, path: Path, *, keys: Iterable[str] | None = None) -> None:
        self.node, self.path = node, path
        self.keys = set(keys) if keys is not None else None
        self._lock = threading.Lock()
        self._file: BinaryIO | None = None
        self._writer: Writer | None = None
        self._channels: dict[tuple[str, str], int] = {}
        self._schemas: dict[str, int] = {}
        self.count = 0

    def __enter__(self) -> Recorder:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file)
        self._writer.start(profile="scout", library="scout-recorder")
        self.node.subscribe_raw("**", self._on_sample)
        return self

    def _on_sample(self, key: str, payload: bytes) -> None:
        if self.keys is not None and key not in self.keys:
            return
        if key.startswith((K.ALIVE + "/", K.DIAG + "/")):
            return
        now_ns = time.time_ns()
        with self._lock:
            if self._writer is None:
                return
            tag = _type_tag(payload)
            channel = self._channels.get((key, tag))  # one channel per key and type: its messages fit its schema
            if channel is None:
                schema = self._schemas.get(tag)
                if schema is None:
                    schema = self._register_schema(tag)
                    self._schemas[tag] = schema
                channel = self._writer.register_channel(key, ENCODING, schema, {
                    "robot": self.node.bus.robot, "scout_schema_version": str(SCHEMA_VERSION)})
                self._channels[key, tag] = channel
            self._writer.add_message(channel, log_time=now_ns, data=payload, publish_time=now_ns,
                                     sequence=self.count)
            self.count += 1

    def _register_schema(self, tag: str) -> int:
        """The MCAP schema id of a SCOUT type tag: its JSON Schema; 0 (no schema) for a payload of no known type."""
        assert self._writer is not None
        cls = next((c for c in ALL_MESSAGES if tag == c.TYPE), None)
        if cls is None:
            return 0
        return self._writer.register_schema(tag, SCHEMA_ENCODING, schema_text(json_schema(cls)).encode())

    def __exit__(self, *exc: object) -> None:
        with self._lock:
            if self._writer is not None:
                self._writer.finish()
                self._writer = None
            if self._file is not None:
                self._file.close()
                self._file = None
        log.info("recording closed", extra=kv(path=str(self.path), messages=self.count))


@dataclass(frozen=True)
class Recorded:
    key: str
    log_time_ns: int
    payload: bytes


def read_recording(path: Path, *, keys: Iterable[str] | None = None) -> Iterator[Recorded]:
    """Messages of a recording in log-time order, optionally only on ``keys``."""
    wanted = set(keys) if keys is not None else None
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            if wanted is None or channel.topic in wanted:
                yield Recorded(channel.topic, message.log_time, bytes(message.data))


def wait_for_subscribers(node: Node, keys: Iterable[str], *, timeout_s: float) -> bool:
    """Wait until some subscriber is routed to one of ``keys`` (a new session learns routes after it opens)."""
    pubs = [node.session.declare_publisher(node.key(k)) for k in keys]
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not node.stopping.is_set():
            # matching_status is typed bool in the stub but is a MatchingStatus at run time (see TypedPublisher).
            if any(p.matching_status.matching for p in pubs):  # type: ignore[attr-defined]
                return True
            time.sleep(0.05)
        return False
    finally:
        for p in pubs:
            p.undeclare()


def replay(
    node: Node, path: Path, *, keys: Iterable[str] | None = None, rate: float = 1.0, settle_s: float = 0.0
) -> int:
    """Publish a recording's payloads onto the bus with their original spacing divided by ``rate`` (0 = as fast
    as possible), after waiting up to ``settle_s`` for a subscriber; returns how many were sent."""
    if settle_s > 0:
        present = sorted({r.key for r in read_recording(path, keys=keys) if r.key in K.KEYS})
        if not wait_for_subscribers(node, present, timeout_s=settle_s):
            log.warning("no subscriber for the replayed keys yet; replaying anyway", extra=kv(keys=present))
    sent = 0
    t0_log: int | None = None
    t0_wall = time.monotonic()
    for rec in read_recording(path, keys=keys):
        if node.stopping.is_set():
            break
        if rec.key not in K.KEYS:
            log.warning("skipping unknown key in recording", extra=kv(key=rec.key))
            continue
        if t0_log is None:
            t0_log = rec.log_time_ns
        if rate > 0:
            due = t0_wall + (rec.log_time_ns - t0_log) / 1e9 / rate
            node.stopping.wait(max(0.0, due - time.monotonic()))
        node.put_raw(rec.key, rec.payload)
        sent += 1
    return sent
