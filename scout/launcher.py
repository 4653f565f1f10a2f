"""Process supervision for the ``scout`` launcher: start services, restart the ones that die, stop them all.

Each service is a separate ``python -m services.<name>`` process (spawned, never forked, so that no Zenoh session
is inherited). Restart policy is compose's ``on-failure``, for crashes only: a service that dies of a signal or
exits with a non-zero code is restarted after an exponential backoff; a clean exit (code 0) is not, and neither is
exit code 2, which every service uses for a bad configuration or input file (``common.service``): restarting it
would only fail again. Such a service is recorded in ``Supervisor.config_errors`` with its own error line, for the
launcher to print and stop on. Output goes to ``<log_dir>/<name>.log``.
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
CONFIG_ERROR_EXIT_CODE = 2  # common.service: bad configuration or input file; final, never restarted
_ERROR_TAIL_BYTES = 64 * 1024  # how much of a failed service's log is searched for its error line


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
    log_offset_bytes: int = 0  # size of the log file when this process was started: its own output follows


def error_line(log_path: Path, *, service: str, offset_bytes: int = 0) -> str:
    """The line a failed service printed about why it failed: its last ``<service>: ...`` line (what
    ``common.service`` prints on exit code 2), else its last non-empty line; "" when the log has nothing."""
    try:
        with open(log_path, "rb") as f:
            f.seek(max(offset_bytes, f.seek(0, 2) - _ERROR_TAIL_BYTES))
            lines = [ln.strip() for ln in f.read().decode(errors="replace").splitlines() if ln.strip()]
    except OSError as exc:
        return f"(log {log_path} unreadable: {exc.strerror})"
    own = [ln for ln in lines if ln.startswith(f"{service}: ")]
    return (own or lines or [""])[-1]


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
        self.config_errors: dict[str, str] = {}  # service -> its error line, for services that exited with code 2
        self.log_dir.mkdir(parents=True, exist_ok=True)

    def log_path(self, name: str) -> Path:
        """The log file of service ``name``."""
        return self.log_dir / f"{name}.log"

    def _spawn(self, child: _Child) -> None:
        spec = child.spec
        env = {**self.base_env, "PYTHONUNBUFFERED": "1", **spec.env}
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), self.base_env.get("PYTHONPATH", "")]))
        with open(self.log_path(spec.name), "ab") as out:
            child.log_offset_bytes = out.tell()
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
            if code == CONFIG_ERROR_EXIT_CODE:
                child.failed = True
                line = error_line(self.log_path(name), service=name, offset_bytes=child.log_offset_bytes)
                self.config_errors[name] = line
                self.on_event(f"{name} exited with code 2 (bad configuration or input; not restarted): {line}")
                log.info("service misconfigured, not restarted", extra=kv(service=name, error=line))
                continue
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

    def kill(self) -> None:
        """SIGKILL every running service now (a second Ctrl-C: the user will not wait for a clean stop)."""
        for child in self.children.values():
            child.failed = True
            if child.popen is not None and child.popen.poll() is None:
                log.warning("killing service", extra=kv(service=child.spec.name, pid=child.popen.pid))
                child.popen.kill()
