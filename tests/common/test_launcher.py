"""The launcher's supervisor restarts crashed services with backoff and stops everything on request."""

from __future__ import annotations

import time
from pathlib import Path

from common.bus import Node
from common.testing import LoopbackBus, wait_until
from scout.launcher import ServiceSpec, Supervisor

HELPERS = Path(__file__).resolve().parents[1] / "helpers"


def _supervisor(bus: LoopbackBus, tmp_path: Path, crashes: int, events: list[str]) -> Supervisor:
    env = {**bus.env(), "FLAKY_MARKER": str(tmp_path / "runs"), "FLAKY_CRASHES": str(crashes)}
    spec = ServiceSpec(name="flaky", module="flaky_service", env=env)
    return Supervisor([spec], log_dir=tmp_path / "logs", base_env={"PYTHONPATH": str(HELPERS)}, backoff_s=0.2,
                      on_event=events.append)


def test_crashed_service_is_restarted_with_backoff(bus: LoopbackBus, client: Node, tmp_path: Path) -> None:
    events: list[str] = []
    sup = _supervisor(bus, tmp_path, crashes=2, events=events)
    sup.start()
    try:
        def up_after_restarts() -> bool:
            sup.poll()
            return (tmp_path / "runs").exists() and (tmp_path / "runs").read_text() == "3" and bool(sup.pid("flaky"))

        assert wait_until(up_after_restarts, timeout_s=30.0), events
        assert client.wait_for_services(["flaky"], timeout_s=10.0) == set()
        restarts = [e for e in events if "restarting" in e]
        assert len(restarts) == 2
        assert "restarting in 0.2 s" in restarts[0] and "restarting in 0.4 s" in restarts[1]  # exponential backoff
    finally:
        codes = sup.stop(timeout_s=8.0)
    assert codes["flaky"] == 0  # SIGTERM -> clean exit


def test_stop_ends_a_running_service_quickly(bus: LoopbackBus, client: Node, tmp_path: Path) -> None:
    events: list[str] = []
    sup = _supervisor(bus, tmp_path, crashes=0, events=events)
    sup.start()
    try:
        assert client.wait_for_services(["flaky"], timeout_s=15.0) == set()
        pid = sup.pid("flaky")
        assert pid is not None
    finally:
        t0 = time.monotonic()
        codes = sup.stop(timeout_s=8.0)
    assert codes["flaky"] == 0
    assert time.monotonic() - t0 < 5.0
    assert wait_until(lambda: "flaky" not in client.alive_services(timeout_s=0.5), timeout_s=5.0)
