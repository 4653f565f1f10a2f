"""Record a mission's bus traffic to MCAP and replay it byte for byte."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import msgpack
from mcap.reader import make_reader

from common import keys as K
from common.bus import Node
from common.messages import encode
from common.samples import sample_messages
from common.testing import LoopbackBus, RouterSession, jsonable, wait_until
from scout.bustools import pubsub_keys
from scout.recorder import Recorder, read_recording, replay

SAMPLES = sample_messages()


def record_every_sample(bus: LoopbackBus, client: Node, path: Path) -> list[str]:
    """Record one sample of every pub/sub key plus a garbage frame (recorded as it travelled, type 'unknown');
    the keys, in the order sent."""
    keys = pubsub_keys()
    with Node("recorder", bus.peer_config(), handle_signals=False) as rec_node, Recorder(rec_node, path) as rec:
        pubs = {k: client.publisher(k, block=True) for k in keys}
        assert wait_until(lambda: all(p.has_subscribers for p in pubs.values()), timeout_s=10.0)
        for k in keys:
            pubs[k].put(SAMPLES[k])
        client.session.put(client.key("sim/frame"), b"\xc1 garbage")
        assert wait_until(lambda: rec.count == len(keys) + 1, timeout_s=10.0)
    return keys


def test_record_then_replay_onto_another_bus(bus: LoopbackBus, client: Node, tmp_path: Path) -> None:
    path = tmp_path / "mission.mcap"
    keys = record_every_sample(bus, client, path)
    recorded = list(read_recording(path))
    got_keys = [r.key for r in recorded if r.payload != b"\xc1 garbage"]
    assert sorted(got_keys) == sorted(keys)  # every key once
    for priority in K.PRIORITIES:  # in the order sent within a priority; none across priorities (common.keys)
        sent_at = [k for k in keys if K.KEYS[k].priority == priority]
        assert [k for k in got_keys if k in sent_at] == sent_at, priority
    assert all(r.payload == encode(SAMPLES[r.key]) for r in recorded if r.payload != b"\xc1 garbage")

    other = LoopbackBus()
    got: dict[str, bytes] = {}
    with RouterSession(other), Node("player", other.peer_config(), handle_signals=False) as player, \
            Node("listener", other.peer_config(), handle_signals=False) as listener:
        listener.subscribe_raw("**", lambda key, payload: got.__setitem__(key, payload))
        assert wait_until(lambda: "listener" in player.alive_services(timeout_s=0.5), timeout_s=10.0)
        sent = replay(player, path, keys=["planner/goal", "mission/status", "sim/frame"], rate=0)
        assert sent == 4  # goal, status, frame and the garbage frame, in recorded order
        assert wait_until(lambda: len(got) == 3, timeout_s=10.0)
    assert got["planner/goal"] == encode(SAMPLES["planner/goal"])
    assert got["mission/status"] == encode(SAMPLES["mission/status"])




def test_a_recording_decodes_with_mcap_and_its_own_json_schemas(bus: LoopbackBus, client: Node,
                                                                  tmp_path: Path) -> None:
    path = tmp_path / "mission.mcap"
    keys = record_every_sample(bus, client, path)
    # Only mcap, msgpack, jsonschema and what the file carries from here on.
    decoded: dict[str, dict] = {}
    schemaless = 0
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            assert channel.message_encoding == "msgpack"
            if schema is None:
                schemaless += 1
                continue
            assert schema.encoding == "jsonschema"
            doc = json.loads(schema.data)
            msg = msgpack.unpackb(message.data)
            jsonschema.Draft202012Validator(doc).validate(jsonable(msg))
            assert msg["type"] == schema.name == doc["properties"]["type"]["const"]
            decoded[channel.topic] = msg
    assert schemaless == 1  # the garbage payload, kept as it travelled
    assert sorted(decoded) == sorted(keys)
    assert decoded["planner/goal"]["x_m"] == SAMPLES["planner/goal"].x_m
