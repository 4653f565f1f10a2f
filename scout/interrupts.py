"""SIGINT/SIGTERM for the launcher commands (``scout run``, ``scout eval``, ``scout up``).

The launcher's services run in their own sessions, so a Ctrl-C in the terminal reaches only the launcher; it must
stop them itself and say that the run did not finish. ``SignalWatch`` records the first signal and runs the
callbacks registered for it (stop the running stack at once; on a second signal, kill the services without
waiting). The command then raises ``InterruptedRunError`` where the run can be abandoned cleanly, and exits with
``128 + signal number`` (130 for SIGINT, 143 for SIGTERM), as a shell expects of an interrupted program.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from types import FrameType
from typing import Any

HANDLED = (signal.SIGINT, signal.SIGTERM)


class InterruptedRunError(Exception):
    """The run was stopped by a signal; nothing it was doing may be counted as done."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(f"interrupted by {self.signal_name}")

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        """The shell's convention for a program ended by a signal: 128 + its number."""
        return 128 + self.signum


class SignalWatch:
    """Context manager: while inside, SIGINT/SIGTERM are recorded (``signum``) instead of raising
    ``KeyboardInterrupt`` at an arbitrary point; ``on_signal`` callbacks run from the handler with the count of
    signals so far (1 = stop now, 2 or more = the user insists). Installs nothing off the main thread."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.count = 0
        self._callbacks: list[Callable[[int], None]] = []
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> SignalWatch:
        if threading.current_thread() is threading.main_thread():
            for sig in HANDLED:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, previous in self._previous.items():
            signal.signal(sig, previous)
        self._previous.clear()

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        # Runs on the main thread between two bytecodes: only set flags and call the short callbacks (no printing:
        # a write to stdout interrupted by a handler that writes to stdout raises "reentrant call").
        self.count += 1
        if self.signum is None:
            self.signum = signum
        for callback in list(self._callbacks):
            callback(self.count)

    def on_signal(self, callback: Callable[[int], None]) -> Callable[[], None]:
        """Register ``callback(count)``; returns a function that unregisters it."""
        self._callbacks.append(callback)
        return lambda: self._callbacks.remove(callback) if callback in self._callbacks else None

    @property
    def interrupted(self) -> bool:
        return self.signum is not None

    def check(self) -> None:
        """Raise ``InterruptedRunError`` if a signal has arrived."""
        if self.signum is not None:
            raise InterruptedRunError(self.signum)
