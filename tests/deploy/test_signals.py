"""SIGTERM under the containers' signal path: each service started with its compose command and environment, under
compose's ``init: true`` (docker-init/tini when installed, else ``init_shim.py``, which does the same), stopped the
way ``docker compose down`` stops it. The container's exit status is the init's: it must be 0.

Two moments: a service that is serving (its liveliness token is on the router), and a client still waiting for the
router (compose starts services and router together; ``SCOUT_BUS__OPEN_TIMEOUT_S`` is 60 there). Before the fix the
second one ignored the signal, went on retrying for the whole timeout and then exited 1 with a ConnectionError, the
one path found here by which a service exits 1 on SIGTERM (issue 16: "the graph container exited with code 1 on
SIGTERM"; no Docker engine here to replay that run)."""

from __future__ import annotations

import re
import shutil
import signal
import sys
from pathlib import Path

import pytest
import yaml

from common.bus import Node
from common.testing import REPO_ROOT, LoopbackBus, ServiceProcess, wait_until
from tests.deploy.conftest import spawn

COMPOSE = yaml.safe_load((REPO_ROOT / "compose.yaml").read_text())["services"]
SHIM = Path(__file__).resolve().parent / "init_shim.py"
SERVICES = ("sim", "perception", "graph", "planner")
# Quick variants of the compose defaults: a small render, the simulated sensor (no models to load).
FAST = {"sim": {"SCOUT_SCENARIO": "simple", "SCOUT_WIDTH": "160", "SCOUT_HEIGHT": "120"},
        "perception": {"SCOUT_BACKEND": "simulated"}}


def _defaults(value: object) -> str:
    return re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", str(value))


def _init_argv() -> list[str]:
    for name in ("docker-init", "tini"):
        path = shutil.which(name)
        if path:
            return [path, "--"]
    return [str(SHIM), "--"]


def _start(name: str, bus: LoopbackBus, tmp_path: Path) -> ServiceProcess:
    svc = COMPOSE[name]
    assert svc.get("init") is True, f"{name} runs without an init in compose.yaml"
    command = [_defaults(a) for a in svc["command"]]
    assert command[:2] == ["python", "-m"], command
    env = {k: _defaults(v) for k, v in svc["environment"].items()}
    assert env["SCOUT_BUS__MODE"] == "client"
    env.update({"SCOUT_BUS__CONNECT": bus.endpoint, "SCOUT_BUS__NAMESPACE": bus.namespace,
                "SCOUT_BUS__ROBOT": bus.robot, **FAST.get(name, {})})
    if "SCOUT_STATE_DIR" in env:
        env["SCOUT_STATE_DIR"] = str(tmp_path / f"{name}-state")
    init = _init_argv()
    argv = [*init[1:], sys.executable, *command[1:]]
    if init[0] == str(SHIM):
        return spawn([str(SHIM), *argv], name=name, log_dir=tmp_path, env=env)
    return spawn(["-c", "import os, sys; os.execv(sys.argv[1], sys.argv[1:])", init[0], *argv],
                 name=name, log_dir=tmp_path, env=env)


def _stop(proc: ServiceProcess, *, within_s: float) -> int | None:
    """SIGTERM to the init (what docker sends to PID 1); its exit status, or None if it did not exit in time."""
    proc.signal(signal.SIGTERM)
    if not wait_until(lambda: not proc.alive(), timeout_s=within_s):
        proc.stop(timeout_s=1.0)
        return None
    return proc.popen.returncode


@pytest.mark.parametrize("name", SERVICES)
def test_serving_service_exits_0_on_sigterm(name: str, bus: LoopbackBus, client: Node, tmp_path: Path) -> None:
    proc = _start(name, bus, tmp_path)
    try:
        assert not client.wait_for_services([name], timeout_s=90), proc.log_text()[-2000:]
        code = _stop(proc, within_s=10.0)  # compose's stop grace period
    finally:
        proc.stop()
    assert code == 0, proc.log_text()[-2000:]
    assert "service down" in proc.log_text()


@pytest.mark.parametrize("name", SERVICES)
def test_client_waiting_for_the_router_exits_0_on_sigterm(name: str, tmp_path: Path) -> None:
    bus = LoopbackBus()  # nothing listens on its port: the client retries, as while the router container starts
    proc = _start(name, bus, tmp_path)
    try:
        assert proc.wait_for_log("router not reachable yet", timeout_s=90), proc.log_text()[-2000:]
        code = _stop(proc, within_s=5.0)  # the compose timeout to give up on the router is 60 s
    finally:
        proc.stop()
    assert code == 0, proc.log_text()[-2000:]
    assert "stopped before serving (stopped while waiting for the router)" in proc.log_text()
    assert "Traceback" not in proc.log_text()


def _service_pid(proc: ServiceProcess) -> int | None:
    """The service process under the init (its only child), once it exists."""
    try:
        children = Path(f"/proc/{proc.popen.pid}/task/{proc.popen.pid}/children").read_text().split()
    except OSError:
        return None
    return int(children[0]) if children else None


def _importing(pid: int | None) -> bool:
    """numpy's core module is mapped: the service is inside its imports (service_main has not run yet)."""
    if pid is None:
        return False
    try:
        return "_multiarray_umath" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs /proc to see the service's libraries")
@pytest.mark.parametrize("name", SERVICES)
def test_sigterm_while_the_service_imports_exits_0(name: str, bus: LoopbackBus, tmp_path: Path) -> None:
    """A stop while the service still imports its dependencies (open3d, scipy, pybullet, onnxruntime: seconds under
    load), before service_main's handlers exist. Issue 18: the first compose-test run on a real engine saw graph and
    planner exit 143 there (compose stopped them seconds after starting them); common.early_stop fixes it."""
    proc = _start(name, bus, tmp_path)
    try:
        assert wait_until(lambda: _importing(_service_pid(proc)), timeout_s=30, period_s=0.002), \
            proc.log_text()[-2000:]
        code = _stop(proc, within_s=10.0)
    finally:
        proc.stop()
    log = proc.log_text()
    assert code == 0, log[-2000:]
    assert "Traceback" not in log, log[-2000:]
