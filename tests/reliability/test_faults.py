"""Faults over real processes on loopback, each in a short mission: SIGKILL of every service in turn, SIGSTOP past
the liveliness lease, a 20% lossy hop, and SIGTERM of the launcher (no orphans)."""

from __future__ import annotations

import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from reliability_harness import Run, children_of, kill, pid_alive

from common import keys as K
from common.messages import MissionStatus, SceneGraph
from common.testing import REPO_ROOT, wait_until


def _wait_back(run: Run, service: str, old_pid: int, *, timeout_s: float = 40.0) -> int:
    """Poll the supervisor until ``service`` runs again under a new pid and its liveliness token is back."""
    sup = run.stack.supervisor
    assert sup is not None and run.stack.node is not None

    def back() -> bool:
        run.stack.poll()
        pid = sup.pid(service)
        return pid is not None and pid != old_pid and service in run.stack.node.alive_services(timeout_s=0.3)

    assert wait_until(back, timeout_s=timeout_s, period_s=0.1), f"{service} did not come back"
    pid = sup.pid(service)
    assert pid is not None
    return pid


def _assert_finished(run: Run) -> None:
    assert run.record is not None and run.record.finished, (
        f"mission did not finish; events {run.events}; last {run.record.statuses[-1] if run.record else None}")
    assert run.fired_at_step is not None, "the fault was never injected"


@pytest.mark.parametrize("service", ["sim", "perception", "planner"])
def test_sigkill_mid_mission_is_survived(mission_run, service: str) -> None:
    def fault(run: Run, _st: MissionStatus) -> None:
        pid = kill(run, service)
        _wait_back(run, service, pid)

    run = mission_run(max_observations=6, at_step=2, fault=fault)
    _assert_finished(run)
    # The launcher's event stream says what happened ...
    assert any(re.match(rf"{service} died \(code -9\); restarting", ev) for ev in run.events), run.events
    events = run.mission_events
    # ... and so does the mission's status stream.
    expected = {"sim": "sim back after an outage", "perception": "perception service back after an outage",
                "planner": "planner restarted: mission"}[service]
    assert any(expected in ev for ev in events), events
    steps = [st.step for st in run.record.statuses]  # type: ignore[union-attr]
    assert run.record.statuses[-1].step <= 6  # type: ignore[union-attr]
    if service == "planner":
        # The restarted planner took the same mission over where it was, and re-read the graph and the map.
        resumed = next(ev for ev in events if "planner restarted" in ev)
        step = int(re.search(r"resumed at step (\d+)/", resumed).group(1))  # type: ignore[union-attr]
        assert step >= run.fired_at_step  # type: ignore[operator]
        n_nodes = int(re.search(r"\((\d+) nodes\)", resumed).group(1))  # type: ignore[union-attr]
        assert n_nodes > 0, "the resumed planner did not read the graph"
        assert steps == sorted(steps), f"steps went backwards after the planner restart: {steps}"
        planner_log = run.log("planner")
        assert planner_log.count("map ready") >= 2  # the map was rebuilt by the new process
    if service == "sim":
        assert "sim state resumed" in run.log("sim")
        # Frame ids continued after the restart: the graph never saw a frame id again.
        assert "already integrated" not in run.log("graph")


def test_sigkill_graph_keeps_every_integrated_frame(mission_run) -> None:
    seen: dict[str, SceneGraph] = {}

    def fault(run: Run, _st: MissionStatus) -> None:
        node = run.stack.node
        assert node is not None
        before = node.get(K.GRAPH_STATE, timeout_s=5.0)
        assert isinstance(before, SceneGraph) and before.frames_integrated > 0
        pid = kill(run, "graph")
        _wait_back(run, "graph", pid)
        after = node.get(K.GRAPH_STATE, timeout_s=10.0)
        assert isinstance(after, SceneGraph)
        seen["before"], seen["after"] = before, after

    run = mission_run(max_observations=6, at_step=2, fault=fault)
    _assert_finished(run)
    before, after = seen["before"], seen["after"]
    assert after.frames_integrated >= before.frames_integrated
    if after.frames_integrated == before.frames_integrated:  # nothing new yet: the very same graph came back
        assert sorted(n.node_id for n in after.nodes) == sorted(n.node_id for n in before.nodes)
    loaded = re.search(r"graph state loaded.*?frames_integrated=(\d+)", run.log("graph"))
    assert loaded is not None and int(loaded.group(1)) == before.frames_integrated
    assert any("graph died (code -9)" in ev for ev in run.events)
    assert any("graph service back after an outage" in ev for ev in run.mission_events)
    assert run.record.statuses[-1].n_nodes >= len(before.nodes) - 2  # type: ignore[union-attr]  # merges only


def test_sigstop_past_the_lease_is_noticed_and_recovered(mission_run) -> None:
    lease_ms = 1000

    def fault(run: Run, _st: MissionStatus) -> None:
        node = run.stack.node
        assert node is not None and run.stack.supervisor is not None
        pid = run.stack.supervisor.pid("graph")
        assert pid is not None
        os.kill(pid, signal.SIGSTOP)
        try:
            # The others notice: the token goes once the lease is over (the launcher sees what the planner sees).
            assert wait_until(lambda: "graph" not in node.alive_services(timeout_s=0.3), timeout_s=4 * lease_ms / 1e3)
        finally:
            os.kill(pid, signal.SIGCONT)
        assert wait_until(lambda: "graph" in node.alive_services(timeout_s=0.3), timeout_s=20)

    run = mission_run(max_observations=6, at_step=2, fault=fault, lease_ms=lease_ms)
    _assert_finished(run)
    node = run.stack.node
    assert node is not None
    stats = node.get_stats("planner")
    assert stats is not None
    assert stats.counters.get("peer_lost.graph", 0) >= 1 and stats.counters.get("peer_back.graph", 0) >= 1, stats
    # The frozen process was not restarted: it recovered by itself.
    assert not any("graph died" in ev for ev in run.events), run.events
    graph_stats = node.get_stats("graph")
    assert graph_stats is not None and graph_stats.counters.get("graph.frames_integrated", 0) >= 1


def _seed_with_drops(rate: float, n: int, at_least: int, *, start: int = 0) -> int:
    """The first seed whose first ``n`` draws drop at least ``at_least`` messages (no vacuous pass)."""
    for seed in range(start, start + 100):
        rng = random.Random(seed)
        if sum(rng.random() < rate for _ in range(n)) >= at_least:
            return seed
    raise AssertionError("no seed")


def test_twenty_percent_loss_converges_or_reaches_the_cap(mission_run) -> None:
    # Independent seeds per hop, each dropping at least one of its first 4 messages (2+ losses per mission).
    seed_frames = _seed_with_drops(0.2, 4, 1)
    seed_obs = _seed_with_drops(0.2, 4, 1, start=seed_frames + 1)
    rate = {"SCOUT_BUS__DROP_RATE": "0.2"}
    run = mission_run(max_observations=6, extra_env={
        "perception": {**rate, "SCOUT_BUS__DROP_SEED": str(seed_frames), "SCOUT_BUS__DROP_KEYS": K.FRAME},
        "graph": {**rate, "SCOUT_BUS__DROP_SEED": str(seed_obs), "SCOUT_BUS__DROP_KEYS": K.OBSERVATIONS},
    })
    assert run.record is not None and run.record.finished, run.events
    last = run.record.statuses[-1]
    assert last.converged or last.step == last.max_steps, last
    node = run.stack.node
    assert node is not None
    dropped = 0
    for service, key in (("perception", K.FRAME), ("graph", K.OBSERVATIONS)):
        stats = node.get_stats(service)
        assert stats is not None
        dropped += stats.counters.get(f"fault_dropped.{key}", 0)
    assert dropped >= 1
    # A lost frame or observation set is a bounded wait that the status stream names, never a hang.
    assert any("graph update timeout" in ev or "graph/state" in ev for ev in run.mission_events), run.mission_events


def test_sigterm_of_the_launcher_leaves_no_orphans(tmp_path: Path) -> None:
    out = tmp_path / "cli"
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), "SCOUT_WIDTH": "160", "SCOUT_HEIGHT": "120"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "scout", "run", "--scenario", "simple", "--method", "scout", "--perception",
         "simulated", "--max-observations", "20", "--port", "0", "--out", str(out)],
        cwd=REPO_ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    services: list[int] = []
    try:
        planner_log = out / "logs" / "planner.log"
        assert wait_until(lambda: planner_log.exists() and "step=1" in planner_log.read_text(errors="replace"),
                          timeout_s=90, period_s=0.2), "mission never reached step 1"
        services = children_of(proc.pid)
        assert len(services) == 4, services
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=15)
        exit_s = time.monotonic() - t0
        assert wait_until(lambda: not any(pid_alive(p) for p in services), timeout_s=5)
        assert exit_s < 10, f"launcher took {exit_s:.1f} s to stop"
        for name in K.SERVICES:
            text = (out / "logs" / f"{name}.log").read_text(errors="replace")
            assert "service down" in text, f"{name} did not close its session cleanly"
            assert "ignored SIGTERM" not in text
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
        for pid in services:
            if pid_alive(pid):
                os.kill(pid, signal.SIGKILL)
