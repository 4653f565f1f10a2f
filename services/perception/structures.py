"""Supporting structures (furniture) of the ``embedded`` segmentation, steps 6 and the issue-14 additions of
``segmentation.py``'s docstring: class-agnostic prisms over the support planes, low structures on the floor,
panels coplanar with a structure, top boards."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import cv2
import numpy as np

from .core import Proposal, mask_bbox
from .depth_geometry import (
    COPLANAR_COS,
    FLOOR_CLEAR_M,
    PLANAR_SHARE,
    PLANE_TOL_M,
    VERT_NORMAL_Z,
    median_normal,
    piece_rows,
)

STRUCT_MARGIN_M = 0.04  # a structure's prism: footprint and top of its support planes plus this
#: an up-facing surface this far above the floor (and below FLOOR_CLEAR_M) is a low platform, not floor (issue 14:
#: a tray's floor is 1 cm up; the rendered floor's up-facing pixels lie within 0.6 mm of z = 0 at the 99.9th
#: percentile, train frames)
LOW_STEP_M = 0.005
LOW_MARGIN_M = 0.01  # a low structure's footprint (of its rim, already) plus this


def structure_proposals(P: np.ndarray, *, valid: np.ndarray, plane_px: np.ndarray, edges: np.ndarray,
                        taken: Sequence[Proposal], planes: Sequence[float], min_seed_px: int,
                        horizontal: np.ndarray | None = None, normals: np.ndarray | None = None) -> list[Proposal]:
    """Class-agnostic proposals of supporting structures (furniture), step 6 of ``segmentation.py``'s docstring.

    ``P`` is the (H, W, 3) world point map, ``plane_px`` the up-facing pixels on the support planes at heights
    ``planes``, ``taken`` the object proposals (their pixels are not structure). Returns one proposal per group
    of seed components whose xy footprints overlap, with ``extras["structure"] = 1``. An object proposal that is
    a piece of the structure (>= 80% inside its prism, and reaching below its lowest board or spanning the gap
    between two of its boards: side panels; objects stand on boards) is merged into it and marked
    ``extras["absorbed"] = 1``. ``horizontal`` (pixels with |n_z| > UP_NORMAL_Z), when given: the structure's
    top board may be one too small to be a support plane (``top_board_height``). ``normals`` (H, W, 3), when
    given: a piece inside the prism that is a panel coplanar with the structure's own pixels is merged too
    (``coplanar_panel``: the back panel of a compartment, seen only partly below its top board).
    """
    z = P[..., 2]
    cand = valid & (z > FLOOR_CLEAR_M)
    for prop in taken:
        if prop.mask is not None:
            cand &= ~prop.mask
    n_comp, comp = cv2.connectedComponents((cand & ~edges).astype(np.uint8), connectivity=4)
    seed_px = plane_px & cand
    counts = np.bincount(comp[seed_px], minlength=n_comp)
    seeds = [c for c in np.flatnonzero(counts >= min_seed_px).tolist() if c > 0]
    # footprint (xy box of the seed points, trimmed) and top height of each seed component
    boxes: list[tuple[np.ndarray, np.ndarray, float]] = []
    for c in seeds:
        pts = P[seed_px & (comp == c)]
        # 0.5-99.5 percentile: drops the few pixels where a board meets the wall behind it (mixed normals look
        # up-facing) yet keeps the boards' ends, which reach the side panels
        lo, hi = np.percentile(pts[:, :2], [0.5, 99.5], axis=0)
        boxes.append((lo - STRUCT_MARGIN_M, hi + STRUCT_MARGIN_M, float(np.percentile(pts[:, 2], 98))))
    out: list[Proposal] = []
    # union of seeds with overlapping footprints (a shelf's boards, seen apart through its openings)
    for group in overlapping_groups([(b[0], b[1]) for b in boxes]):
        members = board_members(group, boxes)
        lo = np.min([boxes[i][0] for i in members], axis=0)
        hi = np.max([boxes[i][1] for i in members], axis=0)
        in_group = np.isin(comp, [seeds[i] for i in members])
        seed_z = z[seed_px & in_group]
        boards = sorted(hz for hz in planes if hz > FLOOR_CLEAR_M
                        and int((np.abs(seed_z - hz) < PLANE_TOL_M).sum()) >= min_seed_px // 2)
        top = max(boxes[i][2] for i in members)
        footprint = (P[..., 0] >= lo[0]) & (P[..., 0] <= hi[0]) & (P[..., 1] >= lo[1]) & (P[..., 1] <= hi[1])
        if horizontal is not None:
            # A board too thin in the image to be a support plane (a top board seen edge-on, or from below its
            # underside) still bounds the structure: without it the prism stopped at the highest support plane
            # and the compartment above (back panel, side panels) was proposed as objects (issue 14).
            extra = top_board_height(z[horizontal & in_group & footprint], above=top + PLANE_TOL_M)
            if extra is not None:
                top = extra
                boards.append(extra)
        top += STRUCT_MARGIN_M
        prism = footprint & (z <= top) & (z > FLOOR_CLEAR_M)
        inside = cand & prism
        for prop in taken:
            if prop.mask is None or prop.extras.get("absorbed") or not boards:
                continue
            # a proposal's box holds its mask: only that window is indexed (the same pixels, in order)
            pz = piece_rows(z, prop.mask, prop.box_xyxy)
            if piece_rows(prism, prop.mask, prop.box_xyxy).mean() < 0.8:
                continue
            z_lo, z_hi = np.percentile(pz, [2, 98])
            below = z_lo < boards[0] - 2 * PLANE_TOL_M
            spans = any(z_lo < a + 2 * PLANE_TOL_M and z_hi > b - 2 * PLANE_TOL_M
                        for a, b in itertools.pairwise(boards))
            if below or spans or (normals is not None and coplanar_panel(P, normals, prop.mask, inside,
                                                                                   box=prop.box_xyxy)):
                inside |= prop.mask
                prop.extras["absorbed"] = 1.0
        box = mask_bbox(inside)
        if box is not None:
            out.append(Proposal(box_xyxy=box, score=1.0, mask=inside, extras={"structure": 1.0}))
    return out


def low_structure_proposals(P: np.ndarray, *, up: np.ndarray, valid: np.ndarray, edges: np.ndarray,
                            taken: Sequence[Proposal], floor_z: float, min_seed_px: int) -> list[Proposal]:
    """Class-agnostic proposals of low structures standing on the floor (a tray, a container's floor; issue 14).

    Their floor is a platform a step above the floor (LOW_STEP_M < z - ``floor_z`` < FLOOR_CLEAR_M, up-facing,
    ``up``), which the object path removes as floor and ``structure_proposals`` never seeds (z < FLOOR_CLEAR_M).
    Seeds: 4-connected components of such pixels outside ``taken`` and depth ``edges`` with >= ``min_seed_px``
    pixels; seeds with overlapping xy footprints are one structure; its mask is every pixel not in ``taken`` in
    the prism over the footprint (+ STRUCT_MARGIN_M) from the step up to the platform (+ STRUCT_MARGIN_M), so the
    rim is part of it; object proposals >= 80% inside that prism (pieces of the rim) are merged into it and
    marked ``extras["absorbed"] = 1``.
    """
    z = P[..., 2]
    cand = valid & (z > floor_z + LOW_STEP_M)
    for prop in taken:
        if prop.mask is not None and not prop.extras.get("absorbed"):
            cand &= ~prop.mask
    low = cand & up & (z < floor_z + FLOOR_CLEAR_M) & ~edges
    n_comp, comp, stats, _ = cv2.connectedComponentsWithStats(low.astype(np.uint8), connectivity=4)
    # The platform's visible part can be much smaller than the structure: seen at a grazing angle, the front rim
    # hides the platform's front (8 cm of a 30 cm tray at 2.2 m). The footprint is therefore that of the pixels
    # from the step up to the platform's top that are joined to the platform in the image (rim faces, whatever
    # proposal holds them), not cut at depth edges.
    band = valid & (z > floor_z + LOW_STEP_M) & ~edges
    boxes: list[tuple[np.ndarray, np.ndarray, float]] = []
    for c in range(1, n_comp):
        if stats[c, cv2.CC_STAT_AREA] < min_seed_px:
            continue
        seed = comp == c
        top = float(np.percentile(z[seed], 98)) + STRUCT_MARGIN_M + PLANE_TOL_M
        _, comp_b = cv2.connectedComponents((band & (z <= top)).astype(np.uint8), connectivity=4)
        joined = np.isin(comp_b, np.unique(comp_b[seed]))
        pts = P[joined]
        lo, hi = np.percentile(pts[:, :2], [0.5, 99.5], axis=0)
        boxes.append((lo - LOW_MARGIN_M, hi + LOW_MARGIN_M, top))
    out: list[Proposal] = []
    for group in overlapping_groups([(b[0], b[1]) for b in boxes]):
        members = board_members(group, boxes)
        lo = np.min([boxes[i][0] for i in members], axis=0)
        hi = np.max([boxes[i][1] for i in members], axis=0)
        top = max(boxes[i][2] for i in members)
        prism = ((P[..., 0] >= lo[0]) & (P[..., 0] <= hi[0]) & (P[..., 1] >= lo[1]) & (P[..., 1] <= hi[1])
                 & (z <= top) & (z > floor_z + LOW_STEP_M))
        inside = cand & prism
        for prop in taken:
            if prop.mask is None or prop.extras.get("absorbed") or prop.extras.get("structure"):
                continue
            share = float(piece_rows(prism, prop.mask, prop.box_xyxy).mean())
            if share >= 0.8:
                inside |= prop.mask
                prop.extras["absorbed"] = 1.0
            elif share > 0:
                # a thing standing in it, joined to the rim in the image (no depth jump between them): the part
                # in the prism is rim, the rest stays the thing's
                rest = prop.mask & ~prism
                if int(rest.sum()) >= min_seed_px:
                    inside |= prop.mask & prism
                    prop.mask = rest
                    prop.box_xyxy = mask_bbox(rest) or prop.box_xyxy
        box = mask_bbox(inside)
        if box is not None:
            out.append(Proposal(box_xyxy=box, score=1.0, mask=inside, extras={"structure": 1.0}))
    return out


PANEL_SHARE = 2.0  # coplanar structure pixels, as a share of a piece's, that make the piece one of its panels


def coplanar_panel(P: np.ndarray, N: np.ndarray, piece: np.ndarray, structure: np.ndarray, *,
                   box: tuple[int, int, int, int] | None = None) -> bool:
    """True if ``piece`` is a planar vertical surface (median normal n with |n_z| < VERT_NORMAL_Z, >=
    PLANAR_SHARE of its normals parallel to n) and the ``structure`` mask holds >= PANEL_SHARE x its pixel count
    (and >= 50) pixels on the same plane (|n . x - d| < PLANE_TOL_M, parallel normal): a piece of a panel whose
    other visible part is already the structure's. Class-agnostic; a thing standing on a board is not coplanar
    with a panel of the structure (unless flush with one). ``box`` (x0, y0, x1, y1), when given, holds every pixel
    of ``piece`` (only that window is indexed)."""
    Np = piece_rows(N, piece, box)
    n = median_normal(Np)
    if n is None:
        return False
    if abs(n[2]) >= VERT_NORMAL_Z or (np.abs(Np @ n) > COPLANAR_COS).mean() < PLANAR_SHARE:
        return False
    d = float(np.median(piece_rows(P, piece, box) @ n))
    ys, xs = np.nonzero(structure)
    if ys.size == 0:
        return False
    Ps, Ns = P[ys, xs], N[ys, xs]
    same = int(((np.abs(Ps @ n - d) < PLANE_TOL_M) & (np.abs(Ns @ n) > COPLANAR_COS)).sum())
    return same >= max(50, PANEL_SHARE * int(piece.sum()))


TOP_BOARD_PX = 30  # horizontal pixels in a 2 cm window that make a top board (issue 14, chosen on train)


def top_board_height(heights: np.ndarray, *, above: float, bin_m: float = 0.01) -> float | None:
    """Mean height of the highest 2-bin window (``bin_m`` bins) above ``above`` holding >= TOP_BOARD_PX of
    ``heights`` (a structure's horizontal pixels), or None."""
    h = heights[heights > above]
    if h.size < TOP_BOARD_PX:
        return None
    idx = np.floor((h - above) / bin_m).astype(np.int64)
    counts = np.bincount(idx)
    pair = counts.copy()
    pair[:-1] += counts[1:]
    ok = np.flatnonzero(pair >= TOP_BOARD_PX)
    if ok.size == 0:
        return None
    b = int(ok[-1])
    return float(h[(idx == b) | (idx == b + 1)].mean())


#: a seed narrower than this share of its group's widest seed, above another of its seeds, is the top of an object
#: standing on that board (a lying cereal box on a table), not a board of the structure
BOARD_SPAN_SHARE = 0.5


def board_members(group: Sequence[int], boxes: Sequence[tuple[np.ndarray, np.ndarray, float]]) -> list[int]:
    """The seeds of ``group`` (indices into ``boxes``: xy footprint lo, hi and top height) that are the structure's
    boards: all but those whose larger footprint side is below BOARD_SPAN_SHARE of the group's widest seed's and
    whose top lies above another seed's (issue 14: a lying box's top, a support plane itself, became a board 7 cm
    above the table top, and every object on the table then "spanned two boards" and was merged into the table)."""
    span = {i: float(np.max(boxes[i][1] - boxes[i][0])) for i in group}
    widest = max(span.values())
    lowest = min(boxes[i][2] for i in group)
    return [i for i in group if span[i] >= BOARD_SPAN_SHARE * widest or boxes[i][2] <= lowest + PLANE_TOL_M]


def overlapping_groups(boxes: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[list[int]]:
    """Indices of axis-aligned (lo, hi) boxes grouped by transitive overlap (union-find), groups in first-index
    order."""
    group = list(range(len(boxes)))

    def root(i: int) -> int:
        while group[i] != i:
            i = group[i]
        return i

    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            if np.all(boxes[i][0] <= boxes[j][1]) and np.all(boxes[j][0] <= boxes[i][1]):
                group[root(j)] = root(i)
    return [[i for i in range(len(boxes)) if root(i) == r] for r in sorted({root(i) for i in range(len(boxes))})]
