"""Segmentation gaps of the embedded backend (issue 14): trays on the floor, a shelf's top compartment, wall
pieces at the floor, lamps cut at their stems, objects against a wall, a box's top on a table. Frames are built by
hand from boxes (``synthetic.render_boxes``)."""

from __future__ import annotations

import numpy as np

from services.perception.core import mask_bbox
from services.perception.panels import split_at_vertical_planes
from services.perception.segmentation import (
    DepthProposer,
    coplanar_panel,
    normals_from_points,
    piece_rows,
    point_map,
    top_board_height,
    vertical_plane_fragment,
)
from services.perception.structures import board_members
from services.perception.synthetic import Box, synthetic_frame
from services.perception.text import l2_normalize

FLOOR = Box((-1.0, -3.0, -0.02), (4.0, 3.0, 0.0), -1, (120, 120, 120))
WALL = Box((3.0, -3.0, 0.0), (3.05, 3.0, 2.5), -1, (200, 200, 190))


def _proposer(**switches: bool) -> DepthProposer:
    """The proposer at the tests' sizes, with the issue-14 steps switched as given (all on by default)."""
    # only the bool switches are passed (mypy cannot tell them from the ssd argument)
    return DepthProposer(min_mask_pixels=60, max_instance_extent_m=0.9, max_depth_m=8.0, **switches)  # type: ignore[arg-type]


def _iou(mask: np.ndarray, target: np.ndarray) -> float:
    return float((mask & target).sum() / max(1, (mask | target).sum()))


def _best(props: list, target: np.ndarray) -> tuple[float, object]:  # type: ignore[type-arg]
    return max(((_iou(p.mask, target), p) for p in props), key=lambda t: t[0], default=(0.0, None))


def _tray(x0: float, y0: float, oid: int) -> list[Box]:
    """A 0.30 x 0.40 m tray 5 cm tall on the floor: a 1 cm floor and 1.2 cm walls (as services/sim's tray)."""
    x1, y1, w, top = x0 + 0.30, y0 + 0.40, 0.012, 0.05
    c = (150, 100, 50)
    return [Box((x0, y0, 0.0), (x1, y1, 0.01), oid, c),
            Box((x0, y0, 0.0), (x0 + w, y1, top), oid, c), Box((x1 - w, y0, 0.0), (x1, y1, top), oid, c),
            Box((x0, y0, 0.0), (x1, y0 + w, top), oid, c), Box((x0, y1 - w, 0.0), (x1, y1, top), oid, c)]


def test_a_shallow_tray_on_the_floor_is_proposed_and_what_stands_in_it_stays_an_object() -> None:
    # camera at 0.6 m, 8 deg down, 45 deg vertical field of view: the floor is seen from ~1.0 m ahead
    boxes = [FLOOR, WALL, *_tray(1.45, -0.2, 20), Box((1.55, -0.05, 0.01), (1.65, 0.05, 0.17), 1, (40, 40, 200))]
    frame, _ = synthetic_frame(boxes=boxes, width=320, height=240)
    seg = frame.segmentation
    assert seg is not None
    tray, thing = seg == 20, seg == 1
    assert tray.sum() > 1500 and thing.sum() > 500  # both in view
    before = _proposer(propose_low_structures=False).detect(frame, [])
    assert _best(before, tray)[0] < 0.5  # its floor (1 cm up) was removed as floor: only rim pieces remained
    after = _proposer().detect(frame, [])
    iou, prop = _best(after, tray)
    assert iou > 0.7 and prop.extras.get("structure")  # type: ignore[attr-defined]
    assert _best(after, thing)[0] > 0.5  # its lowest 5 cm, behind and above the rim, go to the tray
    assert not any((p.mask & (seg < 0)).sum() > 0.5 * p.mask.sum() for p in after if p.mask is not None)


def test_a_plain_floor_and_a_floor_step_under_5_mm_are_not_low_structures() -> None:
    boxes = [FLOOR, WALL, Box((1.4, -0.3, 0.0), (1.8, 0.3, 0.003), -1, (110, 110, 110))]  # a 3 mm mat
    frame, _ = synthetic_frame(boxes=boxes, width=320, height=240)
    assert _proposer().detect(frame, []) == []


def _lamp(oid: int) -> list[Box]:
    """A lamp on a 0.40 m table top: a 2 cm base, a 1 cm thick stem 0.18 m long, a shade 0.12 m tall, their
    fronts flush (the camera sees near faces only, so a stem behind a box shade's front lies outside its points)."""
    c = (200, 60, 160)
    return [Box((2.03, -0.06, 0.40), (2.15, 0.06, 0.42), oid, c),
            Box((2.03, -0.005, 0.42), (2.04, 0.005, 0.60), oid, c),
            Box((2.03, -0.08, 0.60), (2.19, 0.08, 0.72), oid, c)]


def test_a_lamp_cut_at_its_thin_stem_is_one_proposal_but_two_things_on_two_boards_stay_apart() -> None:
    table = Box((1.8, -0.8, 0.37), (2.4, 0.8, 0.40), 10, (140, 90, 50))
    frame, _ = synthetic_frame(boxes=[FLOOR, WALL, table, *_lamp(1)], width=320, height=240)
    seg = frame.segmentation
    assert seg is not None
    lamp = seg == 1
    def pieces(**kw: bool) -> list:  # type: ignore[type-arg]
        # object proposals on the lamp (the table's structure takes the base's 2 cm sides above its top)
        return [p for p in _proposer(**kw).detect(frame, [])
                if (p.mask & lamp).sum() > 20 and not p.extras.get("structure")]

    parts = pieces(join_links=False)
    assert len(parts) == 2 and _best(parts, lamp)[0] < 0.75  # base and shade apart: the stem is all depth edge
    joined = pieces()
    assert len(joined) == 1 and _iou(joined[0].mask, lamp) > 0.8
    # a box on the table under a board 0.3 m above with a box on it: air between them, not a stem
    board = Box((1.8, -0.8, 0.77), (2.4, 0.8, 0.80), 11, (140, 90, 50))
    low, high = Box((2.05, -0.06, 0.40), (2.17, 0.06, 0.50), 2, (40, 160, 40)), \
        Box((2.05, -0.06, 0.80), (2.17, 0.06, 0.90), 3, (200, 40, 40))
    frame, _ = synthetic_frame(boxes=[FLOOR, WALL, table, board, low, high], width=320, height=240)
    seg = frame.segmentation
    assert seg is not None
    props = _proposer().detect(frame, [])
    assert _best(props, seg == 2)[0] > 0.7 and _best(props, seg == 3)[0] > 0.7


def test_top_board_height_is_the_highest_pile_above_the_support_planes() -> None:
    rng = np.random.default_rng(1)
    # 40 horizontal pixels of a top board at 0.80 m (too few for a support plane), scattered pixels elsewhere
    h = np.concatenate([rng.normal(0.80, 0.002, 40), rng.uniform(0.45, 0.75, 20), rng.normal(0.40, 0.002, 400)])
    assert abs(top_board_height(h, above=0.42) - 0.80) < 0.005  # type: ignore[operator]
    assert top_board_height(h[40:], above=0.42) is None  # 20 scattered pixels are no board
    assert top_board_height(h, above=0.85) is None


def _wall_points(*, x_m: float, y_m: tuple[float, float], z_m: tuple[float, float], h: int, w: int) -> np.ndarray:
    """Point map of the plane x = x_m seen face on: columns span y_m, rows z_m (top row first)."""
    P = np.zeros((h, w, 3), np.float32)
    P[..., 0] = x_m
    P[..., 1] = np.linspace(*y_m, w, dtype=np.float32)[None, :]
    P[..., 2] = np.linspace(*z_m, h, dtype=np.float32)[:, None]
    return P


def test_coplanar_panel_takes_a_piece_of_the_structures_own_back_panel_only() -> None:
    # point map of a back panel x = 2.4 m (rows: z 0.9 down to 0.1 m, columns: y -0.6..0.6 m)
    h, w = 80, 120
    P = _wall_points(x_m=2.4, y_m=(-0.6, 0.6), z_m=(0.9, 0.1), h=h, w=w)
    structure = np.zeros((h, w), bool)
    structure[50:, :] = True  # the lower compartment's panel is the structure's already
    piece = np.zeros((h, w), bool)
    piece[10:40, 30:60] = True  # the upper compartment's panel, proposed as an object
    N = normals_from_points(P)
    assert coplanar_panel(P, N, piece, structure)
    # the same piece 10 cm in front of the panel (a box face standing on the board) is not a panel
    Pf = P.copy()
    Pf[10:40, 30:60, 0] = 2.3
    assert not coplanar_panel(Pf, normals_from_points(Pf), piece, structure)


def test_a_wall_piece_at_the_floor_with_mixed_normals_is_a_wall_fragment_with_the_refit() -> None:
    # a wall x = 3 m (columns: y -1.5..1.5 m, rows: z 2 m down to 0) whose bottom rows bend into the floor, so a
    # piece there has mixed normals; the rest of the wall is seen
    h, w = 60, 90
    P = _wall_points(x_m=3.0, y_m=(-1.5, 1.5), z_m=(2.0, 0.0), h=h, w=w)
    P[-1, :, 0] = 2.9  # the last row is floor, 10 cm nearer: the normals of the row above are mixed
    piece = np.zeros((h, w), bool)
    piece[55:59, 40:52] = True  # 4 rows at the floor, 2 of them with mixed normals
    N = normals_from_points(P)
    valid = np.ones((h, w), bool)
    cam = np.array([0.0, 0.0, 1.0])
    assert not vertical_plane_fragment(P, N, valid, piece, cam_xyz=cam, max_extent_m=0.9)  # normal test fails
    assert vertical_plane_fragment(P, N, valid, piece, cam_xyz=cam, max_extent_m=0.9, refine=True)
    # given the piece's box, only that window is indexed: the same answer
    assert vertical_plane_fragment(P, N, valid, piece, cam_xyz=cam, max_extent_m=0.9, refine=True,
                                   box=(40, 55, 52, 59))


def test_normals_are_the_normalised_cross_product_bit_for_bit() -> None:
    """normals_from_points works per component (speed); its result is np.cross of the central differences,
    normalised in float32, to the bit (float32 and float64 point maps, zero normals on the border and where the
    differences vanish)."""
    rng = np.random.default_rng(3)
    for dtype in (np.float32, np.float64):
        P = rng.normal(size=(23, 31, 3)).astype(dtype)
        P[5:9, 5:9] = 0.0
        dx, dy = np.zeros_like(P), np.zeros_like(P)
        dx[:, 1:-1] = P[:, 2:] - P[:, :-2]
        dy[1:-1] = P[2:] - P[:-2]
        want = l2_normalize(np.cross(dx, dy))
        got = normals_from_points(P)
        assert got.dtype == np.float32 and np.array_equal(got, want)
        assert not got[:, 0].any() and not got[0].any() and not got[6:8, 6:8].any()


def test_piece_rows_index_only_the_box_window() -> None:
    rng = np.random.default_rng(4)
    A = rng.normal(size=(20, 30, 3)).astype(np.float32)
    piece = np.zeros((20, 30), bool)
    piece[[3, 3, 7, 9], [4, 11, 5, 10]] = True
    assert np.array_equal(piece_rows(A, piece, (4, 3, 12, 10)), A[piece])
    assert np.array_equal(piece_rows(A[..., 0], piece, None), A[..., 0][piece])
    assert len(piece_rows(A, piece, (5, 3, 12, 10))) == 3  # a box that cuts the piece drops its pixels


def test_an_object_standing_against_the_wall_is_split_from_it_and_the_wall_leaves_no_pieces() -> None:
    # the box touches the wall (x1 = 3.0): its side face, seen from the camera at y = 0, meets the wall without a
    # depth jump, so box and wall were one piece, wider than an object may be, and both were dropped. (A box seen
    # only face-on is flat like the wall: it stays lost, see panels.py.)
    thing = Box((2.84, 0.6, 0.0), (3.0, 0.76, 0.22), 1, (200, 60, 40))
    frame, _ = synthetic_frame(boxes=[FLOOR, WALL, thing], width=320, height=240)
    seg = frame.segmentation
    assert seg is not None and (seg == 1).sum() > 300
    before = _proposer().detect(frame, [])  # (the split is off by default, docs/perception.md)
    assert _best(before, seg == 1)[0] < 0.5
    after = _proposer(split_panels=True).detect(frame, [])
    assert _best(after, seg == 1)[0] > 0.7
    assert not any((p.mask & (seg < 0)).sum() > 0.5 * p.mask.sum() for p in after if p.mask is not None)


def test_a_wall_alone_is_not_split_into_pieces() -> None:
    frame, _ = synthetic_frame(boxes=[FLOOR, WALL], width=320, height=240)
    P = point_map(frame.depth, frame.intrinsics.fx, frame.intrinsics.fy, frame.intrinsics.cx, frame.intrinsics.cy,
                  np.asarray(frame.T_world_cam))
    wall = (frame.depth > 0) & (P[..., 2] > 0.05)
    assert wall.sum() > 5000
    box = mask_bbox(wall)
    assert box is not None
    assert split_at_vertical_planes(P, normals_from_points(P), wall, box, min_pixels=60) == []


def test_the_top_of_a_box_lying_on_a_table_is_not_a_board_of_the_table() -> None:
    table = (np.array([0.0, 0.0]), np.array([1.2, 0.7]), 0.72)
    box_top = (np.array([0.4, 0.3]), np.array([0.68, 0.49]), 0.79)
    assert board_members([0, 1], [table, box_top]) == [0]
    # a shelf's boards have the same width, so every one is a board whatever its height
    shelf = [(np.array([0.0, 0.0]), np.array([0.8, 0.3]), z) for z in (0.05, 0.4, 0.8)]
    assert board_members([0, 1, 2], shelf) == [0, 1, 2]
