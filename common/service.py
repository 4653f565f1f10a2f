"""The entry point every service shares: ``python -m services.<name> [--config PATH]``.

Parses ``--config``, builds the service's typed config (``common.config``), sets up logging and runs the service.
A bad configuration, or one of the service's own ``fatal`` errors (a bad scene or map file, say), ends the process
with exit code 2 and one clear line on stderr, as a supervisor or compose expects from a misconfigured service.

Exit codes on SIGTERM/SIGINT (what ``docker compose down`` sends, through the container's init): 0, wherever the
signal lands after this function starts. Before the service's ``Node`` is open (loading the config, building the
world, loading models, waiting for the router) the signal abandons start-up at once (``ServiceStopped``); once the
node is open its own handler turns the signal into ``node.stopping`` and the service closes its session and
returns. A signal during the interpreter's imports, before this function runs, is handled by
``common.early_stop``, which each ``services/<name>/__main__.py`` installs first: exit 0 as well.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any, TypeVar

from common.bus import ServiceStopped
from common.config import ConfigError, load_config
from common.log import kv, setup_logging

C = TypeVar("C")
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


def _stop_during_start_up(signum: int, _frame: Any) -> None:
    raise ServiceStopped(f"{signal.Signals(signum).name} during start-up")


def service_main(
    name: str,
    config_cls: type[C],
    run: Callable[[C], Any],
    *,
    argv: list[str] | None = None,
    description: str = "",
    fatal: tuple[type[BaseException], ...] = (),
) -> None:
    """Parse arguments, load ``config_cls``, configure logging and call ``run(cfg)``; exit 2 on bad input, 0 when
    stopped by SIGTERM/SIGINT at any point."""
    main_thread = threading.current_thread() is threading.main_thread()
    previous = {sig: signal.signal(sig, _stop_during_start_up) for sig in STOP_SIGNALS} if main_thread else {}
    try:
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
    except ServiceStopped as exc:
        # Nothing was serving yet: nothing to hand over. Logging may not be set up yet, so stderr too.
        logging.getLogger(f"scout.{name}").info("stopped before serving", extra=kv(reason=str(exc)))
        print(f"{name}: stopped before serving ({exc})", file=sys.stderr)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
