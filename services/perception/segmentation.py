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
  - pieces joined by a thin part that the depth edges cut away (a lamp's stem) are merged (``join_thin_links``);
  - a structure's seed narrower than half its widest seed and above another seed is the top of an object standing
    on that board, not a board (``structures.board_members``);
  - optionally (``split_panels``, off), a piece too large for an object loses the pixels of its largest vertical
    planes, and what is left may be objects that stood against a panel or wall without a depth jump (``panels.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import cv2
import numpy as np

from common.messages import Frame

from .core import Proposal, mask_bbox

# the geometry and the structures live in depth_geometry.py and structures.py; their names stay importable here
from .depth_geometry import (  # noqa: F401
    BEYOND_M,
    BEYOND_SHARE,
    COPLANAR_COS,
    DZ_ABS_M,
    DZ_REL,
    FLOOR_CLEAR_M,
    PLANAR_SHARE,
    PLANE_MIN_SHARE,
    PLANE_TOL_M,
    UP_NORMAL_Z,
    VERT_NORMAL_Z,
    depth_edges,
    median_normal,
    normals_from_points,
    piece_rows,
    point_map,
    support_plane_heights,
    vertical_plane_fragment,
)
from .panels import split_at_vertical_planes
from .structures import (  # noqa: F401
    LOW_MARGIN_M,
    LOW_STEP_M,
    PANEL_SHARE,
    STRUCT_MARGIN_M,
    TOP_BOARD_PX,
    coplanar_panel,
    low_structure_proposals,
    overlapping_groups,
    structure_proposals,
    top_board_height,
)

if TYPE_CHECKING:
    from .ssd import SSDDetector


class DepthProposer:
    """Class-agnostic instance masks from depth and colour (detector and segmenter of ``embedded``)."""

    def __init__(self, *, min_mask_pixels: int, max_instance_extent_m: float, max_depth_m: float,
                 ssd: SSDDetector | None = None, propose_structures: bool = True,
                 drop_wall_fragments: bool = True, propose_low_structures: bool = True,
                 find_top_boards: bool = True, merge_panels: bool = True, refine_walls: bool = True,
                 join_links: bool = True, split_panels: bool = False) -> None:
        self.propose_structures = propose_structures
        self.propose_low_structures = propose_low_structures
        self.find_top_boards = find_top_boards
        self.merge_panels = merge_panels
        self.refine_walls = refine_walls
        self.join_links = join_links
        self.split_panels = split_panels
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
        plane_px = np.zeros_like(valid)  # the up-facing pixels on the support planes
        for hz in planes:
            plane_px |= up & (np.abs(heights - hz) < PLANE_TOL_M)
        support = plane_px.copy()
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
            too_large = self._too_large(P[y: y + h, x: x + w][sub])
            if too_large and not self.split_panels:
                continue
            mask = np.zeros_like(valid)
            mask[y: y + h, x: x + w] = sub
            pieces = [(mask, (x, y, x + w, y + h))]
            if too_large:
                # too large for an object: a panel or wall, maybe with objects standing against it (panels.py)
                parts = split_at_vertical_planes(P, N, mask, (x, y, x + w, y + h), min_pixels=self.min_mask_pixels)
                pieces = [(m, b) for m in parts if (b := mask_bbox(m)) is not None]
            for piece, box in pieces:
                if self.drop_wall_fragments and vertical_plane_fragment(
                        P, N, valid, piece, cam_xyz=cam_xyz, max_extent_m=self.max_extent_m,
                        refine=self.refine_walls, box=box):
                    continue
                out.append(Proposal(box_xyxy=box, score=1.0, mask=piece))
        if self.join_links:
            out = join_thin_links(P, valid & ~support, out)
        if self.ssd is not None:
            out.extend(self._ssd_proposals(frame, depth, free, out))
        if self.propose_structures and planes:
            structures = structure_proposals(P, valid=valid, plane_px=plane_px, edges=edges, taken=out,
                                             planes=planes, min_seed_px=max(self.min_mask_pixels, plane_min // 2),
                                             horizontal=up if self.find_top_boards else None,
                                             normals=N if self.merge_panels else None)
            if self.propose_low_structures:
                structures += low_structure_proposals(P, up=up, valid=valid, edges=edges, taken=out + structures,
                                                      floor_z=min(planes), min_seed_px=self.min_mask_pixels)
            out = [p for p in out if not p.extras.get("absorbed")] + structures
        return out

    def _too_large(self, pts: np.ndarray) -> bool:
        """Whether (n, 3) points spread beyond ``max_instance_extent_m`` on some axis (2-98 percentile)."""
        lo, hi = np.percentile(pts, [2, 98], axis=0)
        return bool(np.any(hi - lo > self.max_extent_m))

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
        pts = piece_rows(P, p.mask, p.box_xyxy)  # its box holds the mask: only that window is indexed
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
            pts = piece_rows(P, pa.mask, pa.box_xyxy)
            stats[a] = tuple(np.percentile(pts, [2, 98], axis=0))  # type: ignore[assignment]
    gone = {id(objs[i]) for i in range(len(objs)) if merged_into[i] != i}
    return [p for p in props if id(p) not in gone]
