"""Procedural furniture (shelf, cabinet, table, open box, tray) and the parts mounted on it (handle, knob).

Frames as in ``meshes``: +x is the furniture's FRONT, +y its left (a viewer's right), +z up, origin at the centre
of the floor footprint. Every piece of furniture says where things can rest on it (``support_tops_m``, the free
area ``support_rect_m`` and what hangs above each surface, ``ceilings_m``), which the scene validation and the
ground-truth relations use. Parts have their origin at the centre of the face they are mounted with (their back)
and stick out along +x.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from services.sim import textures as tx
from services.sim.catalog import Builder, Model, _color
from services.sim.meshes import Atlas, Mesh


def shelf(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """An open shelf: plinth, side panels, back panel and boards whose TOP surfaces are at ``levels_m``.

    params: width_m (lateral, 1.3), depth_m (0.4), levels_m ([0.40, 0.80], any number of boards), board_m (0.02).
    """
    w, d = params.get("width_m", 1.3), params.get("depth_m", 0.4)
    levels = tuple(float(z) for z in params.get("levels_m", (0.40, 0.80)))
    tb = params.get("board_m", 0.02)
    atlas = Atlas()
    wood = atlas.add(tx.wood(rng, color=_color(params, "color", (150, 105, 60))), (2, 2))
    dark = atlas.add(tx.wood(rng, color=(110, 75, 42)), (1, 1))
    mesh = Mesh()
    top = max(levels)
    mesh.box((d, w, 0.08), (0, 0, 0.04), dark)  # plinth
    for side in (-1, 1):
        mesh.box((d, tb, top), (0, side * (w / 2 - tb / 2), top / 2), wood)
    mesh.box((tb, w, top), (-d / 2 + tb / 2, 0, top / 2), dark)  # back
    for z in levels:
        mesh.box((d, w, tb), (0, 0, z - tb / 2), wood)
    ordered = sorted(levels)
    ceilings = tuple(next((z2 - tb for z2 in ordered if z2 > z), None) for z in levels)
    return Model(mesh, atlas, support_tops_m=levels, support_rect_m=(-d / 2 + tb, -w / 2 + tb, d / 2, w / 2 - tb),
                 ceilings_m=ceilings)


def cabinet(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """A closed sideboard: a solid body with drawer fronts; things rest on its top (level 0).

    params: width_m (0.9), depth_m (0.45), height_m (0.75), drawers (2), color. Handles and knobs are separate
    scene objects (kind ``handle`` / ``knob`` with ``part_of``), so that they are ground-truth ``belong`` parts.
    """
    w, d, h = params.get("width_m", 0.9), params.get("depth_m", 0.45), params.get("height_m", 0.75)
    drawers = int(params.get("drawers", 2))
    color = _color(params, "color", (200, 195, 185))
    atlas = Atlas()
    body = atlas.add(tx.noise(color, amplitude=0.04, rng=rng), (2, 2))
    top = atlas.add(tx.wood(rng, color=(140, 100, 60)), (1, 1))
    darker = (max(0, color[0] - 20), max(0, color[1] - 20), max(0, color[2] - 20))
    front = atlas.add(tx.noise(darker, amplitude=0.03, rng=rng), (1, 1))
    mesh = Mesh()
    mesh.box((d, w, h - 0.03), (0, 0, (h - 0.03) / 2), body)
    mesh.box((d + 0.01, w + 0.01, 0.03), (0.005, 0, h - 0.015), top)
    gap = 0.012
    if drawers > 0:
        dh = (h - 0.03 - 0.06 - gap * (drawers + 1)) / drawers
        for k in range(drawers):
            zc = 0.06 + gap * (k + 1) + dh * (k + 0.5)
            mesh.box((0.008, w - 2 * gap, dh), (d / 2 + 0.004, 0, zc), front)
    return Model(mesh, atlas, support_tops_m=(h,), support_rect_m=(-d / 2, -w / 2, d / 2, w / 2), ceilings_m=(None,))


def table(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """A table: a top of ``height_m`` (0.72) on four legs; things rest on the top (level 0).

    params: length_m (along x, 0.8), width_m (along y, 1.2), height_m, top_m (thickness 0.03), color.
    """
    lx, wy, h = params.get("length_m", 0.8), params.get("width_m", 1.2), params.get("height_m", 0.72)
    tt = params.get("top_m", 0.03)
    atlas = Atlas()
    wood = atlas.add(tx.wood(rng, color=_color(params, "color", (165, 120, 75))), (2, 2))
    dark = atlas.add(tx.wood(rng, color=(90, 62, 36)), (1, 1))
    mesh = Mesh()
    mesh.box((lx, wy, tt), (0, 0, h - tt / 2), wood)
    leg = 0.05
    for sx in (-1, 1):
        for sy in (-1, 1):
            mesh.box((leg, leg, h - tt), (sx * (lx / 2 - leg), sy * (wy / 2 - leg), (h - tt) / 2), dark)
    return Model(mesh, atlas, support_tops_m=(h,), support_rect_m=(-lx / 2, -wy / 2, lx / 2, wy / 2),
                 ceilings_m=(None,))


def _container(params: dict[str, Any], rng: np.random.Generator, *, length_m: float, width_m: float,
               height_m: float, wall_m: float, color: tuple[int, int, int], cardboard: bool) -> Model:
    sx, sy, sz = params.get("length_m", length_m), params.get("width_m", width_m), params.get("height_m", height_m)
    wall, floor = wall_m, 0.01
    atlas = Atlas(size_px=512)
    tex = (tx.noise(_color(params, "color", color), amplitude=0.06, rng=rng) if cardboard
           else tx.wood(rng, color=_color(params, "color", color)))
    skin = atlas.add(tex, (2, 2))
    mesh = Mesh()
    mesh.box((sx, sy, floor), (0, 0, floor / 2), skin)
    for side in (-1, 1):
        mesh.box((wall, sy, sz), (side * (sx / 2 - wall / 2), 0, sz / 2), skin)
        mesh.box((sx - 2 * wall, wall, sz), (0, side * (sy / 2 - wall / 2), sz / 2), skin)
    return Model(mesh, atlas, support_tops_m=(floor,), container_floor_m=floor, container_rim_m=sz,
                 support_rect_m=(-sx / 2 + wall, -sy / 2 + wall, sx / 2 - wall, sy / 2 - wall), ceilings_m=(None,))


def tray(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """A shallow wooden tray (container) 0.30 x 0.40 x 0.05 with 1.2 cm walls; things rest on its floor."""
    return _container(params, rng, length_m=0.30, width_m=0.40, height_m=0.05, wall_m=0.012, color=(120, 80, 45),
                      cardboard=False)


def open_box(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """An open cardboard box 0.35 x 0.45 x 0.16 (params: length_m, width_m, height_m, color); what stands in it
    with more than half its height below the rim is ``inside`` it."""
    return _container(params, rng, length_m=0.35, width_m=0.45, height_m=0.16, wall_m=0.008, color=(175, 135, 90),
                      cardboard=True)


def handle(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """A bar handle on two posts, 0.14 long (params: length_m, vertical, color); mounted with its back at x = 0."""
    length = params.get("length_m", 0.14)
    atlas = Atlas(size_px=256, grid=2)
    metal = atlas.add(tx.metal(_color(params, "color", (70, 70, 75)), rng=rng), (1, 1))
    mesh = Mesh()
    along = np.array([0.0, 0.0, 1.0]) if params.get("vertical", False) else np.array([0.0, 1.0, 0.0])
    bar = (0.012, 0.012, 0.012) + along * (length - 0.012)
    mesh.box(tuple(bar), (0.028, 0.0, 0.0), metal)
    for s in (-1, 1):
        post = along * s * (length / 2 - 0.012)
        mesh.box((0.024, 0.01, 0.01), (0.012, float(post[1]), float(post[2])), metal)
    return Model(mesh, atlas)


def knob(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """A round knob, radius 0.018, sticking out 0.03 (params: radius_m, color); mounted with its back at x = 0."""
    from services.sim.meshes import FACE_FRONT

    r = params.get("radius_m", 0.018)
    atlas = Atlas(size_px=256, grid=2)
    skin = atlas.add(tx.metal(_color(params, "color", (185, 160, 95)), rng=rng), (1, 1))
    mesh = Mesh()
    mesh.frustum(r_bottom=r * 0.45, r_top=r * 0.45, height=0.015, center=(0.0075, 0, 0), side_uv=skin,
                 R=FACE_FRONT, segments=12)
    mesh.frustum(r_bottom=r, r_top=r * 0.9, height=0.015, center=(0.0225, 0, 0), side_uv=skin, top_uv=skin,
                 R=FACE_FRONT, segments=16)
    return Model(mesh, atlas)


FURNITURE_KINDS: dict[str, Builder] = {
    "shelf": shelf,
    "cabinet": cabinet,
    "table": table,
    "box": open_box,
    "tray": tray,
}
#: Parts mounted on the front of furniture: ground-truth ``belong`` relations (part-to-whole).
PART_KINDS: dict[str, Builder] = {
    "handle": handle,
    "knob": knob,
}
