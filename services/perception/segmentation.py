"""Class-agnostic depth segmentation of the ``embedded`` backend (its detector and segmenter).

Steps (class-agnostic, finds objects no closed-set detector knows):
  1. lift depth to a world-frame point map; surface normals from its image gradients;
  2. supporting planes removed: heights where many upward-facing pixels pile up (floor, shelf boards, table
     tops) are found from a 1 cm height histogram, and the upward-facing pixels at those heights are removed;
  3. depth discontinuities (|dz| > max(DZ_ABS, DZ_REL z) between neighbours) cut the image into smooth pieces;
  4. 4-connected components of what is left are the instances; pieces larger than ``max_instance_extent_m``
     (walls, furniture sides) or smaller than ``min_mask_pixels`` are dropped, and so are fragments of large
     vertical planes (``vertical_plane_fragment``: a planar, vertical piece whose plane, i.e. the pixels of the
     whole frame within PLANE_TOL_M of it with a parallel normal, extends beyond ``max_instance_extent_m`` and
     nothing is seen behind it: the room's walls seen between or around furniture and objects, cut into small
     pieces by what stands before them);
  5. optionally, SSD-MobileNet-v2 COCO boxes that no proposal explains add a proposal (foreground pixels of the
     box near its median depth);
  6. supporting structures (furniture), class-agnostic: 4-connected components of the depth-edge-cut pixels above
     the floor (z > FLOOR_CLEAR_M) and outside the object proposals that hold at least a support plane's worth of
     up-facing plane pixels above the floor (the removed shelf boards, table tops) are seeds; seeds whose xy
     footprints overlap are one structure; its mask is every such pixel inside the vertical prism over the
     footprint (+ STRUCT_MARGIN_M) from the floor up to its highest plane (+ STRUCT_MARGIN_M), so the wall behind
     or above it is not part of it. No extent limit, labelled by the same embedder as any instance.
Issue 14 (segmentation gaps; every threshold chosen on the train suite's cached frames, ``bench/segmentation.py``):
  - a structure's top board too small to be a support plane (edge-on, or its underside) still sets its prism's
    top (``top_board_height``), and a vertical panel piece coplanar with the structure's own pixels joins it
    (``coplanar_panel``): the compartment above the highest support plane was proposed as object pieces;
  - low structures (``low_structure_proposals``): a platform a step above the floor (a tray's floor, 1 cm up,
    was removed as floor) seeds a structure whose prism holds its rim;
  - wall pieces at the floor or at corners have mixed normals there: with ``refine_walls`` planarity is point
    distance and the plane is refitted to all its pixels before the wall tests;
  - pieces joined by a thin part that the depth edges cut away (a lamp's stem) are merged (``join_thin_links``).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import TYPE_CHECKING

import cv2
import numpy as np

from common.messages import Frame

from .core import Proposal, mask_bbox
from .text import l2_normalize

if TYPE_CHECKING:
    from .ssd import SSDDetector

DZ_ABS_M = 0.02
DZ_REL = 0.03
UP_NORMAL_Z = 0.85  # |n_z| above this counts as a horizontal surface
PLANE_TOL_M = 0.012
PLANE_MIN_SHARE = 0.005  # a support plane holds at least this share of the valid pixels
FLOOR_CLEAR_M = 0.03  # world z above which a pixel is not floor (the world frame is gravity-aligned, floor z = 0)
STRUCT_MARGIN_M = 0.04  # a structure's prism: footprint and top of its support planes plus this
#: an up-facing surface this far above the floor (and below FLOOR_CLEAR_M) is a low platform, not floor (issue 14:
#: a tray's floor is 1 cm up; the rendered floor's up-facing pixels lie within 0.6 mm of z = 0 at the 99.9th
#: percentile, train frames)
LOW_STEP_M = 0.005
LOW_MARGIN_M = 0.01  # a low structure's footprint (of its rim, already) plus this


def point_map(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float, T_world_cam: np.ndarray) -> np.ndarray:
    """(H, W, 3) world-frame points of every pixel (pixel centres at +0.5); invalid depth gives z_cam = 0 points."""
    h, w = depth.shape
    u = (np.arange(w, dtype=np.float32) + 0.5 - cx) / fx
    v = (np.arange(h, dtype=np.float32) + 0.5 - cy) / fy
    z = depth.astype(np.float32)
    pc = np.stack([u[None, :] * z, v[:, None] * z, z], axis=-1)
    R = T_world_cam[:3, :3].astype(np.float32)
    t = T_world_cam[:3, 3].astype(np.float32)
    return pc @ R.T + t


def normals_from_points(P: np.ndarray) -> np.ndarray:
    """Unit surface normals (H, W, 3) from central differences of a point map (borders replicated)."""
    dx = np.zeros_like(P)
    dy = np.zeros_like(P)
    dx[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dy[1:-1] = P[2:] - P[:-2]
    n = np.cross(dx, dy)
    return l2_normalize(n, axis=-1)


def depth_edges(depth: np.ndarray) -> np.ndarray:
    """Pixels next to a depth jump |dz| > max(DZ_ABS_M, DZ_REL z) (both sides of the jump are marked)."""
    z = depth.astype(np.float32)
    edge = np.zeros(z.shape, dtype=bool)
    dzx = np.abs(z[:, 1:] - z[:, :-1])
    thr_x = np.maximum(DZ_ABS_M, DZ_REL * np.minimum(z[:, 1:], z[:, :-1]))
    jx = dzx > thr_x
    edge[:, 1:] |= jx
    edge[:, :-1] |= jx
    dzy = np.abs(z[1:] - z[:-1])
    thr_y = np.maximum(DZ_ABS_M, DZ_REL * np.minimum(z[1:], z[:-1]))
    jy = dzy > thr_y
    edge[1:] |= jy
    edge[:-1] |= jy
    return edge


def support_plane_heights(heights: np.ndarray, *, min_count: int, bin_m: float = 0.01) -> list[float]:
    """Heights (m) of horizontal support planes: 1 cm histogram bins of up-facing pixel heights holding at least
    ``min_count`` pixels (with their neighbour bin), peak-refined to the bin's mean."""
    if heights.size == 0:
        return []
    lo = float(heights.min())
    idx = np.floor((heights - lo) / bin_m).astype(np.int64)
    counts = np.bincount(idx)
    pair = counts.copy()
    pair[:-1] += counts[1:]
    out: list[float] = []
    for b in np.flatnonzero(pair >= min_count):
        # local maximum of the two-bin window only, so a plane is reported once
        if (b > 0 and pair[b - 1] > pair[b]) or (b + 1 < len(pair) and pair[b + 1] >= pair[b]):
            continue
        sel = (idx == b) | (idx == b + 1)
        out.append(float(heights[sel].mean()))
    return out


VERT_NORMAL_Z = 0.3  # |n_z| below this counts as a vertical surface
PLANAR_SHARE = 0.8  # share of a piece's pixels whose normal is within ~18 deg of its median normal: planar
COPLANAR_COS = 0.95
BEYOND_M = 0.05
BEYOND_SHARE = 0.01


def median_normal(normals: np.ndarray) -> np.ndarray | None:
    """Unit median of (a subsample of at most ~2000 of) the normals of a piece; None when it is degenerate."""
    n = np.median(normals[:: max(1, len(normals) // 2000)], axis=0)
    norm = float(np.linalg.norm(n))
    return None if norm < 1e-6 else n / norm


def vertical_plane_fragment(P: np.ndarray, N: np.ndarray, valid: np.ndarray, piece: np.ndarray, *,
                            cam_xyz: np.ndarray, max_extent_m: float, stride: int = 2, refine: bool = False) -> bool:
    """True if the pixels ``piece`` lie on a vertical plane (median normal n with |n_z| < VERT_NORMAL_Z, >=
    PLANAR_SHARE of its normals parallel to n) that the frame shows extending beyond ``max_extent_m``: the 2-98
    percentile spread of all valid pixels with |n . x - d| < PLANE_TOL_M and a parallel normal, horizontally along
    the plane or vertically (every ``stride``-th pixel in each direction: an extent needs no full resolution),
    and that bounds the room: at most BEYOND_SHARE of the valid pixels lie more than BEYOND_M behind it, seen from
    the camera centre ``cam_xyz`` (world frame). With ``refine``, planar means >= PLANAR_SHARE of its points
    within PLANE_TOL_M of that plane, and the plane is refitted to all its pixels before the extent and
    room-boundary tests.
    Class-agnostic: it asks only whether the piece belongs to a large flat wall."""
    Np = N[piece]
    n = median_normal(Np)
    if n is None:
        return False
    if abs(n[2]) >= VERT_NORMAL_Z:
        return False
    d = float(np.median(P[piece] @ n))
    if refine:
        # Planar by distance, not by normals: a wall piece at the floor or by a corner has mixed normals along
        # that edge (central differences across it) though its points lie on the wall (issue 14: 29 of the 68
        # room-background predictions on train failed the normal test).
        if (np.abs(P[piece] @ n - d) < PLANE_TOL_M).mean() < PLANAR_SHARE:
            return False
    elif (np.abs(Np @ n) > COPLANAR_COS).mean() < PLANAR_SHARE:
        return False
    Ps, Ns = P[::stride, ::stride], N[::stride, ::stride]
    on_plane = valid[::stride, ::stride] & (np.abs(Ps @ n - d) < PLANE_TOL_M) & (np.abs(Ns @ n) > COPLANAR_COS)
    pts = Ps[on_plane]
    if len(pts) < 2:
        return False
    if refine and len(pts) >= 3:
        # The plane refitted to all its pixels in the frame (least squares): a small piece's median normal is a
        # few degrees off, and over a 3 m wall that tilt puts the room's far side "behind" the plane.
        sub = pts[:: max(1, len(pts) // 4000)].astype(np.float64)
        c = sub.mean(axis=0)
        n2 = np.linalg.svd(sub - c, full_matrices=False)[2][-1]
        if abs(float(n2 @ n)) > COPLANAR_COS and abs(n2[2]) < VERT_NORMAL_Z:
            n = (n2 * np.sign(float(n2 @ n))).astype(np.float32)
            d = float(c @ n)
            on_plane = (valid[::stride, ::stride] & (np.abs(Ps @ n - d) < PLANE_TOL_M)
                        & (np.abs(Ns @ n) > COPLANAR_COS))
            pts = Ps[on_plane]
            if len(pts) < 2:
                return False
    # room boundary: nothing is seen beyond a wall (a box face or a panel has the room behind it)
    cam_side = np.sign(float(cam_xyz @ n) - d)
    beyond = valid[::stride, ::stride] & (cam_side * (Ps @ n - d) < -BEYOND_M)
    if beyond.sum() > BEYOND_SHARE * valid[::stride, ::stride].sum():
        return False
    along = np.array([-n[1], n[0], 0.0], dtype=np.float32)  # horizontal direction in the plane
    lo, hi = np.percentile(np.stack([pts @ along, pts[:, 2]], axis=1), [2, 98], axis=0)
    return bool(np.any(hi - lo > max_extent_m))


class DepthProposer:
    """Class-agnostic instance masks from depth and colour (detector and segmenter of ``embedded``)."""

    def __init__(self, *, min_mask_pixels: int, max_instance_extent_m: float, max_depth_m: float,
                 ssd: SSDDetector | None = None, propose_structures: bool = True,
                 drop_wall_fragments: bool = True, propose_low_structures: bool = True,
                 find_top_boards: bool = True, merge_panels: bool = True, refine_walls: bool = True,
                 join_links: bool = True) -> None:
        self.propose_structures = propose_structures
        self.propose_low_structures = propose_low_structures
        self.find_top_boards = find_top_boards
        self.merge_panels = merge_panels
        self.refine_walls = refine_walls
        self.join_links = join_links
        self.drop_wall_fragments = drop_wall_fragments
        self.min_mask_pixels = min_mask_pixels
        self.max_extent_m = max_instance_extent_m
        self.max_depth_m = max_depth_m
        self.ssd = ssd

    def detect(self, frame: Frame, labels: Sequence[str]) -> list[Proposal]:
        """Instance proposals with full-frame masks."""
        depth = np.where((frame.depth > 0) & (frame.depth <= self.max_depth_m), frame.depth, 0).astype(np.float32)
        valid = depth > 0
        k = frame.intrinsics
        P = point_map(depth, k.fx, k.fy, k.cx, k.cy, np.asarray(frame.T_world_cam))
        N = normals_from_points(P)
        up = valid & (np.abs(N[..., 2]) > UP_NORMAL_Z)
        heights = P[..., 2]
        plane_min = max(50, int(PLANE_MIN_SHARE * valid.sum()))
        planes = support_plane_heights(heights[up], min_count=plane_min)
        support = np.zeros_like(valid)
        for hz in planes:
            support |= up & (np.abs(heights - hz) < PLANE_TOL_M)
        # Everything at or below the lowest support plane is floor.
        if planes:
            support |= valid & (heights < min(planes) + PLANE_TOL_M)
        edges = depth_edges(depth)
        free = valid & ~support & ~edges
        n_comp, comp, stats, _ = cv2.connectedComponentsWithStats(free.astype(np.uint8), connectivity=4)
        cam_xyz = np.asarray(frame.T_world_cam, dtype=np.float64)[:3, 3]
        out: list[Proposal] = []
        for c in range(1, n_comp):
            if stats[c, cv2.CC_STAT_AREA] < self.min_mask_pixels:
                continue
            x, y, w, h = (int(stats[c, i]) for i in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH,
                                                      cv2.CC_STAT_HEIGHT))
            sub = comp[y: y + h, x: x + w] == c
            pts = P[y: y + h, x: x + w][sub]
            lo, hi = np.percentile(pts, [2, 98], axis=0)
            if np.any(hi - lo > self.max_extent_m):
                continue
            mask = np.zeros_like(valid)
            mask[y: y + h, x: x + w] = sub
            if self.drop_wall_fragments and vertical_plane_fragment(
                    P, N, valid, mask, cam_xyz=cam_xyz, max_extent_m=self.max_extent_m, refine=self.refine_walls):
                continue
            out.append(Proposal(box_xyxy=(x, y, x + w, y + h), score=1.0, mask=mask))
        if self.join_links:
            out = join_thin_links(P, valid & ~support, out)
        if self.ssd is not None:
            out.extend(self._ssd_proposals(frame, depth, free, out))
        if self.propose_structures and planes:
            plane_px = np.zeros_like(valid)
            for hz in planes:
                plane_px |= up & (np.abs(heights - hz) < PLANE_TOL_M)
            structures = structure_proposals(P, valid=valid, plane_px=plane_px, edges=edges, taken=out,
                                             planes=planes, min_seed_px=max(self.min_mask_pixels, plane_min // 2),
                                             horizontal=up if self.find_top_boards else None,
                                             normals=N if self.merge_panels else None)
            if self.propose_low_structures:
                structures += low_structure_proposals(P, up=up, valid=valid, edges=edges, taken=out + structures,
                                                      floor_z=min(planes), min_seed_px=self.min_mask_pixels)
            out = [p for p in out if not p.extras.get("absorbed")] + structures
        return out

    def _ssd_proposals(self, frame: Frame, depth: np.ndarray, free: np.ndarray,
                       existing: list[Proposal]) -> list[Proposal]:
        assert self.ssd is not None
        covered = np.zeros_like(free)
        for p in existing:
            if p.mask is not None:
                covered |= p.mask
        extra = []
        for (x0, y0, x1, y1), score in self.ssd.boxes(frame.rgb):
            box_free = free[y0:y1, x0:x1]
            if box_free.sum() < self.min_mask_pixels:
                continue
            if covered[y0:y1, x0:x1][box_free].mean() > 0.5:
                continue  # already explained by a depth proposal
            z = depth[y0:y1, x0:x1]
            med = float(np.median(z[box_free]))
            sub = box_free & (np.abs(z - med) < max(0.05, 0.05 * med))
            mask = np.zeros_like(free)
            mask[y0:y1, x0:x1] = sub
            bb = mask_bbox(mask)
            if bb is not None and sub.sum() >= self.min_mask_pixels:
                extra.append(Proposal(box_xyxy=bb, score=score, mask=mask))
        return extra

    def segment(self, frame: Frame, proposals: list[Proposal]) -> list[Proposal]:
        """Masks come with the proposals."""
        return proposals


def structure_proposals(P: np.ndarray, *, valid: np.ndarray, plane_px: np.ndarray, edges: np.ndarray,
                        taken: Sequence[Proposal], planes: Sequence[float], min_seed_px: int,
                        horizontal: np.ndarray | None = None, normals: np.ndarray | None = None) -> list[Proposal]:
    """Class-agnostic proposals of supporting structures (furniture), step 6 of the module docstring.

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
    for members in overlapping_groups([(b[0], b[1]) for b in boxes]):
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
            pz = z[prop.mask]
            if (prism[prop.mask]).mean() < 0.8:
                continue
            z_lo, z_hi = np.percentile(pz, [2, 98])
            below = z_lo < boards[0] - 2 * PLANE_TOL_M
            spans = any(z_lo < a + 2 * PLANE_TOL_M and z_hi > b - 2 * PLANE_TOL_M
                        for a, b in itertools.pairwise(boards))
            if below or spans or (normals is not None and coplanar_panel(P, normals, prop.mask, inside)):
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
    for members in overlapping_groups([(b[0], b[1]) for b in boxes]):
        lo = np.min([boxes[i][0] for i in members], axis=0)
        hi = np.max([boxes[i][1] for i in members], axis=0)
        top = max(boxes[i][2] for i in members)
        prism = ((P[..., 0] >= lo[0]) & (P[..., 0] <= hi[0]) & (P[..., 1] >= lo[1]) & (P[..., 1] <= hi[1])
                 & (z <= top) & (z > floor_z + LOW_STEP_M))
        inside = cand & prism
        for prop in taken:
            if prop.mask is None or prop.extras.get("absorbed") or prop.extras.get("structure"):
                continue
            share = float(prism[prop.mask].mean())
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


def coplanar_panel(P: np.ndarray, N: np.ndarray, piece: np.ndarray, structure: np.ndarray) -> bool:
    """True if ``piece`` is a planar vertical surface (median normal n with |n_z| < VERT_NORMAL_Z, >=
    PLANAR_SHARE of its normals parallel to n) and the ``structure`` mask holds >= PANEL_SHARE x its pixel count
    (and >= 50) pixels on the same plane (|n . x - d| < PLANE_TOL_M, parallel normal): a piece of a panel whose
    other visible part is already the structure's. Class-agnostic; a thing standing on a board is not coplanar
    with a panel of the structure (unless flush with one)."""
    Np = N[piece]
    n = median_normal(Np)
    if n is None:
        return False
    if abs(n[2]) >= VERT_NORMAL_Z or (np.abs(Np @ n) > COPLANAR_COS).mean() < PLANAR_SHARE:
        return False
    d = float(np.median(P[piece] @ n))
    ys, xs = np.nonzero(structure)
    if ys.size == 0:
        return False
    Ps, Ns = P[ys, xs], N[ys, xs]
    same = int(((np.abs(Ps @ n - d) < PLANE_TOL_M) & (np.abs(Ns @ n) > COPLANAR_COS)).sum())
    return same >= max(50, PANEL_SHARE * int(piece.sum()))


LINK_MIN_GAP_M = 0.02  # pieces closer than this in height are not "linked by a thin part" (they would touch)
LINK_MAX_GAP_M = 0.4
LINK_MARGIN_M = 0.01
LINK_COVER = 0.6  # share of the gap's 1 cm height bins that must hold link pixels


def join_thin_links(P: np.ndarray, free: np.ndarray, props: list[Proposal]) -> list[Proposal]:
    """Merge an object proposal into the one above it when a thin part joins them (a lamp's stem between its
    base and its shade; issue 14: 81 of the 97 unmatched object fragments on train were lamp pieces). The thin part
    is cut away as depth edges, so the pieces are separate components. Class-agnostic test for pieces A (upper)
    and B (lower) whose xy boxes (2-98 percentile of their visible points) overlap, with A's bottom
    LINK_MIN_GAP_M to LINK_MAX_GAP_M above B's top: inside the image box of both, the ``free`` pixels (valid, not
    support planes) in neither proposal whose points lie over the overlap (+ LINK_MARGIN_M) and in the gap's
    heights fill >= LINK_COVER of its 1 cm height bins. Two things on two boards are not joined: the gap between
    them is mostly air. (Over the union of both boxes + 3 cm, other things and panels fill the gap: 909-960
    instead of 1,041 objects found on train.) Returns the proposals with the pieces merged (the link
    pixels join the mask)."""
    objs = [p for p in props if p.mask is not None]
    if len(objs) < 2:
        return props
    z = P[..., 2]
    stats = []
    taken = np.zeros(free.shape, dtype=bool)
    for p in objs:
        assert p.mask is not None
        taken |= p.mask
        pts = P[p.mask]
        lo, hi = np.percentile(pts, [2, 98], axis=0)
        stats.append((lo, hi))
    merged_into = list(range(len(objs)))
    for a in range(len(objs)):
        for b in range(len(objs)):
            if a == b or merged_into[b] != b or merged_into[a] != a:
                continue
            (alo, ahi), (blo, bhi) = stats[a], stats[b]
            gap = float(alo[2] - bhi[2])
            if not LINK_MIN_GAP_M < gap < LINK_MAX_GAP_M:
                continue
            xy_lo = np.maximum(alo[:2], blo[:2]) - LINK_MARGIN_M
            xy_hi = np.minimum(ahi[:2], bhi[:2]) + LINK_MARGIN_M
            if np.any(xy_lo > xy_hi):
                continue
            x0 = min(objs[a].box_xyxy[0], objs[b].box_xyxy[0])
            y0 = min(objs[a].box_xyxy[1], objs[b].box_xyxy[1])
            x1 = max(objs[a].box_xyxy[2], objs[b].box_xyxy[2])
            y1 = max(objs[a].box_xyxy[3], objs[b].box_xyxy[3])
            Pw, zw = P[y0:y1, x0:x1], z[y0:y1, x0:x1]
            link = (free[y0:y1, x0:x1] & ~taken[y0:y1, x0:x1] & (zw > bhi[2]) & (zw < alo[2])
                    & (Pw[..., 0] >= xy_lo[0]) & (Pw[..., 0] <= xy_hi[0])
                    & (Pw[..., 1] >= xy_lo[1]) & (Pw[..., 1] <= xy_hi[1]))
            n_bins = max(1, int(np.ceil(gap / 0.01)))
            bins = np.unique(np.floor((zw[link] - bhi[2]) / 0.01).astype(np.int64))
            if bins.size < LINK_COVER * n_bins:
                continue
            pa, pb = objs[a], objs[b]
            assert pa.mask is not None and pb.mask is not None
            pa.mask = pa.mask | pb.mask
            pa.mask[y0:y1, x0:x1] |= link
            pa.box_xyxy = mask_bbox(pa.mask) or pa.box_xyxy
            merged_into[b] = a
            pts = P[pa.mask]
            stats[a] = tuple(np.percentile(pts, [2, 98], axis=0))  # type: ignore[assignment]
    gone = {id(objs[i]) for i in range(len(objs)) if merged_into[i] != i}
    return [p for p in props if id(p) not in gone]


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
