"""A stop during a service's imports exits 0: the first thing each ``services/<name>/__main__.py`` does.

``common.service.service_main`` turns SIGTERM/SIGINT into a clean exit from the moment it runs; before it, the
interpreter imports the service (open3d, scipy, pybullet, onnxruntime: seconds on a loaded 2-core machine), and a
signal then would end the process by its default action: exit -15, 143 under the container's init. That is what
``docker compose`` saw when it stopped graph and planner right after starting them (issue 18's first compose-test
run). This module imports nothing but ``os``, ``signal`` and ``sys``, so that it can be installed before anything
heavy.
"""

from __future__ import annotations

import os
import signal
import sys
from typing import Any

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


def _stopped(signum: int, _frame: Any) -> None:
    print(f"stopped during start-up ({signal.Signals(signum).name} while importing)", file=sys.stderr, flush=True)
    # Not SystemExit: raised inside an extension module's own import (numpy importing the datetime capsule) it
    # came back as an ImportError with a traceback and exit 1. Nothing is open yet, so nothing is lost.
    os._exit(0)


def install() -> None:
    """SIGTERM/SIGINT until ``service_main`` takes over: exit 0 at once (nothing is serving, nothing to close)."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, _stopped)
