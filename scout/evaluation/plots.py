"""Figures of the paper's kinds: entropy over observations (Fig. 5) and camera trajectories over the map (Fig. 3-4).

Every ``plot_*`` function writes one PNG and returns its path; the matching ``*_figure`` function builds the same
figure and returns it open, for tests and notebooks. Titles name the scene and the perception backend when the caller
passes ``scene=`` / ``perception=`` (a part the caller's ``title`` already contains is not repeated).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: no display on robots, servers or CI
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.artist import Artist
from matplotlib.backend_bases import RendererBase
from matplotlib.legend import Legend
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle
from matplotlib.text import Text
from matplotlib.transforms import Bbox

from common.messages import GroundTruth, GroundTruthObject, MissionStatus, OccupancyMap

#: ``gid`` of the number drawn at each ground-truth box in the trajectory figure (tests find them by it).
LABEL_GID = "truth-label"
FURNITURE_COLOUR = "tab:brown"
OBJECT_COLOUR = "tab:green"
#: Grey levels of the map image: occupied, unknown, free (drawn at ``_MAP_ALPHA`` over white).
_MAP_LEVELS = {"occupied": 0.0, "unknown": 0.5, "free": 1.0}
_MAP_ALPHA = 0.6


def compose_title(title: str = "", *, scene: str = "", perception: str = "") -> str:
    """``title`` plus the scene and the perception backend, each left out when empty or already in ``title``.

    ``compose_title("simple scout", scene="simple", perception="embedded")`` is ``"simple scout (embedded
    perception)"``; ``compose_title("F1", scene="simple", perception="embedded")`` is ``"F1 (scene simple, embedded
    perception)"``.
    """
    extras = []
    if scene and scene not in title:
        extras.append(f"scene {scene}")
    if perception and perception not in title:
        extras.append(f"{perception} perception")
    if not extras:
        return title
    return f"{title} ({', '.join(extras)})" if title else ", ".join(extras)


def _legend(ax: plt.Axes, **kwargs: object) -> None:
    if ax.get_legend_handles_labels()[0]:  # an empty run has nothing to label
        ax.legend(**kwargs)


def _write(fig: plt.Figure, path: Path) -> Path:
    fig.savefig(path)
    plt.close(fig)
    return path


def _finish_series(fig: plt.Figure, ax: plt.Axes, *, ylabel: str, title: str) -> plt.Figure:
    """Finish of the per-observation plots: x is the observation count, with a grid."""
    ax.grid(alpha=0.3)
    ax.set_xlabel("observations")
    ax.set_ylabel(ylabel)
    _legend(ax, fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


# --- Entropy -----------------------------------------------------------------------------------------------------


def entropy_figure(series: Mapping[str, Sequence[MissionStatus]], *, title: str = "", scene: str = "",
                   perception: str = "") -> plt.Figure:
    """The figure of ``plot_entropy``, open."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    for i, (name, statuses) in enumerate(series.items()):
        steps = [s.step for s in statuses if s.n_nodes > 0]
        colour = f"C{i}"
        ax.plot(steps, [s.mean_entropy for s in statuses if s.n_nodes > 0], color=colour,
                label=f"{name}: mean over graph nodes")
        ax.plot(steps, [s.max_entropy for s in statuses if s.n_nodes > 0], color=colour, ls="--", alpha=0.7,
                label=f"{name}: max over graph nodes")
    return _finish_series(fig, ax, ylabel="node label entropy H [nats]",
                          title=compose_title(title, scene=scene, perception=perception))


def plot_entropy(series: Mapping[str, Sequence[MissionStatus]], path: Path, *, title: str = "", scene: str = "",
                 perception: str = "") -> Path:
    """Mean (solid) and max (dashed) node entropy against observation count, one colour per run or method.

    Steps before the graph has a node are left out (an entropy of 0 there would read as "certain")."""
    return _write(entropy_figure(series, title=title, scene=scene, perception=perception), path)


def entropy_bands_figure(runs: Mapping[str, Sequence[Sequence[MissionStatus]]], *, title: str = "", scene: str = "",
                         perception: str = "") -> plt.Figure:
    """The figure of ``plot_entropy_bands``, open."""
    fig, ax = plt.subplots(figsize=(6.4, 3.8), dpi=120)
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
        n = len(trials)
        ax.plot(steps, mean, color=f"C{i}", label=f"{method}: mean over {n} trial{'s' if n != 1 else ''}")
        if n > 1:  # one trial has no spread to show
            ax.fill_between(steps, lo, hi, color=f"C{i}", alpha=0.2, lw=0,
                            label=f"{method}: band = min to max over trials")
    fig = _finish_series(fig, ax, ylabel="mean node label entropy [nats]",
                         title=compose_title(title, scene=scene, perception=perception))
    fig.text(0.01, 0.005, "Each trial's value at a step is the mean label entropy over its graph's nodes; a trial "
             "counts at a step once it has a node and until it ends.", fontsize=6, color="0.35", va="bottom")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return fig


def plot_entropy_bands(runs: Mapping[str, Sequence[Sequence[MissionStatus]]], path: Path, *, title: str = "",
                       scene: str = "", perception: str = "") -> Path:
    """Mean entropy against observations, averaged over trials with min-max bands, one colour per method."""
    return _write(entropy_bands_figure(runs, title=title, scene=scene, perception=perception), path)


# --- Trajectory --------------------------------------------------------------------------------------------------


def _map_handles(occupancy: OccupancyMap) -> list[Patch]:
    g = occupancy.grid
    present = {"occupied": bool((g >= occupancy.occupied_threshold).any()), "unknown": bool((g < 0).any()),
               "free": bool(((g >= 0) & (g < occupancy.occupied_threshold)).any())}
    names = {"occupied": "map: occupied cell (prior 2D map)", "unknown": "map: unknown cell",
             "free": "map: free cell"}
    return [Patch(fc=str(_MAP_LEVELS[k]), alpha=_MAP_ALPHA, ec="0.3", lw=0.5, label=names[k])
            for k in ("occupied", "unknown", "free") if present[k]]


def _box_colour(o: GroundTruthObject) -> str:
    return FURNITURE_COLOUR if o.kind == "furniture" else OBJECT_COLOUR


def _candidate_offsets(w: float, h: float) -> list[tuple[float, float]]:
    """Display-pixel offsets of a label from its anchor: the anchor first, then rings outward, up and down first
    (shelves are long in x, so their objects have room above and below)."""
    out = [(0.0, 0.0)]
    angles = [90, 270, 60, 120, 240, 300, 30, 150, 210, 330, 0, 180]
    step = 0.8 * max(h, w)
    for k in range(1, 40):
        r = k * step
        out += [(r * math.cos(math.radians(a)), r * math.sin(math.radians(a))) for a in angles]
    return out


def _place_labels(ax: plt.Axes, items: Sequence[tuple[str, float, float, str]], *,
                  avoid: Sequence[Bbox] = (), fontsize: float = 6.0, margin_px: float = 2.0) -> list[Text]:
    """Draw each ``(text, x, y, colour)`` at its data point or, where that would overlap a label placed before it,
    an artist in ``avoid``, or leave the axes, at the nearest free spot with a thin leader line back to the point.

    Needs the final layout (call after ``tight_layout`` and a draw): positions are worked out in display pixels."""
    renderer = _renderer(ax.figure)
    inside = ax.get_window_extent(renderer)
    placed: list[Bbox] = list(avoid)
    texts: list[Text] = []
    to_data = ax.transData.inverted()
    for s, x, y, colour in items:
        ax_px, ay_px = ax.transData.transform((x, y))
        t = ax.text(x, y, s, fontsize=fontsize, color=colour, ha="center", va="center", gid=LABEL_GID, zorder=6,
                    fontweight="bold", bbox={"boxstyle": "square,pad=0.12", "fc": "white", "ec": "none",
                                             "alpha": 0.85})
        ext = t.get_window_extent(renderer)
        w, h = ext.width + 2 * margin_px, ext.height + 2 * margin_px
        best: tuple[int, float, float, Bbox] | None = None
        for dx, dy in _candidate_offsets(w, h):
            cx, cy = ax_px + dx, ay_px + dy
            bb = Bbox.from_bounds(cx - w / 2, cy - h / 2, w, h)
            if not (inside.x0 <= bb.x0 and bb.x1 <= inside.x1 and inside.y0 <= bb.y0 and bb.y1 <= inside.y1):
                continue
            hits = sum(bb.overlaps(p) for p in placed)
            if best is None or hits < best[0]:
                best = (hits, cx, cy, bb)
            if hits == 0:
                break
        if best is not None:
            _, cx, cy, bb = best
            tx, ty = to_data.transform((cx, cy))
            t.set_position((tx, ty))
            placed.append(bb)
            if (cx - ax_px, cy - ay_px) != (0.0, 0.0):
                ax.plot([x, tx], [y, ty], "-", color=colour, lw=0.5, alpha=0.8, zorder=5)
        texts.append(t)
    return texts


def _key_legend(kax: plt.Axes, truth: GroundTruth, below: Legend | None, renderer: RendererBase) -> Legend:
    """The numbered key of the ground-truth objects, under ``below`` in the key axes; more columns when long."""
    handles = [Rectangle((0, 0), 0, 0, visible=False) for _ in truth.objects]
    labels = [f"{o.object_id}  {o.label}" for o in truth.objects]
    top = 1.0
    if below is not None:
        bb = below.get_window_extent(renderer).transformed(kax.transAxes.inverted())
        top = bb.y0 - 0.03
    leg: Legend | None = None
    for ncol, fontsize in ((1, 7.0), (2, 7.0), (2, 6.0), (3, 5.5), (4, 5.0)):
        if leg is not None:
            leg.remove()
        leg = kax.legend(handles, labels, loc="upper left", bbox_to_anchor=(0.0, top), ncol=ncol, fontsize=fontsize,
                         handlelength=0, handletextpad=0, columnspacing=1.0, borderaxespad=0.0,
                         title="ground-truth objects\n(number at box = object_id)", title_fontsize=fontsize,
                         alignment="left")
        for text, o in zip(leg.get_texts(), truth.objects, strict=True):
            text.set_color(_box_colour(o))
        if leg.get_window_extent(renderer).transformed(kax.transAxes.inverted()).y0 >= 0.0:
            break
    assert leg is not None
    return leg


def _renderer(fig: Any) -> RendererBase:
    """The Agg canvas' renderer (what text extents are measured with)."""
    return fig.canvas.get_renderer()  # type: ignore[no-any-return]


def _fit_in_figure(fig: plt.Figure, ax: plt.Axes, pad_px: float = 4.0) -> None:
    """Shrink the subplot area until ``ax`` (title and axis labels included) lies inside the figure, then draw.

    ``tight_layout`` does not know about a fixed aspect: for a map wider than its slot it leaves the title or the
    x label outside the figure."""
    for _ in range(4):
        fig.canvas.draw()
        tb, fb = ax.get_tightbbox(_renderer(fig)), fig.bbox
        assert tb is not None
        over_top, over_bottom = tb.y1 - (fb.y1 - pad_px), (fb.y0 + pad_px) - tb.y0
        if over_top <= 0 and over_bottom <= 0:
            return
        sp = fig.subplotpars
        fig.subplots_adjust(top=sp.top - max(over_top, 0) / fb.height,
                            bottom=sp.bottom + max(over_bottom, 0) / fb.height)
    fig.canvas.draw()


def trajectory_figure(
    statuses: Sequence[MissionStatus], occupancy: OccupancyMap | None, truth: GroundTruth | None, *,
    title: str = "", scene: str = "", perception: str = "",
) -> plt.Figure:
    """The figure of ``plot_trajectory``, open: the map axes first, the key axes (legend and numbered key) second."""
    fig = plt.figure(figsize=(9.6, 5.4), dpi=120)
    gs = fig.add_gridspec(1, 2, width_ratios=(3.0, 1.3))
    ax = fig.add_subplot(gs[0])
    kax = fig.add_subplot(gs[1])
    kax.axis("off")
    handles: list[Artist] = []
    if occupancy is not None:
        g = occupancy.grid
        img = np.where(g < 0, _MAP_LEVELS["unknown"],
                       np.where(g >= occupancy.occupied_threshold, _MAP_LEVELS["occupied"], _MAP_LEVELS["free"]))
        extent = (occupancy.origin_x_m, occupancy.origin_x_m + g.shape[1] * occupancy.resolution_m,
                  occupancy.origin_y_m, occupancy.origin_y_m + g.shape[0] * occupancy.resolution_m)
        ax.imshow(img, origin="lower", extent=extent, cmap="gray", vmin=0, vmax=1, alpha=_MAP_ALPHA)
        handles += _map_handles(occupancy)
    if truth is not None:
        kinds = set()
        for o in truth.objects:
            w, h = o.box_max[0] - o.box_min[0], o.box_max[1] - o.box_min[1]
            ax.add_patch(Rectangle((o.box_min[0], o.box_min[1]), w, h, fill=False, ec=_box_colour(o), lw=1))
            kinds.add(o.kind == "furniture")
        if True in kinds:
            handles.append(Patch(fill=False, ec=FURNITURE_COLOUR, label="ground-truth furniture (box, top view)"))
        if False in kinds:
            handles.append(Patch(fill=False, ec=OBJECT_COLOUR, label="ground-truth object (box, top view)"))
    goals = [s.goal for s in statuses if s.goal is not None]
    if goals:
        handles.append(ax.scatter([g.x_m for g in goals], [g.y_m for g in goals], s=14, marker="x", c="tab:red",
                                  label="requested viewpoint (planner goal)", zorder=3))
    poses = [s.achieved_pose for s in statuses if s.achieved_pose is not None]
    if poses:
        xs, ys = [p.x_m for p in poses], [p.y_m for p in poses]
        (line,) = ax.plot(xs, ys, "-", color="tab:blue", lw=0.8, alpha=0.7, label="camera trajectory (achieved poses)")
        ax.quiver(xs, ys, [math.cos(p.yaw_rad) for p in poses], [math.sin(p.yaw_rad) for p in poses],
                  color="tab:blue", scale=25, width=0.004, zorder=3)
        (start,) = ax.plot(xs[0], ys[0], "o", color="tab:blue", mec="black", mew=0.8, ms=7, zorder=4,
                           label="start: first achieved pose")
        handles += [line, Line2D([], [], ls="none", marker=r"$\rightarrow$", ms=11, color="tab:blue",
                                 label="camera heading at each pose"), start]
        if len(poses) > 1:
            (end,) = ax.plot(xs[-1], ys[-1], "s", color="tab:blue", mec="black", mew=0.8, ms=6, zorder=4,
                             label="end: last achieved pose")
            handles.append(end)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    full_title = compose_title(title, scene=scene, perception=perception)
    if full_title:
        ax.set_title(full_title, fontsize=10)
    legend = None
    if handles:
        legend = kax.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.0, 1.0), fontsize=7,
                            borderaxespad=0.0, title="legend", title_fontsize=7, alignment="left")
        kax.add_artist(legend)  # a second kax.legend() (the key) must not replace it
    fig.tight_layout()
    _fit_in_figure(fig, ax)  # final layout (aspect applied): labels are placed in display pixels
    renderer = _renderer(fig)
    if truth is not None and truth.objects:
        _key_legend(kax, truth, legend, renderer)
        avoid = [legend.get_window_extent(renderer)] if legend is not None else []
        # Furniture first: its number sits at its centre, and the objects on it find room around it.
        ordered = sorted(truth.objects, key=lambda o: o.kind != "furniture")
        _place_labels(ax, [(str(o.object_id), float(o.box_min[0] + o.box_max[0]) / 2,
                            float(o.box_min[1] + o.box_max[1]) / 2, _box_colour(o)) for o in ordered], avoid=avoid)
    return fig


def plot_trajectory(
    statuses: Sequence[MissionStatus], occupancy: OccupancyMap | None, truth: GroundTruth | None, path: Path,
    *, title: str = "", scene: str = "", perception: str = "",
) -> Path:
    """Top-down view: the prior map, ground-truth boxes, requested viewpoints and the achieved camera trajectory.

    Each ground-truth box carries its object_id (moved aside with a leader line where boxes crowd); the key beside
    the map names them, under the legend of everything drawn."""
    return _write(trajectory_figure(statuses, occupancy, truth, title=title, scene=scene, perception=perception),
                  path)


# --- F1 ----------------------------------------------------------------------------------------------------------


def f1_figure(series: Mapping[str, Sequence[tuple[int, float, float]]], *, title: str = "", scene: str = "",
              perception: str = "") -> plt.Figure:
    """The figure of ``plot_f1``, open."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    for i, (name, points) in enumerate(series.items()):
        if not points:
            continue
        steps, node_f1, edge_f1 = zip(*points, strict=True)
        ax.plot(steps, node_f1, color=f"C{i}", label=f"{name}: node F1")
        ax.plot(steps, edge_f1, color=f"C{i}", ls="--", label=f"{name}: edge F1")
    ax.set_ylim(0, 1.05)
    return _finish_series(fig, ax, ylabel="F1 against ground truth",
                          title=compose_title(title, scene=scene, perception=perception))


def plot_f1(series: Mapping[str, Sequence[tuple[int, float, float]]], path: Path, *, title: str = "", scene: str = "",
            perception: str = "") -> Path:
    """Node F1 (solid) and edge F1 (dashed) against observation count."""
    return _write(f1_figure(series, title=title, scene=scene, perception=perception), path)
