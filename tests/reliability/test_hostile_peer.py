"""What a hostile or broken peer on the bus could still do (issue 16), each reproduced against the running stack (or,
where timing cannot be controlled from outside, against the component that decides), and what happens now.

One stack for the module (four real services on loopback, a unique namespace, simulated perception, 160x120
renders). Its planner converges as soon as it checks (coverage threshold 0, entropy threshold 1e9), so that a
mission ends at its first step unless something stops it: here, frames that answer no goal of the mission.
"""

from __future__ import annotations

import dataclasses
import itertools
import threading
import time
from collections.abc import Iterator
from typing import Any

import msgpack
import numpy as np
import pytest
from reliability_harness import rss_kib, stack_options, tapped_stack

from common import keys as K
from common.messages import (
    SCHEMA_VERSION,
    BasePose,
    Goal,
    GoalResult,
    MissionCommand,
    MissionStatus,
    RobotDescription,
    SceneGraph,
    encode,
)
from common.samples import sample_messages
from common.testing import wait_until
from scout.stack import Stack, run_mission
from services.graph.node import FrameCache
from services.planner import synthetic as S
from services.planner.config import PlannerConfig
from services.planner.mission import Mission
from services.planner.mission import run_mission as run_core_mission
from services.planner.node import _Keyed

# Test-side goal ids: far above the planner's (time in ms modulo 1e9), so they never answer one of its goals.
_GOAL_IDS = itertools.count(10**12)
# Frame ids no sim will reach in a test run.
HIGH_FRAME_ID = 2_000_000_000


def _pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _frame_wire() -> dict[str, Any]:
    """A valid 160x120 frame with two segmented ground-truth objects (ids 0 and 1), as a msgpack map."""
    frame = sample_messages(width=160, height=120)[K.FRAME]
    seg = np.full((120, 160), -1, np.int32)
    seg[30:90, 20:70], seg[50:100, 100:150] = 0, 1
    return msgpack.unpackb(encode(dataclasses.replace(frame, segmentation=seg)), raw=False)


class Taps:
    """The test side's ears on the stack's outputs (declared once, before any test, so their routes exist)."""

    def __init__(self, stack: Stack) -> None:
        node = stack.node
        assert node is not None
        self.node = node
        self.lock = threading.Lock()
        self.results: dict[int, GoalResult] = {}
        self.updates: dict[int, SceneGraph] = {}
        self.statuses: list[MissionStatus] = []
        node.subscribe(K.GOAL_RESULT, self._on_result)
        node.subscribe(K.GRAPH_UPDATE, self._on_update)
        node.subscribe(K.MISSION_STATUS, self._on_status)
        self.goal_pub = node.publisher(K.GOAL)
        self.command_pub = node.publisher(K.MISSION_COMMAND)

    def _on_result(self, r: GoalResult) -> None:
        with self.lock:
            self.results[r.goal_id] = r

    def _on_update(self, g: SceneGraph) -> None:
        with self.lock:
            self.updates[g.frame_id] = g

    def _on_status(self, s: MissionStatus) -> None:
        with self.lock:
            self.statuses.append(s)

    def result(self, goal_id: int) -> GoalResult | None:
        with self.lock:
            return self.results.get(goal_id)

    def updated(self, frame_id: int) -> bool:
        with self.lock:
            return frame_id in self.updates

    def mission_ids(self) -> set[str]:
        with self.lock:
            return {s.mission_id for s in self.statuses}


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    opts = stack_options(tmp_path_factory.mktemp("hostile"), extra_env={
        "planner": {"SCOUT_COVERAGE_THRESHOLD": "0", "SCOUT_ENTROPY_THRESHOLD": "1e9"}})
    with tapped_stack(opts, Taps) as s:
        yield s


def _taps(stack: Stack) -> Taps:
    return stack.taps  # type: ignore[attr-defined,no-any-return]


def _counters(stack: Stack, service: str, *, timeout_s: float = 15.0) -> dict[str, int]:
    """A service's diag counters. Asked again until ``timeout_s``: right after start-up a query can find no route
    to a queryable yet and come back empty at once."""
    node = stack.node
    assert node is not None
    got: list[dict[str, int]] = []

    def ask() -> bool:
        stats = node.get_stats(service, timeout_s=2.0)
        if stats is not None:
            got.append(dict(stats.counters))
        return bool(got)

    assert wait_until(ask, timeout_s=timeout_s, period_s=0.2), f"{service} does not answer diag"
    return got[0]


def _pipeline_idle(stack: Stack) -> bool:
    """Every frame perception received was processed, overwritten or rejected, and every observation set the graph
    received was integrated or rejected."""
    p, g = _counters(stack, "perception"), _counters(stack, "graph")
    perception_done = (p.get("frames.processed", 0) + p.get("dropped.sim/frame", 0) + p.get("rejected.sim/frame", 0)
                       >= p.get("rx.sim/frame", 0))
    graph_done = g.get("rx.perception/observations", 0) <= (g.get("graph.frames_integrated", 0)
                                                              + g.get("rejected.perception/observations", 0))
    return perception_done and graph_done


def _stack_diagnosis(stack: Stack, service: str) -> str:
    """What a failed wait needs to be explained from CI's output alone: the service's counters, restarts and last
    log lines (the stack's logs are gone once the test's temporary folder is)."""
    node = stack.node
    stats = node.get_stats(service, timeout_s=2.0) if node is not None else None
    restarts = {n: c.restarts for n, c in stack.supervisor.children.items()} if stack.supervisor else {}
    log_path = stack.opts.out_dir / "logs" / f"{service}.log"
    tail = log_path.read_text(errors="replace").splitlines()[-8:] if log_path.exists() else []
    return (f"{service} counters {dict(stats.counters) if stats else None}; restarts {restarts}; "
            f"last {service}.log lines:\n" + "\n".join(tail))


def _send_goal(stack: Stack, *, x_m: float, y_m: float, yaw_rad: float, timeout_s: float = 45.0) -> GoalResult:
    taps = _taps(stack)
    goal_id = next(_GOAL_IDS)
    taps.goal_pub.put(Goal(goal_id=goal_id, x_m=x_m, y_m=y_m, yaw_rad=yaw_rad, kind="manual", reason="hostile test",
                           scores={}, stamp_s=time.time()))
    assert wait_until(lambda: taps.result(goal_id) is not None, timeout_s=timeout_s), \
        f"no result for goal {goal_id} in {timeout_s} s; {_stack_diagnosis(stack, 'sim')}"
    result = taps.result(goal_id)
    assert result is not None
    return result


# ---------------------------------------------------------------------------------------------------------------
# 1. Sim: a finite goal far off the map (was: OverflowError in motion.py, no GoalResult at all).

@pytest.mark.parametrize(("x_m", "y_m"), [(1e308, 0.0), (0.0, -1e308), (1e5, 1e5)])
def test_goal_far_off_the_map_gets_a_result_with_a_reason(stack: Stack, x_m: float, y_m: float) -> None:
    errors_before = _counters(stack, "sim").get("errors.goal", 0)
    result = _send_goal(stack, x_m=x_m, y_m=y_m, yaw_rad=0.0)
    assert not result.reached and result.frame_id == -1
    assert "off the map" in result.reason and len(result.reason) < 200, result.reason
    assert _counters(stack, "sim").get("errors.goal", 0) == errors_before, "the goal raised inside the sim"


# ---------------------------------------------------------------------------------------------------------------
# 2. Graph frame cache poisoning (was: repeats of integrated high ids stayed cached until restart, so every later
#    real frame was evicted on arrival and integrated without depth).

def test_repeated_high_frame_ids_do_not_poison_the_frame_cache(stack: Stack) -> None:
    taps, node = _taps(stack), stack.node
    assert node is not None
    wire = _frame_wire()
    ids = [HIGH_FRAME_ID + i for i in range(16)]
    for frame_id in ids:  # slowly: each one is integrated before the next is sent
        node.put_raw(K.FRAME, _pack({**wire, "frame_id": frame_id}))
        assert wait_until(lambda f=frame_id: taps.updated(f), timeout_s=20), f"frame {frame_id} never integrated"
    for frame_id in ids:  # the same ids again, in a burst
        node.put_raw(K.FRAME, _pack({**wire, "frame_id": frame_id}))
    assert wait_until(lambda: _pipeline_idle(stack), timeout_s=30, period_s=0.3), "the pipeline never drained"
    graph_before = _counters(stack, "graph")

    robot = node.get(K.ROBOT, timeout_s=5.0)
    assert isinstance(robot, RobotDescription)
    start = robot.start_pose
    real_frames = []
    for yaw_rad in (0.0, 1.57, 3.14, -1.57):  # turning on the spot: always reachable, always a new frame
        result = _send_goal(stack, x_m=start.x_m, y_m=start.y_m, yaw_rad=yaw_rad)
        assert result.reached and result.frame_id >= 0, result
        assert wait_until(lambda r=result: taps.updated(r.frame_id), timeout_s=20), "real frame not integrated"
        real_frames.append(result.frame_id)
    graph_after = _counters(stack, "graph")
    missing = graph_after.get("graph.frame_missing", 0) - graph_before.get("graph.frame_missing", 0)
    assert missing == 0, f"{missing} of {len(real_frames)} real frames were integrated without depth"
    graph_log = (stack.opts.out_dir / "logs" / "graph.log").read_text(errors="replace")
    assert f"frame {ids[-1]} is already integrated: not cached" in graph_log  # the repeats were refused on arrival


def test_frame_cache_is_bounded_by_age_and_never_keeps_integrated_ids() -> None:
    base = sample_messages()[K.FRAME]
    now = [0.0]
    integrated = {5}
    cache = FrameCache(8, max_age_s=30.0, is_integrated=integrated.__contains__, clock=lambda: now[0])
    assert not cache.put(dataclasses.replace(base, frame_id=5))  # already integrated: refused
    for i in range(8):  # eight high ids whose observations never come
        assert cache.put(dataclasses.replace(base, frame_id=HIGH_FRAME_ID + i))
    now[0] = 10.0
    assert cache.put(dataclasses.replace(base, frame_id=0))  # a real frame pushes out the longest-waiting one
    assert 0 in cache.ids() and HIGH_FRAME_ID not in cache.ids() and len(cache) == 8
    now[0] = 31.0  # the high ids are now older than max_age_s; the real frame is not
    got = cache.wait_for(0, timeout_s=1.0, stopping=threading.Event())
    assert got is not None and got.frame_id == 0
    assert len(cache) == 0
    t0 = time.monotonic()  # an evicted frame is not waited for
    assert cache.wait_for(HIGH_FRAME_ID + 3, timeout_s=5.0, stopping=threading.Event()) is None
    assert time.monotonic() - t0 < 1.0


# ---------------------------------------------------------------------------------------------------------------
# 3. Ranges at decode, on the bus: out-of-range ids, a start command with a junk or missing field, an observation
#    cap of 2^63-1 and a schema of 1.0 / True (each used to be accepted; the commands started missions).

def _start_wire(mission_id: str) -> dict[str, Any]:
    return msgpack.unpackb(encode(MissionCommand(command="start", mission_id=mission_id, method="scout",
                                                 max_observations=3, seed=0)), raw=False)


def test_out_of_range_ids_and_incomplete_commands_are_rejected_naming_the_field(stack: Stack) -> None:
    node = stack.node
    assert node is not None
    before = {svc: _counters(stack, svc) for svc in ("sim", "perception", "graph", "planner")}
    commands: dict[str, dict[str, Any]] = {}
    for name, mutate in (
        ("cap-2^63", lambda w: {**w, "max_observations": 2**63 - 1}),
        ("no-method", lambda w: {k: v for k, v in w.items() if k != "method"}),
        ("no-cap", lambda w: {k: v for k, v in w.items() if k != "max_observations"}),
        ("junk-field", lambda w: {**w, "junk": [1, 2, 3]}),
        ("junk-seed", lambda w: {**w, "seed": -7}),
        ("schema-float", lambda w: {**w, "schema": float(SCHEMA_VERSION)}),
        ("schema-bool", lambda w: {**w, "schema": True}),
    ):
        commands[f"hostile-{name}"] = mutate(_start_wire(f"hostile-{name}"))
    for wire in commands.values():
        node.put_raw(K.MISSION_COMMAND, _pack(wire))
    frame = _frame_wire()
    bad_frame_ids = [-5, -(2**63), 2**64 - 1]
    for frame_id in bad_frame_ids:
        node.put_raw(K.FRAME, _pack({**frame, "frame_id": frame_id}))
    goal = msgpack.unpackb(encode(Goal(goal_id=1, x_m=0.0, y_m=0.0, yaw_rad=0.0)), raw=False)
    bad_goal_ids = [-1, 2**64 - 1]
    for goal_id in bad_goal_ids:
        node.put_raw(K.GOAL, _pack({**goal, "goal_id": goal_id}))

    want = {("planner", K.MISSION_COMMAND): len(commands), ("graph", K.FRAME): len(bad_frame_ids),
            ("perception", K.FRAME): len(bad_frame_ids), ("sim", K.GOAL): len(bad_goal_ids)}

    def rejected(svc: str, key: str) -> int:
        return _counters(stack, svc).get(f"rejected.{key}", 0) - before[svc].get(f"rejected.{key}", 0)

    assert wait_until(lambda: all(rejected(s, k) >= n for (s, k), n in want.items()), timeout_s=20, period_s=0.3), \
        {f"{s} {k}": (rejected(s, k), n) for (s, k), n in want.items()}
    # None started a mission: the planner counts a start before it queues it.
    planner_now = _counters(stack, "planner")
    assert planner_now.get("command.start", 0) == before["planner"].get("command.start", 0)
    assert not (_taps(stack).mission_ids() & set(commands))
    # Each rejection names the field.
    planner_log = (stack.opts.out_dir / "logs" / "planner.log").read_text(errors="replace")
    for needle in ("max_observations:", "method: missing", "max_observations: missing", "unknown field",
                   "seed:", "schema:"):
        assert needle in planner_log, needle
    graph_log = (stack.opts.out_dir / "logs" / "graph.log").read_text(errors="replace")
    sim_log = (stack.opts.out_dir / "logs" / "sim.log").read_text(errors="replace")
    assert "frame_id: -5 is outside" in graph_log and "goal_id: -1 is outside" in sim_log


# ---------------------------------------------------------------------------------------------------------------
# 4. A frame that answers no goal of the running mission is not an observation of it and cannot make it converge
#    (was: the injected views counted like the robot's own, and the mission declared convergence on them).

def test_frames_injected_during_a_mission_do_not_make_it_converge(stack: Stack) -> None:
    node = stack.node
    assert node is not None and wait_until(lambda: _pipeline_idle(stack), timeout_s=30, period_s=0.3)
    wire = _frame_wire()
    injected: list[int] = []

    def inject(status: MissionStatus) -> None:
        # At the mission's first status: the planner is choosing its first goal; this frame reaches perception and
        # the graph before the first real one (which the sim has yet to render).
        if status.step == 0 and not injected:
            injected.append(HIGH_FRAME_ID + 100)
            node.put_raw(K.FRAME, _pack({**wire, "frame_id": injected[0]}))

    record = run_mission(stack, method="scout", max_observations=4, seed=0, idle_timeout_s=60, on_status=inject)
    assert record.finished, [s.events for s in record.statuses]
    events = [e for s in record.statuses for e in s.events]
    final = record.statuses[-1]
    assert injected and wait_until(lambda: _taps(stack).updated(injected[0]), timeout_s=20)
    # Without the injected frame this planner converges at its first check; with it, it must not.
    assert not final.converged and final.reason == "observation cap of 4 reached", (final.reason, events)
    assert any("answer no goal of mission" in e for e in events), events
    assert final.step == 4


def test_mission_core_does_not_converge_on_foreign_frames() -> None:
    """The deciding rule, without bus timing: a graph whose frame count exceeds the frames the mission's goals
    produced holds views the mission did not ask for."""
    cfg = PlannerConfig(coverage_threshold=0.0, entropy_threshold=1e9)  # converge at the first check

    class IO:
        """MissionIO over a toy world whose graph reports ``foreign`` more integrated frames than it was sent."""

        def __init__(self, foreign: int) -> None:
            self.foreign = foreign
            self.statuses: list[MissionStatus] = []
            self.result: GoalResult | None = None

        def publish_goal(self, goal: Goal) -> None:
            self.result = world.go(goal.goal_id, goal.x_m, goal.y_m, goal.yaw_rad)

        def wait_goal_result(self, goal_id: int, timeout_s: float) -> GoalResult | None:
            return self.result

        def wait_graph_update(self, frame_id: int, timeout_s: float) -> SceneGraph:
            g = world.graph()
            return dataclasses.replace(g, frames_integrated=g.frames_integrated + self.foreign)

        def query_graph_state(self) -> SceneGraph:
            return self.wait_graph_update(-1, 0.0)

        def query_map_and_robot(self) -> tuple[Any, Any]:
            return world.occupancy, world.robot

        def publish_status(self, status: MissionStatus) -> None:
            self.statuses.append(status)

        def should_stop(self) -> bool:
            return False

        def restarted(self) -> set[str]:
            return set()

    def run(mission_id: str, foreign: int) -> tuple[MissionStatus, IO]:
        io = IO(foreign)
        mission = Mission(cfg, mission_id=mission_id, method="scout", max_steps=5, occupancy=world.occupancy,
                          robot=world.robot, graph=world.graph())
        return run_core_mission(mission, io), io

    world = S.ToyWorld(robot=S.robot_description(), occupancy=S.room_map(), nodes=S.shelf_nodes())
    final, _io = run("clean", foreign=0)
    assert final.converged and final.step == 1  # the control: this configuration converges at once

    world = S.ToyWorld(robot=S.robot_description(), occupancy=S.room_map(), nodes=S.shelf_nodes())
    final, io = run("hostile", foreign=2)  # two frames from elsewhere were integrated during the mission
    assert not final.converged and final.step == 5, final.reason
    assert any("2 frame(s) that answer no goal" in e for s in io.statuses for e in s.events)


def test_a_graph_update_that_arrived_before_the_goal_does_not_answer_it() -> None:
    """A peer that announces the next frame id before the sim renders it (or an update left from an older run):
    the planner's wait for that frame's update refuses what arrived before its goal was sent."""
    now = [100.0]
    updates = _Keyed(clock=lambda: now[0])
    updates.put(7, "pre-announced update for frame 7")
    goal_sent_s = 101.0
    now[0] = 102.0
    assert updates.wait(7, 0.05, not_before_s=goal_sent_s) is None and updates.stale == 1
    updates.put(7, "the real update")
    assert updates.wait(7, 0.05, not_before_s=goal_sent_s) == "the real update"



# ---------------------------------------------------------------------------------------------------------------
# 4b. A frame flood during a mission (was: the mission's own frames were overwritten in perception's newest-wins
#     slot, each step waited out its graph-update timeout, and the mission converged on the injected views).

FLOOD_HZ = 200.0  # the rate that stalled a mission for the whole flood in the issue


def test_mission_continues_through_a_frame_flood(stack: Stack) -> None:
    node = stack.node
    assert node is not None and wait_until(lambda: _pipeline_idle(stack), timeout_s=30, period_s=0.3)
    wire = _frame_wire()
    before = _counters(stack, "perception")
    stop = threading.Event()
    sent = [0]

    def flood() -> None:
        t0 = time.monotonic()
        while not stop.is_set():
            node.put_raw(K.FRAME, _pack({**wire, "frame_id": HIGH_FRAME_ID + 1000 + sent[0]}))
            sent[0] += 1
            stop.wait(max(0.0, t0 + sent[0] / FLOOD_HZ - time.monotonic()))  # pacing of the flood itself

    flooder = threading.Thread(target=flood, name="flood", daemon=True)
    flooder.start()
    try:
        record = run_mission(stack, method="scout", max_observations=4, seed=0, idle_timeout_s=60)
    finally:
        stop.set()
        flooder.join(timeout=5)
    assert not flooder.is_alive()
    assert wait_until(lambda: _pipeline_idle(stack), timeout_s=60, period_s=0.3), "the pipeline never drained"
    assert record.finished, [s.events for s in record.statuses]
    events = [e for s in record.statuses for e in s.events]
    final = record.statuses[-1]
    print(f"flood: {sent[0]} frames at {FLOOD_HZ:.0f} Hz; mission events {events}")
    # Newest wins among the flood's frames, the mission's own frames are taken first: no step waits out its graph
    # update, and the injected views neither count as its observations nor make it converge.
    # (Whether the flood outruns perception depends on the machine: assert only that every frame perception got was
    # processed or counted as overwritten, newest wins.)
    after = _counters(stack, "perception")
    got, handled = (after.get("rx.sim/frame", 0) - before.get("rx.sim/frame", 0),
                    sum(after.get(k, 0) - before.get(k, 0)
                        for k in ("frames.processed", "dropped.sim/frame", "rejected.sim/frame")))
    assert got >= sent[0] and handled >= got, (got, handled, sent[0])
    assert not [e for e in events if "graph update timeout" in e], events
    assert final.step == 4 and not final.converged and final.reason == "observation cap of 4 reached", final.reason
    assert stack.supervisor is not None
    assert all(not c.restarts for c in stack.supervisor.children.values()), "a service died under the flood"


# ---------------------------------------------------------------------------------------------------------------
# 5. Memory after rejected large payloads (was: +196 MiB in perception and +216 MiB in the graph, never released:
#    glibc kept Zenoh's freed reassembly fragments; see common/memory.py).

def _rss_mib(stack: Stack, services: tuple[str, ...]) -> dict[str, float]:
    assert stack.supervisor is not None
    return {n: round((rss_kib(stack.supervisor.pid(n) or -1) or 0) / 1024, 1) for n in services}


def test_rejected_large_payloads_leave_memory_at_baseline(stack: Stack) -> None:
    node = stack.node
    assert node is not None and wait_until(lambda: _pipeline_idle(stack), timeout_s=30, period_s=0.3)
    receivers = {"perception": K.FRAME, "graph": K.FRAME, "sim": K.GOAL}
    services = tuple(receivers)

    def trims() -> dict[str, int]:
        return {svc: _counters(stack, svc).get("memory.trims", 0) for svc in services}

    def trimmed_since(before: dict[str, int]) -> bool:
        now = trims()
        return all(now[s] > before[s] for s in services)

    wire = _frame_wire()
    # Sent by the stack's own (hub) session, as when the bound was set: through a second session the payloads take
    # one more hop, whose buffering shifts what the receivers' allocators keep. Nothing is sent after them that a
    # congested session could drop.

    def rejected(svc: str) -> int:
        return _counters(stack, svc).get(f"rejected.{receivers[svc]}", 0)

    sizes_mib = (10, 50, 100, 202)

    def burst() -> None:
        for mib in sizes_mib:  # a frame whose rgb data does not match its shape; the big ones exceed the key limit
            node.put_raw(K.FRAME, _pack({**wire, "rgb": {**wire["rgb"], "data": bytes(mib << 20)}}))
        node.put_raw(K.GOAL, bytes(100 << 20))  # 100 MiB on a 64 KiB key

    want = {"perception": len(sizes_mib), "graph": len(sizes_mib), "sim": 1}

    # Baseline: after one such burst and the trim that follows the quiet second after it. Zenoh's receive path keeps
    # a one-time share of the largest messages it has reassembled (+1..+65 MiB measured after the first burst, flat
    # over later ones; one large message as warm-up left +56..+62 MiB in 2 of 16 runs under load): not what this
    # test is about. What it checks is that a later burst leaves nothing more.
    warm = {svc: rejected(svc) for svc in services}
    start = trims()
    burst()
    assert wait_until(lambda: all(rejected(s) - warm[s] >= want[s] for s in services), timeout_s=60, period_s=0.3)
    wait_until(lambda: trimmed_since(start), timeout_s=10, period_s=0.2)  # no trims before the fix: measure anyway
    baseline = _rss_mib(stack, services)
    before = {svc: _counters(stack, svc) for svc in services}
    burst()

    def all_rejected() -> bool:
        return all(_counters(stack, s).get(f"rejected.{receivers[s]}", 0)
                   - before[s].get(f"rejected.{receivers[s]}", 0) >= want[s] for s in services)

    assert wait_until(all_rejected, timeout_s=60, period_s=0.3), "not every large payload was rejected"
    peak = _rss_mib(stack, services)
    after_rejects = trims()
    wait_until(lambda: trimmed_since(after_rejects), timeout_s=10, period_s=0.2)
    after = _rss_mib(stack, services)
    print(f"RSS MiB baseline {baseline}, right after the rejections {peak}, after the quiet second {after}")
    # 48 MiB: a margin over allocator noise (the first large message's share is in the baseline); before the fix a
    # service kept +100..+300 MiB of the 362 MiB sent.
    assert stack.supervisor is not None
    assert all(not c.restarts for c in stack.supervisor.children.values()), "a service died"
    for svc in services:
        kept_mib = after[svc] - baseline[svc]
        assert kept_mib < 48, f"{svc} kept {kept_mib:.1f} MiB: {baseline} -> {after}"


def test_perception_takes_the_goal_frame_before_a_flood_of_others() -> None:
    """The perception worker's mailbox: frames from elsewhere overwrite each other (newest wins), but a frame that a
    goal result names is handed out first, even when it had already been overwritten."""
    from services.perception.node import GoalFirstMailbox  # here: the module's other tests run without it

    base = sample_messages()[K.FRAME]
    box = GoalFirstMailbox()
    own = dataclasses.replace(base, frame_id=7, goal_id=3)
    assert not box.put(own)
    for i in range(3):  # a flood arrives before the sim's result for frame 7
        box.put(dataclasses.replace(base, frame_id=HIGH_FRAME_ID + i))
    assert box.dropped == 3  # frame 7 and two flood frames were overwritten in the newest-wins slot
    box.note_result(GoalResult(goal_id=3, reached=True, frame_id=7, base_pose=BasePose(x_m=0.0, y_m=0.0, yaw_rad=0.0)))
    assert box.promoted == 1
    first, second = box.get(0.1), box.get(0.1)
    assert first is not None and first.frame_id == 7
    assert second is not None and second.frame_id == HIGH_FRAME_ID + 2
    assert box.get(0.05) is None


def test_a_frame_rendered_for_a_goal_is_kept_when_its_result_comes_after_a_long_flood() -> None:
    """The case a flood on a slow machine produced: the result queued behind the flood in the router, and more flood
    frames arrived than the mailbox remembers, so the result no longer found its frame. The goal (sent long before
    its frame) marks the frame as wanted on arrival."""
    from services.perception.node import RECENT_FRAMES, GoalFirstMailbox

    base = sample_messages()[K.FRAME]
    for knows_goal in (False, True):
        box = GoalFirstMailbox()
        if knows_goal:
            box.note_goal(3)
        box.put(dataclasses.replace(base, frame_id=7, goal_id=3))
        for i in range(RECENT_FRAMES + 2):
            box.put(dataclasses.replace(base, frame_id=HIGH_FRAME_ID + i, goal_id=0))
        box.note_result(GoalResult(goal_id=3, reached=True, frame_id=7,
                                   base_pose=BasePose(x_m=0.0, y_m=0.0, yaw_rad=0.0)))
        first = box.get(0.1)
        assert first is not None
        assert (first.frame_id == 7) is knows_goal  # without the goal the frame is lost: the bound that failed
    # A goal is answered by one frame: frames that repeat its id (a flood copying it) stay newest-wins.
    box = GoalFirstMailbox()
    box.note_goal(3)
    for i in range(5):
        box.put(dataclasses.replace(base, frame_id=HIGH_FRAME_ID + i, goal_id=3))
    assert box.dropped == 3  # the first was wanted; of the other four, three were overwritten
    taken = [box.get(0.05), box.get(0.05), box.get(0.05)]
    assert [f.frame_id if f else None for f in taken] == [HIGH_FRAME_ID, HIGH_FRAME_ID + 4, None]


def test_heap_trimmer_trims_once_per_burst_after_a_quiet_period() -> None:
    from common.memory import HeapTrimmer  # here: the module's other tests run without it

    now, received, trims = [0.0], [0], []

    def fake_trim() -> bool:
        trims.append(now[0])
        return True

    trimmer = HeapTrimmer(lambda: received[0], idle_s=1.0, clock=lambda: now[0], trim=fake_trim)
    for t in (0.5, 2.0):  # nothing received: nothing to give back
        now[0] = t
        trimmer.tick()
    assert not trims
    for t in (2.1, 2.2, 2.3):  # a burst: no trim while it lasts
        now[0], received[0] = t, received[0] + 10
        trimmer.tick()
    now[0] = 3.0
    trimmer.tick()
    assert not trims  # 0.7 s quiet
    now[0] = 3.4
    trimmer.tick()
    now[0] = 9.0
    trimmer.tick()
    assert trims == [3.4] and trimmer.trims == 1  # once, 1 s after the burst, not again while idle


def test_heap_trimmer_also_trims_under_traffic_that_never_pauses() -> None:
    """A peer sending junk every 50 ms (or a camera streaming) never leaves a service idle for a second: a burst's
    buffers are still given back after every 64 MiB received, at most once per 5 s (issue 16 soak)."""
    from common.memory import HeapTrimmer

    now, received, nbytes, trims = [0.0], [0], [0], []

    def fake_trim() -> bool:
        trims.append(round(now[0], 2))
        return True

    trimmer = HeapTrimmer(lambda: received[0], idle_s=1.0, clock=lambda: now[0], trim=fake_trim,
                          received_bytes=lambda: nbytes[0], busy_bytes=64 << 20, busy_period_s=5.0)
    for step in range(1, 400):  # 20 s of a message every 50 ms; a 64 MiB payload at 2 s and two more at 6 s
        now[0] = step * 0.05
        received[0] += 1
        nbytes[0] += 1000 + (64 << 20 if step in (40, 120, 121) else 0)
        trimmer.tick()
    assert trims == [5.0, 10.0]  # not within 5 s of the start or of a trim; once for the two at 6 s
    without = HeapTrimmer(lambda: received[0], idle_s=1.0, clock=lambda: now[0], trim=fake_trim)
    for step in range(400, 800):
        now[0] = step * 0.05
        received[0] += 1
        without.tick()
    assert trims == [5.0, 10.0]  # the idle rule alone never fires under unbroken traffic
