"""The launcher's supervisor restarts crashed services with backoff, never a misconfigured one (exit code 2), and
stops everything on request."""

from __future__ import annotations

import time
from pathlib import Path

from common.bus import Node
from common.testing import LoopbackBus, wait_until
from scout.launcher import ServiceSpec, Supervisor, error_line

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


def test_a_configuration_error_is_final_and_its_line_is_kept(tmp_path: Path) -> None:
    """Exit code 2 (common.service: bad configuration) is not a crash: no restart, the service's own line kept."""
    events: list[str] = []
    marker = tmp_path / "starts"
    spec = ServiceSpec(name="misconfigured", module="misconfigured_service", env={"MISCONFIGURED_MARKER": str(marker)})
    sup = Supervisor([spec], log_dir=tmp_path / "logs", base_env={"PYTHONPATH": str(HELPERS)}, backoff_s=0.05,
                     on_event=events.append)
    sup.start()
    try:
        def failed() -> bool:
            sup.poll()
            return bool(sup.config_errors)

        assert wait_until(failed, timeout_s=20.0), events
        time.sleep(0.5)  # several backoff periods: a restart, if any, would happen now
        for _ in range(5):
            sup.poll()
    finally:
        sup.stop(timeout_s=5.0)
    assert marker.read_text() == "1"  # started once, never restarted
    line = "misconfigured: bad configuration: bus.mode: 'sideways' is not one of ['peer', 'client', 'router']"
    assert sup.config_errors == {"misconfigured": line}
    assert not [e for e in events if "restarting" in e], events
    assert any("code 2" in e and "not restarted" in e and line in e for e in events), events


def test_error_line_prefers_the_services_own_line_from_this_start(tmp_path: Path) -> None:
    log = tmp_path / "graph.log"
    log.write_text("graph: bad configuration: from an earlier start\n")
    offset = log.stat().st_size
    with open(log, "a") as f:
        f.write('2026-01-01T00:00:00Z INFO scout.graph service up\ngraph: state file damaged; move it away\n'
                "Traceback noise after it\n\n")
    assert error_line(log, service="graph", offset_bytes=offset) == "graph: state file damaged; move it away"
    assert error_line(log, service="sim", offset_bytes=offset) == "Traceback noise after it"  # no own line: the last
    assert error_line(tmp_path / "none.log", service="graph").startswith("(log ")
