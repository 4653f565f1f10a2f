"""``scout``: run missions, start the services, inspect the bus.

    scout run --scenario challenging --method scout --perception embedded --seed 0
    scout up --scenario simple                      # start the services and keep them running (Ctrl-C stops)
    scout bus echo [KEY ...] | scout bus get KEY | scout bus status
    scout sim snapshot --scenario challenging --out DIR
    scout scenes generate --suite test --out scenes/   # or --family table_room --seed 3; scout scenes validate F
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common import keys as K
from common.bus import BusConfig, Node
from common.config import ConfigError, load_config
from common.log import setup_logging
from common.messages import GraphQuery, MissionStatus

DEFAULT_PORT = 7447


@dataclass(kw_only=True)
class ToolConfig:
    """Bus settings of the command-line tools (``SCOUT_BUS__CONNECT`` etc. apply)."""

    bus: BusConfig = field(default_factory=lambda: BusConfig(connect=[f"tcp/127.0.0.1:{DEFAULT_PORT}"]))
    log_level: str = "WARNING"


def _scenario(name_or_path: str) -> tuple[Path, list[str]]:
    from services.sim.scenario import load_scenario

    scenario = load_scenario(name_or_path)
    return Path(scenario.path).resolve(), list(scenario.vocabulary)


def format_status(st: MissionStatus) -> str:
    """One terminal line per mission step."""
    goal = ""
    if st.goal is not None:
        goal = f"  {st.goal.kind} goal ({st.goal.x_m:.2f}, {st.goal.y_m:.2f}, {st.goal.yaw_rad:+.2f} rad)"
    line = (f"step {st.step:>3}/{st.max_steps}  coverage {100 * st.coverage:5.1f}%  entropy mean {st.mean_entropy:.3f}"
            f" max {st.max_entropy:.3f}  nodes {st.n_nodes:>3} edges {st.n_edges:>3}{goal}")
    for ev in st.events:
        line += f"\n    ! {ev}"
    if st.done:
        line += f"\n{'converged' if st.converged else 'stopped'}: {st.reason}"
    return line


def _stack_options(args: argparse.Namespace, out_dir: Path) -> Any:
    from scout.stack import StackOptions

    scenario_path, vocabulary = _scenario(args.scenario)
    return StackOptions(scenario_path=scenario_path, vocabulary=vocabulary, perception=args.perception,
                        seed=args.seed, robot=args.robot, namespace=args.namespace, port=args.port,
                        connect=args.connect, out_dir=out_dir, log_level=args.log_level)


def run_one_mission(
    args: argparse.Namespace, *, scenario: str, method: str, seed: int, out_dir: Path, verbose: bool = True,
    scenario_name: str = "",
) -> tuple[dict[str, Any], list[MissionStatus]]:
    """Start (or join) the services, run one mission, write its outputs; returns (summary, status stream)."""
    from scout.report import write_mission_outputs
    from scout.stack import Stack, run_mission

    run_args = argparse.Namespace(**{**vars(args), "scenario": scenario, "seed": seed})
    opts = _stack_options(run_args, out_dir)
    with contextlib.ExitStack() as extras, \
            Stack(opts, on_event=lambda msg: print(f"  [launcher] {msg}", flush=True)) as stack:
        missing = stack.wait_ready(timeout_s=args.start_timeout)
        if missing:
            raise MissionError(f"services not alive after {args.start_timeout:.0f} s: {sorted(missing)}; "
                               f"see {out_dir / 'logs'}")
        assert stack.node is not None
        if getattr(args, "record", False):
            from scout.recorder import Recorder

            extras.enter_context(Recorder(stack.node, out_dir / "mission.mcap"))
        if getattr(args, "rerun", False):
            from scout.viewer import RerunView

            extras.enter_context(RerunView(stack.node, rrd_path=out_dir / "mission.rrd"))
        if verbose:
            print("scout: all services alive; mission starts", flush=True)
        record = run_mission(stack, method=method, max_observations=args.max_observations, seed=seed,
                             on_status=(lambda st: print(format_status(st), flush=True)) if verbose else None)
        if not record.statuses:
            raise MissionError(f"the planner never reported a mission status; see {out_dir / 'logs'}")
        summary = write_mission_outputs(stack.node, out_dir=out_dir, record=record, method=method,
                                        scenario=scenario_name or scenario, perception=args.perception, seed=seed)
    return summary, record.statuses


class MissionError(RuntimeError):
    """A mission that could not run (services not up, planner silent)."""


def cmd_run(args: argparse.Namespace) -> int:
    from services.sim.scenario import load_scenario

    name = load_scenario(args.scenario).name  # validated before any service starts
    out_dir = Path(args.out or f"out/{time.strftime('%Y%m%d-%H%M%S')}-{name}-{args.method}")
    print(f"scout: {args.method} on {args.scenario} with {args.perception} perception; outputs in {out_dir}")
    try:
        summary, statuses = run_one_mission(args, scenario=args.scenario, method=args.method, seed=args.seed,
                                            out_dir=out_dir, scenario_name=name)
    except MissionError as exc:
        print(f"scout: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(summary))
    return 0 if statuses[-1].done else 1


def cmd_eval(args: argparse.Namespace) -> int:
    from scout.evaluation.experiment import run_experiment, write_results
    from scout.scenes import resolve_scenes
    from services.sim.scenario import load_scenario

    out_dir = Path(args.out or f"out/eval-{time.strftime('%Y%m%d-%H%M%S')}")
    spec = ",".join(x for x in (args.scenarios, args.suite) if x) or "simple,challenging"
    # Everything is resolved and validated before the first mission: a typo fails now, not minutes in.
    paths = resolve_scenes(spec, scenes_dir=out_dir / "scenes", suite_size=args.suite_size)
    by_name: dict[str, str] = {}
    for path in paths:
        name = load_scenario(path, validate=False).name
        if name in by_name and by_name[name] != path:
            raise ValueError(f"two scenes are named {name!r}: {by_name[name]} and {path}")
        by_name[name] = path
    scenarios = list(by_name)
    methods = [m for m in args.methods.split(",") if m]
    unknown = sorted(set(methods) - {"scout", "lawnmower"})
    if unknown or not methods:
        raise ValueError(f"unknown methods {unknown}; use scout and/or lawnmower")
    seeds = [int(x) for x in args.seeds.split(",") if x]
    command = "scout " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["eval"] else f"scout eval {args.seeds}"
    shown = scenarios if len(scenarios) <= 4 else f"{len(scenarios)} scenes ({spec})"
    print(f"scout eval: {shown} x {methods} x seeds {seeds}, {args.perception} perception, "
          f"cap {args.max_observations}; outputs in {out_dir}", flush=True)

    def run_one(scenario: str, method: str, seed: int, mission_dir: Path) -> tuple[dict[str, Any], list[Any]]:
        return run_one_mission(args, scenario=by_name[scenario], method=method, seed=seed, out_dir=mission_dir,
                               verbose=args.verbose, scenario_name=scenario)

    try:
        trials = run_experiment(scenarios=scenarios, methods=methods, seeds=seeds, run_one=run_one, out_dir=out_dir)
    except MissionError as exc:
        print(f"scout eval: {exc}", file=sys.stderr)
        return 1
    write_results(trials, out_dir, perception=args.perception, command=command)
    print((out_dir / "results.md").read_text())
    if args.docs:
        from scout.evaluation.experiment import append_to_docs

        append_to_docs(Path(args.docs), out_dir, perception=args.perception)
    return 0


def cmd_record(args: argparse.Namespace) -> int:
    from scout.recorder import Recorder

    with _tool_node(args) as node, Recorder(node, Path(args.file)) as rec:
        print(f"recording scout/{node.bus.robot}/** to {args.file}; Ctrl-C stops", flush=True)
        node.spin() if not args.duration else node.stopping.wait(args.duration)
    print(f"{rec.count} messages recorded")
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from scout.recorder import replay

    with _tool_node(args) as node:
        sent = replay(node, Path(args.file), keys=args.keys or None, rate=args.rate, settle_s=args.settle)
    print(f"{sent} messages replayed")
    return 0


def cmd_up(args: argparse.Namespace) -> int:
    from scout.stack import Stack

    out_dir = Path(args.out or "out/up")
    opts = _stack_options(args, out_dir)
    with Stack(opts, on_event=lambda msg: print(f"[launcher] {msg}", flush=True)) as stack:
        missing = stack.wait_ready(timeout_s=args.start_timeout)
        print("services alive" if not missing else f"not alive yet: {sorted(missing)}", flush=True)
        assert stack.node is not None
        stack.node.spin(tick=stack.poll, period_s=0.2)
    return 0


def _tool_node(args: argparse.Namespace) -> Node:
    overrides: dict[str, Any] = {"bus": {}}
    if args.connect:
        overrides["bus"]["connect"] = [args.connect]
    if args.namespace:
        overrides["bus"]["namespace"] = args.namespace
    if args.robot:
        overrides["bus"]["robot"] = args.robot
    cfg = load_config(ToolConfig, overrides=overrides)
    setup_logging("scout-bus", level=cfg.log_level)
    return Node("bus-tool", cfg.bus)


def cmd_bus(args: argparse.Namespace) -> int:
    from scout.bustools import digest, echo, pubsub_keys, status, summarize

    with _tool_node(args) as node:
        if args.bus_cmd == "echo":
            keys = args.keys or pubsub_keys()
            unknown = [k for k in keys if k not in K.KEYS or K.KEYS[k].queryable]
            if unknown:
                print(f"unknown or queryable keys {unknown}; published keys are {pubsub_keys()}", file=sys.stderr)
                return 2
            echo(node, keys, count=args.count, timeout_s=args.timeout)
        elif args.bus_cmd == "get":
            if args.key not in K.KEYS or not K.KEYS[args.key].queryable:
                print(f"{args.key!r} is not a queryable key", file=sys.stderr)
                return 2
            request = None
            if K.KEYS[args.key].request is GraphQuery:
                if not args.text:
                    print(f"{args.key} needs --text", file=sys.stderr)
                    return 2
                request = GraphQuery(text=args.text, top_k=args.top_k)
            reply = node.get(args.key, timeout_s=args.timeout or 5.0, request=request)
            if reply is None:
                print(f"no reply on {args.key}", file=sys.stderr)
                return 1
            print(json.dumps({"key": args.key, "type": reply.TYPE, "digest": digest(reply),
                              "msg": summarize(reply)}, default=str))
        else:
            print(json.dumps(status(node), default=str))
    return 0


def cmd_sim(rest: list[str]) -> int:
    """``scout sim snapshot ...``: the simulator's own tools, with their own arguments."""
    if rest[:1] != ["snapshot"]:
        print("usage: scout sim snapshot --scenario NAME_OR_PATH --out DIR [--renderer auto|egl|tiny]",
              file=sys.stderr)
        return 2
    from services.sim import snapshot

    return int(snapshot.main(rest[1:]) or 0)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="scout", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)

    def stack_args(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--scenario", default="challenging", help="scenario name under scenarios/ or a path")
        sp.add_argument("--perception", default="embedded", choices=["embedded", "simulated", "openvocab"])
        sp.add_argument("--seed", type=int, default=0)
        sp.add_argument("--robot", default="robot0")
        sp.add_argument("--namespace", default="", help="Zenoh namespace (isolates parallel runs)")
        sp.add_argument("--port", type=int, default=DEFAULT_PORT, help="loopback port of the hub (0 = any free)")
        sp.add_argument("--connect", default="", help="use services already running behind this endpoint")
        sp.add_argument("--out", default="", help="output folder (default out/<time>-<scenario>-<method>)")
        sp.add_argument("--start-timeout", type=float, default=180.0, help="seconds to wait for the services")
        sp.add_argument("--log-level", default="INFO")

    run = sub.add_parser("run", help="run one mission")
    stack_args(run)
    run.add_argument("--method", default="scout", choices=["scout", "lawnmower"])
    run.add_argument("--max-observations", type=int, default=50)
    run.add_argument("--record", action="store_true", help="record every bus message to <out>/mission.mcap")
    run.add_argument("--rerun", action="store_true", help="save a Rerun recording to <out>/mission.rrd")

    ev = sub.add_parser("eval", help="the paper's experiment: scenes x methods x trials, Table I")
    stack_args(ev)
    ev.add_argument("--scenarios", default="",
                    help="comma-separated shipped scene names, scene files and suite names (train, val, test); "
                         "default simple,challenging unless --suite is given")
    ev.add_argument("--suite", default="", help="also run a generated suite: train, val or test")
    ev.add_argument("--suite-size", type=int, default=20, help="scenes per suite")
    ev.add_argument("--methods", default="scout,lawnmower")
    ev.add_argument("--seeds", default="0,1,2", help="comma-separated trial seeds (3 trials as in the paper)")
    ev.add_argument("--max-observations", type=int, default=50)
    ev.add_argument("--docs", default="", help="also write the table into this Markdown file (docs/results.md)")
    ev.add_argument("--verbose", action="store_true", help="print every mission step")

    up = sub.add_parser("up", help="start the services and keep them running")
    stack_args(up)

    bus = sub.add_parser("bus", help="inspect the bus")
    bus.add_argument("--connect", default="", help=f"endpoint (default tcp/127.0.0.1:{DEFAULT_PORT})")
    bus.add_argument("--namespace", default="")
    bus.add_argument("--robot", default="")
    bsub = bus.add_subparsers(dest="bus_cmd", required=True)
    echo = bsub.add_parser("echo", help="print messages as JSON lines")
    echo.add_argument("keys", nargs="*", help="robot-relative keys, e.g. planner/goal (default: all)")
    echo.add_argument("--count", type=int, default=0, help="stop after N messages")
    echo.add_argument("--timeout", type=float, default=0, help="stop after S seconds")
    get = bsub.add_parser("get", help="query a queryable key, e.g. map/occupancy")
    get.add_argument("key")
    get.add_argument("--timeout", type=float, default=5.0)
    get.add_argument("--text", default="", help="query text, for graph/query")
    get.add_argument("--top-k", type=int, default=5)
    bsub.add_parser("status", help="alive services and their counters")

    for name, helptext in (("record", "record every bus message to an MCAP file"),
                           ("replay", "publish a recording onto the bus")):
        sp = sub.add_parser(name, help=helptext)
        sp.add_argument("file")
        sp.add_argument("--connect", default="", help=f"endpoint (default tcp/127.0.0.1:{DEFAULT_PORT})")
        sp.add_argument("--namespace", default="")
        sp.add_argument("--robot", default="")
        if name == "record":
            sp.add_argument("--duration", type=float, default=0, help="seconds (default: until Ctrl-C)")
        else:
            sp.add_argument("--keys", nargs="*", default=[], help="only these keys, e.g. sim/frame sim/goal_result")
            sp.add_argument("--rate", type=float, default=1.0, help="speed factor; 0 = as fast as possible")
            sp.add_argument("--settle", type=float, default=5.0,
                            help="wait up to S seconds for a subscriber of the replayed keys before sending")

    sub.add_parser("sim", help="simulator tools: scout sim snapshot --scenario NAME --out DIR", add_help=False)
    sub.add_parser("scenes", help="scout scenes generate --suite test --out DIR | scout scenes validate PATH ...",
                   add_help=False)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["sim"]:
        return cmd_sim(argv[1:])
    if argv[:1] == ["scenes"]:
        from scout import scenes

        return scenes.main(argv[1:])
    args = build_parser().parse_args(argv)
    if args.cmd in ("run", "up", "eval"):
        setup_logging("scout", level="WARNING")
    commands = {"run": cmd_run, "up": cmd_up, "eval": cmd_eval, "bus": cmd_bus, "record": cmd_record,
                "replay": cmd_replay}
    try:
        return commands[args.cmd](args)
    except (ConfigError, ValueError, FileNotFoundError) as exc:
        print(f"scout: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
