"""Two processes exchange every message type over Zenoh; malformed payloads are rejected, counted, survived."""

from __future__ import annotations

import json
import signal
import time

from common import keys as K
from common.bus import Node
from common.samples import sample_messages, sample_requests
from common.testing import LoopbackBus, ServiceProcess, start_service, wait_until
from scout.bustools import digest, pubsub_keys

SAMPLES = sample_messages()


def _json_lines(proc: ServiceProcess) -> list[dict]:
    out = []
    for line in proc.log_text().splitlines():
        if line.startswith("{"):
            out.append(json.loads(line))
    return out


def _tool_args(bus: LoopbackBus, *args: str) -> list[str]:
    return ["bus", "--connect", bus.endpoint, "--namespace", bus.namespace, *args]


def test_every_published_type_crosses_processes_and_garbage_is_rejected(bus: LoopbackBus, client: Node) -> None:
    keys = pubsub_keys()
    echo = start_service("scout", env={}, args=_tool_args(bus, "echo"), name="echo")
    try:
        assert echo.wait_for_log('"ready"', timeout_s=20.0), echo.log_text()
        pubs = {key: client.publisher(key, block=True) for key in keys}
        assert wait_until(lambda: all(p.has_subscribers for p in pubs.values()), timeout_s=10.0)
        for key in keys:  # garbage first: the subscriber must survive it and still serve what follows
            client.session.put(client.key(key), b"\xc1 not msgpack")
        for key in keys:
            pubs[key].put(SAMPLES[key])
        assert wait_until(lambda: len(_json_lines(echo)) >= len(keys) + 1, timeout_s=15.0), echo.log_text()
        received = {d["key"]: d for d in _json_lines(echo) if "key" in d}
        assert set(received) == set(keys)
        for key in keys:
            assert received[key]["type"] == SAMPLES[key].TYPE
            assert received[key]["digest"] == digest(SAMPLES[key]), key  # decoded then re-encoded: same bytes
        stats = client.get_stats("bus-tool", timeout_s=5.0)
        assert stats is not None
        for key in keys:
            assert stats.counters.get(f"rejected.{key}") == 1, (key, stats.counters)
        log = echo.log_text()
        assert all(f"key={key} reason=not valid msgpack" in log for key in keys), log
        t0 = time.monotonic()
        echo.signal(signal.SIGTERM)
        assert wait_until(lambda: not echo.alive(), timeout_s=5.0)
        assert echo.popen.returncode == 0
        assert time.monotonic() - t0 < 5.0
    finally:
        echo.stop()


def test_every_queryable_type_crosses_processes(bus: LoopbackBus, client: Node) -> None:
    queryables = [k for k, spec in K.KEYS.items() if spec.queryable]
    for key in queryables:
        client.queryable(key, lambda _req, key=key: SAMPLES[key])
    procs = {}
    try:
        for key in queryables:
            extra = ["--text", sample_requests()[key].text] if key in sample_requests() else []
            procs[key] = start_service("scout", env={}, args=_tool_args(bus, "get", key, "--timeout", "10", *extra),
                                       name=key.replace("/", "_"))
        assert wait_until(lambda: not any(p.alive() for p in procs.values()), timeout_s=40.0)
        for key, proc in procs.items():
            assert proc.popen.returncode == 0, proc.log_text()
            (reply,) = [d for d in _json_lines(proc) if "digest" in d]
            assert reply["digest"] == digest(SAMPLES[key]), key
        assert client.counters[f"query.{K.GRAPH_QUERY}"] == 1  # the request decoded on our side
    finally:
        for proc in procs.values():
            proc.stop()
