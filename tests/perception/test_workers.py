"""The embedded backend's model worker threads (services/perception/workers.py)."""

from __future__ import annotations

import threading
import time

import numpy as np

from services.perception.workers import ModelWorkers


class _Model:
    """Records whether two threads ever used it at once."""

    def __init__(self) -> None:
        self.busy = False
        self.clash = False
        self.lock = threading.Lock()

    def use(self, seconds: float) -> None:
        with self.lock:
            self.clash |= self.busy
            self.busy = True
        time.sleep(seconds)
        self.busy = False


def test_every_item_runs_once_and_no_model_or_first_job_is_used_by_two_threads_at_once() -> None:
    """Runs started before the previous one was waited for (a caller that raised in between) still give each
    item's own result and never share a model, nor the first job's net, between two threads."""
    rng = np.random.default_rng(0)
    models = [_Model(), _Model()]
    ssd = _Model()
    workers = ModelWorkers(models)
    try:
        pending = []
        for run in range(24):
            waits = rng.uniform(0.0, 0.006, 6)

            def job(model: _Model, i: int, run: int = run, waits: np.ndarray = waits) -> np.ndarray:
                model.use(float(waits[i]))
                return np.array([10.0 * run + i, 0.0], np.float32)

            def first(run: int = run) -> int:
                ssd.use(0.003 * (run % 3))
                return run

            pending.append(workers.run(6, 2, job, first))
        for run, p in enumerate(pending):
            out, value = p.result()
            assert value == run and np.array_equal(out[:, 0], 10.0 * run + np.arange(6))
        assert not models[0].clash and not models[1].clash and not ssd.clash
    finally:
        workers.close()


def test_one_model_runs_everything_on_the_calling_thread() -> None:
    seen: set[int] = set()
    workers = ModelWorkers(["m"])

    def job(model: str, i: int) -> np.ndarray:
        seen.add(threading.get_ident())
        return np.full(3, i, np.float32)

    out, value = workers.run(4, 3, job, lambda: "first").result()
    assert seen == {threading.get_ident()} and value == "first" and np.array_equal(out[:, 0], np.arange(4))
