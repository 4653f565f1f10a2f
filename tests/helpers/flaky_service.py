"""A stand-in service for launcher tests: joins the bus, then dies or runs as its environment says."""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from common.bus import BusConfig, Node
from common.config import load_config


@dataclass(kw_only=True)
class FlakyConfig:
    bus: BusConfig = field(default_factory=BusConfig)


def main() -> int:
    marker = Path(os.environ["FLAKY_MARKER"])  # test-harness knob, not service configuration
    runs = int(marker.read_text()) + 1 if marker.exists() else 1
    marker.write_text(str(runs))
    cfg = load_config(FlakyConfig)
    with Node("flaky", cfg.bus) as node:
        if runs <= int(os.environ.get("FLAKY_CRASHES", "0")):
            time.sleep(0.3)
            os._exit(3)  # a crash: no cleanup, non-zero code
        node.spin()
    return 0


if __name__ == "__main__":
    sys.exit(main())
