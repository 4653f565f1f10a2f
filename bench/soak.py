"""Soak: missions back to back on one running stack, resident memory (RSS) of every service sampled over time.

The stack stays up for the whole run (the graph keeps integrating frames of the same scene, so its node count
saturates); each mission is a fresh planner mission. RSS is read from /proc every ``--sample-s`` seconds. Memory
is "flat" when the growth from the end of the warm-up missions to the end of the run stays under ``--flat-mib``.

    .venv/bin/python bench/soak.py [--missions 8] [--max-observations 10] [--warmup 2] [--width 320 --height 240]
    .venv/bin/python bench/soak.py --method lawnmower --missions 10 --max-observations 50 --warmup 2   # patrol

Mixed attack (issue 16): ``--attack-s 600`` runs missions back to back for that long while a hostile peer on the
same loopback bus sends bounded malformed and oversized traffic (``Attacker``): malformed payloads on every key a
service subscribes to and junk query requests, frames bigger than the configured camera, frames that declare huge
arrays in a few bytes, and a payload one byte over its key's limit, each at a fixed rate. Every service is configured
for the soak's camera (``SCOUT_BUS__MAX_IMAGE_WIDTH/HEIGHT``). The run passes when the last mission completes, no
service restarted, and each service's RSS at the end is within ``--within`` (10%) of its value after warm-up.

    .venv/bin/python bench/soak.py --attack-s 600 --warmup 2 --max-observations 10

Prints a table per mission and ends with one JSON line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import msgpack  # noqa: E402
import numpy as np  # noqa: E402

from common import keys as K  # noqa: E402
from common.bus import Node  # noqa: E402
from common.messages import DecodeError, decode, encode  # noqa: E402
from common.samples import sample_messages  # noqa: E402
from scout.stack import Stack, StackOptions, run_mission  # noqa: E402
from services.sim.scenario import load_scenario  # noqa: E402


def rss_mib(pid: int | None) -> float | None:
    """Resident set size of ``pid`` in MiB (None when it is gone)."""
    if pid is None:
        return None
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


class Sampler(threading.Thread):
    """Samples every service's RSS on a period until stopped; ``samples`` is [(t_s, mission, {service: MiB})]."""

    def __init__(self, stack: Stack, period_s: float) -> None:
        super().__init__(name="rss-sampler", daemon=True)
        self.stack, self.period_s = stack, period_s
        self.samples: list[tuple[float, int, dict[str, float | None]]] = []
        self.mission = 0
        self.stop = threading.Event()
        self.t0 = time.monotonic()

    def snapshot(self) -> dict[str, float | None]:
        sup = self.stack.supervisor
        assert sup is not None
        return {name: rss_mib(sup.pid(name)) for name in K.SERVICES}

    def run(self) -> None:
        while not self.stop.wait(self.period_s):
            self.samples.append((time.monotonic() - self.t0, self.mission, self.snapshot()))


# Keys some service subscribes to (the attack's targets) and the one queryable that takes a request.
ATTACKED_KEYS = (K.GOAL, K.FRAME, K.OBSERVATIONS, K.MISSION_COMMAND, K.GOAL_RESULT, K.GRAPH_UPDATE)


def malformed(key: str, rng: np.random.Generator) -> list[bytes]:
    """Payloads the decoder refuses on ``key`` (each checked here before it is sent)."""
    samples = sample_messages()
    good = encode(samples[key])
    wire = msgpack.unpackb(good, raw=False)
    first = next(k for k in wire if k not in ("schema", "type"))
    return [b"", good[: len(good) // 2], msgpack.packb([1, 2, 3]), msgpack.packb({**wire, "schema": 99}),
            msgpack.packb({**wire, "type": "NoSuchMessage"}), b"\xc6\x7f\xff\xff\xff" + b"\x00" * 16,
            b"\xdf\x7f\xff\xff\xff", b"\xd4\x05\x00", msgpack.packb({**wire, first: {"junk": True}}),
            rng.integers(0, 256, int(rng.integers(1, 512)), dtype=np.uint8).tobytes()]


class Attacker(threading.Thread):
    """A hostile peer with its own session: bounded malformed and oversized traffic until stopped.

    Per second: ``rate_hz`` malformed payloads (round robin over ``ATTACKED_KEYS`` and the payload families) and one
    junk ``graph/query`` request; every ``big_every_s``, a valid frame of ``big_size`` (over the services' camera);
    every second, a frame declaring a 2^31 x 2^31 depth in a few bytes; every ``oversize_every_s``, a payload one
    byte over ``sim/frame``'s 64 MiB limit. ``sent`` counts each family."""

    def __init__(self, node: Node, *, rate_hz: float, big_size: tuple[int, int], big_every_s: float,
                 oversize_every_s: float, seed: int = 0) -> None:
        super().__init__(name="attacker", daemon=True)
        self.node, self.rate_hz = node, rate_hz
        self.big_every_s, self.oversize_every_s = big_every_s, oversize_every_s
        self.stop = threading.Event()
        self.sent: dict[str, int] = {"malformed": 0, "junk_query": 0, "over_camera": 0, "declared_huge": 0,
                                     "over_key_limit": 0}
        rng = np.random.default_rng(seed)
        self.payloads = [(key, p) for key in ATTACKED_KEYS for p in malformed(key, rng)]
        for key, payload in self.payloads:
            spec = K.KEYS[key]
            try:
                decode(spec.message, payload)
            except DecodeError:
                continue
            raise AssertionError(f"attack payload on {key} is a valid message")
        w, h = big_size
        self.big_frame = encode(sample_messages(width=w, height=h)[K.FRAME])
        wire = msgpack.unpackb(encode(sample_messages()[K.FRAME]), raw=False)
        wire["depth"] = {**wire["depth"], "shape": [2**31, 2**31]}
        self.declared_huge = msgpack.packb(wire, use_bin_type=True)

    def run(self) -> None:
        period = 1.0 / self.rate_hz
        t0 = time.monotonic()
        next_big = t0 + self.big_every_s
        next_huge = t0 + 1.0
        next_over = t0 + self.oversize_every_s
        i = 0
        while not self.stop.is_set():
            key, payload = self.payloads[i % len(self.payloads)]
            self.node.put_raw(key, payload)
            self.sent["malformed"] += 1
            if i % max(1, int(self.rate_hz)) == 0:
                for _reply in self.node.session.get(self.node.key(K.GRAPH_QUERY), payload=payload, timeout=1.0):
                    pass
                self.sent["junk_query"] += 1
            now = time.monotonic()
            if now >= next_big:
                self.node.put_raw(K.FRAME, self.big_frame)
                self.sent["over_camera"] += 1
                next_big = now + self.big_every_s
            if now >= next_huge:
                self.node.put_raw(K.FRAME, self.declared_huge)
                self.sent["declared_huge"] += 1
                next_huge = now + 1.0
            if now >= next_over:
                self.node.put_raw(K.FRAME, b"\x00" * (K.KEYS[K.FRAME].max_bytes + 1))
                self.sent["over_key_limit"] += 1
                next_over = now + self.oversize_every_s
            i += 1
            self.stop.wait(max(0.0, t0 + i * period - time.monotonic()))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="simple")
    p.add_argument("--method", default="scout", choices=["scout", "lawnmower"],
                   help="lawnmower runs its whole sweep: a patrol of ~50 views per mission")
    p.add_argument("--missions", type=int, default=8)
    p.add_argument("--max-observations", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2, help="missions before the flatness baseline")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--sample-s", type=float, default=1.0)
    p.add_argument("--flat-mib", type=float, default=25.0, help="allowed growth after warm-up, per service")
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--attack-s", type=float, default=0.0,
                   help="mixed attack: run missions back to back this long under hostile traffic (0: no attack)")
    p.add_argument("--attack-rate-hz", type=float, default=20.0, help="malformed payloads per second")
    p.add_argument("--within", type=float, default=0.10, help="attack: allowed RSS change after warm-up (share)")
    args = p.parse_args()
    if args.attack_s <= 0 and not 0 <= args.warmup < args.missions:
        p.error("--warmup must be in [0, --missions)")
    out = args.out or Path(tempfile.mkdtemp(prefix="scout-soak-"))
    scenario = load_scenario(args.scenario)
    opts = StackOptions(scenario_path=Path(scenario.path).resolve(), vocabulary=list(scenario.vocabulary),
                        perception="simulated", out_dir=out,
                        extra_env={"sim": {"SCOUT_WIDTH": str(args.width), "SCOUT_HEIGHT": str(args.height)}})
    if args.attack_s > 0:  # a deployment configures every service for its camera: frames beyond it are refused early
        camera = {"SCOUT_BUS__MAX_IMAGE_WIDTH": str(args.width), "SCOUT_BUS__MAX_IMAGE_HEIGHT": str(args.height)}
        for name in K.SERVICES:
            opts.extra_env.setdefault(name, {}).update(camera)
    per_mission: list[dict[str, object]] = []
    t_start = time.monotonic()
    with Stack(opts, on_event=lambda msg: print(f"  ! {msg}")) as stack:
        missing = stack.wait_ready(timeout_s=90)
        if missing:
            raise SystemExit(f"services not alive: {sorted(missing)}; see {out / 'logs'}")
        sampler = Sampler(stack, args.sample_s)
        start_rss = sampler.snapshot()
        sampler.start()
        attacker: Attacker | None = None
        attack_node: Node | None = None
        if args.attack_s > 0:
            assert stack.node is not None
            logging.getLogger("scout.launcher").setLevel(logging.ERROR)  # its own rejections of the attack's updates
            peer = dataclasses.replace(stack.node.bus, mode="peer", listen=[], connect=[stack.endpoint])
            attack_node = Node("intruder", peer, handle_signals=False)
            attack_node.open()
            attacker = Attacker(attack_node, rate_hz=args.attack_rate_hz, big_size=(2 * args.width, 2 * args.height),
                                big_every_s=2.0, oversize_every_s=30.0)
            attacker.start()
            print(f"attack: {args.attack_s:.0f} s of malformed ({args.attack_rate_hz:g}/s) and oversized traffic")
        print(f"soak: {args.missions} {args.method} missions x {args.max_observations} observations"
              f" on {args.scenario}, {args.width}x{args.height}; logs in {out / 'logs'}")
        print(f"{'mission':>7} {'steps':>5} {'s':>6} {'nodes':>5}  " + "  ".join(f"{n:>10}" for n in K.SERVICES))
        print(f"{'start':>7} {'':>5} {'':>6} {'':>5}  " + "  ".join(f"{start_rss[n] or 0:>8.1f}Mi" for n in K.SERVICES))
        i = -1
        while stack.node is None or not stack.node.stopping.is_set():  # SIGTERM/SIGINT ends the run
            i += 1
            if args.attack_s > 0:
                if time.monotonic() - t_start >= args.attack_s and i > args.warmup:
                    break
            elif i >= args.missions:
                break
            sampler.mission = i + 1
            t0 = time.monotonic()
            record = run_mission(stack, method=args.method, max_observations=args.max_observations, seed=i,
                                 idle_timeout_s=90)
            last = record.statuses[-1] if record.statuses else None
            rss = sampler.snapshot()
            row = {"mission": i + 1, "finished": record.finished, "steps": last.step if last else 0,
                   "nodes": last.n_nodes if last else 0, "reason": last.reason if last else "",
                   "wall_s": round(time.monotonic() - t0, 1), "rss_mib": {k: round(v or 0, 1) for k, v in rss.items()}}
            per_mission.append(row)
            print(f"{i + 1:>7} {row['steps']:>5} {row['wall_s']:>6} {row['nodes']:>5}  "
                  + "  ".join(f"{rss[n] or 0:>8.1f}Mi" for n in K.SERVICES))
        attack_sent: dict[str, int] = {}
        if attacker is not None and attack_node is not None:
            attacker.stop.set()
            attacker.join(timeout=10)
            attack_sent = dict(attacker.sent)
            attack_node.close()
        rejected = {}
        if stack.node is not None:
            for name in K.SERVICES:
                st = stack.node.get_stats(name)
                rejected[name] = sum(v for k, v in (st.counters.items() if st else []) if k.startswith("rejected."))
        alive = {name: stack.supervisor.pid(name) is not None for name in K.SERVICES} if stack.supervisor else {}
        sampler.stop.set()
        sampler.join(timeout=5)
        restarts = {name: child.restarts for name, child in stack.supervisor.children.items()} \
            if stack.supervisor else {}
    base = per_mission[args.warmup - 1]["rss_mib"] if args.warmup else {k: round(v or 0, 1)
                                                                          for k, v in start_rss.items()}
    end = per_mission[-1]["rss_mib"]
    growth = {n: round(end[n] - base[n], 1) for n in K.SERVICES}  # type: ignore[index]
    peak = {n: round(max((s[2][n] or 0) for s in sampler.samples), 1) if sampler.samples else None
            for n in K.SERVICES}
    flat = all(g < args.flat_mib for g in growth.values())
    change = {n: round((end[n] - base[n]) / base[n], 4) if base[n] else None for n in K.SERVICES}  # type: ignore[index,operator]
    within = all(c is not None and abs(c) <= args.within for c in change.values())
    print(f"growth after warm-up ({args.warmup} missions) to the end, MiB: {growth}; peak {peak}; "
          f"flat (< {args.flat_mib} MiB): {flat}")
    result = {
        "bench": "soak", "scenario": args.scenario, "method": args.method, "missions": len(per_mission),
        "max_observations": args.max_observations, "size": f"{args.width}x{args.height}",
        "observations_total": sum(int(r["steps"]) for r in per_mission),  # type: ignore[call-overload]
        "finished": sum(bool(r["finished"]) for r in per_mission), "wall_s": round(time.monotonic() - t_start, 1),
        "rss_start_mib": {k: round(v or 0, 1) for k, v in start_rss.items()}, "rss_after_warmup_mib": base,
        "rss_end_mib": end, "rss_peak_mib": peak, "growth_after_warmup_mib": growth, "flat": flat,
        "restarts": restarts, "samples": len(sampler.samples),
    }
    if args.attack_s > 0:
        last_done = bool(per_mission[-1]["finished"])
        result.update({"attack_s": args.attack_s, "attack_sent": attack_sent, "rejected": rejected, "alive": alive,
                       "rss_change_after_warmup": change, "within": args.within,
                       "passed": last_done and within and all(alive.values()) and not any(restarts.values())})
        print(f"attack: sent {attack_sent}; rejected by service {rejected}; RSS change after warm-up {change} "
              f"(within {args.within:.0%}: {within}); last mission finished: {last_done}; alive: {alive}")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
