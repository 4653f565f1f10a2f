"""What compose's ``init: true`` puts at PID 1 (docker-init, i.e. tini), reduced to the part a stop exercises:
start the command as a child, forward SIGTERM/SIGINT/SIGHUP/SIGQUIT to it, and exit with its exit status (128 + N
when a signal N ended it). The tests use the real ``docker-init``/``tini`` instead when one is on PATH.

    python tests/deploy/init_shim.py -- python -m services.graph
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys

FORWARDED = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP, signal.SIGQUIT)


def main(argv: list[str]) -> int:
    if argv[:1] == ["--"]:
        argv = argv[1:]
    if not argv:
        print("usage: init_shim.py -- COMMAND [ARG...]", file=sys.stderr)
        return 2
    child = subprocess.Popen(argv)

    def forward(signum: int, _frame: object) -> None:
        try:
            os.kill(child.pid, signum)
        except ProcessLookupError:
            pass  # already gone: its status is collected below, as tini does ("child was dead")

    for sig in FORWARDED:
        signal.signal(sig, forward)
    code = child.wait()
    return 128 - code if code < 0 else code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
