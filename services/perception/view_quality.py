"""How much of an object one view shows (``Observation.view_quality``, every backend; pure numpy)."""

from __future__ import annotations

import numpy as np

#: view_quality: mask area (pixels) at which the area factor reaches 1 - 1/e (as the simulated sensor's g_area).
VIEW_AREA_PX = 800.0
#: view_quality: a contour pixel counts as occluded when a neighbour outside the mask is nearer by more than
#: max(VIEW_OCCLUSION_ABS_M, VIEW_OCCLUSION_REL z).
VIEW_OCCLUSION_ABS_M = 0.02
VIEW_OCCLUSION_REL = 0.03


def view_quality(mask: np.ndarray, depth: np.ndarray) -> float:
    """How much of an object one view shows, in [0, 1]: g_border * g_area * g_occlusion.

    ``mask`` is the instance's full-frame bool mask, ``depth`` the frame's depth (m, 0 = no return).
    - g_border = 1 - b: b is the share of the mask's contour pixels (mask pixels with a 4-neighbour outside the
      mask, or on the image border) that lie on the image border, i.e. where the view cuts the object;
    - g_area = 1 - exp(-A / VIEW_AREA_PX), A the mask's pixels (small masks carry little evidence);
    - g_occlusion = 1 - o: o is the share of the contour pixels inside the image with a 4-neighbour outside the
      mask whose depth is valid and nearer by more than max(VIEW_OCCLUSION_ABS_M, VIEW_OCCLUSION_REL z): something
      in front cuts the object there (a depth edge where the object is the far side).
    An empty mask has quality 0. Pure function (numpy only).
    """
    m = np.asarray(mask, dtype=bool)
    area = int(m.sum())
    if area == 0:
        return 0.0
    H, W = m.shape
    rows = np.flatnonzero(m.any(axis=1))
    cols = np.flatnonzero(m.any(axis=0))
    # the mask's box with one pixel of context, clipped to the image; padded by one more pixel, so that a padded
    # pixel next to a mask pixel is always outside the image
    wy0, wy1 = max(0, int(rows[0]) - 1), min(H, int(rows[-1]) + 2)
    wx0, wx1 = max(0, int(cols[0]) - 1), min(W, int(cols[-1]) + 2)
    mw = m[wy0:wy1, wx0:wx1]
    zw = np.asarray(depth[wy0:wy1, wx0:wx1], dtype=np.float32)
    mp, zp = np.pad(mw, 1), np.pad(zw, 1)
    outside = np.ones(mp.shape, dtype=bool)
    outside[1:-1, 1:-1] = False
    thr = np.maximum(VIEW_OCCLUSION_ABS_M, VIEW_OCCLUSION_REL * zw)
    contour = np.zeros(mw.shape, dtype=bool)
    border = np.zeros(mw.shape, dtype=bool)
    occluded = np.zeros(mw.shape, dtype=bool)
    h, w = mw.shape
    for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        nb_m = mp[1 + dy: 1 + dy + h, 1 + dx: 1 + dx + w]
        nb_z = zp[1 + dy: 1 + dy + h, 1 + dx: 1 + dx + w]
        nb_out = outside[1 + dy: 1 + dy + h, 1 + dx: 1 + dx + w]
        edge = mw & ~nb_m
        contour |= edge
        border |= edge & nb_out
        occluded |= edge & ~nb_out & (nb_z > 0) & (nb_z < zw - thr)
    n_contour = int(contour.sum())
    b = int(border.sum()) / n_contour
    o = int((occluded & ~border).sum()) / n_contour
    g_area = 1.0 - float(np.exp(-area / VIEW_AREA_PX))
    return float(np.clip((1.0 - b) * g_area * (1.0 - o), 0.0, 1.0))
