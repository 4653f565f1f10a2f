"""A stand-in service for the deployment tests (the real services may not run here): a ``Node`` named ``--name``
that publishes a sample message on each ``--publish`` key every ``--period`` seconds and serves each ``--serve`` key,
with bus settings from SCOUT_BUS__* like a real service. Goals carry ``--tag`` in ``reason``.

    python tests/deploy/fake_service.py --name planner --publish planner/goal --tag robot0
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from dataclasses import dataclass, field
from typing import Any

from common import keys as K
from common.bus import BusConfig, Node
from common.config import load_config
from common.log import setup_logging
from common.samples import sample_messages


@dataclass(kw_only=True)
class FakeConfig:
    bus: BusConfig = field(default_factory=BusConfig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--name", required=True)
    p.add_argument("--publish", action="append", default=[])
    p.add_argument("--serve", action="append", default=[])
    p.add_argument("--tag", default="")
    p.add_argument("--period", type=float, default=0.1)
    args = p.parse_args(argv)
    setup_logging(args.name, level="INFO")
    cfg = load_config(FakeConfig)
    samples = sample_messages()
    samples[K.GOAL] = dataclasses.replace(samples[K.GOAL], reason=args.tag)
    with Node(args.name, cfg.bus) as node:
        pubs = [(node.publisher(key), samples[key]) for key in args.publish]
        for key in args.serve:
            node.queryable(key, lambda _req, key=key: samples[key])

        def tick() -> Any:
            for pub, msg in pubs:
                pub.put(msg)

        print(f"fake {args.name} up on robot {cfg.bus.robot}", flush=True)
        node.spin(tick=tick, period_s=args.period)
    return 0


if __name__ == "__main__":
    sys.exit(main())
