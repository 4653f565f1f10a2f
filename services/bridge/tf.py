"""A small TF buffer: static and time-stamped transforms by child frame, and the composition of a frame chain.

Pure (numpy only). ``lookup(target, source, stamp_s)`` walks from ``source`` up its parents until ``target`` and
composes ``T_target_source``; each time-stamped link is interpolated between its samples around ``stamp_s`` (as tf2
does), or taken from its newest (oldest) sample when the stamp is at most the tolerance past it. A frame with no known
parent on the way is ``unknown_tf``; a stamp further beyond a link's samples is ``stale_tf``.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.bridge.convert import RosInputError, matrix_to_quat, quat_to_matrix, stamp_s, transform_to_matrix

#: Longest parent chain followed (a loop in a broken tree must not hang the lookup).
MAX_CHAIN = 32


@dataclass
class _Link:
    parent: str
    stamps_s: list[float] = field(default_factory=list)
    transforms: list[np.ndarray] = field(default_factory=list)


def interpolate(T0: np.ndarray, T1: np.ndarray, a: float) -> np.ndarray:
    """The rigid transform a fraction ``a`` of the way from ``T0`` to ``T1`` (translation linear, rotation slerp)."""
    q0 = np.array(matrix_to_quat(T0[:3, :3]))
    q1 = np.array(matrix_to_quat(T1[:3, :3]))
    dot = float(q0 @ q1)
    if dot < 0:  # the shorter way round
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + a * (q1 - q0)
    else:
        theta = math.acos(dot)
        q = (math.sin((1 - a) * theta) * q0 + math.sin(a * theta) * q1) / math.sin(theta)
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(*(float(v) for v in q))
    T[:3, 3] = (1 - a) * T0[:3, 3] + a * T1[:3, 3]
    return T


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
        """The link at ``stamp``: interpolated between the samples around it (tf2's rule: any gap between two
        samples is bridged), or the first/last sample when the stamp lies outside them by at most the tolerance."""
        if stamp is None:
            return link.transforms[-1]
        stamps = link.stamps_s
        if stamp > stamps[-1]:
            if stamp - stamps[-1] > tolerance_s:
                raise RosInputError("stale_tf", f"{link.parent} -> {child}: the newest transform is "
                                                f"{stamp - stamps[-1]:.3f} s older than the image stamp {stamp:.3f} "
                                                f"(tolerance {tolerance_s} s)")
            return link.transforms[-1]
        if stamp < stamps[0]:
            if stamps[0] - stamp > tolerance_s:
                raise RosInputError("stale_tf", f"{link.parent} -> {child}: the oldest transform kept is "
                                                f"{stamps[0] - stamp:.3f} s newer than the image stamp {stamp:.3f}")
            return link.transforms[0]
        i = bisect.bisect_left(stamps, stamp)
        if stamps[i] == stamp or i == 0:
            return link.transforms[i]
        a = (stamp - stamps[i - 1]) / (stamps[i] - stamps[i - 1])
        return interpolate(link.transforms[i - 1], link.transforms[i], a)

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
