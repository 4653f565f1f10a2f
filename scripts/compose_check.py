"""Checks for `make compose-test` (scripts/compose_test.sh), run inside the images it just built.

    python compose_check.py outputs DIR --cap N        # a mission folder: summary, metrics in range, graph loadable
    python compose_check.py acl                        # secured profile: out-of-scope put refused, own key delivered

``outputs`` needs networkx (the mission image); ``acl`` runs in a service image with that service's credentials
(``SCOUT_BUS__*`` from its compose environment): one session puts a marked payload on a key of another role and on
one of its own, a second session subscribed to ``scout/<robot>/**`` must see the second and never the first; then a
session with a wrong password must be refused at open. Exit 0 and one ``compose-check: ok ...`` line, else exit 1
and the reason.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from common import keys as K
from common.bus import BusConfig, open_session
from common.config import load_config


@dataclass(kw_only=True)
class ProbeConfig:
    """The probe's bus settings, from the service's SCOUT_BUS__* environment (its certificate and password)."""

    bus: BusConfig = field(default_factory=BusConfig)


def fail(msg: str) -> int:
    print(f"compose-check: FAIL: {msg}", flush=True)
    return 1


def _rates(obj: Any, path: str = "") -> list[tuple[str, float]]:
    """Every precision/recall/f1/coverage number in a metrics document, with where it is."""
    out: list[tuple[str, float]] = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            where = f"{path}.{k}" if path else str(k)
            if isinstance(v, int | float) and not isinstance(v, bool) and any(
                    t in str(k) for t in ("precision", "recall", "f1", "coverage")):
                out.append((where, float(v)))
            else:
                out.extend(_rates(v, where))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out.extend(_rates(v, f"{path}[{i}]"))
    return out


def check_outputs(folder: Path, cap: int) -> int:
    import networkx as nx

    need = ("summary.json", "metrics.json", "graph.json", "mission.jsonl")
    missing = [n for n in need if not (folder / n).is_file()]
    if missing:
        return fail(f"{folder}: missing {missing} (have {sorted(p.name for p in folder.iterdir())})")
    summary = json.loads((folder / "summary.json").read_text())
    if summary.get("interrupted"):
        return fail(f"{folder}: mission interrupted: {summary.get('reason')}")
    obs = int(summary.get("observations", -1))
    if not 1 <= obs <= cap:
        return fail(f"{folder}: {obs} observations, expected 1..{cap}")
    if not (summary.get("converged") or obs == cap):
        return fail(f"{folder}: stopped after {obs} of {cap} observations without converging: {summary.get('reason')}")
    metrics = json.loads((folder / "metrics.json").read_text())
    rates = _rates(metrics)
    if not rates:
        return fail(f"{folder}/metrics.json: no precision/recall values")
    bad = [(k, v) for k, v in rates if not (math.isfinite(v) and 0.0 <= v <= 1.0)]
    if bad:
        return fail(f"{folder}/metrics.json: values outside [0, 1]: {bad[:5]}")
    graph = nx.node_link_graph(json.loads((folder / "graph.json").read_text()), edges="edges")
    if graph.number_of_nodes() != int(summary.get("nodes", -1)):
        return fail(f"{folder}/graph.json: {graph.number_of_nodes()} nodes, summary says {summary.get('nodes')}")
    statuses = [json.loads(ln) for ln in (folder / "mission.jsonl").read_text().splitlines() if ln.strip()]
    print(f"compose-check: ok {folder.name}: {obs}/{cap} observations ({summary.get('reason')}), "
          f"{graph.number_of_nodes()} nodes, {graph.number_of_edges()} edges, "
          f"node P/R {summary.get('node_precision')}/{summary.get('node_recall')}, "
          f"edge P/R {summary.get('edge_precision')}/{summary.get('edge_recall')}, "
          f"{len(statuses)} status messages, {len(rates)} metric values in [0, 1]", flush=True)
    return 0


def check_acl(own_key: str, foreign_key: str, timeout_s: float) -> int:
    bus = load_config(ProbeConfig, overrides={"bus": {"mode": "client", "listen": [], "open_timeout_s": 10.0}}).bus
    marker = f"compose-test-probe-{uuid.uuid4().hex}".encode()
    seen: dict[str, int] = {}
    lock = threading.Lock()
    got_own = threading.Event()
    own_full, foreign_full = K.full_key(bus.robot, own_key), K.full_key(bus.robot, foreign_key)

    def on_sample(sample: Any) -> None:
        if bytes(sample.payload.to_bytes()) == marker:
            with lock:
                seen[str(sample.key_expr)] = seen.get(str(sample.key_expr), 0) + 1
            if str(sample.key_expr) == own_full:
                got_own.set()

    listener = open_session(bus)
    try:
        writer = open_session(bus)
    except BaseException:
        listener.close()
        raise
    try:
        sub = listener.declare_subscriber(K.full_key(bus.robot, "**"), on_sample)
        # The foreign key first, then the own key on the same session: the router keeps a session's order, so once
        # the own key's sample is in, the foreign one would have been too had the router let it through.
        deadline = time.monotonic() + timeout_s
        while not got_own.is_set() and time.monotonic() < deadline:
            writer.put(foreign_full, marker)
            writer.put(own_full, marker)
            got_own.wait(0.5)
        # One more round after the first delivery, so that a foreign put is certainly behind a delivered own one.
        writer.put(foreign_full, marker)
        writer.put(own_full, marker)
        target = seen.get(own_full, 0) + 1
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with lock:
                if seen.get(own_full, 0) >= target:
                    break
            got_own.clear()
            got_own.wait(0.2)
        sub.undeclare()
    finally:
        writer.close()
        listener.close()
    with lock:
        own_n, foreign_n = seen.get(own_full, 0), seen.get(foreign_full, 0)
    if own_n == 0:
        return fail(f"as {bus.user!r}: its own key {own_full} never delivered within {timeout_s} s (no baseline)")
    if foreign_n:
        return fail(f"as {bus.user!r}: {foreign_n} puts on {foreign_full} (another role's key) got through the ACL")
    try:
        wrong = open_session(replace(bus, password=(bus.password or "x") + "-wrong", open_timeout_s=0.0))
    except Exception as exc:  # zenoh refuses the session at open: any error type is a refusal
        refused = f"{type(exc).__name__}: {str(exc)[:80]}"
    else:
        wrong.close()
        return fail(f"as {bus.user!r} with a wrong password: the session opened")
    print(f"compose-check: ok acl as {bus.user!r}: {own_n} puts on its own {own_key} delivered, every put on "
          f"{foreign_key} refused by the router, a wrong password refused at open ({refused})", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="compose_check", description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    o = sub.add_parser("outputs")
    o.add_argument("folder", type=Path)
    o.add_argument("--cap", type=int, required=True)
    a = sub.add_parser("acl")
    a.add_argument("--own", default="perception/observations")
    a.add_argument("--foreign", default="planner/goal")
    a.add_argument("--timeout", type=float, default=20.0)
    args = p.parse_args(argv)
    if args.what == "outputs":
        return check_outputs(args.folder, args.cap)
    return check_acl(args.own, args.foreign, args.timeout)


if __name__ == "__main__":
    sys.exit(main())
