"""Procedural object and furniture models: each kind builds one textured ``Mesh`` plus its texture ``Atlas``.

Sizes are real-world (metres). Object frame as in ``meshes``: +x front, +y left (viewer's right), +z up, origin at
the centre of the bottom face. ``params`` (from the scene file) may override the documented keys of each kind.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.sim import textures as tx
from services.sim.meshes import ALONG_Y, FACE_FRONT, Atlas, Mesh, rot_y, yaw_matrix


@dataclass
class Model:
    """A built model: geometry in the object frame and its texture.

    ``support_tops_m`` lists the heights (object frame) of surfaces other things can rest on, e.g. shelf boards;
    ``support_rect_m`` = (x0, y0, x1, y1) is the free area of those surfaces (inside side panels, back and walls),
    and ``ceilings_m`` per surface the height of whatever hangs above it (the next board, a top panel; None: open).
    """

    mesh: Mesh
    atlas: Atlas
    support_tops_m: tuple[float, ...] = ()
    container_floor_m: float | None = None
    container_rim_m: float | None = None
    support_rect_m: tuple[float, float, float, float] | None = None
    ceilings_m: tuple[float | None, ...] = ()


def scaled(model: Model, scale: float) -> Model:
    """``model`` scaled by ``scale`` about its frame's origin (the base centre), heights and areas with it; the
    normals and the texture stay (an object ``scale`` other than 1 in a scene file)."""
    if scale <= 0:
        raise ValueError(f"scale must be positive, got {scale}")
    m = model.mesh
    mesh = Mesh(v=[v * scale for v in m.v], vt=list(m.vt), vn=list(m.vn), f=list(m.f), _n=m._n)
    rect = None if model.support_rect_m is None else tuple(c * scale for c in model.support_rect_m)
    return Model(mesh=mesh, atlas=model.atlas, support_tops_m=tuple(z * scale for z in model.support_tops_m),
                 container_floor_m=None if model.container_floor_m is None else model.container_floor_m * scale,
                 container_rim_m=None if model.container_rim_m is None else model.container_rim_m * scale,
                 support_rect_m=rect,  # type: ignore[arg-type]
                 ceilings_m=tuple(None if c is None else c * scale for c in model.ceilings_m))


def _color(params: dict[str, Any], key: str, default: tuple[int, int, int]) -> tuple[int, int, int]:
    value = params.get(key, default)
    return tuple(int(c) for c in value)  # type: ignore[return-value]


def cereal_box(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """A cereal box, 0.19 w x 0.07 d x 0.28 h (params: width_m, depth_m, height_m, brand, color)."""
    w, d, h = params.get("width_m", 0.19), params.get("depth_m", 0.07), params.get("height_m", 0.28)
    color = _color(params, "color", (235, 150, 20))
    atlas = Atlas()
    front = atlas.add(tx.cereal_front(rng, brand=params.get("brand", "CORN FLAKES"), color=color), (2, 2))
    back = atlas.add(tx.cereal_side(rng, color=color), (1, 1))
    side = atlas.add(tx.cereal_side(rng, color=color), (1, 1))
    top = atlas.add(tx.solid((max(0, color[0] - 30), max(0, color[1] - 30), max(0, color[2] - 30))), (1, 1))
    mesh = Mesh()
    mesh.box((d, w, h), (0, 0, h / 2), {"+x": front, "-x": back, "+y": side, "-y": side, "+z": top, "-z": top})
    return Model(mesh, atlas)


def canister(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """A kitchen canister with a label and a lid, radius 0.055, height 0.18 (params: radius_m, height_m, text)."""
    r, h = params.get("radius_m", 0.055), params.get("height_m", 0.18)
    atlas = Atlas()
    label = atlas.add(tx.label_band(rng, text=params.get("text", "COFFEE"), color=_color(params, "color", (30, 90, 60)),
                                    stripe=(210, 180, 80)), (2, 2))
    steel = atlas.add(tx.metal(rng=rng), (1, 1))
    lid = atlas.add(tx.metal((60, 60, 65), rng=rng), (1, 1))
    mesh = Mesh()
    body_h = h * 0.86
    mesh.frustum(r_bottom=r, r_top=r, height=body_h, center=(0, 0, body_h / 2), side_uv=label, bottom_uv=steel)
    mesh.frustum(r_bottom=r * 1.04, r_top=r * 1.02, height=h - body_h, center=(0, 0, body_h + (h - body_h) / 2),
                 side_uv=lid, top_uv=lid)
    mesh.frustum(r_bottom=r * 0.18, r_top=r * 0.18, height=0.012, center=(0, 0, h + 0.006), side_uv=lid, top_uv=lid)
    return Model(mesh, atlas)


def clock(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """A round twin-bell alarm clock facing +x: dial radius 0.055, on two feet, bells and a handle on top."""
    r, t = params.get("radius_m", 0.055), params.get("thickness_m", 0.045)
    rim = _color(params, "color", (170, 30, 35))
    atlas = Atlas()
    face = atlas.add(tx.clock_face(), (2, 2))
    case = atlas.add(tx.solid(rim), (1, 1))
    chrome = atlas.add(tx.metal(rng=rng), (1, 1))
    mesh = Mesh()
    foot_h = 0.012
    cz = foot_h + r
    mesh.frustum(r_bottom=r, r_top=r, height=t, center=(0, 0, cz), side_uv=case, top_uv=face, bottom_uv=case,
                 R=FACE_FRONT, segments=32)
    for side in (-1, 1):
        # Feet as deep as the case: a thinner foot lets the clock rock forward or back.
        mesh.box((t, 0.01, foot_h + 0.01), (0, side * r * 0.6, (foot_h + 0.01) / 2), chrome)
        # Bells: short wide domes above the dial, tilted outwards.
        a = side * 0.55
        bx = (0.0, side * r * 0.62, cz + r * 0.92)
        mesh.frustum(r_bottom=r * 0.42, r_top=r * 0.12, height=r * 0.34, center=bx, side_uv=chrome, bottom_uv=chrome,
                     top_uv=chrome, R=_rot_x(-a))
    mesh.box((0.008, r * 0.9, 0.008), (0, 0, cz + r * 1.22), chrome)
    return Model(mesh, atlas)


def _rot_x(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def mug(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """A ceramic coffee mug, radius 0.042, height 0.10, handle on its +y side (params: color, text)."""
    r, h = params.get("radius_m", 0.042), params.get("height_m", 0.10)
    color = _color(params, "color", (30, 80, 170))
    atlas = Atlas(size_px=512)
    body = atlas.add(tx.mug_side(rng, color=color, text=params.get("text", "")), (2, 2))
    top = atlas.add(tx.coffee_top(), (1, 1))
    glaze = atlas.add(tx.solid(color), (1, 1))
    mesh = Mesh()
    mesh.frustum(r_bottom=r * 0.95, r_top=r, height=h, center=(0, 0, h / 2), side_uv=body, top_uv=top,
                 bottom_uv=glaze, segments=28)
    mesh.torus_arc(major_r=h * 0.30, minor_r=h * 0.06, center=(0, r * 0.98, h * 0.52), uv=glaze,
                   start_rad=-math.pi / 2, end_rad=math.pi / 2, R=yaw_matrix(math.pi / 2))
    return Model(mesh, atlas)


def can(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """A 330 ml soda can, radius 0.033, height 0.122 (params: color, text)."""
    r, h = params.get("radius_m", 0.033), params.get("height_m", 0.122)
    atlas = Atlas()
    label = atlas.add(tx.label_band(rng, text=params.get("text", "COLA"), color=_color(params, "color", (200, 20, 30)),
                                    wave=True), (2, 2))
    alu = atlas.add(tx.metal(rng=rng), (1, 1))
    mesh = Mesh()
    neck = 0.012
    mesh.frustum(r_bottom=r * 0.85, r_top=r, height=0.008, center=(0, 0, 0.004), side_uv=alu, bottom_uv=alu)
    mesh.frustum(r_bottom=r, r_top=r, height=h - neck - 0.008, center=(0, 0, 0.008 + (h - neck - 0.008) / 2),
                 side_uv=label)
    mesh.frustum(r_bottom=r, r_top=r * 0.82, height=neck, center=(0, 0, h - neck / 2), side_uv=alu, top_uv=alu)
    return Model(mesh, atlas)


def stapler(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """A desk stapler lying along y (lateral), 0.16 long: black base, red top arm, chrome strip and anvil."""
    length = params.get("length_m", 0.16)
    atlas = Atlas(size_px=512)
    black = atlas.add(tx.noise((25, 25, 28), amplitude=0.15, rng=rng), (1, 1))
    red = atlas.add(tx.noise(_color(params, "color", (190, 25, 30)), amplitude=0.04, rng=rng), (1, 1))
    chrome = atlas.add(tx.metal(rng=rng), (1, 1))
    mesh = Mesh()
    mesh.box((0.038, length, 0.014), (0, 0, 0.007), black)
    mesh.box((0.030, length * 0.16, 0.006), (0, length * 0.38, 0.017), chrome)  # anvil plate
    # Arm: slightly raised at the front end, hinge block at the back.
    mesh.box((0.034, length * 0.22, 0.034), (0, -length * 0.38, 0.031), black)
    arm_R = _rot_x(-0.08)
    mesh.box((0.034, length * 0.94, 0.022), (0, -length * 0.01, 0.041), red, R=arm_R)
    mesh.box((0.036, length * 0.6, 0.004), (0, length * 0.05, 0.054), chrome, R=arm_R)
    return Model(mesh, atlas)


def teddy(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """A small sitting teddy bear (about 0.05 w x 0.045 d x 0.085 h) made of ellipsoids, facing +x."""
    s = params.get("scale", 1.0)
    atlas = Atlas(size_px=512)
    fur = atlas.add(tx.fur(rng, color=_color(params, "color", (150, 95, 45))), (2, 2))
    light = atlas.add(tx.fur(rng, color=(215, 175, 125)), (1, 1))
    dark = atlas.add(tx.solid((15, 10, 8)), (1, 1))
    mesh = Mesh()

    def e(radii: tuple[float, float, float], c: tuple[float, float, float], uv: Any) -> None:
        mesh.ellipsoid(radii=tuple(v * s for v in radii), center=tuple(v * s for v in c), uv=uv)  # type: ignore[arg-type]

    e((0.017, 0.019, 0.025), (0, 0, 0.025), fur)  # body
    # A flat seat under the body: the ellipsoids alone touch the ground at three points and the bear tips over.
    mesh.box((0.03, 0.034, 0.003), (0.002, 0, 0.0015), fur)
    e((0.010, 0.011, 0.014), (0.005, 0, 0.026), light)  # belly
    e((0.015, 0.015, 0.014), (0.002, 0, 0.062), fur)  # head
    e((0.006, 0.007, 0.005), (0.015, 0, 0.058), light)  # snout
    e((0.0025, 0.003, 0.0025), (0.0205, 0, 0.060), dark)  # nose
    for side in (-1, 1):
        e((0.005, 0.005, 0.005), (0.0, side * 0.011, 0.075), fur)  # ears
        e((0.0025, 0.0025, 0.0025), (0.0135, side * 0.006, 0.066), dark)  # eyes
        e((0.006, 0.006, 0.012), (0.004, side * 0.020, 0.032), fur)  # arms
        e((0.011, 0.007, 0.006), (0.010, side * 0.010, 0.006), fur)  # legs
    return Model(mesh, atlas)


def book(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """A hardback book standing upright with its cover facing +x, 0.15 w x 0.03 d x 0.22 h (params: title)."""
    w, d, h = params.get("width_m", 0.15), params.get("depth_m", 0.03), params.get("height_m", 0.22)
    color = _color(params, "color", (40, 60, 120))
    atlas = Atlas()
    cover = atlas.add(tx.book_cover(rng, title=params.get("title", "FIELD GUIDE"), color=color), (2, 2))
    board = atlas.add(tx.solid(color), (1, 1))
    paper = atlas.add(tx.pages(), (1, 1))
    mesh = Mesh()
    mesh.box((d, w, h), (0, 0, h / 2), {"+x": cover, "-x": board, "+y": paper, "-y": board, "+z": paper, "-z": paper})
    return Model(mesh, atlas)


def bottle(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """A water bottle (radius 0.034, height 0.24): translucent-blue body, white label, neck and blue cap."""
    r, h = params.get("radius_m", 0.034), params.get("height_m", 0.24)
    atlas = Atlas()
    label = atlas.add(tx.label_band(rng, text=params.get("text", "WATER"), color=(235, 240, 245),
                                    text_color=(20, 90, 180), stripe=(20, 90, 180)), (2, 2))
    plastic = atlas.add(tx.noise((150, 190, 220), amplitude=0.05, rng=rng), (1, 1))
    cap = atlas.add(tx.solid((20, 70, 170)), (1, 1))
    mesh = Mesh()
    hb = h * 0.62
    mesh.frustum(r_bottom=r, r_top=r, height=h * 0.18, center=(0, 0, h * 0.09), side_uv=plastic, bottom_uv=plastic)
    mesh.frustum(r_bottom=r, r_top=r, height=hb - h * 0.18, center=(0, 0, h * 0.18 + (hb - h * 0.18) / 2),
                 side_uv=label)
    mesh.frustum(r_bottom=r, r_top=r * 0.38, height=h * 0.22, center=(0, 0, hb + h * 0.11), side_uv=plastic)
    mesh.frustum(r_bottom=r * 0.4, r_top=r * 0.4, height=h * 0.16, center=(0, 0, hb + h * 0.22 + h * 0.08),
                 side_uv=cap, top_uv=cap)
    return Model(mesh, atlas)


def lamp(params: dict[str, Any], rng: np.random.Generator) -> Model:
    """A table lamp: round base, brass stem, linen drum shade (height 0.36)."""
    h = params.get("height_m", 0.36)
    atlas = Atlas()
    shade = atlas.add(tx.lampshade(rng, color=_color(params, "color", (235, 220, 180))), (2, 2))
    brass = atlas.add(tx.metal((190, 160, 90), rng=rng), (1, 1))
    dark = atlas.add(tx.solid((40, 35, 30)), (1, 1))
    bulb = atlas.add(tx.solid((255, 250, 220)), (1, 1))
    mesh = Mesh()
    mesh.frustum(r_bottom=0.075, r_top=0.06, height=0.025, center=(0, 0, 0.0125), side_uv=dark, top_uv=brass,
                 bottom_uv=dark)
    stem_h = h * 0.62
    mesh.frustum(r_bottom=0.009, r_top=0.009, height=stem_h, center=(0, 0, 0.025 + stem_h / 2), side_uv=brass)
    mesh.ellipsoid(radii=(0.025, 0.025, 0.03), center=(0, 0, 0.025 + stem_h), uv=bulb)
    shade_h = h * 0.42
    mesh.frustum(r_bottom=0.11, r_top=0.07, height=shade_h, center=(0, 0, h - shade_h / 2), side_uv=shade,
                 top_uv=bulb, bottom_uv=bulb, segments=32)
    return Model(mesh, atlas)


def floor_slab(size_xy: tuple[float, float], rng: np.random.Generator) -> Model:
    """Floor: a thin tiled slab whose top is z = 0."""
    atlas = Atlas(size_px=512, grid=1)
    tiles = atlas.add(tx.floor_tiles(rng), (1, 1))
    mesh = Mesh()
    mesh.box((size_xy[0], size_xy[1], 0.02), (0, 0, -0.01), tiles)
    return Model(mesh, atlas)


def wall_slab(size: tuple[float, float, float], rng: np.random.Generator) -> Model:
    """One wall: a painted box with its bottom at z = 0."""
    atlas = Atlas(size_px=256, grid=1)
    paint = atlas.add(tx.wall_paint(rng), (1, 1))
    mesh = Mesh()
    mesh.box(size, (0, 0, size[2] / 2), paint)
    return Model(mesh, atlas)


OBJECT_KINDS: dict[str, Callable[[dict[str, Any], np.random.Generator], Model]] = {  # things that rest on surfaces
    "cereal_box": cereal_box,
    "canister": canister,
    "clock": clock,
    "mug": mug,
    "can": can,
    "stapler": stapler,
    "teddy": teddy,
    "book": book,
    "bottle": bottle,
    "lamp": lamp,
}
Builder = Callable[[dict[str, Any], np.random.Generator], Model]

__all__ = ["ALONG_Y", "OBJECT_KINDS", "Builder", "Model", "rot_y"]
