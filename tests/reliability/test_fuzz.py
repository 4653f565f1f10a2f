"""Bad input to every subscriber and queryable of every running service (hypothesis): no crash, bounded memory,
every rejection counted, and a valid message right after is still served."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reliability_harness import rss_kib, stack_options, tapped_stack

from common import keys as K
from common.messages import (
    BasePose,
    DecodeError,
    Goal,
    GoalResult,
    GraphQuery,
    GraphQueryResult,
    MissionCommand,
    SceneGraph,
    decode,
    encode,
)
from common.samples import sample_messages
from common.testing import wait_until
from scout.stack import Stack

# Every subscription of every service (from the services' manifests / node.py files).
SUBSCRIBERS: dict[str, list[str]] = {
    "sim": [K.GOAL],
    "perception": [K.FRAME],
    "graph": [K.FRAME, K.OBSERVATIONS],
    "planner": [K.MISSION_COMMAND, K.GOAL_RESULT, K.GRAPH_UPDATE],
}
QUERYABLES: dict[str, str] = {K.OCCUPANCY: "sim", K.GROUND_TRUTH: "sim", K.ROBOT: "sim", K.VOCABULARY: "perception",
                              K.GRAPH_STATE: "graph", K.GRAPH_QUERY: "graph"}
SAMPLES = sample_messages()
# Mutations may decode into a valid message: base the command's on a stop, so that no fuzz case starts a mission.
SAMPLES[K.MISSION_COMMAND] = MissionCommand(command="stop", mission_id="fuzz-base")


def must_reject(key: str, payload: bytes) -> bool:
    """Whether the platform's own rules refuse ``payload`` on ``key`` (the oracle for the services' counters)."""
    spec = K.KEYS[key]
    if len(payload) > spec.max_bytes:
        return True
    try:
        decode(spec.message, payload)
    except DecodeError:
        return True
    return False


def _wire(key: str) -> dict[str, Any]:
    return msgpack.unpackb(encode(SAMPLES[key]), raw=False)


def _pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def crafted(key: str) -> list[tuple[str, bytes]]:
    """Hand-made bad payloads for ``key``: each must be rejected at decode (counted as ``rejected.<key>``)."""
    good = encode(SAMPLES[key])
    out = [("empty", b""), ("truncated", good[: len(good) // 2]), ("not a map", _pack([1, 2, 3])),
           ("unknown schema", _pack({**_wire(key), "schema": 99})),
           ("wrong type tag", _pack({**_wire(key), "type": "NoSuchMessage"})),
           ("huge declared bin", b"\xc6\x7f\xff\xff\xff" + b"\x00" * 16),
           ("huge declared map", b"\xdf\x7f\xff\xff\xff"),
           ("ext type", b"\xd4\x05\x00"),
           ("oversize", b"\x00" * (K.KEYS[key].max_bytes + 1))]
    w = _wire(key)
    first_field = next(k for k in w if k not in ("schema", "type"))
    out.append(("wrong field type", _pack({**w, first_field: {"nested": "nonsense"}})))
    out.append(("missing field", _pack({k: v for k, v in w.items() if k != first_field})))
    if key == K.FRAME:
        for name, mutate in (
            ("nan depth", lambda a: {**a, "data": np.full(a["shape"], np.nan, np.float32).tobytes()}),
            ("wrong dtype", lambda a: {**a, "dtype": "float16"}),
            ("wrong shape", lambda a: {**a, "shape": [a["shape"][0] + 1, a["shape"][1]]}),
            ("huge shape", lambda a: {**a, "shape": [2**31, 2**31]}),
        ):
            out.append((name, _pack({**w, "depth": mutate(w["depth"])})))
        pose = w["T_world_cam"]
        out.append(("inf pose", _pack({**w, "T_world_cam": {**pose, "data": np.full((4, 4), np.inf).tobytes()}})))
    if key == K.GOAL:
        out.append(("nan goal", _pack({**w, "x_m": math.nan})))
    if key == K.GOAL_RESULT:
        out.append(("inf base pose", _pack({**w, "base_pose": {**w["base_pose"], "x_m": math.inf}})))
    return out


@st.composite
def mutated(draw: st.DrawFn, key: str) -> bytes:
    """Random bytes, a random cut of a valid message, or a valid message with one field replaced by junk."""
    good = encode(SAMPLES[key])
    kind = draw(st.sampled_from(["bytes", "cut", "field"]))
    if kind == "bytes":
        return draw(st.binary(max_size=512))
    if kind == "cut":
        return good[: draw(st.integers(0, len(good) - 1))]
    w = _wire(key)
    name = draw(st.sampled_from(sorted(k for k in w if k not in ("schema", "type"))))
    int64 = st.integers(-(2**63), 2**63 - 1)  # msgpack itself cannot carry more
    junk = draw(st.one_of(st.none(), st.text(max_size=8), int64,
                          st.floats(allow_nan=True, allow_infinity=True), st.lists(int64, max_size=4),
                          st.binary(max_size=16), st.just({"dtype": "object", "shape": [3], "data": b"xyz"})))
    if w[name] == junk or (isinstance(junk, float) and isinstance(w[name], float) and math.isfinite(junk)):
        junk = {"junk": True}  # guarantee a change the decoder must refuse
    return _pack({**w, name: junk})


class Taps:
    """What the test side hears of the services' outputs (declared once, so routes exist before any test)."""

    def __init__(self, stack: Stack) -> None:
        node = stack.node
        assert node is not None
        self.results: list[GoalResult] = []
        self.updates: list[SceneGraph] = []
        self.observations: dict[int, float] = {}  # frame id -> arrival time
        node.subscribe(K.GOAL_RESULT, self.results.append)
        node.subscribe(K.GRAPH_UPDATE, self.updates.append)
        node.subscribe(K.OBSERVATIONS, lambda o: self.observations.setdefault(o.frame_id, time.monotonic()))
        self.goal_pub = node.publisher(K.GOAL)
        self.command_pub = node.publisher(K.MISSION_COMMAND)


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    # Under a flood the graph's frame cache evicts frames before their observations arrive; it remembers evicted ids
    # and does not wait for them (issue 16), but a frame that never reached the graph would still be waited for
    # frame_wait_s: a short wait keeps this module's run bounded. The flood test reports how many frames were missed.
    opts = stack_options(tmp_path_factory.mktemp("fuzz"), extra_env={"graph": {"SCOUT_FRAME_WAIT_S": "0.2"}})
    with tapped_stack(opts, Taps) as s:
        yield s


def _counters(stack: Stack) -> dict[str, dict[str, int]]:
    assert stack.node is not None
    out = {}
    for name in SUBSCRIBERS:
        stats = stack.node.get_stats(name, timeout_s=5.0)
        assert stats is not None, f"{name} does not answer diag"
        out[name] = dict(stats.counters)
    return out


def _rejected(counters: dict[str, dict[str, int]], service: str, key: str) -> int:
    return counters[service].get(f"rejected.{key}", 0)


def _rss(stack: Stack) -> dict[str, int]:
    assert stack.supervisor is not None
    return {n: rss_kib(stack.supervisor.pid(n) or -1) or 0 for n in SUBSCRIBERS}


def test_crafted_bad_input_is_rejected_counted_and_survived(stack: Stack) -> None:
    node = stack.node
    assert node is not None
    before = _counters(stack)
    sent: dict[str, int] = {}
    for key in {k for keys in SUBSCRIBERS.values() for k in keys}:
        for _why, payload in crafted(key):
            node.put_raw(key, payload)
            sent[key] = sent.get(key, 0) + 1

    def all_counted() -> bool:
        now = _counters(stack)
        return all(_rejected(now, svc, key) - _rejected(before, svc, key) >= sent[key]
                   for svc, keys in SUBSCRIBERS.items() for key in keys)

    assert wait_until(all_counted, timeout_s=20, period_s=0.3), (sent, _counters(stack))
    # Rejections are logged with their reason.
    log_text = (stack.opts.out_dir / "logs" / "graph.log").read_text(errors="replace")
    assert "message rejected" in log_text and "schema version 99" in log_text
    _assert_served(stack)


def test_random_bad_input_never_kills_a_service(stack: Stack) -> None:
    node = stack.node
    assert node is not None
    rss_before = _rss(stack)
    keys = sorted({k for ks in SUBSCRIBERS.values() for k in ks})
    sent: dict[str, int] = {}
    bad: dict[str, int] = {}
    before = _counters(stack)

    @settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(data=st.data())
    def fuzz(data: st.DataObject) -> None:
        key = data.draw(st.sampled_from(keys))
        payload = data.draw(mutated(key))
        node.put_raw(key, payload)
        sent[key] = sent.get(key, 0) + 1
        bad[key] = bad.get(key, 0) + must_reject(key, payload)
        # Queryables get junk request payloads too: they answer (an error for a bad graph/query) and live on.
        qkey = data.draw(st.sampled_from(sorted(QUERYABLES)))
        for _reply in node.session.get(node.key(qkey), payload=data.draw(st.binary(max_size=64)), timeout=2.0):
            pass

    fuzz()

    def shortfall() -> list[tuple[str, str, int, int, int, int]]:
        # Every payload arrived, and every one the decoder refuses was counted as a rejection (a junk payload that
        # happens to be a valid message is served like any other).
        now = _counters(stack)
        out = []
        for svc, ks in SUBSCRIBERS.items():
            for key in ks:
                rx = now[svc].get(f"rx.{key}", 0) - before[svc].get(f"rx.{key}", 0)
                rej = _rejected(now, svc, key) - _rejected(before, svc, key)
                # >=: valid fuzz frames make perception and graph publish real observations and updates too
                if rx < sent.get(key, 0) or rej < bad.get(key, 0):
                    out.append((svc, key, rx, sent.get(key, 0), rej, bad.get(key, 0)))
        return out

    assert wait_until(lambda: not shortfall(), timeout_s=20, period_s=0.3), (
        "(service, key, received, sent, rejected, must reject):", shortfall())
    assert sum(bad.values()) >= 0.8 * sum(sent.values())  # the fuzz is mostly bad input, not valid traffic
    assert stack.supervisor is not None
    assert all(not c.restarts for c in stack.supervisor.children.values()), "a service died under fuzz"
    rss_after = _rss(stack)
    for name, kib in rss_after.items():
        assert kib - rss_before[name] < 64 * 1024, f"{name} RSS grew {rss_before[name]} -> {kib} KiB"
    _assert_served(stack)


def _assert_served(stack: Stack) -> None:
    """A valid message to each service is still handled correctly right after the bad ones."""
    node = stack.node
    assert node is not None and stack.supervisor is not None
    assert all(stack.supervisor.pid(n) is not None for n in SUBSCRIBERS), "a service died"
    # Queryables answer with valid messages.
    for key in (K.OCCUPANCY, K.ROBOT, K.GROUND_TRUTH, K.VOCABULARY, K.GRAPH_STATE):
        assert node.get(key, timeout_s=5.0) is not None, key
    q = node.get(K.GRAPH_QUERY, timeout_s=5.0, request=GraphQuery(text="mug", top_k=2))
    assert isinstance(q, GraphQueryResult) and q.text == "mug"
    # sim: a goal at the robot's own start pose is answered with its goal id and a frame.
    robot = node.get(K.ROBOT, timeout_s=5.0)
    taps: Taps = stack.taps  # type: ignore[attr-defined]
    results, updates, observations = taps.results, taps.updates, taps.observations
    goal_id = 900_000 + len(results)
    p: BasePose = robot.start_pose
    taps.goal_pub.put(Goal(goal_id=goal_id, x_m=p.x_m, y_m=p.y_m, yaw_rad=p.yaw_rad, kind="geometric",
                                    reason="fuzz check", scores={}, stamp_s=time.time()))
    assert wait_until(lambda: any(r.goal_id == goal_id for r in results), timeout_s=20), "sim did not answer"
    res = next(r for r in results if r.goal_id == goal_id)
    # perception and graph: that frame is processed and integrated.
    if res.frame_id >= 0:
        assert wait_until(lambda: res.frame_id in observations, timeout_s=20)
        assert wait_until(lambda: any(u.frame_id == res.frame_id for u in updates), timeout_s=20)
    # planner: a stop command is still taken.
    before = node.get_stats("planner", timeout_s=5.0)
    assert before is not None
    taps.command_pub.put(MissionCommand(command="stop", mission_id="fuzz"))

    def stopped() -> bool:
        now = node.get_stats("planner", timeout_s=2.0)
        return now is not None and now.counters.get("command.stop", 0) > before.counters.get("command.stop", 0)

    assert wait_until(stopped, timeout_s=10, period_s=0.2)


def _flood(stack: Stack, wire: dict[str, Any], *, base_id: int, n: int) -> dict[str, Any]:
    """Publish ``n`` frames back to back (as fast as the bus takes them), wait until the pipeline is idle again, and
    report. Unpaced, the flood outruns perception on any machine: sending a frame costs a fraction of decoding it, so
    newest-wins is exercised without depending on how fast perception is."""
    node = stack.node
    assert node is not None
    seen = stack.taps.observations  # type: ignore[attr-defined]
    before = _counters(stack)
    payloads = [_pack({**wire, "frame_id": base_id + i}) for i in range(n)]
    t0 = time.monotonic()
    for payload in payloads:
        node.put_raw(K.FRAME, payload)
    sent_s = time.monotonic()
    last = base_id + n - 1
    assert wait_until(lambda: last in seen, timeout_s=10), "the newest frame was never processed"
    latency_s = seen[last] - sent_s

    def graph_idle() -> bool:  # every observation set that reached the graph was integrated or rejected
        c = _counters(stack)["graph"]
        return c.get("rx.perception/observations", 0) <= (c.get("graph.frames_integrated", 0)
                                                         + c.get("rejected.perception/observations", 0))

    assert wait_until(graph_idle, timeout_s=30, period_s=0.3), "the graph never drained its queue"

    def trimmed() -> bool:  # memory is compared once each service has handed the burst's buffers back
        c = _counters(stack)
        return all(c[svc].get("memory.trims", 0) > before[svc].get("memory.trims", 0)
                   for svc in ("perception", "graph"))

    assert wait_until(trimmed, timeout_s=20, period_s=0.3), "no heap trim after the flood"
    after = _counters(stack)

    def delta(svc: str, name: str) -> int:
        return after[svc].get(name, 0) - before[svc].get(name, 0)

    return {"sent": n, "rate_hz": round(n / max(sent_s - t0, 1e-6)),
            "perception_rx": delta("perception", "rx.sim/frame"),
            "processed": delta("perception", "frames.processed"),
            "overwritten": delta("perception", "dropped.sim/frame"),
            "graph_rx": delta("graph", "rx.sim/frame"), "integrated": delta("graph", "graph.frames_integrated"),
            "graph_frame_missing": delta("graph", "graph.frame_missing"),
            "latency_ms": round(latency_s * 1000), "rss_kib": _rss(stack)}


def test_frame_flood_stays_bounded(stack: Stack) -> None:
    """Two floods of 120 frames sent back to back to perception and graph: newest wins (the flood's last frame is
    processed, older ones are overwritten and counted, never queued), every frame is accounted for, and memory
    after the second flood is where the first left it. Counts vary with the machine; these properties do not."""
    # Quarter-VGA frames with two segmented objects (ground-truth ids 0 and 1): realistic work per frame.
    frame = sample_messages(width=320, height=240)[K.FRAME]
    seg = np.full((240, 320), -1, np.int32)
    seg[60:180, 40:140], seg[100:200, 200:300] = 0, 1
    wire = msgpack.unpackb(encode(replace(frame, segmentation=seg)), raw=False)
    first = _flood(stack, wire, base_id=5_000_000, n=120)
    second = _flood(stack, wire, base_id=6_000_000, n=120)
    print(f"flood 1: {first}\nflood 2: {second}")
    for run in (first, second):
        assert run["perception_rx"] >= run["sent"] and run["graph_rx"] >= run["sent"]
        # Every frame was either handled or overwritten by a newer one (and counted): newest wins. The last one
        # is never overwritten, so it is always processed (checked in _flood).
        assert run["processed"] + run["overwritten"] >= run["sent"] - 1
        assert run["overwritten"] >= 1, run  # the flood did outrun perception: the mailbox dropped, not queued
        assert run["processed"] < run["sent"], run
    for name in ("perception", "graph"):
        grew_kib = second["rss_kib"][name] - first["rss_kib"][name]
        assert grew_kib < 32 * 1024, f"{name} RSS kept growing: {first['rss_kib'][name]} -> {second['rss_kib'][name]}"
