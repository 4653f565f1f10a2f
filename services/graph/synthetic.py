"""Synthetic observations for the graph tests and bench: box-surface support points and unit embeddings."""

from __future__ import annotations

import numpy as np

from common.messages import Observation


def box_surface(lo: tuple[float, float, float], hi: tuple[float, float, float], *, step_m: float = 0.01,
                faces: tuple[str, ...] = ("x-", "x+", "y-", "y+", "z+")) -> np.ndarray:
    """Points on the named faces of an axis-aligned box, on a grid of ``step_m``."""
    lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
    out = []
    for face in faces:
        axis = "xyz".index(face[0])
        others = [a for a in range(3) if a != axis]
        g0 = np.arange(lo_a[others[0]], hi_a[others[0]] + 1e-9, step_m)
        g1 = np.arange(lo_a[others[1]], hi_a[others[1]] + 1e-9, step_m)
        u, v = np.meshgrid(g0, g1)
        pts = np.zeros((u.size, 3))
        pts[:, others[0]] = u.ravel()
        pts[:, others[1]] = v.ravel()
        pts[:, axis] = lo_a[axis] if face[1] == "-" else hi_a[axis]
        out.append(pts)
    return np.concatenate(out)


def unit(v: np.ndarray | list[float]) -> np.ndarray:
    a = np.asarray(v, dtype=np.float32)
    return (a / np.linalg.norm(a)).astype(np.float32)


def observation(points: np.ndarray, f_vis: np.ndarray, f_text: np.ndarray, *, label: str = "x",
                confidence: float = 0.9) -> Observation:
    """An Observation with a dummy 2D box/mask around the given world support points."""
    return Observation(bbox_xyxy=np.array([0, 0, 2, 2], np.int32), mask=np.ones((2, 2), bool),
                       points=np.asarray(points, np.float32), f_vis=np.asarray(f_vis, np.float32),
                       f_text=np.asarray(f_text, np.float32), label=label, confidence=confidence)
