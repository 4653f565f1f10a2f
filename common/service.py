"""The entry point every service shares: ``python -m services.<name> [--config PATH]``.

Parses ``--config``, builds the service's typed config (``common.config``), sets up logging and runs the service.
A bad configuration, or one of the service's own ``fatal`` errors (a bad scene or map file, say), ends the process
with exit code 2 and one clear line on stderr, as a supervisor or compose expects from a misconfigured service.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable
from typing import Any, TypeVar

from common.config import ConfigError, load_config
from common.log import kv, setup_logging

C = TypeVar("C")


def service_main(
    name: str,
    config_cls: type[C],
    run: Callable[[C], Any],
    *,
    argv: list[str] | None = None,
    description: str = "",
    fatal: tuple[type[BaseException], ...] = (),
) -> None:
    """Parse arguments, load ``config_cls``, configure logging and call ``run(cfg)``; exit 2 on bad input."""
    parser = argparse.ArgumentParser(prog=f"python -m services.{name}", description=description or None)
    parser.add_argument("--config", help=f"YAML or JSON file with {config_cls.__name__} fields")
    args = parser.parse_args(argv)
    try:
        cfg = load_config(config_cls, path=args.config)
    except ConfigError as exc:
        print(f"{name}: bad configuration: {exc}", file=sys.stderr)
        sys.exit(2)
    setup_logging(name, level=getattr(cfg, "log_level", "INFO"), json_lines=getattr(cfg, "log_json", False))
    try:
        run(cfg)
    except fatal as exc:
        logging.getLogger(f"scout.{name}").error("cannot start", extra=kv(error=str(exc)))
        print(f"{name}: {exc}", file=sys.stderr)
        sys.exit(2)
