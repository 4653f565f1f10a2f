"""``scout``: run missions, start the services, inspect the bus.

    scout run --scenario challenging --method scout --perception embedded --seed 0
    scout up --scenario simple                      # start the services and keep them running (Ctrl-C stops)
    scout bus echo [KEY ...] | scout bus get KEY | scout bus status
    scout sim snapshot --scenario challenging --out DIR
    scout scenes generate --suite test --out scenes/   # or --family table_room --seed 3; scout scenes validate F
    scout bag BAG --ros-config robot.yaml --vocabulary chair,table,cup   # perception + graph over a rosbag2 file
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common import keys as K
from common.bus import BusConfig, Node
from common.config import ConfigError, load_config, read_file
from common.log import setup_logging
from common.messages import MAX_OBSERVATIONS, MAX_SEED, ErrorReply, GraphQuery, MissionStatus
from scout import runstate
from scout.bustools import summarize
from scout.interrupts import InterruptedRunError, SignalWatch
from scout.stack import ServiceConfigError

DEFAULT_PORT = 7447
TOOL_OPEN_TIMEOUT_S = 2.0  # a bus tool retries reaching the hub this long, then says nothing is there


@dataclass(kw_only=True)
class ToolConfig:
    """Bus settings of the command-line tools (``SCOUT_BUS__CONNECT`` etc. apply).

    A client of the hub, not a peer: a client's session is connected when it opens, so the first liveliness query
    sees every service (a new peer answered it before it had met the others: `scout bus status` listed all four
    services in 2-3 of 10 calls), and with no hub it fails at once instead of finding only itself."""

    bus: BusConfig = field(default_factory=lambda: BusConfig(mode="client", connect=[f"tcp/127.0.0.1:{DEFAULT_PORT}"],
                                                             open_timeout_s=TOOL_OPEN_TIMEOUT_S))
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


# What a mission writes into its folder (scout.report, the recorder, the viewer, runstate.export_final_graph). A new
# mission in the same folder removes them first, so that nothing an earlier run left can pass for this run's result.
MISSION_OUTPUTS = ("mission.jsonl", "graph.json", "ground_truth.json", "metrics.json", "summary.json", "entropy.png",
                   "trajectory.png", "f1.png", "mission.mcap", "mission.rrd", "graph.sparkdsg.json",
                   f"{runstate.FINAL_GRAPH_DIR}/{runstate.GRAPH_STATE_FILE}")
RECORDINGS = ("mission.mcap", "mission.rrd")  # kept from an interrupted mission: they show what happened
# After an interrupt the services get this long to exit on SIGTERM before they are killed: the command must end
# within a few seconds of Ctrl-C (they take 0.02-0.2 s when healthy, docs/reliability.md).
INTERRUPT_STOP_TIMEOUT_S = 3.0


class MissionError(RuntimeError):
    """A mission that could not run (services not up, planner silent)."""


def config_env(args: argparse.Namespace) -> dict[str, dict[str, str]]:
    """Check ``--config [SERVICE=]PATH`` and an inherited ``SCOUT_CONFIG`` now (the file must exist and parse),
    and return the per-service ``SCOUT_CONFIG`` for the services; raises ``ConfigError`` naming the file."""
    inherited = os.environ.get("SCOUT_CONFIG", "")
    if inherited:
        try:
            read_file(inherited)
        except ConfigError as exc:
            raise ConfigError(f"SCOUT_CONFIG: {exc}") from exc
    given: list[str] = list(getattr(args, "config", None) or [])
    connect = str(getattr(args, "connect", ""))
    if given and connect:
        raise ConfigError("--config applies to the services the launcher starts; with --connect the running "
                          "services have their own configuration")
    every: str | None = None
    per_service: dict[str, str] = {}
    for item in given:
        name, sep, rest = item.partition("=")
        service, path = (name, rest) if sep and name in K.SERVICES else (None, item)
        try:
            read_file(path)
        except ConfigError as exc:  # "cannot read config file PATH: No such file or directory", or bad YAML
            raise ConfigError(f"--config {item}: {exc}") from exc
        resolved = str(Path(path).resolve())
        if service is None:
            every = resolved
        else:
            per_service[service] = resolved
    out: dict[str, dict[str, str]] = {}
    for service in K.SERVICES:
        chosen = per_service.get(service, every)
        if chosen is not None:
            out[service] = {"SCOUT_CONFIG": chosen}
    return out


def _check_state_flags(args: argparse.Namespace) -> None:
    if getattr(args, "connect", "") and (getattr(args, "resume", None) or getattr(args, "keep_state", False)):
        raise ValueError("--resume and --keep-state apply to the services the launcher starts; with --connect the "
                         "running services keep their own state")


def resume_source(args: argparse.Namespace, out_dir: Path, *, scene: str) -> Path | None:
    """The kept state folder that ``--resume`` names (checked against the scene and perception now), or None."""
    which = getattr(args, "resume", None)
    if not which:
        return None
    path, meta = runstate.find_resumable(out_dir, which=which, scene=scene, perception=args.perception)
    print(f"scout: resuming {path} (kept {meta.created}): {runstate.describe(path)}; a new mission starts on it",
          flush=True)
    return path


def _stack_options(args: argparse.Namespace, out_dir: Path, *, scene_name: str = "",
                   resume_from: Path | None = None) -> Any:
    from scout.stack import StackOptions, perception_profiles

    scenario_path, vocabulary = _scenario(args.scenario)
    env = config_env(args)
    # The graph and planner parameters for the simulated sensor; a --config file or SCOUT_CONFIG replaces them.
    for service, profile in perception_profiles(args.perception).items():
        env.setdefault(service, profile)
    # --belief / --sensor-errors, when given, by environment (which overrides a --config file's value); when not
    # given, the services' own configuration decides
    if getattr(args, "belief", None):
        env.setdefault("graph", {})["SCOUT_PSGG__BELIEF"] = args.belief
    if getattr(args, "sensor_errors", None):
        env.setdefault("perception", {})["SCOUT_SENSOR_ERRORS"] = args.sensor_errors
    return StackOptions(scenario_path=scenario_path, vocabulary=vocabulary, perception=args.perception,
                        seed=args.seed, robot=args.robot, namespace=args.namespace, port=args.port,
                        connect=args.connect, router=getattr(args, "router", ""), out_dir=out_dir,
                        log_level=args.log_level, extra_env=env,
                        scene_name=scene_name, keep_state=bool(getattr(args, "keep_state", False)),
                        resume_from=resume_from)


def clear_mission_outputs(out_dir: Path, *, keep: tuple[str, ...] = ()) -> None:
    """Remove what an earlier mission wrote into ``out_dir`` (``MISSION_OUTPUTS`` except ``keep``)."""
    for name in MISSION_OUTPUTS:
        if name not in keep:
            (out_dir / name).unlink(missing_ok=True)


def mark_interrupted(out_dir: Path, *, statuses: list[MissionStatus], signal_name: str, **labels: Any) -> None:
    """Leave an interrupted mission's folder saying so: ``summary.json`` with ``"interrupted": true`` and the status
    stream so far, nothing scored (an interrupted mission is not a trial)."""
    clear_mission_outputs(out_dir, keep=RECORDINGS)
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / "mission.jsonl", "w") as f:
        for st in statuses:
            f.write(json.dumps(summarize(st), default=str) + "\n")
    (out_dir / "summary.json").write_text(json.dumps({
        **labels, "interrupted": True, "signal": signal_name, "reason": f"interrupted by {signal_name}",
        "observations": statuses[-1].step if statuses else 0}, indent=1))


def run_one_mission(
    args: argparse.Namespace, *, scenario: str, method: str, seed: int, out_dir: Path, verbose: bool = True,
    scenario_name: str = "", watch: SignalWatch | None = None, resume_from: Path | None = None,
) -> tuple[dict[str, Any], list[MissionStatus]]:
    """Start (or join) the services, run one mission, write its outputs; returns (summary, status stream).

    Raises ``InterruptedRunError`` when ``watch`` saw SIGINT/SIGTERM (the services are stopped at once and the
    folder is marked interrupted), ``ServiceConfigError`` when a service exits with a configuration error, and
    ``MissionError`` when the mission could not run."""
    from scout.report import write_mission_outputs
    from scout.stack import Stack, run_mission

    with contextlib.ExitStack() as scope:
        if watch is None:
            watch = scope.enter_context(SignalWatch())
        watch.check()
        run_args = argparse.Namespace(**{**vars(args), "scenario": scenario, "seed": seed})
        opts = _stack_options(run_args, out_dir, scene_name=scenario_name or scenario, resume_from=resume_from)
        clear_mission_outputs(out_dir)
        stack = Stack(opts, on_event=lambda msg: print(f"  [launcher] {msg}", flush=True), handle_signals=False)

        def on_signal(count: int) -> None:
            stack.stop_timeout_s = INTERRUPT_STOP_TIMEOUT_S
            if stack.node is not None:
                stack.node.stopping.set()  # ends every wait of the mission loop within 0.2 s
            if count > 1 and stack.supervisor is not None:
                stack.supervisor.kill()  # a second Ctrl-C: do not wait for a clean stop

        scope.callback(watch.on_signal(on_signal))
        labels = {"scenario": scenario_name or scenario, "method": method, "perception": args.perception,
                  "seed": seed}
        # the belief is read back from the final graph (scout.report); the sensor's errors only from the flag
        setting = {"sensor_errors": (getattr(args, "sensor_errors", None) or "as configured")
                   if args.perception == "simulated" else "real"}
        statuses: list[MissionStatus] = []
        summary: dict[str, Any] = {}
        try:
            with contextlib.ExitStack() as extras, stack:
                watch.check()  # a signal while the stack started, before its node could be told
                missing = stack.wait_ready(timeout_s=args.start_timeout)
                watch.check()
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
                statuses = record.statuses
                watch.check()
                if not record.statuses:
                    raise MissionError(f"the planner never reported a mission status; see {out_dir / 'logs'}")
                summary = write_mission_outputs(stack.node, out_dir=out_dir, record=record, method=method,
                                                scenario=labels["scenario"], perception=args.perception, seed=seed,
                                                **setting)
                watch.check()  # the bus queries of the outputs end early on a signal: they are not trustworthy
                if stack.state_dir is not None:
                    runstate.export_final_graph(stack.state_dir, out_dir)
                    if opts.keep_state:
                        print(f"scout: service state kept in {stack.state_dir} (continue with --resume)", flush=True)
        except InterruptedRunError as exc:
            mark_interrupted(out_dir, statuses=statuses, signal_name=exc.signal_name, **labels)
            raise
    return summary, statuses


def _config_error_text(exc: ServiceConfigError) -> str:
    lines = [f"  {line or f'{name} exited with code 2'}" for name, line in sorted(exc.errors.items())]
    return ("a service has a bad configuration or input file (exit code 2; not restarted, a restart would fail "
            "again):\n" + "\n".join(lines) + f"\n  logs: {exc.log_dir}")


def cmd_run(args: argparse.Namespace) -> int:
    from services.sim.scenario import load_scenario

    name = load_scenario(args.scenario).name  # validated before any service starts
    config_env(args)
    _check_state_flags(args)
    if args.resume and not args.out:
        raise ValueError("--resume needs --out: the output folder of the run whose kept state (--keep-state) to "
                         "resume")
    out_dir = Path(args.out or f"out/{time.strftime('%Y%m%d-%H%M%S')}-{name}-{args.method}")
    print(f"scout: {args.method} on {args.scenario} with {args.perception} perception; outputs in {out_dir}")
    resume_from = resume_source(args, out_dir, scene=name)
    with SignalWatch() as watch:
        try:
            summary, statuses = run_one_mission(args, scenario=args.scenario, method=args.method, seed=args.seed,
                                                out_dir=out_dir, scenario_name=name, watch=watch,
                                                resume_from=resume_from)
        except (InterruptedRunError, ServiceConfigError, MissionError) as exc:
            return _report_failure(exc, prefix="scout", interrupted=f"the mission did not finish and is marked "
                                                                    f"interrupted in {out_dir / 'summary.json'}")
    print(json.dumps(summary))
    return 0 if statuses[-1].done else 1


def _report_failure(exc: Exception, *, prefix: str, interrupted: str) -> int:
    """Print why a run stopped; the exit code: the signal's for an interrupt, 2 for a configuration error, else 1."""
    if isinstance(exc, InterruptedRunError):
        print(f"{prefix}: {exc}; {interrupted}", file=sys.stderr)
        return exc.exit_code
    if isinstance(exc, ServiceConfigError):
        print(f"{prefix}: {_config_error_text(exc)}", file=sys.stderr)
        return 2
    print(f"{prefix}: {exc}", file=sys.stderr)
    return 1


def cmd_eval(args: argparse.Namespace) -> int:
    from scout.evaluation.experiment import run_experiment, write_results
    from scout.scenes import resolve_scenes
    from services.sim.scenario import load_scenario

    out_dir = Path(args.out or f"out/eval-{time.strftime('%Y%m%d-%H%M%S')}")
    spec = ",".join(x for x in (args.scenarios, args.suite) if x) or "simple,challenging"
    # Everything is resolved and validated before the first mission: a typo fails now, not minutes in.
    config_env(args)
    _check_state_flags(args)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = sorted(set(methods) - {"scout", "lawnmower"})
    if unknown or not methods:
        raise ValueError(f"--methods: unknown methods {unknown}; use scout and/or lawnmower")
    seeds = int_list(args.seeds, option="--seeds")
    paths = resolve_scenes(spec, scenes_dir=out_dir / "scenes", suite_size=args.suite_size,
                           size_jitter=args.size_jitter)
    by_name: dict[str, str] = {}
    for path in paths:
        name = load_scenario(path, validate=False).name
        if name in by_name and by_name[name] != path:
            raise ValueError(f"two scenes are named {name!r}: {by_name[name]} and {path}")
        by_name[name] = path
    scenarios = list(by_name)
    command = "scout " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["eval"] else f"scout eval {args.seeds}"
    shown = scenarios if len(scenarios) <= 4 else f"{len(scenarios)} scenes ({spec})"
    perception = f"settings {args.settings}" if args.settings else f"{args.perception} perception"
    print(f"scout eval: {shown} x {methods} x seeds {seeds}, {perception}, "
          f"cap {args.max_observations}; outputs in {out_dir}", flush=True)

    settings = eval_settings(args)
    matrix: dict[str, list[Any]] = {}
    with SignalWatch() as watch:
        for name, sub in settings:
            sub_dir = out_dir / name if len(settings) > 1 else out_dir
            if len(settings) > 1:
                print(f"scout eval: setting {name} ({sub.perception} perception, {sub.belief} belief); outputs in "
                      f"{sub_dir}", flush=True)

            def run_one(scenario: str, method: str, seed: int, mission_dir: Path, sub: argparse.Namespace = sub
                        ) -> tuple[dict[str, Any], list[Any]]:
                return run_one_mission(sub, scenario=by_name[scenario], method=method, seed=seed,
                                       out_dir=mission_dir, verbose=args.verbose, scenario_name=scenario, watch=watch)

            try:
                trials = run_experiment(scenarios=scenarios, methods=methods, seeds=seeds, run_one=run_one,
                                        out_dir=sub_dir)
            except (InterruptedRunError, ServiceConfigError, MissionError) as exc:
                stale = " (results.md there is from an earlier eval)" if (sub_dir / "results.md").exists() else ""
                why = f"the running mission is marked interrupted and is not a trial; no results written{stale}"
                return _report_failure(exc, prefix="scout eval", interrupted=why)
            # a --settings run is labelled by its setting even when it names one (not by --perception's default)
            write_results(trials, sub_dir, perception=name if args.settings else args.perception,
                          command=command, suite=(f"{args.suite}-sized" if args.suite and args.size_jitter > 0
                                                  else args.suite or None))
            matrix[name] = trials
            if len(settings) == 1:
                print((sub_dir / "results.md").read_text())
    if len(settings) > 1:
        from scout.evaluation.matrix import write_matrix

        write_matrix(matrix, out_dir, command=command)
        print((out_dir / "matrix.md").read_text())
    elif args.docs:
        from scout.evaluation.experiment import append_to_docs

        append_to_docs(Path(args.docs), out_dir, perception=args.perception)
    return 0


#: ``scout eval --settings`` names: (perception backend, the simulated sensor's errors)
PERCEPTION_SETTINGS = {"simulated-independent": ("simulated", "independent"),
                       "simulated-correlated": ("simulated", "correlated"),
                       "embedded": ("embedded", "correlated"), "openvocab": ("openvocab", "correlated")}


def eval_settings(args: argparse.Namespace) -> list[tuple[str, argparse.Namespace]]:
    """(name, arguments) per perception setting x belief of ``--settings`` / ``--beliefs``; without --settings the
    one setting of --perception, --sensor-errors and --belief."""
    if not args.settings:
        return [(args.perception, args)]
    names = [x.strip() for x in args.settings.split(",") if x.strip()]
    beliefs = [x.strip() for x in args.beliefs.split(",") if x.strip()]
    bad = sorted(set(names) - set(PERCEPTION_SETTINGS)) + sorted(set(beliefs) - {"paper", "dirichlet"})
    if bad or not names or not beliefs:
        raise ValueError(f"--settings/--beliefs: unknown {bad}; settings are {sorted(PERCEPTION_SETTINGS)}, beliefs "
                         "paper and dirichlet")
    out = []
    for name in names:
        perception, errors = PERCEPTION_SETTINGS[name]
        for belief in beliefs:
            out.append((f"{name}-{belief}", argparse.Namespace(**{**vars(args), "perception": perception,
                                                                  "sensor_errors": errors, "belief": belief})))
    return out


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
    """Start the services and keep them running until SIGINT/SIGTERM (then exit 0: that is how ``up`` stops)."""
    from scout.stack import Stack
    from services.sim.scenario import load_scenario

    name = load_scenario(args.scenario).name
    config_env(args)
    _check_state_flags(args)
    out_dir = Path(args.out or "out/up")
    resume_from = resume_source(args, out_dir, scene=name)
    opts = _stack_options(args, out_dir, scene_name=name, resume_from=resume_from)
    with SignalWatch() as watch:
        stack = Stack(opts, on_event=lambda msg: print(f"[launcher] {msg}", flush=True), handle_signals=False)

        def on_signal(count: int) -> None:
            stack.stop_timeout_s = INTERRUPT_STOP_TIMEOUT_S
            if stack.node is not None:
                stack.node.stopping.set()
            if count > 1 and stack.supervisor is not None:
                stack.supervisor.kill()

        unregister = watch.on_signal(on_signal)
        kept: Path | None = None
        try:
            with stack:
                assert stack.node is not None
                if watch.interrupted:
                    stack.node.stopping.set()
                missing = stack.wait_ready(timeout_s=args.start_timeout)
                if not watch.interrupted:
                    print("services alive" if not missing else f"not alive yet: {sorted(missing)}", flush=True)
                # Not node.spin(tick=...): it logs and swallows a tick's exceptions, and a configuration error must
                # end the command.
                while not stack.node.stopping.wait(0.2):
                    stack.poll()
                kept = stack.state_dir if opts.keep_state else None
        except ServiceConfigError as exc:
            print(f"scout up: {_config_error_text(exc)}", file=sys.stderr)
            return 2
        finally:
            unregister()
    if kept is not None:
        print(f"scout up: service state kept in {kept} (continue with --resume)", flush=True)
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
            reply = node.query(args.key, timeout_s=args.timeout or 5.0, request=request)
            if reply is None:
                print(f"no reply on {args.key}", file=sys.stderr)
                return 1
            if isinstance(reply, ErrorReply):  # the service's structured error: code, field, reason
                print(json.dumps({"key": args.key, "type": reply.TYPE, "msg": summarize(reply)}), file=sys.stderr)
                return 1
            print(json.dumps({"key": args.key, "type": reply.TYPE, "digest": digest(reply),
                              "msg": summarize(reply)}, default=str))
        else:
            report = status(node)
            print(json.dumps(report, default=str))
            if not report["alive"]:
                print(f"scout bus status: no service answered at {', '.join(node.bus.connect)} (namespace "
                      f"{node.bus.namespace!r}, robot {node.bus.robot!r}); is `scout up` running there? Check "
                      "--connect, --namespace and --robot", file=sys.stderr)
                return 1
    return 0


SIM_USAGE = "usage: scout sim snapshot --scenario NAME_OR_PATH --out DIR [--renderer auto|egl|tiny]"


def cmd_sim(rest: list[str]) -> int:
    """``scout sim snapshot ...``: the simulator's own tools, with their own arguments."""
    from services.sim import snapshot

    if rest[:1] in (["-h"], ["--help"]):
        print("scout sim: simulator tools; one so far, snapshot (RGB, depth and segmentation PNGs of a scene)\n")
        try:
            snapshot.main(["--help"])
        except SystemExit as exc:  # argparse ends --help with SystemExit(0) after printing
            return int(exc.code or 0)
        return 0
    if rest[:1] != ["snapshot"]:
        print(SIM_USAGE, file=sys.stderr)
        return 2
    return int(snapshot.main(rest[1:]) or 0)


def int_list(text: str, *, option: str) -> list[int]:
    """``"0,1,2"`` -> ``[0, 1, 2]``; ValueError naming ``option`` on anything else."""
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError as exc:
        raise ValueError(f"{option}: expected comma-separated integers, got {text!r}") from exc
    if not values:
        raise ValueError(f"{option}: give at least one value")
    if option == "--seeds" and not all(0 <= v <= MAX_SEED for v in values):
        raise ValueError(f"{option}: seeds must be in [0, {MAX_SEED}], got {values}")
    return values


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _observation_cap(text: str) -> int:
    """An observation cap within the range ``mission.command`` accepts (common/messages.py)."""
    value = _positive_int(text)
    if value > MAX_OBSERVATIONS:
        raise argparse.ArgumentTypeError(f"must be <= {MAX_OBSERVATIONS}, got {value}")
    return value


def _seed(text: str) -> int:
    value = int(text)
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be in [0, {MAX_SEED}], got {value}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


class _NotForThisCommand(argparse.Action):
    """An option of a sibling command given to this one: an error with a hint, never silently ignored (and never
    taken as an abbreviation of a longer option: the parsers set allow_abbrev=False)."""

    def __init__(self, option_strings: list[str], dest: str, *, hint: str, **kwargs: Any) -> None:
        kwargs.pop("nargs", None)
        super().__init__(option_strings, dest, nargs="?", help=argparse.SUPPRESS, **kwargs)
        self.hint = hint

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        parser.error(f"{option_string} does not apply here: {self.hint}")


def build_parser() -> argparse.ArgumentParser:
    """The ``scout`` argument parser (``sim`` and ``scenes`` parse their own arguments)."""
    p = argparse.ArgumentParser(prog="scout", description=__doc__, formatter_class=argparse.RawTextHelpFormatter,
                                allow_abbrev=False)
    sub = p.add_subparsers(dest="cmd", required=True)

    def stack_args(sp: argparse.ArgumentParser, *, out_default: str) -> None:
        sp.add_argument("--perception", default="embedded", choices=["embedded", "simulated", "openvocab"],
                        help="perception backend (default %(default)s)")
        sp.add_argument("--belief", default=None, choices=["dirichlet", "paper"],
                        help="label belief of the graph: dirichlet (novelty-weighted evidence, existence) or paper "
                             "(p <- p q, the paper-reproduction table) (default: the graph's configuration, "
                             "dirichlet unless a --config file says otherwise)")
        sp.add_argument("--sensor-errors", default=None, choices=["correlated", "independent"],
                        help="simulated perception only: errors persistent per object and viewpoint (correlated) or "
                             "drawn afresh every frame (independent: kinder than real perception) (default: the "
                             "perception service's configuration, correlated unless a --config file says otherwise)")
        sp.add_argument("--robot", default="robot0", help="robot name in every key (default %(default)s)")
        sp.add_argument("--namespace", default="", help="Zenoh namespace (isolates parallel runs)")
        sp.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help="loopback port of the hub (0 = any free; default %(default)s)")
        where = sp.add_mutually_exclusive_group()
        where.add_argument("--connect", default="", help="use services already running behind this endpoint")
        where.add_argument("--router", default="",
                           help="start the services as clients of the router running at this endpoint (shared by "
                                "several robots, each with its own --robot) instead of a hub of the launcher's own")
        sp.add_argument("--out", default="", help=f"output folder (default {out_default})")
        sp.add_argument("--start-timeout", type=_positive_float, default=180.0,
                        help="seconds to wait for the services (default %(default)s)")
        sp.add_argument("--log-level", default="INFO", type=str.upper,
                        choices=["DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"],
                        help="the services' log level (default %(default)s)")
        sp.add_argument("--config", action="append", default=[], metavar="[SERVICE=]PATH",
                        help="YAML/JSON configuration file for every service (or only SERVICE: sim, perception, "
                             "graph, planner), passed as SCOUT_CONFIG; repeatable; checked before anything starts")
        sp.add_argument("--keep-state", action="store_true",
                        help="keep the services' state folder (state/<scene>-<time>-<id>/ in the mission's output "
                             "folder) after the run; by default it is removed and every run starts fresh")

    def scene_args(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--scenario", default="challenging",
                        help="scenario name under scenarios/ or a path (default %(default)s)")
        sp.add_argument("--seed", type=_seed, default=0, help="simulator and sensor-model seed (default %(default)s)")
        sp.add_argument("--resume", nargs="?", const="latest", default=None, metavar="STATE_DIR",
                        help="start from a kept state (--keep-state) instead of fresh: the newest one of this "
                             "scene under <out>/state/, or STATE_DIR; refused if made for another scene or "
                             "perception")

    run = sub.add_parser("run", help="run one mission", allow_abbrev=False)
    stack_args(run, out_default="out/<time>-<scene>-<method>")
    scene_args(run)
    run.add_argument("--method", default="scout", choices=["scout", "lawnmower"], help="default %(default)s")
    run.add_argument("--max-observations", type=_observation_cap, default=50,
                     help="observation cap (default %(default)s)")
    run.add_argument("--record", action="store_true", help="record every bus message to <out>/mission.mcap")
    run.add_argument("--rerun", action="store_true", help="save a Rerun recording to <out>/mission.rrd")

    ev = sub.add_parser("eval", help="the paper's experiment: scenes x methods x trials, Table I",
                        allow_abbrev=False)
    stack_args(ev, out_default="out/eval-<time>; each mission in <out>/<scene>-<method>-<seed>/")
    ev.add_argument("--scenarios", default="",
                    help="comma-separated shipped scene names, scene files and suite names (train, val, test); "
                         "default simple,challenging unless --suite is given")
    ev.add_argument("--suite", default="", help="also run a generated suite: train, val or test")
    ev.add_argument("--suite-size", type=_positive_int, default=20, help="scenes per suite (default %(default)s)")
    ev.add_argument("--size-jitter", type=float, default=0.0, metavar="J",
                    help="a suite's objects each scaled by its own factor in [1-J, 1+J] (default 0: as generated)")
    ev.add_argument("--methods", default="scout,lawnmower", help="comma-separated (default %(default)s)")
    ev.add_argument("--seeds", default="0,1,2",
                    help="comma-separated trial seeds (default %(default)s: 3 trials as in the paper)")
    ev.add_argument("--max-observations", type=_observation_cap, default=50,
                    help="observation cap of every mission (default %(default)s)")
    ev.add_argument("--docs", default="", help="also write the table into this Markdown file (docs/results.md)")
    ev.add_argument("--settings", default="",
                    help="run each perception setting (simulated-independent, simulated-correlated, embedded, "
                         "openvocab; comma-separated) x each of --beliefs into <out>/<setting>-<belief>/, and "
                         "compare them per scene in <out>/matrix.md")
    ev.add_argument("--beliefs", default="paper,dirichlet", help="with --settings (default %(default)s)")
    ev.add_argument("--verbose", action="store_true", help="print every mission step")
    ev.add_argument("--scenario", action=_NotForThisCommand, hint="scout eval takes --scenarios (comma-separated)")
    ev.add_argument("--seed", action=_NotForThisCommand, hint="scout eval takes --seeds (comma-separated)")
    ev.add_argument("--method", action=_NotForThisCommand, hint="scout eval takes --methods (comma-separated)")
    ev.add_argument("--resume", action=_NotForThisCommand,
                    hint="every mission of scout eval starts fresh (--resume is for scout run and scout up)")
    for flag in ("--record", "--rerun"):
        ev.add_argument(flag, action=_NotForThisCommand, hint=f"{flag} is for scout run")

    up = sub.add_parser("up", help="start the services and keep them running", allow_abbrev=False)
    stack_args(up, out_default="out/up")
    scene_args(up)

    bus = sub.add_parser("bus", help="inspect the bus", allow_abbrev=False)
    bus.add_argument("--connect", default="", help=f"endpoint (default tcp/127.0.0.1:{DEFAULT_PORT})")
    bus.add_argument("--namespace", default="")
    bus.add_argument("--robot", default="")
    bsub = bus.add_subparsers(dest="bus_cmd", required=True)
    echo = bsub.add_parser("echo", help="print messages as JSON lines", allow_abbrev=False)
    echo.add_argument("keys", nargs="*", help="robot-relative keys, e.g. planner/goal (default: all)")
    echo.add_argument("--count", type=int, default=0, help="stop after N messages")
    echo.add_argument("--timeout", type=float, default=0, help="stop after S seconds")
    get = bsub.add_parser("get", help="query a queryable key, e.g. map/occupancy", allow_abbrev=False)
    get.add_argument("key")
    get.add_argument("--timeout", type=float, default=5.0)
    get.add_argument("--text", default="", help="query text, for graph/query")
    get.add_argument("--top-k", type=int, default=5)
    bsub.add_parser("status", help="alive services and their counters")

    for name, helptext in (("record", "record every bus message to an MCAP file"),
                           ("replay", "publish a recording onto the bus")):
        sp = sub.add_parser(name, help=helptext, allow_abbrev=False)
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

    from scout.bag import add_arguments as bag_arguments

    bag_arguments(sub.add_parser("bag", help="perception and the scene graph over a rosbag2 recording (MCAP, SQLite)",
                                 allow_abbrev=False))
    sub.add_parser("sim", help="simulator tools: scout sim snapshot --scenario NAME --out DIR", add_help=False)
    sub.add_parser("scenes", help="scout scenes generate --suite test --out DIR | scout scenes validate PATH ...",
                   add_help=False)
    sub.add_parser("protocol", help="docs/protocol.md and the JSON Schemas: scout protocol --write | --check",
                   add_help=False)
    sub.add_parser("export", help="scout export out/.../graph.json --format spark-dsg --out graph.sparkdsg.json",
                   add_help=False)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["sim"]:
        return cmd_sim(argv[1:])
    if argv[:1] == ["scenes"]:
        from scout import scenes

        return scenes.main(argv[1:])
    if argv[:1] == ["protocol"]:
        from scout import protocol

        return protocol.main(argv[1:])
    if argv[:1] == ["export"]:
        from scout import export

        return export.main(argv[1:])
    args = build_parser().parse_args(argv)
    if args.cmd in ("run", "up", "eval", "bag"):
        setup_logging("scout", level="WARNING")
    from scout.bag import cmd_bag

    commands = {"run": cmd_run, "up": cmd_up, "eval": cmd_eval, "bus": cmd_bus, "record": cmd_record,
                "replay": cmd_replay, "bag": cmd_bag}
    try:
        return commands[args.cmd](args)
    except (ConfigError, ValueError, FileNotFoundError) as exc:
        print(f"scout: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C before a command's own handling began (e.g. while a suite is generated)
        print("scout: interrupted by SIGINT before anything ran", file=sys.stderr)
        return 130
    except ConnectionError as exc:  # a bus tool found no hub at its endpoint
        print(f"scout: {exc}; is `scout up` (or a router) running there? Check --connect and --namespace",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
