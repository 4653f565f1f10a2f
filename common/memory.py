"""Giving freed heap memory back to the operating system after a burst of bus traffic.

Measured (issue 16, 2-core dev machine): a subscriber that received four messages of 10, 50, 100 and 202 MiB kept
~220 MiB more resident after all of them were dropped, and an idle service after a frame flood kept what the flood
had touched. The memory is not leaked: Zenoh reassembles a large message from its 64 KiB fragments on its own
threads, and glibc keeps the freed fragments in those threads' arenas instead of returning them (raising
``M_MMAP_THRESHOLD`` with ``mallopt`` did not change that, the fragments are small). ``malloc_trim(0)`` returns
them: the same subscriber went from 251 MiB back to 25 MiB.

``HeapTrimmer`` calls ``malloc_trim(0)`` once a service has been quiet for ``idle_s`` after receiving anything, so
it costs little while traffic flows and runs once per burst (a few milliseconds), and, under traffic that never
pauses, after every 64 MiB received (at most every 5 s); ``node_trimmer`` also fixes
glibc's mmap threshold (``fix_mmap_threshold``), without which the Python copies of 10-32 MiB payloads stayed in
the heap (measured, four bursts of 10+50+100+202 MiB frames and a 100 MiB goal: trimming alone left perception
+20..36 MiB and the graph +2..55 MiB over baseline; with the fixed threshold +1 MiB and +20 MiB, flat over the
bursts). On a C library without ``malloc_trim``/``mallopt`` (musl, macOS) both do nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

from common.log import kv
from common.messages import ServiceStats

log = logging.getLogger("scout.memory")

M_MMAP_THRESHOLD = -3  # glibc mallopt parameter (malloc.h)
#: Allocations from this size up get their own mapping. glibc's default starts at 128 KiB and rises, after each
#: such block is freed, up to 32 MiB: after a rejected 202 MiB payload, the copies of later 10-32 MiB payloads landed
#: in the heap and stayed there. Fixed at 4 MiB a 640x480 frame (2.15 MB) and its arrays still come from the heap.
MMAP_THRESHOLD_BYTES = 4 * 1024 * 1024
#: Under traffic that never pauses, trim after this many bytes received (counted before size checks, so rejected
#: payloads count), at most once per BUSY_TRIM_PERIOD_S: a 640x480 stream at 30 Hz trims every 5 s, at a few ms each.
BUSY_TRIM_BYTES = 64 * 1024 * 1024
BUSY_TRIM_PERIOD_S = 5.0


def _load_malloc_trim() -> Callable[[int], int] | None:
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        libc = ctypes.CDLL(name)
    except OSError:
        return None
    trim = getattr(libc, "malloc_trim", None)
    if trim is None:
        return None
    trim.argtypes = [ctypes.c_size_t]
    trim.restype = ctypes.c_int
    return trim  # type: ignore[no-any-return]


_MALLOC_TRIM = _load_malloc_trim()


class _Counting(Protocol):
    def stats(self) -> ServiceStats: ...
    def count(self, name: str, n: int = 1) -> None: ...


def rss_mib() -> float | None:
    """This process's resident set size in MiB (Linux /proc), None elsewhere."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def trim_heap() -> bool:
    """Return free heap memory of every malloc arena to the OS; False when the C library cannot."""
    if _MALLOC_TRIM is None:
        return False
    _MALLOC_TRIM(0)
    return True


class HeapTrimmer:
    """Trim the heap once the traffic counted by ``activity()`` has stopped for ``idle_s``.

    ``activity`` returns a number that grows with every message received (e.g. the sum of a node's ``rx.*``
    counters). ``tick()`` is cheap and is meant to be called often from one thread (a node's spin loop)."""

    def __init__(self, activity: Callable[[], int], *, idle_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic, trim: Callable[[], bool] = trim_heap,
                 on_trim: Callable[[], None] = lambda: None, received_bytes: Callable[[], int] | None = None,
                 busy_bytes: int = BUSY_TRIM_BYTES, busy_period_s: float = BUSY_TRIM_PERIOD_S) -> None:
        self.activity = activity
        self.idle_s = idle_s
        # Traffic that never pauses for idle_s (a camera streaming, a peer sending junk every 50 ms) would keep a
        # burst's buffers forever: trim also after every busy_bytes received, at most once per busy_period_s.
        self.received_bytes = received_bytes
        self.busy_bytes, self.busy_period_s = busy_bytes, busy_period_s
        self._bytes_at_trim = received_bytes() if received_bytes is not None else 0
        self._last_trim_s = clock()
        self.clock = clock
        self.trim = trim
        self.on_trim = on_trim  # called after each trim (a node counts it, so tests can wait for it)
        self._seen = activity()
        self._last_change_s = clock()
        self._dirty = False  # traffic arrived since the last trim
        self.trims = 0
        self.released_mib = 0.0  # total RSS drop measured around the trims

    def tick(self) -> None:
        now = self.clock()
        seen = self.activity()
        if seen != self._seen:
            self._seen, self._last_change_s, self._dirty = seen, now, True
            if not self._busy_due(now):
                return
        elif not self._dirty or now - self._last_change_s < self.idle_s:
            return
        self._trim_now(now)

    def _busy_due(self, now: float) -> bool:
        if self.received_bytes is None or now - self._last_trim_s < self.busy_period_s:
            return False
        return self.received_bytes() - self._bytes_at_trim >= self.busy_bytes

    def _trim_now(self, now: float) -> None:
        self._dirty = False
        self._last_trim_s = now
        if self.received_bytes is not None:
            self._bytes_at_trim = self.received_bytes()
        before = rss_mib()
        if not self.trim():
            return
        after = rss_mib()
        self.trims += 1
        self.on_trim()
        if before is not None and after is not None:
            released = max(0.0, before - after)
            self.released_mib += released
            if released >= 16.0:  # worth a line: a burst left this much behind
                log.info("heap trimmed after a burst of traffic",
                         extra=kv(rss_before_mib=round(before, 1), rss_after_mib=round(after, 1)))


#: The ``common.bus.Node`` counter of payload bytes received on any key (not an ``rx.`` counter: not activity).
RX_BYTES = "rx_bytes"


def rx_activity(counters: Callable[[], dict[str, int]]) -> Callable[[], int]:
    """An ``activity`` function over a node's counters: messages and queries received on any key so far (each is
    counted on arrival, before its size or content is checked, so rejected payloads count too)."""

    def total() -> int:
        return sum(v for k, v in counters().items() if k.startswith(("rx.", "query.")))

    return total


def fix_mmap_threshold(threshold_bytes: int = MMAP_THRESHOLD_BYTES) -> bool:
    """Serve every allocation of ``threshold_bytes`` or more with its own mmap (returned to the OS on free), and
    stop glibc from raising that threshold after such a free; False when the C library cannot."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        mallopt = ctypes.CDLL(name).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, threshold_bytes))


def node_trimmer(node: _Counting, *, idle_s: float = 1.0) -> HeapTrimmer:
    """A ``HeapTrimmer`` driven by a ``common.bus.Node``'s receive counters, counting ``memory.trims`` in it (the
    diag counters do not count as traffic); call its ``tick`` from ``node.spin``."""
    fix_mmap_threshold()
    return HeapTrimmer(rx_activity(lambda: node.stats().counters), idle_s=idle_s,
                       on_trim=lambda: node.count("memory.trims"),
                       received_bytes=lambda: node.stats().counters.get(RX_BYTES, 0))
