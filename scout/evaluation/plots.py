"""Figures of the paper's kinds: entropy over observations (Fig. 5) and camera trajectories over the map (Fig. 3-4)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on robots, servers or CI
import matplotlib.pyplot as plt
import numpy as np

from common.messages import GroundTruth, MissionStatus, OccupancyMap


def _legend(ax: plt.Axes, **kwargs: object) -> None:
    if ax.get_legend_handles_labels()[0]:  # an empty run has nothing to label
        ax.legend(**kwargs)


def _save_series(fig: plt.Figure, ax: plt.Axes, path: Path, *, ylabel: str, title: str) -> Path:
    """Finish of the per-observation plots: x is the observation count, with a grid."""
    ax.grid(alpha=0.3)
    return _save(fig, ax, path, xlabel="observations", ylabel=ylabel, title=title, legend_kw={"fontsize": 8})


def _save(fig: plt.Figure, ax: plt.Axes, path: Path, *, xlabel: str, ylabel: str, title: str,
          legend_kw: dict[str, object]) -> Path:
    """Shared finish of every figure: axis labels, legend (when there is something to label), title, file."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    _legend(ax, **legend_kw)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_entropy(series: Mapping[str, Sequence[MissionStatus]], path: Path, *, title: str = "") -> Path:
    """Mean (solid) and max (dashed) node entropy against observation count, one colour per run or method."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    for i, (name, statuses) in enumerate(series.items()):
        steps = [s.step for s in statuses if s.n_nodes > 0]
        colour = f"C{i}"
        ax.plot(steps, [s.mean_entropy for s in statuses if s.n_nodes > 0], color=colour, label=f"{name} mean")
        ax.plot(steps, [s.max_entropy for s in statuses if s.n_nodes > 0], color=colour, ls="--", alpha=0.7,
                label=f"{name} max")
    return _save_series(fig, ax, path, ylabel="node entropy H [nats]", title=title)


def plot_entropy_bands(runs: Mapping[str, Sequence[Sequence[MissionStatus]]], path: Path, *, title: str = "") -> Path:
    """Mean entropy against observations, averaged over trials with min-max bands, one colour per method."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    for i, (method, trials) in enumerate(runs.items()):
        length = max((len(t) for t in trials), default=0)
        if length == 0:
            continue
        grid = np.full((len(trials), length), np.nan)
        for k, statuses in enumerate(trials):
            # Steps before the first node exists have no entropy to show (0 would read as "certain").
            values = [s.mean_entropy if s.n_nodes > 0 else np.nan for s in statuses]
            grid[k, : len(values)] = values
        steps = np.arange(0, length)  # statuses start with step 0 (mission started)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns before the first node
            mean, lo, hi = np.nanmean(grid, axis=0), np.nanmin(grid, axis=0), np.nanmax(grid, axis=0)
        ax.plot(steps, mean, color=f"C{i}", label=f"{method} (mean of {len(trials)})")
        ax.fill_between(steps, lo, hi, color=f"C{i}", alpha=0.2)
    return _save_series(fig, ax, path, ylabel="mean node entropy [nats]", title=title)


def plot_trajectory(
    statuses: Sequence[MissionStatus], occupancy: OccupancyMap | None, truth: GroundTruth | None, path: Path,
    *, title: str = "",
) -> Path:
    """Top-down view: the prior map, ground-truth boxes, requested viewpoints and the achieved camera trajectory."""
    fig, ax = plt.subplots(figsize=(6.4, 5.2), dpi=120)
    if occupancy is not None:
        g = occupancy.grid
        img = np.where(g < 0, 0.5, np.where(g >= occupancy.occupied_threshold, 0.0, 1.0))
        extent = (occupancy.origin_x_m, occupancy.origin_x_m + g.shape[1] * occupancy.resolution_m,
                  occupancy.origin_y_m, occupancy.origin_y_m + g.shape[0] * occupancy.resolution_m)
        ax.imshow(img, origin="lower", extent=extent, cmap="gray", vmin=0, vmax=1, alpha=0.6)
    if truth is not None:
        for o in truth.objects:
            w, h = o.box_max[0] - o.box_min[0], o.box_max[1] - o.box_min[1]
            colour = "tab:brown" if o.kind == "furniture" else "tab:green"
            ax.add_patch(plt.Rectangle((o.box_min[0], o.box_min[1]), w, h, fill=False, ec=colour, lw=1))
            if o.kind != "furniture":
                ax.text(o.box_max[0], o.box_max[1], o.label, fontsize=5, color=colour)
    goals = [s.goal for s in statuses if s.goal is not None]
    if goals:
        ax.scatter([g.x_m for g in goals], [g.y_m for g in goals], s=14, marker="x", c="tab:red", label="viewpoints")
    poses = [s.achieved_pose for s in statuses if s.achieved_pose is not None]
    if poses:
        xs, ys = [p.x_m for p in poses], [p.y_m for p in poses]
        ax.plot(xs, ys, "-", color="tab:blue", lw=0.8, alpha=0.7, label="camera trajectory")
        ax.quiver(xs, ys, [math.cos(p.yaw_rad) for p in poses], [math.sin(p.yaw_rad) for p in poses],
                  color="tab:blue", scale=25, width=0.004)
        ax.plot(xs[0], ys[0], "o", color="tab:blue", ms=5)
    ax.set_aspect("equal")
    return _save(fig, ax, path, xlabel="x [m]", ylabel="y [m]", title=title,
                 legend_kw={"fontsize": 7, "loc": "upper right"})


def plot_f1(series: Mapping[str, Sequence[tuple[int, float, float]]], path: Path, *, title: str = "") -> Path:
    """Node F1 (solid) and edge F1 (dashed) against observation count."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    for i, (name, points) in enumerate(series.items()):
        if not points:
            continue
        steps, node_f1, edge_f1 = zip(*points, strict=True)
        ax.plot(steps, node_f1, color=f"C{i}", label=f"{name} nodes")
        ax.plot(steps, edge_f1, color=f"C{i}", ls="--", label=f"{name} edges")
    ax.set_ylim(0, 1.05)
    return _save_series(fig, ax, path, ylabel="F1", title=title)
