"""Process supervision for the ``scout`` launcher: start services, restart the ones that die, stop them all.

Each service is a separate ``python -m services.<name>`` process (spawned, never forked, so that no Zenoh session
is inherited). Restart policy is compose's ``on-failure``: a service that exits with a non-zero code or a signal is
restarted after an exponential backoff; a clean exit (code 0) is not. Output goes to ``<log_dir>/<name>.log``.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from common.log import kv

log = logging.getLogger("scout.launcher")
REPO_ROOT = Path(__file__).resolve().parents[1]


@dataclass(kw_only=True)
class ServiceSpec:
    """How to start one service process."""

    name: str
    module: str
    env: Mapping[str, str] = field(default_factory=dict)
    args: list[str] = field(default_factory=list)
    restart: Literal["no", "on-failure"] = "on-failure"


@dataclass
class _Child:
    spec: ServiceSpec
    popen: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    next_start_s: float = 0.0
    started_s: float = 0.0
    failed: bool = False


class Supervisor:
    """Starts, watches and stops a set of service processes. Call ``poll()`` regularly from the main loop."""

    def __init__(
        self,
        specs: list[ServiceSpec],
        *,
        log_dir: Path,
        base_env: Mapping[str, str] | None = None,
        backoff_s: float = 0.5,
        max_backoff_s: float = 10.0,
        max_restarts: int = 20,
        on_event: Callable[[str], None] | None = None,
    ) -> None:
        self.children = {s.name: _Child(s) for s in specs}
        self.log_dir = log_dir
        self.base_env = dict(os.environ if base_env is None else base_env)
        self.backoff_s, self.max_backoff_s, self.max_restarts = backoff_s, max_backoff_s, max_restarts
        self.on_event = on_event or (lambda _msg: None)
        self.log_dir.mkdir(parents=True, exist_ok=True)

    def _spawn(self, child: _Child) -> None:
        spec = child.spec
        env = {**self.base_env, "PYTHONUNBUFFERED": "1", **spec.env}
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), self.base_env.get("PYTHONPATH", "")]))
        with open(self.log_dir / f"{spec.name}.log", "ab") as out:
            child.popen = subprocess.Popen(
                [sys.executable, "-m", spec.module, *spec.args],
                env=env,
                stdout=out,
                stderr=subprocess.STDOUT,
                cwd=REPO_ROOT,
                start_new_session=True,  # Ctrl-C in the terminal reaches the launcher only; it stops children itself
            )
        child.started_s = time.monotonic()
        log.info("service started", extra=kv(service=spec.name, pid=child.popen.pid, restarts=child.restarts))

    def start(self) -> None:
        for child in self.children.values():
            self._spawn(child)

    def pid(self, name: str) -> int | None:
        popen = self.children[name].popen
        return popen.pid if popen is not None and popen.poll() is None else None

    def poll(self) -> None:
        """Notice exited services and restart them per policy, with backoff."""
        now = time.monotonic()
        for child in self.children.values():
            if child.failed:
                continue
            if child.popen is None:
                if now >= child.next_start_s:
                    self._spawn(child)
                continue
            code = child.popen.poll()
            if code is None:
                continue
            name = child.spec.name
            child.popen = None
            if code == 0 or child.spec.restart == "no":
                self.on_event(f"{name} exited with code {code}")
                child.failed = True  # a clean exit is final, as under compose's on-failure policy
                continue
            if child.restarts >= self.max_restarts:
                child.failed = True
                self.on_event(f"{name} exited with code {code}; restart limit {self.max_restarts} reached, giving up")
                log.error("service given up", extra=kv(service=name, code=code))
                continue
            # Reset the backoff when the service had run for a while: it was a crash, not a crash loop.
            ran_s = now - child.started_s
            delay = self.backoff_s if ran_s > 30 else min(self.max_backoff_s, self.backoff_s * 2**child.restarts)
            child.restarts += 1
            child.next_start_s = now + delay
            self.on_event(f"{name} died (code {code}); restarting in {delay:.1f} s (restart {child.restarts})")
            log.warning("service died, restarting", extra=kv(service=name, code=code, delay_s=delay))

    def stop(self, *, timeout_s: float = 8.0) -> dict[str, int | None]:
        """SIGTERM every service, SIGKILL those still running after ``timeout_s``; returns exit codes."""
        for child in self.children.values():
            child.failed = True  # no restarts while stopping
            if child.popen is not None and child.popen.poll() is None:
                child.popen.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        codes: dict[str, int | None] = {}
        for name, child in self.children.items():
            if child.popen is None:
                codes[name] = None
                continue
            try:
                codes[name] = child.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("service ignored SIGTERM, killing", extra=kv(service=name, pid=child.popen.pid))
                child.popen.kill()
                codes[name] = child.popen.wait(timeout=5)
        return codes
