"""The Node runtime in one process: typed pub/sub, guards, queryables, liveliness, newest-wins mailboxes."""

from __future__ import annotations

import dataclasses
import logging
import threading

import pytest

from common import keys as K
from common import messages as m
from common.bus import Mailbox, Node
from common.samples import sample_messages, sample_requests
from common.testing import LoopbackBus, wait_until

SAMPLES = sample_messages()


def _matched(pub: object) -> bool:
    return wait_until(lambda: pub.has_subscribers, timeout_s=5.0)  # type: ignore[attr-defined]


def test_bad_payload_is_logged_counted_and_the_next_valid_one_still_arrives(
    bus: LoopbackBus, client: Node, caplog: pytest.LogCaptureFixture
) -> None:
    got: list[m.Goal] = []
    with Node("svc", bus.peer_config(), handle_signals=False) as svc:
        svc.subscribe(K.GOAL, got.append)
        pub = client.publisher(K.GOAL)
        assert _matched(pub)
        with caplog.at_level(logging.WARNING, logger="scout.svc"):
            client.session.put(client.key(K.GOAL), b"\x93\x01\x02")  # a msgpack array, not a message
            client.session.put(client.key(K.GOAL), m.encode(SAMPLES[K.MISSION_COMMAND]))  # wrong type
            pub.put(SAMPLES[K.GOAL])
            assert wait_until(lambda: got, timeout_s=5.0)
        assert got == [SAMPLES[K.GOAL]]
        assert svc.counters[f"rejected.{K.GOAL}"] == 2
        reasons = [r for r in caplog.records if r.getMessage() == "message rejected"]
        assert len(reasons) == 2
        assert all(r.fields["key"] == K.GOAL for r in reasons)  # type: ignore[attr-defined]
        assert "expected message type" in reasons[1].fields["reason"]  # type: ignore[attr-defined]


def test_size_limit_is_enforced_before_decoding(bus: LoopbackBus, client: Node) -> None:
    got: list[m.Goal] = []
    with Node("svc", bus.peer_config(), handle_signals=False) as svc:
        svc.subscribe(K.GOAL, got.append)
        pub = client.publisher(K.GOAL)
        assert _matched(pub)
        client.session.put(client.key(K.GOAL), b"\x00" * (K.KEYS[K.GOAL].max_bytes + 1))
        assert wait_until(lambda: svc.counters[f"rejected.{K.GOAL}"] == 1, timeout_s=10.0)
        # Goals use DROP congestion control: keep offering the valid one until the subscriber has it.
        assert wait_until(lambda: pub.put(SAMPLES[K.GOAL]) or got, timeout_s=10.0, period_s=0.2)
        assert svc.counters[f"rejected.{K.GOAL}"] == 1


def test_a_failing_handler_is_counted_and_does_not_stop_the_subscriber(bus: LoopbackBus, client: Node) -> None:
    seen: list[int] = []

    def handler(msg: m.Goal) -> None:
        seen.append(msg.goal_id)
        if msg.goal_id == 1:
            raise RuntimeError("boom")

    with Node("svc", bus.peer_config(), handle_signals=False) as svc:
        svc.subscribe(K.GOAL, handler)
        pub = client.publisher(K.GOAL)
        assert _matched(pub)
        for goal_id in (1, 2):
            pub.put(m.Goal(goal_id=goal_id, x_m=0.0, y_m=0.0, yaw_rad=0.0))
        assert wait_until(lambda: len(seen) == 2, timeout_s=5.0)
        assert svc.counters[f"errors.sub.{K.GOAL}"] == 1


def test_queryable_answers_rejects_bad_requests_and_reports_unavailable(bus: LoopbackBus, client: Node) -> None:
    answer = SAMPLES[K.GRAPH_QUERY]
    ready = threading.Event()
    with Node("svc", bus.peer_config(), handle_signals=False) as svc:
        svc.queryable(K.GRAPH_QUERY, lambda req: answer if req.text.startswith("where") else None)
        svc.queryable(K.OCCUPANCY, lambda _req: SAMPLES[K.OCCUPANCY] if ready.is_set() else None)
        reply = client.get(K.GRAPH_QUERY, timeout_s=3.0, request=sample_requests()[K.GRAPH_QUERY])
        assert reply is not None and m.encode(reply) == m.encode(answer)
        assert client.get(K.GRAPH_QUERY, timeout_s=3.0, request=m.GraphQuery(text="mug?")) is None
        replies = list(client.session.get(client.key(K.GRAPH_QUERY), payload=b"junk", timeout=3.0))
        errors = [m.decode(m.ErrorReply, r.err.payload.to_bytes()) for r in replies if r.err is not None]
        assert [(e.key, e.code, e.service) for e in errors] == [(K.GRAPH_QUERY, "malformed", "svc")]
        assert svc.counters[f"rejected.{K.GRAPH_QUERY}"] == 1
        assert client.get(K.OCCUPANCY, timeout_s=3.0) is None
        ready.set()
        grid = client.get(K.OCCUPANCY, timeout_s=3.0)
        assert grid is not None and (grid.grid == SAMPLES[K.OCCUPANCY].grid).all()


def test_get_without_queryable_returns_none_quickly(client: Node) -> None:
    assert client.get(K.GROUND_TRUTH, timeout_s=1.0) is None


def test_liveliness_and_stats(bus: LoopbackBus, client: Node) -> None:
    events: list[tuple[str, bool]] = []
    client.watch_alive(lambda name, alive: events.append((name, alive)))
    svc = Node("graph", bus.peer_config(), handle_signals=False)
    svc.open()
    try:
        assert client.wait_for_services(["graph"], timeout_s=5.0) == set()
        svc.count("rx.sim/frame", 3)
        stats = client.get_stats("graph", timeout_s=3.0)
        assert stats is not None and stats.counters["rx.sim/frame"] == 3
    finally:
        svc.close()
    assert wait_until(lambda: ("graph", False) in events, timeout_s=5.0)
    assert ("graph", True) in events
    assert "graph" not in client.alive_services(timeout_s=1.0)


def test_namespaces_isolate_buses(bus: LoopbackBus, client: Node) -> None:
    other = LoopbackBus(port=bus.port)  # same hub, another namespace
    got: list[m.Goal] = []
    with Node("svc", other.peer_config(), handle_signals=False) as svc:
        svc.subscribe(K.GOAL, got.append)
        pub = client.publisher(K.GOAL)
        pub.put(SAMPLES[K.GOAL])
        assert not wait_until(lambda: got, timeout_s=1.0)
        assert not pub.has_subscribers


def test_mailbox_keeps_the_newest_and_counts_the_rest() -> None:
    box: Mailbox[int] = Mailbox()
    assert box.get(0.01) is None
    for i in range(5):
        box.put(i)
    assert box.get(0.01) == 4
    assert (box.received, box.dropped) == (5, 4)
    threading.Timer(0.05, box.put, args=(9,)).start()
    assert box.get(2.0) == 9


def test_publisher_refuses_the_wrong_type(client: Node) -> None:
    with pytest.raises(TypeError, match="carries Goal"):
        client.publisher(K.GOAL).put(SAMPLES[K.MISSION_COMMAND])  # type: ignore[arg-type]


def test_fault_injection_drops_the_configured_share(bus: LoopbackBus, client: Node) -> None:
    lossy = dataclasses.replace(bus.peer_config(), drop_rate=0.5, drop_keys=[K.GOAL], drop_seed=1)
    got: list[int] = []
    with Node("svc", lossy, handle_signals=False) as svc:
        svc.subscribe(K.GOAL, lambda msg: got.append(msg.goal_id))
        pub = client.publisher(K.GOAL)
        assert _matched(pub)
        for i in range(200):
            pub.put(m.Goal(goal_id=i, x_m=0.0, y_m=0.0, yaw_rad=0.0))
        assert wait_until(lambda: svc.counters[f"rx.{K.GOAL}"] == 200, timeout_s=10.0)
        assert len(got) + svc.counters[f"fault_dropped.{K.GOAL}"] == 200
        assert 70 < len(got) < 130  # binomial(200, 0.5): far outside this is a broken knob
