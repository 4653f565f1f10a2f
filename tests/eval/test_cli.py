"""The `scout` command's own entry points, as the README lists them."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common.testing import REPO_ROOT
from scout.cli import main


def _scout(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "scout", *args], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=timeout_s)


def test_sim_snapshot_writes_pngs(tmp_path: Path) -> None:
    out = tmp_path / "snap"
    proc = _scout("sim", "snapshot", "--scenario", "simple", "--out", str(out), "--renderer", "tiny",
                  "--width", "160", "--height", "120")
    assert proc.returncode == 0, proc.stderr
    names = {p.name for p in out.glob("*.png")}
    assert {"simple_front_rgb.png", "simple_front_depth.png", "simple_front_seg.png"} <= names


def test_sim_without_a_tool_and_a_bad_scenario_exit_2(tmp_path: Path) -> None:
    assert _scout("sim").returncode == 2
    bad = tmp_path / "bad.yaml"
    bad.write_text("room: {width_m: -1}\n")
    proc = _scout("run", "--scenario", str(bad), "--port", "0", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert str(bad) in proc.stderr  # the message names the file


def _main_exit(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """Run ``scout.cli.main`` in-process; argparse's errors (SystemExit) count as the exit code."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(("argv", "hint"), [
    (["eval", "--scenario", "simple"], "--scenario does not apply here: scout eval takes --scenarios"),
    (["eval", "--seed", "1"], "--seed does not apply here: scout eval takes --seeds"),
    (["eval", "--method", "scout"], "--method does not apply here: scout eval takes --methods"),
    (["eval", "--resume"], "every mission of scout eval starts fresh"),
    (["eval", "--scen", "simple"], "unrecognized arguments: --scen"),  # no abbreviations: --scen is not --scenarios
    (["run", "--max-obs", "3"], "unrecognized arguments: --max-obs"),
    (["run", "--max-observations", "0"], "must be >= 1"),
])
def test_options_that_do_not_apply_are_errors(argv: list[str], hint: str, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _main_exit(argv, capsys)
    assert code == 2 and hint in err, err


def test_eval_checks_seeds_and_methods_before_any_mission(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _main_exit(["eval", "--seeds", "0,x", "--out", str(tmp_path / "e")], capsys)
    assert code == 2 and "--seeds: expected comma-separated integers, got '0,x'" in err
    code, out, err = _main_exit(["eval", "--methods", "scout,lawnmover", "--out", str(tmp_path / "e")], capsys)
    assert code == 2 and "unknown methods ['lawnmover']" in err
    assert not (tmp_path / "e").exists() and "scout eval:" not in out  # nothing started


def test_sim_help_prints_the_snapshot_help() -> None:
    for flag in ("--help", "-h"):
        proc = _scout("sim", flag)
        assert proc.returncode == 0, proc.stderr
        assert "usage: scout sim snapshot" in proc.stdout and "--scenario" in proc.stdout


def test_out_help_states_the_true_default(capsys: pytest.CaptureFixture[str]) -> None:
    for command, default in (("run", "out/<time>-<scene>-<method>"), ("eval", "out/eval-<time>"), ("up", "out/up")):
        code, out, _ = _main_exit([command, "--help"], capsys)
        assert code == 0 and f"(default {default}" in " ".join(out.split()), (command, out)


def test_a_missing_config_file_fails_before_anything_starts(tmp_path: Path) -> None:
    """``--config`` and ``SCOUT_CONFIG`` are checked up front: exit 2 with the reason, no service started."""
    out = tmp_path / "o"
    t0 = time.monotonic()
    proc = _scout("run", "--scenario", "simple", "--port", "0", "--out", str(out), "--config", str(tmp_path / "x.yaml"))
    assert proc.returncode == 2
    assert f"--config {tmp_path / 'x.yaml'}: cannot read config file" in proc.stderr
    assert "No such file or directory" in proc.stderr
    env = {**os.environ, "SCOUT_CONFIG": str(tmp_path / "missing.yaml")}
    proc = subprocess.run([sys.executable, "-m", "scout", "run", "--scenario", "simple", "--port", "0", "--out",
                           str(out)], cwd=REPO_ROOT, capture_output=True, text=True, timeout=60, env=env)
    elapsed_s = time.monotonic() - t0
    assert proc.returncode == 2
    assert f"SCOUT_CONFIG: cannot read config file {tmp_path / 'missing.yaml'}: No such file" in proc.stderr
    assert not out.exists()  # no logs, no state folder: nothing ran
    assert elapsed_s < 20.0  # two interpreter starts on a loaded machine; no service start, no retry


def test_resume_refuses_another_scenes_state(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from scout import runstate

    out = tmp_path / "up"
    kept = out / "state" / "challenging-1"
    runstate.write_meta(kept, runstate.RunMeta(scene="challenging", perception="embedded", seed=0,
                                               created="2026-01-01T00:00:00", run_id="challenging-1"))
    code, _, err = _main_exit(["up", "--scenario", "simple", "--resume", "--out", str(out)], capsys)
    assert code == 2 and "no kept state for scene 'simple'" in err and "challenging" in err
    code, _, err = _main_exit(["up", "--scenario", "simple", "--resume", str(kept), "--out", str(out)], capsys)
    assert code == 2 and "holds the state of scene 'challenging', not 'simple': refusing" in err
    code, _, err = _main_exit(["run", "--scenario", "simple", "--resume"], capsys)
    assert code == 2 and "--resume needs --out" in err
    code, _, err = _main_exit(["run", "--scenario", "simple", "--keep-state", "--connect", "tcp/127.0.0.1:1"], capsys)
    assert code == 2 and "with --connect" in err
    assert sorted(p.name for p in (out / "state").iterdir()) == ["challenging-1"]  # nothing started, nothing added


def test_config_files_go_to_every_service_or_to_one(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import argparse

    from scout.cli import config_env

    monkeypatch.delenv("SCOUT_CONFIG", raising=False)
    common_file, graph_file = tmp_path / "all.yaml", tmp_path / "graph.yaml"
    common_file.write_text("log_level: DEBUG\n")
    graph_file.write_text("psgg: {tau: 20}\n")
    env = config_env(argparse.Namespace(config=[str(common_file), f"graph={graph_file}"], connect=""))
    assert env == {"sim": {"SCOUT_CONFIG": str(common_file)}, "perception": {"SCOUT_CONFIG": str(common_file)},
                   "graph": {"SCOUT_CONFIG": str(graph_file)}, "planner": {"SCOUT_CONFIG": str(common_file)}}
    assert config_env(argparse.Namespace(config=[], connect="")) == {}
    broken = tmp_path / "broken.yaml"
    broken.write_text("a: [1\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        config_env(argparse.Namespace(config=[str(broken)], connect=""))
    with pytest.raises(ValueError, match="with --connect"):
        config_env(argparse.Namespace(config=[str(common_file)], connect="tcp/10.0.0.1:7447"))


def _service_env(tmp_path: Path, service: str, *argv: str) -> dict[str, str]:
    """The extra environment ``scout run <argv>`` gives ``service``."""
    from scout.cli import _stack_options, build_parser

    args = build_parser().parse_args(["run", "--scenario", "simple", *argv])
    return _stack_options(args, tmp_path).extra_env.get(service, {})


def test_simulated_perception_gets_the_graph_parameters_fitted_for_it(tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    from common.config import load_config
    from scout.stack import SIMULATED_GRAPH_PROFILE
    from services.graph.config import GraphConfig
    from services.graph.params import PsggParams

    monkeypatch.delenv("SCOUT_CONFIG", raising=False)
    assert _service_env(tmp_path, "graph", "--perception", "simulated")["SCOUT_CONFIG"] == str(SIMULATED_GRAPH_PROFILE)
    fitted = load_config(GraphConfig, path=str(SIMULATED_GRAPH_PROFILE)).psgg
    assert fitted.merge_fragment_with_existence and not PsggParams().merge_fragment_with_existence
    assert "SCOUT_CONFIG" not in _service_env(tmp_path, "graph", "--perception", "embedded")
    own = tmp_path / "graph.yaml"
    own.write_text("psgg: {tau: 20}\n")
    assert _service_env(tmp_path, "graph", "--perception", "simulated",
                        "--config", f"graph={own}")["SCOUT_CONFIG"] == str(own)


def test_simulated_perception_keeps_the_papers_coverage_range(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from common.config import load_config
    from scout.stack import SIMULATED_PLANNER_PROFILE
    from services.planner.config import PlannerConfig

    monkeypatch.delenv("SCOUT_CONFIG", raising=False)
    planner = _service_env(tmp_path, "planner", "--perception", "simulated")
    assert planner["SCOUT_CONFIG"] == str(SIMULATED_PLANNER_PROFILE)
    assert load_config(PlannerConfig, path=str(SIMULATED_PLANNER_PROFILE)).coverage_range_m == 0.0  # the camera's
    assert "SCOUT_CONFIG" not in _service_env(tmp_path, "planner", "--perception", "embedded")  # the default, 2.5 m
    own = tmp_path / "planner.yaml"
    own.write_text("coverage_range_m: 1.0\n")
    assert _service_env(tmp_path, "planner", "--perception", "simulated",
                        "--config", f"planner={own}")["SCOUT_CONFIG"] == str(own)
