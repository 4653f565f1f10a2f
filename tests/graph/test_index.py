"""The spatial index of the graph: box queries against a scan, the indexed core against the scanning one, and a
far node that no step of a frame may look at."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.geometry import PinholeIntrinsics, camera_pose, project
from services.graph.core import CameraView, ObjectNode, Psgg, Vocab
from services.graph.index import BoxIndex, frustum_box
from services.graph.params import PsggParams
from services.graph.synthetic import box_surface, observation, unit


def test_box_query_matches_a_scan_after_moves_and_removals() -> None:
    rng = np.random.default_rng(3)
    index = BoxIndex(cell_m=0.5)
    boxes: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for step in range(400):
        i = int(rng.integers(0, 60))
        if step % 7 == 0:
            index.remove(i)
            boxes.pop(i, None)
        else:
            lo = rng.uniform(-4, 4, 3)
            hi = lo + rng.uniform(0, 1.5, 3) ** 2  # some flat, some larger than a cell
            index.put(i, lo, hi)
            boxes[i] = (lo, hi)
    assert len(index) == len(boxes)
    for _ in range(200):
        qlo = rng.uniform(-5, 5, 3)
        qhi = qlo + rng.uniform(0, 3, 3)
        expected = {i for i, (lo, hi) in boxes.items() if np.all(lo <= qhi) and np.all(qlo <= hi)}
        assert index.query(qlo, qhi) == expected


def test_a_box_touching_the_query_face_counts_and_a_cell_size_must_be_positive() -> None:
    index = BoxIndex(cell_m=1.0)
    index.put(7, np.array([1.0, 0.0, 0.0]), np.array([2.0, 1.0, 1.0]))
    assert index.query(np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0])) == {7}  # closed boxes
    assert index.query(np.array([0.0, 0.0, 0.0]), np.array([0.999, 1.0, 1.0])) == set()
    with pytest.raises(ValueError):
        BoxIndex(cell_m=0.0)


def test_the_frustum_box_holds_every_point_that_projects_into_the_image() -> None:
    intr = PinholeIntrinsics.from_fov(width=64, height=48, fov_y_rad=1.0)
    T = camera_pose(x_m=1.0, y_m=2.0, yaw_rad=0.7, height_m=1.2, pitch_rad=0.3)
    lo, hi = frustum_box(intr, T, 4.0)
    pts = np.random.default_rng(0).uniform(-6, 8, (20000, 3))
    uv, z = project(pts, intr, T)
    seen = (z > 0) & (z <= 4.0) & (uv[:, 0] >= 0) & (uv[:, 0] < 64) & (uv[:, 1] >= 0) & (uv[:, 1] < 48)
    assert seen.sum() > 100
    assert np.all(pts[seen] >= lo) and np.all(pts[seen] <= hi)
    assert np.all(hi - lo < 10.0)  # and it is a bound, not the whole space


LABELS = [f"c{k}" for k in range(6)]


def _random_scene(rng: np.random.Generator) -> list[tuple[np.ndarray, int]]:
    """Objects on the floor and on three two-board shelves over a 6 m x 6 m room, with their label index."""
    out: list[tuple[np.ndarray, int]] = []
    for s in range(3):
        x, y = 1.5 + 1.8 * s, 1.0 + 1.5 * s
        out.append((box_surface((x, y, 0.0), (x + 1.0, y + 0.4, 0.8), step_m=0.02), 0))
        for k in range(4):
            ox, oz = x + 0.05 + 0.24 * k, (0.0 if k % 2 else 0.4)
            out.append((box_surface((ox, y + 0.1, oz), (ox + 0.1, y + 0.2, oz + 0.12), step_m=0.02), 1 + k % 5))
    for _ in range(25):
        x, y = rng.uniform(0, 6, 2)
        size = rng.uniform(0.08, 0.4)
        out.append((box_surface((x, y, 0.0), (x + size, y + size, size), step_m=0.02), int(rng.integers(1, 6))))
    return out


def _frames(rng: np.random.Generator, scene: list[tuple[np.ndarray, int]], n: int, dim: int
            ) -> list[tuple[list, tuple[float, float]]]:
    E = np.eye(dim)
    frames = []
    centres = np.array([pts.mean(axis=0)[:2] for pts, _ in scene])
    for _ in range(n):
        cam = rng.uniform(0, 6, 2)
        near = np.argsort(np.linalg.norm(centres - cam, axis=1))[:int(rng.integers(3, 10))]
        obs = []
        for i in near:
            pts, k = scene[int(i)]
            if rng.random() < 0.3:  # a partial view: a fragment for the merge to find
                pts = pts[pts[:, 0] < np.median(pts[:, 0])]
            f = unit(E[k] + rng.normal(0, 0.3, dim))
            obs.append(observation(pts + rng.normal(0, 0.004, pts.shape), f, f))
        frames.append((obs, (float(cam[0]), float(cam[1]))))
    return frames


@pytest.mark.parametrize("belief", ["paper", "dirichlet"])
def test_the_indexed_core_builds_the_graph_the_scan_builds(belief: str) -> None:
    rng = np.random.default_rng(11)
    scene = _random_scene(rng)
    vocab = Vocab.create(vocabulary_id="v", model_id="t", labels=LABELS, embeddings=np.eye(len(LABELS)))
    intr = PinholeIntrinsics.from_fov(width=64, height=48, fov_y_rad=1.0)
    depth = np.full((48, 64), 5.0, np.float32)
    fast = Psgg(PsggParams(belief=belief, tau=5.0), vocab)
    scan = Psgg(PsggParams(belief=belief, tau=5.0), vocab, spatial_index=False)
    assert fast.index is not None and scan.index is None
    n_merged = n_missed = 0
    for t, (obs, cam_xy) in enumerate(_frames(rng, scene, 30, len(LABELS))):
        T = camera_pose(x_m=cam_xy[0], y_m=cam_xy[1], yaw_rad=float(rng.uniform(-math.pi, math.pi)), height_m=0.8,
                        pitch_rad=0.2)
        camera = CameraView(depth=depth, intrinsics=intr, T_world_cam=T)
        a = fast.integrate(obs, frame_id=t, camera_xy=cam_xy, camera=camera)
        b = scan.integrate(obs, frame_id=t, camera_xy=cam_xy, camera=camera)
        assert (a.created, a.updated, a.merged, a.missed) == (b.created, b.updated, b.merged, b.missed)
        assert list(fast.nodes) == list(scan.nodes)
        for i in fast.nodes:
            np.testing.assert_array_equal(fast.nodes[i].box_min, scan.nodes[i].box_min)
            np.testing.assert_array_equal(fast.nodes[i].log_belief, scan.nodes[i].log_belief)
            assert fast.nodes[i].existence_log_odds == scan.nodes[i].existence_log_odds
        assert fast.edges == scan.edges
        n_merged += len(a.merged)
        n_missed += len(a.missed)
    rels = {e[2] for e in scan.edges}
    # the scene exercised what the index must not change: merges, several relations (and misses with existence)
    assert n_merged > 0 and {"on", "next_to"} <= rels and len(scan.nodes) > 20
    assert n_missed > 0 or belief == "paper"
    full = sorted(fast.edges)
    fast.refresh_edges()
    assert sorted(fast.edges) == full  # the incremental edges are the full recomputation's


class _Tripwire(ObjectNode):
    """A node whose every field read fails: no step may read a node the index did not return."""

    def __getattribute__(self, name: str) -> object:
        if name in ("node_id", "__class__", "__dict__"):
            return object.__getattribute__(self, name)
        raise AssertionError(f"node far away read: {name}")


def test_a_far_node_is_never_considered() -> None:
    vocab = Vocab.create(vocabulary_id="v", model_id="t", labels=LABELS, embeddings=np.eye(len(LABELS)))
    g = Psgg(PsggParams(belief="dirichlet", tau=5.0), vocab)
    mug = box_surface((0.0, 0.0, 0.0), (0.1, 0.1, 0.12))
    g.integrate([observation(mug, unit([1, 0, 0, 0, 0, 0]), unit([1, 0, 0, 0, 0, 0]))], frame_id=0,
                camera_xy=(0.0, -1.0))
    far = object.__new__(_Tripwire)
    object.__setattr__(far, "node_id", 99)
    g.nodes[99] = far
    g.next_node_id = 100
    assert g.index is not None
    g.index.put(99, np.array([40.0, 40.0, 0.0]), np.array([40.2, 40.2, 0.2]))
    intr = PinholeIntrinsics.from_fov(width=64, height=48, fov_y_rad=1.0)
    T = camera_pose(x_m=0.05, y_m=-1.0, yaw_rad=math.pi / 2, height_m=0.4, pitch_rad=0.0)
    camera = CameraView(depth=np.full((48, 64), 5.0, np.float32), intrinsics=intr, T_world_cam=T)
    book = box_surface((0.3, 0.0, 0.0), (0.5, 0.15, 0.05))
    for t in range(1, 4):
        report = g.integrate([observation(mug, unit([1, 0, 0, 0, 0, 0]), unit([1, 0, 0, 0, 0, 0])),
                              observation(book, unit([0, 1, 0, 0, 0, 0]), unit([0, 1, 0, 0, 0, 0]))],
                             frame_id=t, camera_xy=(0.05, -1.0), camera=camera)
        assert 99 not in report.updated + report.missed
    assert any(e[2] == "next_to" for e in g.edges)  # the frame's own steps did run


def test_edges_of_a_dirty_node_with_a_partner_beyond_the_dirty_region_survive() -> None:
    # a row of boxes 25 cm apart: a frame that sees the first makes the next two dirty (within dirty_radius_m), and
    # the third, clean but next to the second, must stay its neighbour
    vocab = Vocab.create(vocabulary_id="v", model_id="t", labels=LABELS, embeddings=np.eye(len(LABELS)))
    row = [box_surface((0.35 * k, 0.0, 0.0), (0.35 * k + 0.1, 0.1, 0.1)) for k in range(6)]
    f = unit([1, 0, 0, 0, 0, 0])
    graphs = [Psgg(PsggParams(belief="paper", tau=5.0), vocab, spatial_index=s) for s in (True, False)]
    for g in graphs:
        g.integrate([observation(p, f, f) for p in row], frame_id=0, camera_xy=(0.0, -1.0))
        assert (2, 3, "next_to") in g.edges
        g.integrate([observation(row[0] + np.array([0.0, 0.0, 0.001]), f, f)], frame_id=1, camera_xy=(0.0, -1.0))
    assert graphs[0].edges == graphs[1].edges and (2, 3, "next_to") in graphs[0].edges
