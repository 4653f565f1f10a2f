"""Ground-truth relation rules on hand-built boxes."""

from __future__ import annotations

import numpy as np

from services.sim.relations import (
    Item,
    compute_relations,
    convex_hull_xy,
    footprint_gap_m,
    footprint_halfplanes,
    segment_hits_convex,
    segment_hits_rect,
)


def box(oid: int, x0: float, x1: float, *, y0: float = 0.0, y1: float = 0.1, z0: float = 0.4, z1: float = 0.5,
        surface: tuple = (0, 0), support: int | None = 0, surface_z: float = 0.4, **kw) -> Item:  # type: ignore[no-untyped-def]
    return Item(object_id=oid, box_min=np.array([x0, y0, z0]), box_max=np.array([x1, y1, z1]), surface=surface,
                support_id=support, surface_z_m=surface_z, **kw)


SHELF = box(0, -1.0, 1.0, y0=-0.2, y1=0.3, z0=0.0, z1=0.8, surface=("floor",), support=None, surface_z=0.0)


def rel(rs, kind):  # type: ignore[no-untyped-def]
    return {(r.subject, r.object) for r in rs if r.relation == kind}


def test_row_of_three_gives_two_next_to_and_three_on() -> None:
    items = [SHELF, box(1, 0.0, 0.1), box(2, 0.15, 0.25), box(3, 0.30, 0.40)]
    rs = compute_relations(items, max_gap_m=0.3)
    assert rel(rs, "on") == {(1, 0), (2, 0), (3, 0)}
    # 1 and 3 are 0.2 m apart (within the gap) but 2 lies between them.
    assert rel(rs, "next_to") == {(1, 2), (2, 3)}


def test_gap_threshold_and_separate_surfaces() -> None:
    items = [SHELF, box(1, 0.0, 0.1), box(2, 0.45, 0.55), box(3, 0.12, 0.2, surface=(0, 1), z0=0.8, z1=0.9,
                                                                   surface_z=0.8)]
    rs = compute_relations(items, max_gap_m=0.3)
    assert rel(rs, "next_to") == set()  # 1-2: gap 0.35 m; 3 is on another board
    assert rel(rs, "on") == {(1, 0), (2, 0), (3, 0)}


def test_object_behind_another_is_next_to_it_and_to_diagonal_neighbours() -> None:
    # 2 stands behind 1 (y larger); 3 is beside 1. Segment 2-3 passes behind 1, so 2-3 are next to each other.
    items = [SHELF, box(1, 0.0, 0.1, y0=0.0, y1=0.08), box(2, 0.0, 0.1, y0=0.12, y1=0.2),
             box(3, 0.15, 0.25, y0=0.0, y1=0.08)]
    assert rel(compute_relations(items, max_gap_m=0.3), "next_to") == {(1, 2), (1, 3), (2, 3)}


def test_inside_versus_on_a_container_and_belong() -> None:
    tray = box(5, 1.0, 1.4, y0=0.0, y1=0.3, z0=0.0, z1=0.05, surface=("floor",), support=None, surface_z=0.0,
               is_container=True, rim_z_m=0.05)
    lamp = box(6, 1.1, 1.3, y0=0.05, y1=0.25, z0=0.01, z1=0.37, surface=(5, 0), support=5, surface_z=0.01)
    pen = box(7, 1.15, 1.2, y0=0.1, y1=0.12, z0=0.01, z1=0.04, surface=(5, 0), support=5, surface_z=0.01)
    cap = box(8, 1.15, 1.2, y0=0.13, y1=0.14, z0=0.01, z1=0.02, surface=(5, 0), support=5, surface_z=0.01,
              part_of=7)
    rs = compute_relations([SHELF, tray, lamp, pen, cap], max_gap_m=0.3)
    assert rel(rs, "on") == {(6, 5)}  # the lamp sticks far out of a 5 cm tray: on, as the paper counts it
    assert rel(rs, "inside") == {(7, 5), (8, 5)}  # the pen is below the rim
    assert rel(rs, "belong") == {(8, 7)}
    assert (0, 5) in rel(rs, "next_to")  # shelf and tray both stand on the floor, 0.0 m gap in x


def test_geometry_helpers() -> None:
    a, b = box(1, 0.0, 0.1), box(2, 0.4, 0.5, y0=0.4, y1=0.5)
    assert np.isclose(footprint_gap_m(a, b), np.hypot(0.3, 0.3))
    assert segment_hits_rect(np.array([0.0, 0.0]), np.array([1.0, 1.0]), np.array([0.4, 0.4]), np.array([0.6, 0.6]))
    assert not segment_hits_rect(np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([0.4, 0.1]),
                                 np.array([0.6, 0.2]))


def test_paper_rule_row_of_three_and_another_board() -> None:
    # A B C in a row on board 0; D stands on board 1 of the same shelf, right above B.
    a, b, c = box(1, 0.0, 0.1), box(2, 0.15, 0.25), box(3, 0.30, 0.40)
    d = box(4, 0.15, 0.25, surface=(0, 1), z0=0.8, z1=0.9, surface_z=0.8)
    rs = compute_relations([SHELF, a, b, c, d])  # default: the paper's rule, no distance bound
    assert rel(rs, "next_to") == {(1, 2), (2, 3)}  # B lies between A and C; D is on another board
    assert not any(4 in pair for pair in rel(rs, "next_to"))
    assert rel(rs, "on") == {(1, 0), (2, 0), (3, 0), (4, 0)}


def test_paper_rule_has_no_distance_bound_but_max_gap_still_can() -> None:
    far = [SHELF, box(1, -0.9, -0.8), box(2, 0.8, 0.9)]  # 1.6 m apart, nothing between them
    assert rel(compute_relations(far, max_gap_m=None), "next_to") == {(1, 2)}
    assert rel(compute_relations(far, max_gap_m=0.3), "next_to") == set()


def test_touching_neighbours_do_not_block_and_rotated_footprint_blocks_what_it_covers() -> None:
    # 2 touches 1 and 3 exactly: the 2 mm shrink keeps 1-2 and 2-3 next to each other, 1-3 blocked.
    row = [SHELF, box(1, 0.0, 0.1), box(2, 0.1, 0.2), box(3, 0.2, 0.3)]
    assert rel(compute_relations(row), "next_to") == {(1, 2), (2, 3)}
    # A 45-degree-yawed square between 1 and 3 but off their line (y 0.05): its world box reaches the line, its
    # oriented footprint (a diamond with its lower corner at y 0.07) does not.
    diamond_xy = np.array([[0.5, 0.07], [0.57, 0.14], [0.5, 0.21], [0.43, 0.14]])
    lo = np.array([0.43, 0.04, 0.4])  # a world box taller in y than the diamond: the yawed object's loose box
    hi = np.array([0.57, 0.21, 0.5])
    ends = [SHELF, box(1, 0.0, 0.1), box(3, 0.9, 1.0)]
    loose = Item(object_id=5, box_min=lo, box_max=hi, surface=(0, 0), support_id=0, surface_z_m=0.4)
    tight = Item(object_id=5, box_min=lo, box_max=hi, surface=(0, 0), support_id=0, surface_z_m=0.4,
                 footprint_xy_m=diamond_xy)
    assert (1, 3) not in rel(compute_relations([*ends, loose]), "next_to")
    assert (1, 3) in rel(compute_relations([*ends, tight]), "next_to")
    # Moved onto the line, the diamond blocks.
    on_line = Item(object_id=5, box_min=lo, box_max=hi, surface=(0, 0), support_id=0, surface_z_m=0.4,
                   footprint_xy_m=diamond_xy - np.array([0.0, 0.05]))
    assert (1, 3) not in rel(compute_relations([*ends, on_line]), "next_to")


def test_convex_segment_test_matches_the_rectangle_test() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        p, q = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
        lo = rng.uniform(-0.8, 0.3, 2)
        hi = lo + rng.uniform(0.05, 0.5, 2)
        it = Item(object_id=0, box_min=np.r_[lo, 0.0], box_max=np.r_[hi, 1.0], surface=("floor",), support_id=None,
                  surface_z_m=0.0)
        corners = np.array([[lo[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]], [hi[0], lo[1]]])  # any order
        as_poly = Item(object_id=0, box_min=it.box_min, box_max=it.box_max, surface=("floor",), support_id=None,
                       surface_z_m=0.0, footprint_xy_m=corners)
        want = segment_hits_rect(p, q, lo + 0.002, hi - 0.002)
        assert segment_hits_convex(p, q, footprint_halfplanes(it, shrink_m=0.002)) == want
        assert segment_hits_convex(p, q, footprint_halfplanes(as_poly, shrink_m=0.002)) == want


def test_footprint_from_all_corners_of_a_rolled_box() -> None:
    # 8 corners of a box rolled about x, dropped to xy: repeated and interior points must not matter.
    square = np.array([[0.4, 0.0], [0.6, 0.0], [0.6, 0.1], [0.4, 0.1]])
    top_face = square + np.array([0.0, 0.02])  # a rolled box: its top face is shifted in y
    corners = np.vstack([square, top_face, [[0.5, 0.05]]])  # and a point inside
    hull = convex_hull_xy(corners)
    assert len(hull) == 4 and {tuple(np.round(c, 6)) for c in hull} == {(0.4, 0.0), (0.6, 0.0), (0.6, 0.12),
                                                                        (0.4, 0.12)}
    it = Item(object_id=5, box_min=np.array([0.4, 0.0, 0.4]), box_max=np.array([0.6, 0.12, 0.5]), surface=(0, 0),
              support_id=0, surface_z_m=0.4, footprint_xy_m=corners)
    ends = [SHELF, box(1, 0.0, 0.1), box(3, 0.9, 1.0)]
    assert (1, 3) not in rel(compute_relations([*ends, it]), "next_to")  # the segment y = 0.05 crosses it
