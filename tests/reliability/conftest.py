"""Fixtures of the reliability tests (helpers live in ``reliability_harness``, importable from the test files)."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # importlib mode: make the sibling helper importable

from reliability_harness import Run, stack_options

from common.messages import MissionStatus
from scout.stack import Stack, run_mission


@pytest.fixture
def mission_run(tmp_path: Path) -> Iterator[Callable[..., Run]]:
    """``mission_run(max_observations=, at_step=, fault=, extra_env=)``: run one mission on a fresh stack and call
    ``fault(run, status)`` once, when the status of step ``at_step`` arrives. The stack is stopped afterwards."""
    stacks: list[Stack] = []

    def go(*, max_observations: int, at_step: int | None = None, fault: Callable[[Run, MissionStatus], None]
           | None = None, extra_env: dict[str, dict[str, str]] | None = None, lease_ms: int = 0,
           idle_timeout_s: float = 60.0) -> Run:
        opts = stack_options(tmp_path / f"run{len(stacks)}", extra_env=extra_env, lease_ms=lease_ms)
        run = Run(stack=Stack(opts))
        run.stack.on_event = run.events.append
        stacks.append(run.stack)
        run.stack.__enter__()
        missing = run.stack.wait_ready(timeout_s=60)
        assert not missing, f"services not alive: {missing}"

        def on_status(st: MissionStatus) -> None:
            if fault is not None and run.fired_at_step is None and at_step is not None and st.step >= at_step \
                    and not st.done:
                run.fired_at_step = st.step
                fault(run, st)

        run.record = run_mission(run.stack, method="scout", max_observations=max_observations, seed=0,
                                 idle_timeout_s=idle_timeout_s, on_status=on_status)
        return run

    try:
        yield go
    finally:
        for stack in stacks:
            stack.__exit__(None, None, None)


