"""The `scout` command as a user runs it, on the four real services: every run starts fresh, resuming is explicit,
a signal stops a run or an eval at once without counting it, and a configuration error ends a run at once."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from common.testing import REPO_ROOT, wait_until

# Small renders keep a mission short on 2 shared cores (the simulated backend reads the segmentation mask).
ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "SCOUT_WIDTH": "160", "SCOUT_HEIGHT": "120"}
SCORES = ("node_precision", "node_recall", "edge_precision", "edge_recall", "nodes", "edges", "observations")


def _scout(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "scout", *args, "--port", "0", "--namespace",
                           f"t-{uuid.uuid4().hex[:8]}"], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=timeout_s, env=ENV)


def _start(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "scout", *args, "--port", "0", "--namespace",
                             f"t-{uuid.uuid4().hex[:8]}"], cwd=REPO_ROOT, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int(d.joinpath("stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    out.append(int(d.name))
            except (FileNotFoundError, ProcessLookupError, IndexError, ValueError):
                continue
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False


def _cleanup(proc: subprocess.Popen[str], services: list[int]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)
    for pid in services:
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)


def _scores(mission: Path) -> dict[str, float]:
    summary = json.loads((mission / "metrics.json").read_text())["summary"]
    return {k: summary[k] for k in SCORES}


@pytest.mark.slow
def test_runs_into_one_folder_are_fresh_and_resume_is_explicit(tmp_path: Path) -> None:
    out = tmp_path / "mission"
    run = ("run", "--scenario", "simple", "--method", "scout", "--perception", "simulated", "--max-observations", "3",
           "--out", str(out))
    first = _scout(*run, "--keep-state")
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    kept = sorted((out / "state").iterdir())
    assert len(kept) == 1 and "service state kept in" in first.stdout
    scores = _scores(out)
    assert scores["nodes"] > 0
    assert (out / "graph-state" / "graph_state.msgpack").is_file()  # the final graph, for bench/fit_edges.py

    second = _scout(*run)  # the same run into the same folder, the first one's state still there
    assert second.returncode == 0, second.stdout[-3000:] + second.stderr[-3000:]
    assert "step   0/3" in second.stdout and " nodes   0 edges   0" in second.stdout.split("step   1/3")[0]
    assert "resum" not in second.stdout
    assert _scores(out) == scores  # fresh: identical numbers
    assert sorted((out / "state").iterdir()) == kept  # its own state folder was removed; the kept one untouched

    third = _scout(*run, "--resume")
    assert third.returncode == 0, third.stdout[-3000:] + third.stderr[-3000:]
    assert f"scout: resuming {kept[0]}" in third.stdout and f"graph with {scores['nodes']} nodes" in third.stdout
    step0 = next(line for line in third.stdout.splitlines() if line.startswith("step   0/3"))
    assert f"nodes {scores['nodes']:>3}" in step0  # the mission started on the resumed graph
    assert sorted((out / "state").iterdir()) == kept  # resuming copied the kept state; it did not change it

    other = _scout("up", "--scenario", "challenging", "--perception", "simulated", "--resume", "--out", str(out))
    assert other.returncode == 2 and "no kept state for scene 'challenging'" in other.stderr, other.stderr


def test_a_service_configuration_error_ends_the_run_at_once(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("no_such_key: 1\n")  # parses, so the services read it and refuse it (exit code 2)
    t0 = time.monotonic()
    proc = _scout("run", "--scenario", "simple", "--perception", "simulated", "--max-observations", "3", "--out",
                  str(tmp_path / "o"), "--config", str(bad), timeout_s=60)
    elapsed_s = time.monotonic() - t0
    assert proc.returncode == 2, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "bad configuration" in proc.stderr and "unknown keys ['no_such_key']" in proc.stderr  # the service's line
    assert "not restarted" in proc.stderr and "restarting" not in proc.stdout
    assert "not alive" not in proc.stdout + proc.stderr
    assert elapsed_s < 15.0, f"{elapsed_s:.1f} s"  # ~4.5 s measured on 2 loaded cores, interpreter starts included
    assert not (tmp_path / "o" / "state").exists()


def test_sigint_during_an_eval_stops_it_at_once_and_counts_nothing(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    proc = _start("eval", "--scenarios", "simple", "--methods", "scout", "--seeds", "0,1", "--perception", "simulated",
                  "--max-observations", "30", "--out", str(out))
    services: list[int] = []
    try:
        planner_log = out / "simple-scout-0" / "logs" / "planner.log"
        assert wait_until(lambda: planner_log.exists() and "step=2" in planner_log.read_text(errors="replace"),
                          timeout_s=90, period_s=0.1), "the first mission never reached step 2"
        services = _children(proc.pid)
        assert len(services) == 4, services
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=15)
        exit_s = time.monotonic() - t0
        assert proc.returncode == 130, stdout[-3000:] + stderr[-3000:]
        assert exit_s < 5.0, f"eval took {exit_s:.1f} s to stop"
        assert not [pid for pid in services if _alive(pid)]  # every service it started is gone
        assert "interrupted by SIGINT" in stderr and "not a trial" in stderr
        assert not (out / "results.md").exists() and not (out / "results.json").exists()
        assert not (out / "simple-scout-1").exists()  # no mission started after the interrupt
        summary = json.loads((out / "simple-scout-0" / "summary.json").read_text())
        assert summary["interrupted"] is True and summary["signal"] == "SIGINT" and summary["observations"] < 30
        assert not (out / "simple-scout-0" / "metrics.json").exists()  # nothing scored
        assert not (out / "simple-scout-0" / "state").exists()  # its state folder was removed
    finally:
        _cleanup(proc, services)


def test_sigterm_while_the_services_start_exits_143_without_a_bogus_timeout(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = _start("run", "--scenario", "simple", "--perception", "simulated", "--max-observations", "3", "--out",
                  str(out))
    services: list[int] = []
    try:
        assert wait_until(lambda: len(_children(proc.pid)) == 4, timeout_s=60, period_s=0.05)
        services = _children(proc.pid)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=15)
        exit_s = time.monotonic() - t0
        assert proc.returncode == 143, stdout[-3000:] + stderr[-3000:]
        assert exit_s < 5.0, f"run took {exit_s:.1f} s to stop"
        assert not [pid for pid in services if _alive(pid)]
        assert "interrupted by SIGTERM" in stderr and "not alive" not in stdout + stderr
        assert json.loads((out / "summary.json").read_text())["interrupted"] is True
    finally:
        _cleanup(proc, services)
