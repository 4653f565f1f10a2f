"""Ground-truth relation rules on hand-built boxes."""

from __future__ import annotations

import numpy as np

from services.sim.relations import Item, compute_relations, footprint_gap_m, segment_hits_rect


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
