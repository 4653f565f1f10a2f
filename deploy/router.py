"""A Zenoh router as a plain Python process, for hosts and tests without ``zenohd`` (same wire protocol).

    python deploy/router.py --listen tcp/0.0.0.0:7447
    python deploy/router.py --config deploy/zenoh/router-secure.json5 --cfg 'listen/endpoints=["tls/127.0.0.1:7448"]'

``--config`` reads a zenohd configuration file (JSON5/YAML); each ``--cfg KEY=JSON`` then overrides one key, like
zenohd's ``--cfg KEY:VALUE``. Multicast scouting is always off. Prints ``router up ...`` once listening and exits
cleanly on SIGTERM/SIGINT. Only ``eclipse-zenoh`` is needed.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

import zenoh


def build_config(args: argparse.Namespace) -> zenoh.Config:
    """The router's ``zenoh.Config`` from ``--config``, ``--listen`` and ``--cfg``."""
    conf = zenoh.Config.from_file(args.config) if args.config else zenoh.Config()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if args.listen:
        conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    for item in args.cfg:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"router: --cfg wants KEY=JSON, got {item!r}")
        conf.insert_json5(key, value)
    return conf


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="router", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--config", default="", help="zenohd configuration file")
    p.add_argument("--listen", action="append", default=[], help="endpoint, e.g. tcp/0.0.0.0:7447 (repeatable)")
    p.add_argument("--cfg", action="append", default=[], help="KEY=JSON override (repeatable)")
    args = p.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        conf = build_config(args)
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        print(f"router: cannot start: {exc}", file=sys.stderr, flush=True)
        return 2
    try:
        listen = json.loads(conf.get_json("listen/endpoints"))
        print(f"router up zid={session.info.zid()} config={args.config or '-'} listen={listen}", flush=True)
        while not stop.wait(0.2):
            pass
    finally:
        session.close()
    print("router down", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
