"""Both cores for the ``embedded`` backend's model invocations (issue 14: < 200 ms per frame on 2 cores).

Per frame the embedded backend invokes the int8 EfficientNet-Lite3 once per crop (its input has a fixed batch of
1) and the SSD once per mosaic of proposal crops; both release the GIL while they run. One after the other, each
on its own intra-op threads, they use two cores poorly: the SSD takes 91 ms on one thread and 57 ms on two (114
core-ms; EfficientNet 13.5 and 7.8 ms), and meanwhile the support-point denoising, which holds the GIL, waits.
Here each worker thread owns a single-threaded interpreter; the crops are taken from one queue by every worker,
the SSD pass is the first job of one of them, and the caller's thread is free for the denoising meanwhile.

Outputs are the serial path's bit for bit: each crop is classified on its own by the same model (an int8
interpreter's result does not depend on the thread or its thread count; ``test_embedded`` checks it), and the SSD
sees the same mosaics.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np


class Pending:
    """Results of one ``ModelWorkers.run``: ``result()`` waits for them."""

    def __init__(self, out: np.ndarray, futures: list[Future], first: Future | None,
                 first_value: Any = None) -> None:
        self._out, self._futures, self._first, self._first_value = out, futures, first, first_value

    def result(self) -> tuple[np.ndarray, Any]:
        """(the (n, classes) outputs of every item, the ``first`` job's return value or None); re-raises a worker's
        exception."""
        for f in self._futures:
            f.result()
        value = self._first.result() if self._first is not None else self._first_value
        return self._out, value


class ModelWorkers:
    """``len(models)`` worker threads, worker k invoking ``models[k]`` (not thread-safe objects, one per thread);
    with one model everything runs on the caller's thread at ``run``'s call (the serial path)."""

    def __init__(self, models: list[Any]) -> None:
        if not models:
            raise ValueError("ModelWorkers needs at least one model")
        self.models = models
        self._pool = ThreadPoolExecutor(max_workers=len(models), thread_name_prefix="embedded-model") \
            if len(models) > 1 else None
        # A model (and the first job's, the SSD net) is used by one thread at a time even when a run is started
        # before the last one was waited for (a caller that raised in between): each job holds its model's lock.
        self._locks = [threading.Lock() for _ in models]
        self._first_lock = threading.Lock()

    def run(self, n: int, n_out: int, job: Callable[[Any, int], np.ndarray],
            first: Callable[[], Any] | None = None) -> Pending:
        """Start ``job(model, i)`` for i < n (each returns a (n_out,) row) on every worker, ``first()`` (a job on
        no model, e.g. the SSD pass) before any item on worker 0; returns at once with more than one worker."""
        out = np.zeros((n, n_out), dtype=np.float32)
        if self._pool is None:
            value = first() if first is not None else None
            for i in range(n):
                out[i] = job(self.models[0], i)
            return Pending(out, [], None, value)
        items: queue.SimpleQueue[int] = queue.SimpleQueue()
        for i in range(n):
            items.put(i)

        def drain(k: int) -> None:
            with self._locks[k]:
                while True:
                    try:
                        i = items.get_nowait()
                    except queue.Empty:
                        return
                    out[i] = job(self.models[k], i)

        def first_then_drain() -> Any:
            with self._first_lock:
                value = first() if first is not None else None
            drain(0)
            return value

        head = self._pool.submit(first_then_drain)
        rest = [self._pool.submit(drain, k) for k in range(1, len(self.models))]
        return Pending(out, rest, head)

    def close(self) -> None:
        """Stop the worker threads (idempotent)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
