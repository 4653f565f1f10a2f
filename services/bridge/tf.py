"""A small TF buffer: static and time-stamped transforms by child frame, and the composition of a frame chain.

Pure (numpy only). ``lookup(target, source, stamp_s)`` walks from ``source`` up its parents until ``target`` and
composes ``T_target_source``; each time-stamped link takes its sample nearest to ``stamp_s`` (no interpolation), which
must lie within the tolerance. A frame with no known parent on the way is ``unknown_tf``; a link whose nearest sample
is too far from the stamp is ``stale_tf``.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.bridge.convert import RosInputError, stamp_s, transform_to_matrix

#: Longest parent chain followed (a loop in a broken tree must not hang the lookup).
MAX_CHAIN = 32


@dataclass
class _Link:
    parent: str
    stamps_s: list[float] = field(default_factory=list)
    transforms: list[np.ndarray] = field(default_factory=list)


class TfBuffer:
    """Transforms by child frame; ``history_s`` of time-stamped samples is kept per link."""

    def __init__(self, *, history_s: float = 10.0) -> None:
        self.history_s = history_s
        self.static: dict[str, tuple[str, np.ndarray]] = {}
        self.dynamic: dict[str, _Link] = {}

    def add_message(self, msg: Any, *, static: bool) -> int:
        """Add every transform of a tf2_msgs/TFMessage; returns how many were added (bad ones raise RosInputError)."""
        for ts in msg.transforms:
            self.add(ts.header.frame_id, ts.child_frame_id, stamp_s(ts.header), transform_to_matrix(ts.transform),
                     static=static)
        return len(msg.transforms)

    def add(self, parent: str, child: str, stamp: float, T_parent_child: np.ndarray, *, static: bool) -> None:
        """Add one transform (frame names without a leading slash, as tf2 uses them)."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        if not parent or not child or parent == child:
            raise RosInputError("bad_tf", f"transform {parent!r} -> {child!r} names no or the same frame")
        if static:
            self.static[child] = (parent, T_parent_child)
            return
        link = self.dynamic.get(child)
        if link is None or link.parent != parent:
            link = self.dynamic[child] = _Link(parent)  # a re-parented frame starts afresh
        i = bisect.bisect_right(link.stamps_s, stamp)
        link.stamps_s.insert(i, stamp)
        link.transforms.insert(i, T_parent_child)
        cut = bisect.bisect_left(link.stamps_s, link.stamps_s[-1] - self.history_s)
        if cut:
            del link.stamps_s[:cut], link.transforms[:cut]

    def _sample(self, child: str, link: _Link, stamp: float | None, tolerance_s: float) -> np.ndarray:
        if stamp is None:
            return link.transforms[-1]
        i = bisect.bisect_left(link.stamps_s, stamp)
        best = min((j for j in (i - 1, i) if 0 <= j < len(link.stamps_s)),
                   key=lambda j: abs(link.stamps_s[j] - stamp))
        dt = link.stamps_s[best] - stamp
        if abs(dt) > tolerance_s:
            raise RosInputError("stale_tf", f"{link.parent} -> {child}: nearest transform is {dt:+.3f} s from "
                                            f"the image stamp {stamp:.3f} (tolerance {tolerance_s} s)")
        return link.transforms[best]

    def lookup(self, target: str, source: str, stamp: float | None, *, tolerance_s: float) -> np.ndarray:
        """``T_target_source`` at ``stamp`` (None: the latest sample of every link)."""
        target, frame = target.lstrip("/"), source.lstrip("/")
        T = np.eye(4)
        for _ in range(MAX_CHAIN):
            if frame == target:
                return T
            if frame in self.static:
                parent, T_link = self.static[frame]
            elif frame in self.dynamic:
                parent, T_link = self.dynamic[frame].parent, self._sample(frame, self.dynamic[frame], stamp,
                                                                          tolerance_s)
            else:
                raise RosInputError("unknown_tf", f"no transform from {frame!r} towards {target!r} "
                                             f"(known frames: {sorted({*self.static, *self.dynamic})[:12]})")
            T = T_link @ T
            frame = parent
        raise RosInputError("unknown_tf", f"{source!r} -> {target!r}: chain longer than {MAX_CHAIN} links (a loop?)")

    def newest_stamp(self) -> float:
        """Stamp of the newest time-stamped transform (-inf when none)."""
        return max((link.stamps_s[-1] for link in self.dynamic.values() if link.stamps_s), default=float("-inf"))
