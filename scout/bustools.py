"""Bus inspection tools (``scout bus echo|get|status``), the SCOUT counterpart of ``ros2 topic echo``."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
import threading
from collections.abc import Iterable
from typing import Any, TextIO

import numpy as np

from common import keys as K
from common.bus import Node
from common.messages import Message, encode


def summarize(msg: Any, *, depth: int = 0) -> Any:
    """A small JSON-able view of a message: arrays become ``"<dtype[shape]>"``, long lists are counted."""
    if isinstance(msg, np.ndarray):
        return f"<{msg.dtype.name}{list(msg.shape)}>"
    if dataclasses.is_dataclass(msg):
        return {f.name: summarize(getattr(msg, f.name), depth=depth + 1) for f in dataclasses.fields(msg)}
    if isinstance(msg, list):
        if depth > 1 or len(msg) > 8:
            return f"<{len(msg)} items>"
        return [summarize(v, depth=depth + 1) for v in msg]
    if isinstance(msg, dict):
        return {k: summarize(v, depth=depth + 1) for k, v in msg.items()}
    return msg


def digest(msg: Message) -> str:
    """SHA-256 of the message's canonical encoding (equal digests = equal content)."""
    return hashlib.sha256(encode(msg)).hexdigest()


def echo(node: Node, keys: Iterable[str], *, out: TextIO = sys.stdout, count: int = 0, timeout_s: float = 0) -> int:
    """Print one JSON line per message received on ``keys`` until ``count`` messages, timeout or stop."""
    lock = threading.Lock()
    seen = 0
    done = threading.Event()

    def make_printer(key: str) -> Any:
        def on_msg(msg: Message) -> None:
            nonlocal seen
            line = json.dumps({"key": key, "type": msg.TYPE, "digest": digest(msg), "msg": summarize(msg)},
                              default=str)
            with lock:
                out.write(line + "\n")
                out.flush()
                seen += 1
                if count and seen >= count:
                    done.set()

        return on_msg

    for key in keys:
        node.subscribe(key, make_printer(key))
    print(json.dumps({"ready": sorted(keys)}), file=out, flush=True)
    deadline_s = timeout_s or None
    waited = 0.0
    while not done.is_set() and not node.stopping.is_set():
        done.wait(0.1)
        waited += 0.1
        if deadline_s is not None and waited >= deadline_s:
            break
    return seen


def pubsub_keys() -> list[str]:
    """Every published (non-queryable) key."""
    return [k for k, spec in K.KEYS.items() if not spec.queryable]


def status(node: Node, *, timeout_s: float = 2.0) -> dict[str, Any]:
    """Alive services (not counting ``node`` itself), the SCOUT services among them that are missing, and every
    alive service's counters (``None`` for one that did not answer within ``timeout_s``)."""
    alive = sorted(node.alive_services(timeout_s=timeout_s) - {node.service})
    out: dict[str, Any] = {"robot": node.bus.robot, "alive": alive,
                           "missing": [s for s in K.SERVICES if s not in alive], "stats": {}}
    for name in alive:
        stats = node.get_stats(name, timeout_s=timeout_s)
        out["stats"][name] = None if stats is None else {"uptime_s": round(stats.uptime_s, 1), **stats.counters}
    return out
