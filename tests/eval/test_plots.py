"""Figures a reader understands without the code: legends for all that is drawn, labels that do not collide, the
scene and perception in every title, a colour bar in metres on depth snapshots."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.legend import Legend
from matplotlib.text import Text
from PIL import Image

from common.messages import BasePose, Goal, GroundTruth, GroundTruthObject, MissionStatus, OccupancyMap
from scout.evaluation import plots
from services.sim.snapshot import colorize_depth, depth_with_colorbar, main


def _status(step: int, *, pose: tuple[float, float, float] | None = None, n_nodes: int = 1,
            mean_h: float = 1.0, max_h: float = 2.0) -> MissionStatus:
    goal = BasePose(x_m=pose[0], y_m=pose[1], yaw_rad=pose[2]) if pose else None
    return MissionStatus(
        mission_id="m", method="scout", step=step, max_steps=30, coverage=0.1 * step, mean_entropy=mean_h,
        max_entropy=max_h, n_nodes=n_nodes, n_edges=0, converged=False, done=False,
        goal=Goal(goal_id=step, x_m=goal.x_m + 0.03, y_m=goal.y_m, yaw_rad=goal.yaw_rad) if goal else None,
        achieved_pose=goal)


def _statuses(n: int = 20) -> list[MissionStatus]:
    out = [_status(0, n_nodes=0)]
    for k in range(1, n):
        a = 2 * math.pi * k / n
        out.append(_status(k, pose=(1.5 * math.cos(a), 1.5 * math.sin(a) - 0.3, a + math.pi), mean_h=2 - k / n))
    return out


def _box(oid: int, label: str, lo: tuple[float, float, float], hi: tuple[float, float, float],
         kind: str = "object") -> GroundTruthObject:
    return GroundTruthObject(object_id=oid, label=label, kind=kind, box_min=np.array(lo, float),
                             box_max=np.array(hi, float))


# The paper's challenging scene as the simulator gives it: 11 objects on two shelf levels, overlapping top-down.
CHALLENGING = [
    ("shelf", (-0.65, 1.55, 0.0), (0.65, 1.95, 0.8), "furniture"),
    ("container", (0.8, 1.47, 0.0), (1.2, 1.77, 0.05), "furniture"),
    ("cereal box", (-0.52, 1.64, 0.8), (-0.44, 1.82, 1.08), "object"),
    ("mug", (-0.24, 1.61, 0.8), (-0.12, 1.69, 0.9), "object"),
    ("clock", (-0.26, 1.77, 0.8), (-0.15, 1.82, 0.94), "object"),
    ("can", (0.07, 1.62, 0.8), (0.13, 1.68, 0.92), "object"),
    ("toy", (0.07, 1.68, 0.8), (0.13, 1.72, 0.88), "object"),
    ("canister", (0.36, 1.67, 0.8), (0.48, 1.79, 0.99), "object"),
    ("book", (-0.5, 1.68, 0.4), (-0.34, 1.72, 0.62), "object"),
    ("mug", (-0.09, 1.61, 0.4), (0.03, 1.69, 0.5), "object"),
    ("stapler", (-0.13, 1.71, 0.4), (0.03, 1.74, 0.46), "object"),
    ("bottle", (0.32, 1.67, 0.4), (0.38, 1.73, 0.64), "object"),
    ("lamp", (0.89, 1.51, 0.01), (1.11, 1.73, 0.37), "object"),
]


def challenging_truth() -> GroundTruth:
    return GroundTruth(scenario="challenging", relations=[], objects=[
        _box(i, label, lo, hi, kind) for i, (label, lo, hi, kind) in enumerate(CHALLENGING)])


def packed_truth(n_objects: int = 12) -> GroundTruth:
    """A shelf with ``n_objects`` small boxes packed shoulder to shoulder along 0.6 m, half of them on a lower
    level straight under the upper ones (the same x-y footprint from above)."""
    objects = [_box(0, "shelf", (-0.4, 1.55, 0.0), (0.4, 1.9, 0.8), "furniture")]
    per_level = n_objects // 2
    for k in range(n_objects):
        x0 = -0.3 + (k % per_level) * 0.6 / per_level
        z = 0.8 if k < per_level else 0.4
        objects.append(_box(k + 1, f"thing {k + 1}", (x0, 1.65, z), (x0 + 0.6 / per_level - 0.005, 1.72, z + 0.1)))
    return GroundTruth(scenario="packed", relations=[], objects=objects)


def room_map() -> OccupancyMap:
    grid = np.zeros((84, 104), dtype=np.int8)
    grid[:2, :] = grid[-2:, :] = grid[:, :2] = grid[:, -2:] = 100
    grid[73:79, 39:65] = 100  # the shelf
    grid[30:34, 80:90] = -1
    return OccupancyMap(resolution_m=0.05, origin_x_m=-2.6, origin_y_m=-2.1, grid=grid)


def _legend_texts(fig: plt.Figure) -> list[str]:
    return [t.get_text() for leg in _legends(fig) for t in leg.get_texts()]


def _legends(fig: plt.Figure) -> list[Legend]:
    return [a for ax in fig.axes for a in ax.get_children() if isinstance(a, Legend)]


@pytest.mark.parametrize("truth", [challenging_truth(), packed_truth(12), packed_truth(20)],
                         ids=["challenging", "packed-13", "packed-21"])
def test_trajectory_labels_overlap_neither_each_other_nor_a_legend(truth: GroundTruth) -> None:
    fig = plots.trajectory_figure(_statuses(), room_map(), truth, title="t")
    try:
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        labels = [t for t in fig.axes[0].texts if t.get_gid() == plots.LABEL_GID]
        assert sorted(t.get_text() for t in labels) == sorted(str(o.object_id) for o in truth.objects)
        boxes = [t.get_window_extent(renderer) for t in labels]
        for (a, ta), (b, tb) in itertools.combinations(zip(boxes, labels, strict=True), 2):
            assert not a.overlaps(b), f"labels {ta.get_text()} and {tb.get_text()} overlap"
        legends = [leg.get_window_extent(renderer) for leg in _legends(fig)]
        assert len(legends) == 2  # the legend and the numbered key
        assert not legends[0].overlaps(legends[1])
        ax_box = fig.axes[0].get_window_extent(renderer)
        for bb, t in zip(boxes, labels, strict=True):
            assert not any(bb.overlaps(leg) for leg in legends), f"label {t.get_text()} runs into a legend"
            assert ax_box.x0 <= bb.x0 and bb.x1 <= ax_box.x1 and ax_box.y0 <= bb.y0 and bb.y1 <= ax_box.y1
        for leg in legends:  # nothing falls off the figure, the key included
            assert fig.bbox.x0 <= leg.x0 and leg.x1 <= fig.bbox.x1 and fig.bbox.y0 <= leg.y0 and leg.y1 <= fig.bbox.y1
        title = fig.axes[0].title.get_window_extent(renderer)
        assert fig.bbox.y0 <= title.y0 and title.y1 <= fig.bbox.y1
    finally:
        plt.close(fig)


def test_trajectory_key_names_every_object_by_its_number() -> None:
    truth = challenging_truth()
    fig = plots.trajectory_figure(_statuses(), room_map(), truth)
    try:
        texts = _legend_texts(fig)
        for o in truth.objects:
            assert f"{o.object_id}  {o.label}" in texts
    finally:
        plt.close(fig)


def test_trajectory_legend_explains_everything_drawn() -> None:
    fig = plots.trajectory_figure(_statuses(), room_map(), challenging_truth())
    try:
        text = "\n".join(_legend_texts(fig))
        for needle in ("ground-truth furniture", "ground-truth object", "heading", "start", "occupied cell",
                       "free cell", "unknown cell", "viewpoint", "trajectory"):
            assert needle in text, needle
    finally:
        plt.close(fig)


def test_trajectory_without_truth_or_poses_still_renders(tmp_path: Path) -> None:
    path = plots.plot_trajectory([_status(0, n_nodes=0)], None, None, tmp_path / "t.png", title="empty")
    assert path.stat().st_size > 0


@pytest.mark.parametrize("kind", ["entropy", "bands", "trajectory", "f1"])
def test_titles_name_scene_and_perception_once(kind: str) -> None:
    sts = _statuses()
    builders = {
        "entropy": lambda **kw: plots.entropy_figure({"scout": sts}, **kw),
        "bands": lambda **kw: plots.entropy_bands_figure({"scout": [sts, sts[:10]]}, **kw),
        "trajectory": lambda **kw: plots.trajectory_figure(sts, room_map(), challenging_truth(), **kw),
        "f1": lambda **kw: plots.f1_figure({"scout": [(1, 0.2, 0.1), (2, 0.4, 0.3)]}, **kw),
    }
    for title in ("simple scout", "F1 against observations", ""):
        fig = builders[kind](title=title, scene="simple", perception="embedded")
        try:
            shown = fig.axes[0].get_title()
            assert "simple" in shown and "embedded" in shown, shown
            assert shown.count("simple") == 1 and shown.count("embedded") == 1, shown
            assert title in shown
        finally:
            plt.close(fig)


def test_compose_title_keeps_a_title_that_has_both() -> None:
    t = "simple: mean node entropy (embedded perception)"
    assert plots.compose_title(t, scene="simple", perception="embedded") == t
    assert plots.compose_title("simple scout", scene="simple", perception="embedded") == \
        "simple scout (embedded perception)"
    assert plots.compose_title("x") == "x"


def test_entropy_band_is_explained_and_spans_min_to_max() -> None:
    a = [_status(k, mean_h=1.0 + k) for k in range(4)]
    b = [_status(k, mean_h=3.0 + k) for k in range(4)]
    fig = plots.entropy_bands_figure({"scout": [a, b]}, title="x")
    try:
        texts = _legend_texts(fig)
        assert any("mean over 2 trials" in t for t in texts), texts
        assert any("min to max over trials" in t for t in texts), texts
        ax = fig.axes[0]
        assert np.allclose(ax.lines[0].get_ydata(), [2.0, 3.0, 4.0, 5.0])  # the mean of the two trials
        ys = ax.collections[0].get_paths()[0].vertices[:, 1]
        assert ys.min() == pytest.approx(1.0) and ys.max() == pytest.approx(6.0)  # band: min..max of the trials
    finally:
        plt.close(fig)


def test_entropy_legend_says_mean_and_max_over_nodes() -> None:
    fig = plots.entropy_figure({"scout": _statuses()})
    try:
        texts = _legend_texts(fig)
        assert "scout: mean over graph nodes" in texts and "scout: max over graph nodes" in texts
    finally:
        plt.close(fig)


def test_old_call_signatures_still_write_files(tmp_path: Path) -> None:
    sts = _statuses()
    plots.plot_entropy({"scout": sts}, tmp_path / "e.png", title="simple scout")
    plots.plot_entropy_bands({"scout": [sts]}, tmp_path / "b.png", title="b")
    plots.plot_trajectory(sts, room_map(), challenging_truth(), tmp_path / "t.png", title="simple scout")
    plots.plot_f1({"scout": [(1, 0.5, 0.2)]}, tmp_path / "f.png", title="F1 against observations")
    for name in ("e.png", "b.png", "t.png", "f.png"):
        assert (tmp_path / name).stat().st_size > 0
    assert not plt.get_fignums()  # every figure closed


def test_depth_colorbar_is_beside_an_unchanged_image() -> None:
    depth = np.tile(np.linspace(0.5, 3.0, 160, dtype=np.float32), (120, 1))
    depth[:10, :10] = 0.0
    out = depth_with_colorbar(depth)
    assert out.shape[0] == 120 and out.shape[1] > 160 + 20 and out.dtype == np.uint8
    assert np.array_equal(out[:, :160], colorize_depth(depth))
    panel = out[:, 160:].astype(int)
    # The bar: the ramp's far colour (blue) near its top, its near colour (red) near its bottom.
    column = panel[:, 4 + 3]
    coloured = np.flatnonzero(np.ptp(column, axis=1) > 60)
    top, bottom = column[coloured[0] + 2], column[coloured[-1] - 2]
    assert top[2] > top[0] and bottom[0] > bottom[2]
    assert (panel < 100).all(axis=-1).sum() > 30  # tick labels and the "no return" swatch are dark pixels


def test_snapshot_depth_png_has_a_colour_bar(tmp_path: Path) -> None:
    assert main(["--scenario", "simple", "--out", str(tmp_path), "--renderer", "tiny", "--width", "160",
                 "--height", "120"]) == 0
    with Image.open(tmp_path / "simple_front_rgb.png") as rgb, Image.open(tmp_path / "simple_front_depth.png") as d:
        assert rgb.size == (160, 120)
        assert d.height == 120 and d.width > 160


def test_label_text_is_drawn_as_text() -> None:
    fig = plots.trajectory_figure([], None, packed_truth(4))
    try:
        assert all(isinstance(t, Text) for t in fig.axes[0].texts)
        assert len(fig.axes) == 2  # the map and the key beside it
    finally:
        plt.close(fig)
