"""Each edge rule on constructed boxes (indices are input order)."""

from __future__ import annotations

import numpy as np

from services.graph.edges import box_gap, compute_edges, segments_hit_boxes
from services.graph.params import PsggParams
from services.graph.synthetic import box_surface


def run(boxes: list[tuple[tuple[float, ...], tuple[float, ...]]], points: list[np.ndarray] | None = None,
        **params: float) -> set[tuple[int, int, str]]:
    bmin = np.array([b[0] for b in boxes], float)
    bmax = np.array([b[1] for b in boxes], float)
    pts = points if points is not None else [box_surface(lo, hi) for lo, hi in boxes]
    return set(compute_edges(bmin, bmax, pts, PsggParams(**params)))


SHELF = ((0.0, 0.0, 0.0), (1.3, 0.4, 0.9))


def shelf_points() -> np.ndarray:
    return np.concatenate([box_surface((0, 0, 0.39), (1.3, 0.4, 0.4), faces=("z+",)),  # lower board top z=0.40
                           box_surface((0, 0, 0.79), (1.3, 0.4, 0.8), faces=("z+",)),  # upper board top z=0.80
                           box_surface((0, 0, 0), (1.3, 0.4, 0.9), faces=("x-", "x+", "y+"))])


def test_on_a_shelf_board_and_on_a_box_top() -> None:
    mug = ((0.2, 0.1, 0.40), (0.3, 0.2, 0.50))  # on the lower board
    can = ((0.6, 0.1, 0.80), (0.7, 0.2, 0.95))  # on the upper board
    book = ((1.0, 0.1, 0.40), (1.2, 0.3, 0.45))
    cup = ((1.05, 0.15, 0.45), (1.12, 0.22, 0.55))  # on the book, not the shelf: the narrowest support wins
    pts = [shelf_points()] + [box_surface(lo, hi) for lo, hi in (mug, can, book, cup)]
    edges = run([SHELF, mug, can, book, cup], pts)
    assert {e for e in edges if e[2] == "on"} == {(1, 0, "on"), (2, 0, "on"), (3, 0, "on"), (4, 3, "on")}
    assert not any(e[2] == "inside" for e in edges)  # the shelf's box contains them, but they are supported


def test_on_needs_support_points_at_the_bottom() -> None:
    mug = ((0.2, 0.1, 0.50), (0.3, 0.2, 0.60))  # floating 10 cm above the lower board
    edges = run([SHELF, mug], [shelf_points(), box_surface(*mug)])
    assert (1, 0, "on") not in edges
    assert (1, 0, "inside") in edges  # fully within the shelf's box and unsupported: containment


def test_side_by_side_peers_are_not_on_each_other() -> None:
    a = ((0.0, 0.0, 0.40), (0.1, 0.1, 0.5))
    b = ((0.12, 0.0, 0.40), (0.22, 0.1, 0.5))
    assert run([a, b]) == {(0, 1, "next_to")}


def test_inside_a_container() -> None:
    bin_box = ((0.0, 0.0, 0.0), (0.4, 0.4, 0.4))
    toy = ((0.15, 0.15, 0.1), (0.25, 0.25, 0.2))  # held inside, no floor points under it
    bin_pts = box_surface(*bin_box, faces=("x-", "x+", "y-", "y+"))
    bin_pts = bin_pts[(bin_pts[:, 2] > 0.3)]  # only the rim is seen
    edges = run([bin_box, toy], [bin_pts, box_surface(*toy)])
    assert edges == {(1, 0, "inside")}
    # too big to be contained (vol ratio above inside_max_volume_ratio)
    assert (1, 0, "inside") not in run([bin_box, toy], [bin_pts, box_surface(*toy)], inside_max_volume_ratio=0.01)


def test_belong_part_of_a_whole() -> None:
    cabinet = ((0.0, 0.0, 0.0), (0.5, 0.5, 1.0))
    handle = ((0.2, -0.02, 0.6), (0.3, 0.0, 0.65))  # on the front face, not resting on anything
    edges = run([cabinet, handle])
    assert edges == {(1, 0, "belong")}
    # a small thing standing on the floor beside the cabinet is not a part of it
    beside = ((0.2, -0.03, 0.0), (0.3, 0.0, 0.05))
    assert (1, 0, "belong") not in run([cabinet, beside])


def test_next_to_needs_no_third_object_between() -> None:
    a = ((0.0, 0.0, 0.4), (0.1, 0.1, 0.5))
    b = ((0.15, 0.0, 0.4), (0.25, 0.1, 0.5))
    c = ((0.30, 0.0, 0.4), (0.40, 0.1, 0.5))
    wide = {"next_to_max_gap_m": 0.5}  # a-c is close enough; only b in between prevents the edge
    assert run([a, b, c], **wide) == {(0, 1, "next_to"), (1, 2, "next_to")}
    assert run([a, c], **wide) == {(0, 1, "next_to")}
    assert run([a, c], next_to_max_gap_m=0.15) == set()  # 0.2 m apart > 0.15 m
    assert run([a, c]) == {(0, 1, "next_to")}  # within the 0.30 m default


def test_next_to_needs_the_same_surface() -> None:
    a = ((0.20, 0.1, 0.40), (0.30, 0.2, 0.50))  # on the lower board
    b = ((0.40, 0.1, 0.80), (0.50, 0.2, 0.95))  # on the upper board: box gap sqrt(0.1^2 + 0.3^2) = 0.316 m
    pts = [shelf_points(), box_surface(*a), box_surface(*b)]
    wide = {"next_to_max_gap_m": 0.5, "next_to_require_z_overlap": False}
    # both on the one shelf node, but bottoms 0.4 m apart (two boards): no edge; without the rule: next_to
    edges = run([SHELF, a, b], pts, **wide)
    assert {(1, 0, "on"), (2, 0, "on")} <= edges and (1, 2, "next_to") not in edges
    assert (1, 2, "next_to") in run([SHELF, a, b], pts, next_to_same_support=False, **wide)
    # two things on the floor (no support node), bottoms level: neighbours; one of them raised 20 cm: not
    f1, f2 = ((2.0, 0.0, 0.0), (2.1, 0.1, 0.1)), ((2.2, 0.0, 0.0), (2.3, 0.1, 0.1))
    assert run([f1, f2]) == {(0, 1, "next_to")}
    f3 = ((2.2, 0.0, 0.2), (2.3, 0.1, 0.3))
    assert run([f1, f3], next_to_require_z_overlap=False) == set()
    assert run([f1, f3], next_to_require_z_overlap=False, next_to_same_support=False) == {(0, 1, "next_to")}
    # one on the shelf, one on the floor beside it, level with each other in height: different supports
    floor = ((1.35, 0.1, 0.0), (1.45, 0.2, 0.5))
    low = ((1.2, 0.1, 0.40), (1.28, 0.2, 0.48))
    edges = run([SHELF, low, floor], [shelf_points(), box_surface(*low), box_surface(*floor)])
    assert (1, 0, "on") in edges and (1, 2, "next_to") not in edges


def test_on_finds_a_board_seen_only_in_front_of_the_object() -> None:
    # the board's top is seen only up to 6 cm in front of the mug (the mug hides the rest): the support points lie
    # outside a 3 cm grown footprint but inside the 8 cm default
    mug = ((0.2, 0.15, 0.40), (0.3, 0.25, 0.50))
    board = box_surface((0.0, 0.0, 0.40), (1.3, 0.09, 0.40), faces=("z+",))  # y <= 0.09: 6 cm before the mug
    pts = [np.concatenate([board, box_surface((0, 0, 0), (1.3, 0.4, 0.9), faces=("x-", "x+"))]), box_surface(*mug)]
    assert (1, 0, "on") in run([SHELF, mug], pts)
    assert (1, 0, "on") not in run([SHELF, mug], pts, on_footprint_margin_m=0.03)


def test_on_for_a_partly_hidden_subject() -> None:
    # a stapler behind a mug shows only its top 1 cm: its seen bottom is 5 cm above the board it stands on
    top_only = ((0.2, 0.1, 0.45), (0.36, 0.13, 0.46))
    pts = [shelf_points(), box_surface(*top_only)]
    assert (1, 0, "on") in run([SHELF, top_only], pts)  # 5 cm <= on_max_gap_m 3 cm + on_max_drop_m 6 cm
    assert (1, 0, "on") not in run([SHELF, top_only], pts, on_max_drop_m=0.0)


def test_next_to_ignores_the_shared_support_and_needs_height_overlap() -> None:
    a = ((0.2, 0.1, 0.40), (0.3, 0.2, 0.50))
    b = ((0.35, 0.1, 0.40), (0.45, 0.2, 0.50))
    high = ((0.35, 0.1, 0.60), (0.45, 0.2, 0.70))  # 10 cm above b's top, within the gap but not side by side
    pts = [shelf_points(), box_surface(*a), box_surface(*b), box_surface(*high)]
    edges = run([SHELF, a, b, high], pts)
    assert (1, 2, "next_to") in edges  # the shelf's box holds both centres: not "between"
    assert (2, 3, "next_to") not in edges and (1, 3, "next_to") not in edges
    edges_any_height = run([SHELF, a, b, high], pts, next_to_require_z_overlap=False, next_to_same_support=False)
    assert (2, 3, "next_to") in edges_any_height
    # the surface rule alone also separates them (b stands on the board, high floats in the shelf's box)
    assert (2, 3, "next_to") not in run([SHELF, a, b, high], pts, next_to_require_z_overlap=False)


def test_geometry_helpers() -> None:
    bmin = np.array([[0.0, 0, 0], [2.0, 0, 0]])
    bmax = np.array([[1.0, 1, 1], [3.0, 1, 1]])
    np.testing.assert_allclose(box_gap(bmin, bmax), [[0, 1], [1, 0]])
    hit = segments_hit_boxes(np.array([[-1.0, 0.5, 0.5], [-1.0, 2.0, 0.5]]), np.array([[5.0, 0.5, 0.5],
                                                                                        [5.0, 2.0, 0.5]]), bmin, bmax)
    assert hit.tolist() == [[True, True], [False, False]]
    short = segments_hit_boxes(np.array([[-1.0, 0.5, 0.5]]), np.array([[-0.5, 0.5, 0.5]]), bmin, bmax)
    assert short.tolist() == [[False, False]]
