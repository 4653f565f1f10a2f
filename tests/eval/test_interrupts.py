"""SIGINT/SIGTERM handling of the launcher commands: recorded, stop callbacks run, exit codes 130/143, and an
interrupted mission never becomes a trial."""

from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Any

import pytest

from scout.evaluation.experiment import run_experiment
from scout.interrupts import InterruptedRunError, SignalWatch


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_watch_records_the_signal_and_runs_callbacks(sig: signal.Signals, code: int) -> None:
    calls: list[int] = []
    before = signal.getsignal(sig)
    with SignalWatch() as watch:
        unregister = watch.on_signal(calls.append)
        watch.check()  # nothing yet
        os.kill(os.getpid(), sig)  # delivered to the main thread before the next bytecode runs
        os.kill(os.getpid(), sig)
        assert watch.interrupted and watch.count == 2 and calls == [1, 2]
        unregister()
        with pytest.raises(InterruptedRunError) as info:
            watch.check()
    assert info.value.exit_code == code and info.value.signal_name == sig.name
    assert signal.getsignal(sig) is before  # restored on exit


def test_an_interrupted_mission_is_not_a_trial_and_ends_the_experiment(tmp_path: Path) -> None:
    ran: list[tuple[str, str, int]] = []
    progress: list[str] = []

    def run_one(scenario: str, method: str, seed: int, _out: Path) -> tuple[dict[str, Any], list[Any]]:
        ran.append((scenario, method, seed))
        if len(ran) == 2:
            raise InterruptedRunError(signal.SIGINT)
        return {"node_precision": 1.0}, []

    with pytest.raises(InterruptedRunError):
        run_experiment(scenarios=["simple"], methods=["scout", "lawnmower"], seeds=[0, 1], run_one=run_one,
                       out_dir=tmp_path, on_progress=progress.append)
    assert ran == [("simple", "scout", 0), ("simple", "lawnmower", 0)]  # nothing started after the interrupt
    assert "interrupted by SIGINT" in progress[-1] and "not a trial" in progress[-1]
    assert "1 of 4 missions had finished" in progress[-1]
