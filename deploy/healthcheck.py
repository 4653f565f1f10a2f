"""Container healthcheck: exit 0 when the named services' liveliness tokens are on the bus, 1 otherwise.

    python deploy/healthcheck.py sim [perception ...]     # compose: healthcheck.test

It joins the bus the way the service does (``SCOUT_BUS__*`` from the environment, so the secured profile's
certificates and password apply) but always as a short-lived ``client`` that declares nothing: it only asks the
router for ``scout/<robot>/alive/<service>``. A service that is alive but wedged still holds its token; the
token proves the process is up and connected to the router, which is what restart policies and ``depends_on``
need. Equivalent to ``scout bus status`` listing the service, without a token of its own.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field

from common import keys as K
from common.bus import BusConfig, open_session
from common.config import ConfigError, load_config


@dataclass(kw_only=True)
class HealthConfig:
    """Only the bus section of a service's configuration is read (other SCOUT_* variables are ignored)."""

    bus: BusConfig = field(default_factory=lambda: BusConfig(connect=["tcp/127.0.0.1:7447"]))


def alive(bus: BusConfig, services: list[str], *, timeout_s: float) -> set[str]:
    """The subset of ``services`` whose liveliness token the router reports."""
    prefix = K.alive_key(bus.robot, "")
    found: set[str] = set()
    session = open_session(bus)
    try:
        for reply in session.liveliness().get(K.alive_key(bus.robot, "*"), timeout=timeout_s):
            if reply.ok is not None:
                found.add(str(reply.ok.key_expr)[len(prefix):])
    finally:
        session.close()
    return found & set(services)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="healthcheck", description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("services", nargs="+")
    p.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for the router's answer")
    args = p.parse_args(argv)
    try:
        # Environment as the service sees it; only SCOUT_BUS__* names fields of HealthConfig, the rest is ignored.
        cfg = load_config(HealthConfig, overrides={"bus": {"mode": "client", "listen": [], "open_timeout_s": 0.0}})
        found = alive(cfg.bus, args.services, timeout_s=args.timeout)
    except (ConfigError, ConnectionError) as exc:
        print(f"unhealthy: {exc}", file=sys.stderr)
        return 1
    missing = sorted(set(args.services) - found)
    if missing:
        print(f"unhealthy: no liveliness token for {missing} on robot {cfg.bus.robot}", file=sys.stderr)
        return 1
    print(f"healthy: {sorted(found)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
