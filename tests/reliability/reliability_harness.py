"""Helpers of the reliability tests: a real four-service stack on loopback running one short mission, with a fault
injected at a chosen mission step, and the process-level probes (pids, RSS, orphans) the tests assert on."""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.testing import wait_until
from scout.stack import MissionRecord, Stack, StackOptions
from services.sim.scenario import load_scenario

# Small renders keep a mission short on 2 shared cores; the simulated backend reads the segmentation mask.
SIM_ENV = {"SCOUT_WIDTH": "160", "SCOUT_HEIGHT": "120"}
FAST_TIMEOUTS = {"SCOUT_GOAL_TIMEOUT_S": "20", "SCOUT_GRAPH_TIMEOUT_S": "6", "SCOUT_FETCH_TIMEOUT_S": "3"}


def rss_kib(pid: int) -> int | None:
    """Resident set size of a process in KiB (Linux /proc), None when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def pid_alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


def children_of(pid: int) -> list[int]:
    """Direct child pids of ``pid`` (via /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int(d.joinpath("stat").read_text().rsplit(")", 1)[1].split()[1])
            except (FileNotFoundError, IndexError, ValueError):
                continue
            if ppid == pid:
                out.append(int(d.name))
    return out


@dataclass
class Run:
    """One mission under a fault: the record, the launcher's events and the stack (still open inside ``with``)."""

    stack: Stack
    record: MissionRecord | None = None
    events: list[str] = field(default_factory=list)
    fired_at_step: int | None = None

    @property
    def mission_events(self) -> list[str]:
        return [ev for st in (self.record.statuses if self.record else []) for ev in st.events]

    def log(self, service: str) -> str:
        return (self.stack.opts.out_dir / "logs" / f"{service}.log").read_text(errors="replace")


def stack_options(out_dir: Path, *, extra_env: dict[str, dict[str, str]] | None = None,
                  lease_ms: int = 0) -> StackOptions:
    scenario = load_scenario("simple")
    env: dict[str, dict[str, str]] = {"sim": dict(SIM_ENV), "planner": dict(FAST_TIMEOUTS)}
    for name, extra in (extra_env or {}).items():
        env.setdefault(name, {}).update(extra)
    if lease_ms:
        for name in ("sim", "perception", "graph", "planner"):
            env.setdefault(name, {})["SCOUT_BUS__LEASE_MS"] = str(lease_ms)
    return StackOptions(scenario_path=Path(scenario.path).resolve(), vocabulary=list(scenario.vocabulary),
                        perception="simulated", out_dir=out_dir, extra_env=env)


def kill(run: Run, service: str, sig: int = signal.SIGKILL) -> int:
    """Send ``sig`` to a supervised service; returns its pid."""
    assert run.stack.supervisor is not None
    pid = run.stack.supervisor.pid(service)
    assert pid is not None, f"{service} is not running"
    os.kill(pid, sig)
    return pid


@contextmanager
def tapped_stack(opts: StackOptions, make_taps: Callable[[Stack], Any]) -> Iterator[Stack]:
    """A running stack with a test's taps (``stack.taps``: publishers and recorders on its bus), ready when its
    services are alive and the taps' goal and command publishers have subscribers. Tests inject through the stack's
    own (hub) session: goals and commands there are BLOCK at their own priority (``common.keys``), so a burst of
    injected frames on the same session cannot drop them. (A second, peer-mode session for injection left the sim
    unreachable from the hub in about 1 of 3 runs after another stack's module: not used.)"""
    with Stack(opts, on_event=lambda _m: None) as s:
        s.taps = make_taps(s)  # type: ignore[attr-defined]
        assert not s.wait_ready(timeout_s=60)
        node = s.node
        assert node is not None
        # Every service answers its diag queryable: a liveliness token appears when a service's session opens, a
        # moment before its queryables' routes (and planner/goal has other readers than the sim since they mark
        # the frames rendered for a goal, so the goal publisher's subscribers no longer mean the sim is up).
        assert wait_until(lambda: all(node.get_stats(svc, timeout_s=1.0) is not None for svc in s.opts.services),
                          timeout_s=30, period_s=0.2)
        assert wait_until(lambda: s.taps.goal_pub.has_subscribers and s.taps.command_pub.has_subscribers,
                          timeout_s=20)
        yield s
