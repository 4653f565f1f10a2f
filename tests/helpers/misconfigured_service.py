"""A stand-in service for launcher tests: fails the way ``common.service`` does on a bad configuration (one line on
stderr, exit code 2), counting its starts in a marker file so that a test can see whether it was restarted."""

from __future__ import annotations

import os
import sys
from pathlib import Path


def main() -> int:
    marker = Path(os.environ["MISCONFIGURED_MARKER"])  # test-harness knob, not service configuration
    marker.write_text(str(int(marker.read_text()) + 1 if marker.exists() else 1))
    print("some start-up chatter")
    print("misconfigured: bad configuration: bus.mode: 'sideways' is not one of ['peer', 'client', 'router']",
          file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
