"""Helpers for tests and benchmarks that run real service processes on loopback.

``LoopbackBus`` picks a free port and a unique Zenoh namespace, so that tests can run in parallel without seeing
each other; ``RouterSession`` runs the hub (a router-mode session in the test process, no zenohd needed);
``start_service`` spawns ``python -m services.<name>`` connected to it and ``ServiceProcess.stop`` ends it by PID.
"""

from __future__ import annotations

import base64
import os
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from common.bus import BusConfig, free_port, open_session

REPO_ROOT = Path(__file__).resolve().parents[1]


@dataclass
class LoopbackBus:
    """One isolated loopback bus: a port for the hub, a namespace and a robot name."""

    port: int = field(default_factory=free_port)
    namespace: str = field(default_factory=lambda: f"test-{uuid.uuid4().hex[:10]}")
    robot: str = "robot0"

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def router_config(self) -> BusConfig:
        return BusConfig(mode="router", listen=[self.endpoint], robot=self.robot, namespace=self.namespace)

    def peer_config(self) -> BusConfig:
        """A session that connects to the hub (what services and test clients use)."""
        return BusConfig(mode="peer", connect=[self.endpoint], robot=self.robot, namespace=self.namespace)

    def env(self) -> dict[str, str]:
        """Environment that makes a service process join this bus."""
        return {
            "SCOUT_BUS__MODE": "peer",
            "SCOUT_BUS__CONNECT": self.endpoint,
            "SCOUT_BUS__NAMESPACE": self.namespace,
            "SCOUT_BUS__ROBOT": self.robot,
        }


class RouterSession:
    """A router-mode Zenoh session listening on the bus endpoint, closed on exit."""

    def __init__(self, bus: LoopbackBus) -> None:
        self.bus = bus
        self.session: zenoh.Session | None = None

    def __enter__(self) -> RouterSession:
        self.session = open_session(self.bus.router_config())
        return self

    def __exit__(self, *exc: object) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None


class ServiceProcess:
    """A child process started by a test; its output goes to a log file that tests can read."""

    def __init__(self, name: str, popen: subprocess.Popen[bytes], log_path: Path) -> None:
        self.name, self.popen, self.log_path = name, popen, log_path

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def wait_for_log(self, needle: str, *, timeout_s: float) -> bool:
        """Wait until ``needle`` appears in the process output (or it exits)."""
        return wait_until(lambda: needle in self.log_text() or not self.alive(), timeout_s=timeout_s) and (
            needle in self.log_text()
        )

    def signal(self, sig: int) -> None:
        if self.alive():
            os.kill(self.pid, sig)

    def stop(self, *, timeout_s: float = 8.0) -> int:
        """SIGTERM, then SIGKILL after ``timeout_s``; returns the exit code (negative: killed by a signal)."""
        if self.alive():
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(timeout=5)
        return int(self.popen.returncode)


def start_service(
    module: str,
    *,
    env: Mapping[str, str],
    args: list[str] | None = None,
    log_dir: Path | None = None,
    name: str | None = None,
) -> ServiceProcess:
    """Start ``python -m <module>`` (e.g. ``services.graph``) with extra environment, output captured to a file."""
    name = name or module.rsplit(".", 1)[-1]
    log_dir = log_dir or Path(tempfile.mkdtemp(prefix="scout-"))
    log_path = log_dir / f"{name}-{uuid.uuid4().hex[:6]}.log"
    child_env = {"OPENBLAS_NUM_THREADS": "1", **os.environ, "PYTHONUNBUFFERED": "1", **env}
    child_env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), os.environ.get("PYTHONPATH", "")]))
    with open(log_path, "wb") as out:
        popen = subprocess.Popen(
            [sys.executable, "-m", module, *(args or [])],
            env=child_env,
            stdout=out,
            stderr=subprocess.STDOUT,
            cwd=REPO_ROOT,
        )
    return ServiceProcess(name, popen, log_path)


def wait_until(predicate: Callable[[], Any], *, timeout_s: float, period_s: float = 0.05) -> bool:
    """Poll ``predicate`` until it is truthy or ``timeout_s`` passes; returns whether it became truthy."""
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(period_s)


def jsonable(raw: Any) -> Any:
    """A decoded msgpack value as JSON sees it (what the JSON Schemas describe): bin as base64 text."""
    if isinstance(raw, bytes):
        return base64.b64encode(raw).decode()
    if isinstance(raw, dict):
        return {k: jsonable(v) for k, v in raw.items()}
    if isinstance(raw, list):
        return [jsonable(v) for v in raw]
    return raw
