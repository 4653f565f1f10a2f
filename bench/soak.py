"""Soak: missions back to back on one running stack, resident memory (RSS) of every service sampled over time.

The stack stays up for the whole run (the graph keeps integrating frames of the same scene, so its node count
saturates); each mission is a fresh planner mission. RSS is read from /proc every ``--sample-s`` seconds. Memory
is "flat" when the growth from the end of the warm-up missions to the end of the run stays under ``--flat-mib``.

    .venv/bin/python bench/soak.py [--missions 8] [--max-observations 10] [--warmup 2] [--width 320 --height 240]
    .venv/bin/python bench/soak.py --method lawnmower --missions 10 --max-observations 50 --warmup 2   # patrol

Prints a table per mission and ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from common import keys as K  # noqa: E402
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
    except FileNotFoundError:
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
    args = p.parse_args()
    if not 0 <= args.warmup < args.missions:
        p.error("--warmup must be in [0, --missions)")
    out = args.out or Path(tempfile.mkdtemp(prefix="scout-soak-"))
    scenario = load_scenario(args.scenario)
    opts = StackOptions(scenario_path=Path(scenario.path).resolve(), vocabulary=list(scenario.vocabulary),
                        perception="simulated", out_dir=out,
                        extra_env={"sim": {"SCOUT_WIDTH": str(args.width), "SCOUT_HEIGHT": str(args.height)}})
    per_mission: list[dict[str, object]] = []
    t_start = time.monotonic()
    with Stack(opts, on_event=lambda msg: print(f"  ! {msg}")) as stack:
        missing = stack.wait_ready(timeout_s=90)
        if missing:
            raise SystemExit(f"services not alive: {sorted(missing)}; see {out / 'logs'}")
        sampler = Sampler(stack, args.sample_s)
        start_rss = sampler.snapshot()
        sampler.start()
        print(f"soak: {args.missions} {args.method} missions x {args.max_observations} observations"
              f" on {args.scenario}, {args.width}x{args.height}; logs in {out / 'logs'}")
        print(f"{'mission':>7} {'steps':>5} {'s':>6} {'nodes':>5}  " + "  ".join(f"{n:>10}" for n in K.SERVICES))
        print(f"{'start':>7} {'':>5} {'':>6} {'':>5}  " + "  ".join(f"{start_rss[n] or 0:>8.1f}Mi" for n in K.SERVICES))
        for i in range(args.missions):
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
    print(f"growth after warm-up ({args.warmup} missions) to the end, MiB: {growth}; peak {peak}; "
          f"flat (< {args.flat_mib} MiB): {flat}")
    result = {
        "bench": "soak", "scenario": args.scenario, "method": args.method, "missions": args.missions,
        "max_observations": args.max_observations, "size": f"{args.width}x{args.height}",
        "observations_total": sum(int(r["steps"]) for r in per_mission),  # type: ignore[call-overload]
        "finished": sum(bool(r["finished"]) for r in per_mission), "wall_s": round(time.monotonic() - t_start, 1),
        "rss_start_mib": {k: round(v or 0, 1) for k, v in start_rss.items()}, "rss_after_warmup_mib": base,
        "rss_end_mib": end, "rss_peak_mib": peak, "growth_after_warmup_mib": growth, "flat": flat,
        "restarts": restarts, "samples": len(sampler.samples),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
