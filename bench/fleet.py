"""Fleets on one router: 1, 2, 4 and 8 robots, each with its own four services, sharing one router process.

Every robot is a ``scout.stack.Stack`` (sim, perception ``simulated``, graph, planner: four processes) started with
``router=`` as clients of ONE router process (``deploy/router.py``) on 127.0.0.1, multicast scouting off, under its
own robot name (``scout/<robot>/...``) in a namespace unique to the run. Each robot runs one SCOUT mission with a
fixed observation cap. Then a **mesh**: two router processes connected to each other (the second one's connect
endpoint is the first one's listener), robots split across them, and each robot's perception and graph on the other
router than its sim and planner, so that every frame, observation and graph update crosses the router-to-router
link (the multi-host layout of docs/deployment.md, perception on an edge host).

Figures, per robot count:

- **per-step latency** (median, p95 over every step of every robot): ``MissionStatus.stamp_s`` of step k (the
  planner closes the step, right after it received and took in the graph update of the step's frame) minus the
  frame's ``stamp_s`` (the sim stamps it after rendering, just before publishing it; the graph update carries that
  stamp, which is how the launcher matches it). It covers: the frame through the router to perception, detection,
  the observations through the router to the graph, integration, the update through the router to the planner, its
  decoding. It excludes the drive wait, rendering and the planner's choice of the next goal. Both stamps are
  ``time.time()`` on this host. A step whose latest graph update at the launcher is older than the step's goal (a
  refused goal; an update that reached the launcher after the status) gives no sample (``skipped``).
  ``goal_to_step`` (reported beside it): the step's status stamp minus its goal's stamp minus the drive time
  (both stamps the planner's: adds rendering and the goal's trip to the sim).
- **router CPU**: the router process's CPU seconds (user + system, /proc/<pid>/stat) over the wall time of the
  mission phase (a fraction of one core), and per step of the fleet.
- **RSS**: each service process's peak resident set size (/proc/<pid>/status VmRSS, sampled every 0.5 s) during
  the missions, mean over the robots (and the largest), MiB.
- **CPU per step**: each service's CPU seconds during the missions over the fleet's steps, ms (what a step costs,
  whatever else the machine runs: flat across robot counts means the bus adds no per-step work as the fleet grows).
- **CPU context**: the machine's busy cores during the missions (/proc/stat) and how much of it was not this
  bench's processes (other work on the machine: the latencies are then upper bounds).

**Paced and unpaced.** Unpaced, every sim teleports at once and each robot's four services compute back to back:
8 robots x 4 services on a 2-core machine is CPU-bound by construction and the latency grows with the robots for
want of cores, not of the bus. A real base drives for seconds between views: ``--drive-time-s`` (the sim's
``drive_time_s``, a wait before each goal's move and render) paces every robot like that, so that the per-step
latency measures contention on the bus and the router. Both are run for every robot count and reported separately
(``paced`` with the drive time, ``unpaced`` with 0). Paced missions start staggered over one drive time (robot i
after i/N of it): robots of a fleet are not in lockstep (``--no-stagger``: all at once, the worst case).

Bounded: every wait has a timeout (start-up, each mission, the router's start), every process (routers by pid;
services through their Stack's supervisor) is stopped on exit, on an error and on Ctrl-C/SIGTERM (checked: none
left after a SIGINT mid-run). Default run (6 observations per mission, for every robot count; the 1-robot p95 is then
about the largest of 6): 430 s on the 2-core development machine under a load average of 14-24 from other work,
about 11 GiB of memory at 8 robots. Figures and their caveats: docs/deployment.md, "Fleets".

    .venv/bin/python bench/fleet.py [--robots 1,2,4,8] [--observations 6] [--drive-time-s 3] [--scenario simple]
                                    [--mesh-robots 2] [--no-unpaced] [--out out/bench-fleet]

Prints a table and ends with one JSON line (``paced``/``unpaced``: robot count -> figures; ``mesh``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from bench.soak import rss_mib  # noqa: E402
from common import keys as K  # noqa: E402
from common.bus import free_port  # noqa: E402
from common.log import setup_logging  # noqa: E402
from scout.cli import _scenario  # noqa: E402
from scout.stack import MissionRecord, Stack, StackOptions, run_mission  # noqa: E402

ROUTER_SCRIPT = REPO / "deploy" / "router.py"
CLOCK_TICKS_PER_S = os.sysconf("SC_CLK_TCK")
SAMPLE_PERIOD_S = 0.5


class StopRequestedError(Exception):
    """SIGINT/SIGTERM: unwind, stopping every process this bench started."""


# -- /proc readings ---------------------------------------------------------------------------------------------------
def cpu_s(pid: int | None) -> float | None:
    """CPU seconds (user + system) used so far by ``pid``; None when it is gone."""
    if pid is None:
        return None
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    fields = text[text.rindex(")") + 2:].split()  # after "pid (comm) ": field 3 (state) is fields[0]
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS_PER_S  # utime, stime: fields 14 and 15


def machine_busy_s() -> tuple[float, float]:
    """(busy CPU seconds of all cores, total CPU seconds of all cores) since boot, from /proc/stat."""
    values = [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    idle = values[3] + values[4]  # idle + iowait
    total = sum(values[:8])  # without guest time, which is already in user
    return (total - idle) / CLOCK_TICKS_PER_S, total / CLOCK_TICKS_PER_S


# -- router processes -------------------------------------------------------------------------------------------------
class Router:
    """``deploy/router.py`` as its own process (so that its CPU can be measured), stopped by pid on exit."""

    def __init__(self, *, log_path: Path, connect: list[str] | None = None, start_timeout_s: float = 30.0) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.connect = connect or []
        self.log_path = log_path
        self.start_timeout_s = start_timeout_s
        self.popen: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> Router:
        args = [sys.executable, str(ROUTER_SCRIPT), "--listen", self.endpoint]
        if self.connect:
            # Router to router: this one dials the other's listener; Zenoh routes between them (multicast off).
            args += ["--cfg", f"connect/endpoints={json.dumps(self.connect)}"]
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "wb") as out:
            self.popen = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, cwd=REPO,
                                          start_new_session=True)  # Ctrl-C reaches the bench; it stops the router
        deadline = time.monotonic() + self.start_timeout_s
        while "router up" not in self.log_path.read_text(errors="replace"):
            if self.popen.poll() is not None or time.monotonic() > deadline:
                text = self.log_path.read_text(errors="replace")
                self.__exit__()
                raise RuntimeError(f"router did not start within {self.start_timeout_s:.0f} s:\n{text}")
            time.sleep(0.1)
        return self

    @property
    def pid(self) -> int | None:
        return self.popen.pid if self.popen is not None and self.popen.poll() is None else None

    def __exit__(self, *exc: object) -> None:
        if self.popen is None or self.popen.poll() is not None:
            return
        self.popen.send_signal(signal.SIGTERM)
        try:
            self.popen.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait(timeout=5)


# -- one fleet run ----------------------------------------------------------------------------------------------------
@dataclass
class RobotPlan:
    """One robot of a run: its name, the router of its sim/planner/launcher and (mesh) of perception/graph."""

    name: str
    router: str
    edge_router: str = ""  # perception and graph connect here when set (the mesh's cross-router layout)
    start_delay_s: float = 0.0


@dataclass
class Sampler:
    """Samples every service's RSS (peak per process) while the missions run."""

    pids: dict[tuple[str, str], int]  # (robot, service) -> pid
    peak_rss_mib: dict[tuple[str, str], float] = field(default_factory=dict)
    stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        while not self.stop.wait(SAMPLE_PERIOD_S):
            self.sample()

    def sample(self) -> None:
        for key, pid in self.pids.items():
            rss = rss_mib(pid)
            if rss is not None:
                self.peak_rss_mib[key] = max(rss, self.peak_rss_mib.get(key, 0.0))


def step_samples(record: MissionRecord, *, drive_time_s: float) -> tuple[list[float], list[float], int]:
    """(frame-to-step latencies, goal-to-step latencies minus the drive, skipped steps), in ms, one per goal."""
    frame_ms: list[float] = []
    goal_ms: list[float] = []
    skipped = 0
    seen: set[int] = set()
    for status, graph in zip(record.statuses, record.graphs, strict=True):
        goal = status.goal
        if goal is None or goal.goal_id in seen:
            continue  # the "started" status, or a repeated status of a step already counted (the final one)
        seen.add(goal.goal_id)
        if graph is None or not goal.stamp_s < graph.stamp_s <= status.stamp_s:
            skipped += 1
            continue
        frame_ms.append(1e3 * (status.stamp_s - graph.stamp_s))
        goal_ms.append(1e3 * (status.stamp_s - goal.stamp_s - drive_time_s))
    return frame_ms, goal_ms, skipped


def _pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 1) if values else None


def _event_printer(robot: str) -> Callable[[str], None]:
    """The launcher's events of one robot (a service that died and was restarted, ...), on stderr."""
    def show(msg: str) -> None:
        print(f"  [{robot}] {msg}", file=sys.stderr, flush=True)
    return show


@contextlib.contextmanager
def _stacks(plans: list[RobotPlan], *, args: argparse.Namespace, namespace: str, drive_time_s: float,
            out_dir: Path, exit_codes: dict[str, int | None]) -> Iterator[list[Stack]]:
    """Enter one Stack per robot; on exit stop them all at once (SIGTERM to every service, in parallel) and fill
    ``exit_codes`` (``robot/service`` -> exit code; -9: it ignored SIGTERM for 8 s and was killed)."""
    scenario_path, vocabulary = _scenario(args.scenario)
    stacks: list[Stack] = []
    try:
        for plan in plans:
            extra: dict[str, dict[str, str]] = {"sim": {"SCOUT_DRIVE_TIME_S": str(drive_time_s)}}
            if plan.edge_router:
                for svc in ("perception", "graph"):
                    extra[svc] = {"SCOUT_BUS__CONNECT": plan.edge_router}
            opts = StackOptions(scenario_path=scenario_path, vocabulary=vocabulary, perception="simulated",
                                seed=args.seed, robot=plan.name, namespace=namespace, router=plan.router,
                                out_dir=out_dir / plan.name, log_level="WARNING", extra_env=extra)
            stack = Stack(opts, on_event=_event_printer(plan.name), handle_signals=False, stop_timeout_s=8.0)
            stack.__enter__()
            stacks.append(stack)
        yield stacks
    finally:
        for stack in stacks:
            if stack.node is not None:
                stack.node.stopping.set()  # ends every run_mission loop still following its status stream
        threads = [threading.Thread(target=stack.__exit__, daemon=True) for stack in stacks]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=20.0)  # Supervisor.stop kills after 8 s; this only bounds a stuck session close
        for stack in stacks:
            if stack.supervisor is not None:
                for name, child in stack.supervisor.children.items():
                    exit_codes[f"{stack.opts.robot}/{name}"] = None if child.popen is None else child.popen.poll()


def run_fleet(plans: list[RobotPlan], routers: list[Router], *, args: argparse.Namespace, drive_time_s: float,
              observations: int, label: str, out_dir: Path) -> dict[str, Any]:
    """Start every robot of ``plans`` on the running ``routers``, run one mission each, return the figures."""
    namespace = f"fleet-{uuid.uuid4().hex[:8]}"
    t_start = time.monotonic()
    exit_codes: dict[str, int | None] = {}
    with _stacks(plans, args=args, namespace=namespace, drive_time_s=drive_time_s, out_dir=out_dir,
                 exit_codes=exit_codes) as stacks:
        deadline = time.monotonic() + args.start_timeout_s
        for stack in stacks:
            missing = stack.wait_ready(timeout_s=max(1.0, deadline - time.monotonic()))
            if missing:
                raise RuntimeError(f"{label}: {stack.opts.robot}: services not alive after {args.start_timeout_s:.0f}"
                                   f" s: {sorted(missing)} (logs in {stack.opts.out_dir / 'logs'})")
        startup_s = time.monotonic() - t_start
        pids = {(s.opts.robot, name): pid for s in stacks for name in K.SERVICES
                if s.supervisor is not None and (pid := s.supervisor.pid(name)) is not None}
        sampler = Sampler(pids)
        records: dict[str, MissionRecord] = {}
        errors: dict[str, str] = {}

        def mission(stack: Stack, delay_s: float, seed: int) -> None:
            assert stack.node is not None
            if stack.node.stopping.wait(delay_s):
                return
            try:
                records[stack.opts.robot] = run_mission(stack, method="scout", max_observations=observations,
                                                        seed=seed, idle_timeout_s=max(60.0, 3 * drive_time_s + 60.0))
            except Exception as exc:  # e.g. ServiceConfigError from Stack.poll: reported with the run's figures
                errors[stack.opts.robot] = f"{type(exc).__name__}: {exc}"

        threads = [threading.Thread(target=mission, args=(s, p.start_delay_s, args.seed + i), daemon=True,
                                    name=f"mission-{p.name}")
                   for i, (s, p) in enumerate(zip(stacks, plans, strict=True))]
        service_cpu0 = {key: cpu_s(pid) for key, pid in pids.items()}
        router_cpu0 = [cpu_s(r.pid) for r in routers]
        ours = [*pids.values(), *(r.pid for r in routers if r.pid), os.getpid()]
        ours_cpu0 = sum(c for p in ours if (c := cpu_s(p)) is not None)
        busy0, total0 = machine_busy_s()
        t0 = time.monotonic()
        sampler_thread = threading.Thread(target=sampler.run, daemon=True, name="rss-sampler")
        sampler_thread.start()
        for t in threads:
            t.start()
        mission_deadline = t0 + args.mission_timeout_s
        for t in threads:
            t.join(timeout=max(0.0, mission_deadline - time.monotonic()))
        timed_out = any(t.is_alive() for t in threads)
        wall_s = time.monotonic() - t0
        service_cpu1 = {key: cpu_s(pid) for key, pid in pids.items()}
        router_cpu1 = [cpu_s(r.pid) for r in routers]
        ours_cpu1 = sum(c for p in ours if (c := cpu_s(p)) is not None)
        busy1, total1 = machine_busy_s()
        sampler.stop.set()
        sampler_thread.join(timeout=5)
        sampler.sample()
    frame_ms: list[float] = []
    goal_ms: list[float] = []
    skipped = steps = finished = 0
    reasons: list[str] = []
    for plan in plans:
        rec = records.get(plan.name)
        if rec is None:
            reasons.append(f"{plan.name}: no mission record ({errors.get(plan.name, 'not finished in time')})")
            continue
        f_ms, g_ms, sk = step_samples(rec, drive_time_s=drive_time_s)
        frame_ms += f_ms
        goal_ms += g_ms
        skipped += sk
        steps += rec.statuses[-1].step if rec.statuses else 0
        finished += int(rec.finished)
        if rec.statuses:
            reasons.append(f"{plan.name}: {rec.statuses[-1].reason or 'not finished'}")
    n_cores = os.cpu_count() or 1
    cores = (busy1 - busy0) / max(1e-9, (total1 - total0) / n_cores)  # busy cores on average
    ours_cores = (ours_cpu1 - ours_cpu0) / max(1e-9, wall_s)
    router_cpu = [(b - a) if a is not None and b is not None else None for a, b in zip(router_cpu0, router_cpu1,
                                                                                         strict=True)]
    rss: dict[str, dict[str, float]] = {}
    for svc in K.SERVICES:
        values = [v for (robot, name), v in sampler.peak_rss_mib.items() if name == svc]
        if values:
            rss[svc] = {"mean": round(float(np.mean(values)), 1), "max": round(max(values), 1)}
    # CPU per step (service CPU seconds over the fleet's steps): what the work costs, whatever else the machine
    # runs; flat across robot counts = the bus adds no per-step work as the fleet grows.
    cpu_ms_per_step: dict[str, float] = {}
    for svc in K.SERVICES:
        used = [b - a for (robot, name), a in service_cpu0.items() if name == svc
                and a is not None and (b := service_cpu1.get((robot, name))) is not None]
        if used and steps:
            cpu_ms_per_step[svc] = round(1e3 * sum(used) / steps, 1)
    result: dict[str, Any] = {
        "robots": len(plans), "observations_cap": observations, "drive_time_s": drive_time_s,
        "missions_finished": finished, "steps": steps, "samples": len(frame_ms), "skipped": skipped,
        "step_median_ms": _pct(frame_ms, 50), "step_p95_ms": _pct(frame_ms, 95),
        "goal_to_step_median_ms": _pct(goal_ms, 50), "goal_to_step_p95_ms": _pct(goal_ms, 95),
        "router_cpu_fraction": [round(c / wall_s, 3) if c is not None else None for c in router_cpu],
        "router_cpu_ms_per_step": [round(1e3 * c / max(1, steps), 1) if c is not None else None
                                   for c in router_cpu],
        "router_rss_mib": [round(v, 1) if (v := rss_mib(r.pid)) is not None else None for r in routers],
        "rss_mib": rss, "cpu_ms_per_step": cpu_ms_per_step,
        "machine_busy_cores": round(cores, 2), "bench_cores": round(ours_cores, 2),
        "other_cores": round(max(0.0, cores - ours_cores), 2),
        "startup_s": round(startup_s, 1), "mission_wall_s": round(wall_s, 1), "timed_out": timed_out,
        "end_reasons": reasons,
        "unclean_exits": {k: v for k, v in exit_codes.items() if v not in (0, None)},
    }
    print(f"{label:>8} {len(plans):>2} robots: {finished}/{len(plans)} missions, {steps} steps, step latency "
          f"median {result['step_median_ms']} ms p95 {result['step_p95_ms']} ms (goal-to-step median "
          f"{result['goal_to_step_median_ms']} ms); router CPU {result['router_cpu_fraction']} of a core; RSS MiB "
          + ", ".join(f"{s} {v['mean']:.0f}" for s, v in rss.items())
          + "; CPU ms/step " + ", ".join(f"{s} {v:.0f}" for s, v in cpu_ms_per_step.items())
          + f"; machine {cores:.2f} cores busy ({result['other_cores']:.2f} not ours); start-up {startup_s:.0f} s, "
          f"missions {wall_s:.0f} s", flush=True)
    return result


def one_router_run(n: int, *, args: argparse.Namespace, drive_time_s: float, label: str) -> dict[str, Any]:
    """``n`` robots on one fresh router process."""
    out_dir = Path(args.out) / f"{label}-{n}"
    stagger = drive_time_s > 0 and not args.no_stagger
    with Router(log_path=out_dir / "router.log") as router:
        plans = [RobotPlan(name=f"robot{i}", router=router.endpoint,
                           start_delay_s=(i * drive_time_s / n) if stagger else 0.0) for i in range(n)]
        return run_fleet(plans, [router], args=args, drive_time_s=drive_time_s,
                         observations=args.observations, label=label, out_dir=out_dir)


def mesh_run(n: int, *, args: argparse.Namespace, drive_time_s: float) -> dict[str, Any]:
    """``n`` robots over two routers connected to each other; each robot's perception and graph on the other one."""
    out_dir = Path(args.out) / f"mesh-{n}"
    with Router(log_path=out_dir / "router-a.log") as a, \
            Router(log_path=out_dir / "router-b.log", connect=[a.endpoint]) as b:
        eps = [a.endpoint, b.endpoint]
        stagger = drive_time_s > 0 and not args.no_stagger
        plans = [RobotPlan(name=f"robot{i}", router=eps[i % 2], edge_router=eps[(i + 1) % 2],
                           start_delay_s=(i * drive_time_s / n) if stagger else 0.0) for i in range(n)]
        result = run_fleet(plans, [a, b], args=args, drive_time_s=drive_time_s, observations=args.observations,
                           label="mesh", out_dir=out_dir)
    result["layout"] = ("two routers, B connects to A; robot i's sim, planner and launcher on router i%2, its "
                        "perception and graph on the other: every frame, observation and graph update crosses the "
                        "router-to-router link")
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", default="1,2,4,8", help="robot counts on one router (default %(default)s)")
    p.add_argument("--observations", type=int, default=6, help="observation cap of every mission (default 6)")
    p.add_argument("--drive-time-s", type=float, default=3.0,
                   help="paced runs: the sim's drive_time_s, seconds per goal (default %(default)s)")
    p.add_argument("--no-unpaced", action="store_true", help="skip the unpaced runs (drive time 0)")
    p.add_argument("--no-stagger", action="store_true", help="paced missions all start at once (lockstep)")
    p.add_argument("--mesh-robots", type=int, default=2,
                   help="robots of the two-router mesh run, split across the routers (default 2); 0 = none")
    p.add_argument("--scenario", default="simple")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--start-timeout-s", type=float, default=240.0, help="for every robot's services to be alive")
    p.add_argument("--mission-timeout-s", type=float, default=300.0, help="for all missions of one run")
    p.add_argument("--out", default="out/bench-fleet")
    args = p.parse_args()
    setup_logging("bench-fleet", level="WARNING")  # the supervisors' warnings (a service killed on stop) with fields
    counts = [int(v) for v in args.robots.split(",") if v.strip()]
    if not counts or min(counts) < 1 or args.observations < 1 or not math.isfinite(args.drive_time_s) or (
            args.drive_time_s < 0):
        p.error("--robots wants positive counts, --observations >= 1, --drive-time-s >= 0")

    def on_signal(signum: int, _frame: object) -> None:
        # Once: the unwinding that follows stops every process, and a second Ctrl-C must not cut it short.
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        raise StopRequestedError(signal.Signals(signum).name)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    t0 = time.monotonic()
    results: dict[str, Any] = {
        "scenario": args.scenario, "observations_cap": args.observations, "drive_time_s": args.drive_time_s,
        "stagger": not args.no_stagger, "cores": os.cpu_count(),
        "latency": "step = MissionStatus.stamp_s (planner took the step's graph update) - the step frame's stamp_s "
                   "(sim, after rendering); paced = the sim waits drive_time_s per goal (a driving base), "
                   "unpaced = 0",
        "paced": {}, "unpaced": {},
    }
    def attempt(run: Any, *run_args: Any, **kwargs: Any) -> dict[str, Any]:
        # A run that cannot start (services not alive in time, a router that does not come up) is reported in the
        # JSON and the bench goes on with the next one; its processes were stopped on the way out.
        try:
            return dict(run(*run_args, **kwargs))
        except RuntimeError as exc:
            print(f"run failed: {exc}", file=sys.stderr)
            return {"error": str(exc)[:500]}

    try:
        for n in counts:
            results["paced"][str(n)] = attempt(one_router_run, n, args=args, drive_time_s=args.drive_time_s,
                                               label="paced")
            if not args.no_unpaced:
                results["unpaced"][str(n)] = attempt(one_router_run, n, args=args, drive_time_s=0.0, label="unpaced")
        if args.mesh_robots > 0:
            results["mesh"] = attempt(mesh_run, args.mesh_robots, args=args, drive_time_s=args.drive_time_s)
    except StopRequestedError as exc:
        print(f"interrupted ({exc}): every process started was stopped", file=sys.stderr)
        results["interrupted"] = str(exc)
    lo, hi = str(min(counts)), str(max(counts))
    for kind in ("paced", "unpaced"):
        runs = results[kind]
        if lo in runs and hi in runs and runs[lo].get("step_median_ms") and runs[hi].get("step_median_ms"):
            results[f"{kind}_median_ratio_{hi}_to_{lo}"] = round(runs[hi]["step_median_ms"]
                                                                  / runs[lo]["step_median_ms"], 2)
    results["bench_wall_s"] = round(time.monotonic() - t0, 1)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
