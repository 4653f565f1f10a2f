"""Structured errors: every queryable error and every command gets a typed reply (code, field, reason)."""

from __future__ import annotations

import queue

import msgpack
import pytest
import zenoh

from common import keys as K
from common import messages as m
from common.bus import Node, RequestError
from common.samples import sample_messages, sample_requests
from common.testing import LoopbackBus, wait_until

SAMPLES = sample_messages()


def _wire(msg: m.Message) -> dict:
    return msgpack.unpackb(m.encode(msg))


def _pack(wire: object) -> bytes:
    return msgpack.packb(wire, use_bin_type=True)


@pytest.mark.parametrize(("payload", "code", "field"), [
    (b"\xc1junk", "malformed", ""),
    (_pack([1, 2]), "malformed", ""),
    (_pack({**_wire(SAMPLES[K.GOAL]), "schema": 1}), "unsupported_schema", "schema"),
    (_pack({**_wire(SAMPLES[K.GOAL]), "schema": 2.0}), "unsupported_schema", "schema"),
    (_pack(_wire(SAMPLES[K.MISSION_COMMAND])), "wrong_type", "type"),
    (_pack({**_wire(SAMPLES[K.GOAL]), "goal_id": -1}), "invalid_field", "goal_id"),
    (_pack({**_wire(SAMPLES[K.GOAL]), "x_m": "far"}), "invalid_field", "x_m"),
    (_pack({k: v for k, v in _wire(SAMPLES[K.GOAL]).items() if k != "yaw_rad"}), "invalid_field", "yaw_rad"),
])
def test_decode_errors_carry_a_code_and_the_field(payload: bytes, code: str, field: str) -> None:
    with pytest.raises(m.DecodeError) as info:
        m.decode(m.Goal, payload)
    assert (info.value.code, info.value.field) == (code, field), info.value.reason
    assert code in m.ERROR_CODES


def test_field_paths_of_nested_and_unknown_fields() -> None:
    assert m.field_of_reason("observations[0].mask: expected 2 dimensions") == "observations[0].mask"
    assert m.field_of_reason("'junk': unknown field in a start command") == "junk"
    assert m.field_of_reason("not valid msgpack: ExtraData: x") == ""


def test_error_messages_refuse_unknown_codes() -> None:
    with pytest.raises(m.DecodeError, match="code"):
        m.encode(m.ErrorReply(key=K.GRAPH_QUERY, code="oops", reason="x"))
    with pytest.raises(m.DecodeError, match="code"):
        m.encode(m.CommandReply(mission_id="a", command="start", accepted=True, code="rejected"))
    with pytest.raises(m.DecodeError, match="code"):
        m.encode(m.CommandReply(mission_id="a", command="start", accepted=False))


def _errors(client: Node, rel: str, payload: bytes | None) -> list[m.ErrorReply]:
    replies: list[zenoh.Reply] = []

    def ask() -> bool:
        # A queryable declared a moment ago may not be routed yet (no reply, or Zenoh's own "Timeout"): ask again.
        got = list(client.session.get(client.key(rel), payload=payload, timeout=3.0))
        replies[:] = [r for r in got if r.err is None or r.err.payload.to_bytes() != b"Timeout"]
        return bool(replies)

    assert wait_until(ask, timeout_s=10.0)
    assert all(r.err is not None for r in replies)
    return [m.decode(m.ErrorReply, r.err.payload.to_bytes()) for r in replies if r.err is not None]


def test_every_queryable_error_is_an_error_reply(bus: LoopbackBus, client: Node) -> None:
    def handler(req: m.GraphQuery) -> m.Message | None:
        if req.text == "none":
            return None
        if req.text == "boom":
            raise RuntimeError("bug")
        raise RequestError("rejected", "query embedding has 3 values, the vocabulary 8", field="embedding")

    query = sample_requests()[K.GRAPH_QUERY]
    with Node("svc", bus.peer_config(), handle_signals=False) as svc:
        svc.queryable(K.GRAPH_QUERY, handler)
        cases = {
            "malformed": (b"junk", ""),
            "invalid_field": (_pack({**_wire(query), "top_k": 0}), "top_k"),
            "too_large": (b"\x00" * (K.KEYS[K.GRAPH_QUERY].max_bytes + 1), ""),
            "unavailable": (m.encode(m.GraphQuery(text="none")), ""),
            "internal": (m.encode(m.GraphQuery(text="boom")), ""),
            "rejected": (m.encode(m.GraphQuery(text="mug")), "embedding"),
        }
        for code, (payload, field) in cases.items():
            (err,) = _errors(client, K.GRAPH_QUERY, payload)
            assert (err.key, err.code, err.field, err.service) == (K.GRAPH_QUERY, code, field, "svc"), err
            assert err.reason
        assert svc.counters[f"errors.query.{K.GRAPH_QUERY}"] == 1
        missing = _errors(client, K.GRAPH_QUERY, None)  # no request at all
        assert missing[0].code == "malformed"


def test_commands_are_answered_on_query_and_on_the_reply_key(bus: LoopbackBus, client: Node) -> None:
    taken: list[m.MissionCommand] = []

    def handler(cmd: m.MissionCommand) -> m.CommandReply:
        if cmd.mission_id == "busy":
            raise RequestError("rejected", "a mission is already starting")
        taken.append(cmd)
        return m.CommandReply(mission_id=cmd.mission_id, command=cmd.command, accepted=True)

    replies: queue.Queue[m.CommandReply] = queue.Queue()
    start = SAMPLES[K.MISSION_COMMAND]
    with Node("planner", bus.peer_config(), handle_signals=False) as svc:
        svc.command(K.MISSION_COMMAND, handler)
        client.subscribe(K.reply_key(K.MISSION_COMMAND), replies.put)

        def ask(payload: bytes) -> m.CommandReply:
            got = list(client.session.get(client.key(K.MISSION_COMMAND), payload=payload, timeout=3.0))
            assert len(got) == 1 and got[0].ok is not None
            return m.decode(m.CommandReply, got[0].ok.payload.to_bytes())

        assert wait_until(lambda: list(client.session.get(client.key(K.MISSION_COMMAND), payload=m.encode(start),
                                                          timeout=1.0)), timeout_s=10.0)
        ok = ask(m.encode(start))
        assert (ok.mission_id, ok.command, ok.accepted, ok.code) == ("m1", "start", True, "")
        no_seed = _pack({k: v for k, v in _wire(start).items() if k != "seed"})
        bad = ask(no_seed)
        assert (bad.accepted, bad.code, bad.field) == (False, "invalid_field", "seed"), bad
        busy = ask(m.encode(m.MissionCommand(command="stop", mission_id="busy")))
        assert (busy.mission_id, busy.command, busy.accepted, busy.code) == ("busy", "stop", False, "rejected")
        # A put gets its reply published on mission/command_reply (the rejected one with what was wrong).
        pub = client.publisher(K.MISSION_COMMAND)
        assert wait_until(lambda: pub.has_subscribers, timeout_s=5.0)
        client.session.put(client.key(K.MISSION_COMMAND), b"\x00not msgpack",
                           congestion_control=zenoh.CongestionControl.BLOCK)
        first = replies.get(timeout=5.0)
        assert (first.accepted, first.code, first.mission_id) == (False, "malformed", "")
        client.session.put(client.key(K.MISSION_COMMAND), m.encode(start),
                           congestion_control=zenoh.CongestionControl.BLOCK)
        second = replies.get(timeout=5.0)
        assert (second.accepted, second.mission_id) == (True, "m1")
        assert {c.mission_id for c in taken} == {"m1"} and len(taken) >= 3  # readiness probe, query, put
        assert svc.counters[f"rejected.{K.MISSION_COMMAND}"] >= 3


def test_node_query_returns_the_error_reply_and_get_returns_none(bus: LoopbackBus, client: Node) -> None:
    with Node("svc", bus.peer_config(), handle_signals=False) as svc:
        svc.queryable(K.GRAPH_STATE, lambda _req: None)
        assert wait_until(lambda: isinstance(client.query(K.GRAPH_STATE, timeout_s=2.0), m.ErrorReply),
                          timeout_s=10.0)
        err = client.query(K.GRAPH_STATE, timeout_s=2.0)
        assert (err.code, err.service) == ("unavailable", "svc")
        assert client.get(K.GRAPH_STATE, timeout_s=2.0) is None
