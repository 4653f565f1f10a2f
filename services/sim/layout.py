"""Where everything in a scene goes: poses of furniture, objects and parts, wall pieces, and oriented boxes.

One placement rule shared by the simulator (``world``) and the scene validation (``validate``), so that what is
checked is exactly what gets built. Pure geometry over the scene spec and each model's mesh (numpy only).

An object on a surface: rotation ``R = Rz(support yaw + yaw) Ry(pitch) Rx(roll)``; the midpoint of its own
vertical axis (``R @ (0, 0, h/2)``) lands over the ``offset_m`` point, and it is lowered until its lowest vertex
touches the surface. Upright objects (roll = pitch = 0) therefore stand with their frame origin at the offset.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from services.sim import catalog
from services.sim.catalog import Model
from services.sim.furniture import FURNITURE_KINDS, PART_KINDS
from services.sim.meshes import yaw_matrix as rot_z
from services.sim.relations import Item
from services.sim.scenario import FLOOR, FurnitureSpec, ObjectSpec, Scenario


def rot_rpy(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """``Rz(yaw) Ry(pitch) Rx(roll)``: the convention of pybullet's ``getQuaternionFromEuler``."""
    cr, sr, cp, sp = math.cos(roll_rad), math.sin(roll_rad), math.cos(pitch_rad), math.sin(pitch_rad)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return rot_z(yaw_rad) @ ry @ rx


@dataclass(frozen=True, kw_only=True)
class OrientedBox:
    """A box with centre ``center``, axes the columns of ``R`` and half sizes ``half``."""

    center: np.ndarray
    R: np.ndarray
    half: np.ndarray

    def corners(self) -> np.ndarray:
        """(8, 3) world corners."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        return self.center + (signs * self.half) @ self.R.T

    def shrunk(self, by_m: float) -> OrientedBox:
        return OrientedBox(center=self.center, R=self.R, half=np.maximum(self.half - by_m, 1e-6))


def penetration_m(a: OrientedBox, b: OrientedBox) -> float:
    """How deep two oriented boxes interpenetrate (the smallest overlap over the 15 separating axes); <= 0 when
    they are apart or just touch."""
    d = b.center - a.center
    gap_m = float(np.linalg.norm(d)) - float(np.linalg.norm(a.half)) - float(np.linalg.norm(b.half))
    if gap_m > 0:  # the bounding spheres are apart: so are the boxes (most pairs of a large scene; saves the SAT)
        return -gap_m
    axes = [a.R[:, i] for i in range(3)] + [b.R[:, i] for i in range(3)]
    axes += [np.cross(a.R[:, i], b.R[:, j]) for i in range(3) for j in range(3)]
    depth = math.inf
    for ax in axes:
        n = float(np.linalg.norm(ax))
        if n < 1e-9:  # parallel edges: covered by the face axes
            continue
        ax = ax / n
        ra = float(np.sum(np.abs(a.R.T @ ax) * a.half))
        rb = float(np.sum(np.abs(b.R.T @ ax) * b.half))
        depth = min(depth, ra + rb - abs(float(d @ ax)))
        if depth <= 0:
            return depth
    return depth


@dataclass(frozen=True, kw_only=True)
class Placed:
    """One built thing: its model-frame pose in the world and its extent.

    ``role`` is "furniture", "object" or "part"; ``support`` names what it rests on (FLOOR for furniture and floor
    objects, "" for parts), ``surface_z_m`` the height of that surface.
    """

    object_id: int
    name: str
    role: str
    support: str
    level: int
    position: np.ndarray
    R: np.ndarray
    local_min: np.ndarray
    local_max: np.ndarray
    surface_z_m: float
    world_min: np.ndarray
    world_max: np.ndarray

    @property
    def obb(self) -> OrientedBox:
        c_local = (self.local_min + self.local_max) / 2.0
        return OrientedBox(center=self.position + self.R @ c_local, R=self.R,
                           half=(self.local_max - self.local_min) / 2.0)

    @property
    def yaw_rad(self) -> float:
        return math.atan2(float(self.R[1, 0]), float(self.R[0, 0]))


def _placed(oid: int, name: str, role: str, support: str, level: int, model: Model, pos: np.ndarray, R: np.ndarray,
            surface_z_m: float) -> Placed:
    V = model.mesh.vertices()
    W = V @ R.T + pos
    return Placed(object_id=oid, name=name, role=role, support=support, level=level, position=pos, R=R,
                  local_min=V.min(axis=0), local_max=V.max(axis=0), surface_z_m=surface_z_m,
                  world_min=W.min(axis=0), world_max=W.max(axis=0))


def place_furniture(oid: int, f: FurnitureSpec, model: Model) -> Placed:
    """Furniture stands on the floor at its position, front facing ``yaw``."""
    return _placed(oid, f.name, "furniture", FLOOR, 0, model, np.array([f.x_m, f.y_m, 0.0]), rot_z(f.yaw_rad), 0.0)


def surface_height_m(support: Placed | None, support_model: Model | None, level: int) -> float:
    """World height of a support's surface (0 for the floor)."""
    if support is None or support_model is None:
        return 0.0
    return float(support.position[2] + support_model.support_tops_m[level])


def place_object(oid: int, o: ObjectSpec, model: Model, support: Placed | None, support_model: Model | None) -> Placed:
    """An object resting on ``support`` (None: the floor), or a part mounted on ``support``'s front face."""
    V = model.mesh.vertices()
    if not o.on:  # a part: its back on the whole's front face, at [lateral, z]
        assert support is not None and support_model is not None, "a part needs its whole"
        front_x = float(support.local_max[0])
        pos = support.position + support.R @ np.array([front_x, o.lateral_m, 0.0]) + np.array([0, 0, o.depth_m])
        return _placed(oid, o.name, "part", "", 0, model, pos, support.R @ rot_z(o.yaw_rad), 0.0)
    if support is None:
        yaw, anchor_xy = o.yaw_rad, np.array([o.lateral_m, o.depth_m])
    else:
        yaw = support.yaw_rad + o.yaw_rad
        anchor_xy = support.position[:2] + support.R[:2, :2] @ np.array([o.depth_m, o.lateral_m])
    R = rot_rpy(o.roll_rad, o.pitch_rad, yaw)
    z = surface_height_m(support, support_model, o.level)
    h = float(V[:, 2].max())
    axis_mid = R @ np.array([0.0, 0.0, h / 2.0])
    lowest = float((V @ R.T)[:, 2].min())
    pos = np.array([anchor_xy[0] - axis_mid[0], anchor_xy[1] - axis_mid[1], z - lowest])
    return _placed(oid, o.name, "object", o.on, o.level, model, pos, R, z)


def place_scene(scenario: Scenario, models: dict[str, Model]) -> list[Placed]:
    """Placements by object id (furniture first, then objects, in file order); urdf objects are skipped (their
    extent is known only once pybullet has loaded them)."""
    out: list[Placed] = []
    by_name: dict[str, Placed] = {}
    for f in scenario.furniture:
        pl = place_furniture(len(out), f, models[f.name])
        out.append(pl)
        by_name[f.name] = pl
    n_f = len(out)
    for i, o in enumerate(scenario.objects):
        if o.kind == "urdf":
            continue
        host = o.on or o.part_of
        support = by_name.get(host) if host != FLOOR else None
        out.append(place_object(n_f + i, o, models[o.name], support, models[host] if support else None))
    return out


def wall_boxes(scenario: Scenario) -> list[OrientedBox]:
    """The four outer walls and every piece of the interior walls between their doorways, full height."""
    room = scenario.room
    sx, sy, t, h = room.size_x_m, room.size_y_m, room.wall_thickness_m, room.wall_height_m
    I3 = np.eye(3)
    out = [OrientedBox(center=np.array((*c, h / 2)), R=I3, half=np.array((*size, h / 2)))
           for c, size in (((0.0, sy / 2 + t / 2), (sx / 2 + t, t / 2)), ((0.0, -sy / 2 - t / 2), (sx / 2 + t, t / 2)),
                           ((sx / 2 + t / 2, 0.0), (t / 2, sy / 2)), ((-sx / 2 - t / 2, 0.0), (t / 2, sy / 2)))]
    for w in room.walls:
        d = np.array([w.x1_m - w.x0_m, w.y1_m - w.y0_m]) / w.length_m
        R = rot_z(math.atan2(d[1], d[0]))
        start = 0.0
        for end, nxt in [*((dr.center_m - dr.width_m / 2, dr.center_m + dr.width_m / 2) for dr in w.doors),
                         (w.length_m, w.length_m)]:
            if end - start > 1e-3:
                mid = np.array([w.x0_m, w.y0_m]) + d * (start + end) / 2
                out.append(OrientedBox(center=np.array([mid[0], mid[1], h / 2]), R=R,
                                       half=np.array([(end - start) / 2, t / 2, h / 2])))
            start = nxt
    return out


def disc_hits_box(x_m: float, y_m: float, radius_m: float, box: OrientedBox) -> bool:
    """Whether a disc on the floor (the robot's footprint) overlaps the footprint of a box turned about z only."""
    local = box.R[:2, :2].T @ (np.array([x_m, y_m]) - box.center[:2])
    nearest = np.clip(local, -box.half[:2], box.half[:2])
    return bool(np.hypot(*(local - nearest)) < radius_m)


def build_models(scenario: Scenario, rng_for: Callable[[str], np.random.Generator]) -> dict[str, Model]:
    """Every furniture, object and part model of the scene by name (urdf objects excluded)."""
    models: dict[str, Model] = {}
    for f in scenario.furniture:
        models[f.name] = FURNITURE_KINDS[f.kind](f.params, rng_for(f.name))
    for o in scenario.objects:
        if o.kind != "urdf":
            build = catalog.OBJECT_KINDS.get(o.kind) or PART_KINDS[o.kind]
            model = build(o.params, rng_for(o.name))
            models[o.name] = model if o.scale == 1.0 else catalog.scaled(model, o.scale)
    return models


def relation_items(scenario: Scenario, placed: list[Placed], models: dict[str, Model]) -> list[Item]:
    """What the ground-truth relation rules need of each placed thing (its support surface, container rim)."""
    ids = {pl.name: pl.object_id for pl in placed}
    part_of = {o.name: o.part_of for o in scenario.objects}
    items = []
    for pl in placed:
        model = models.get(pl.name)
        is_container = model is not None and model.container_rim_m is not None
        rim = float(pl.position[2] + model.container_rim_m) if is_container and model else None
        if pl.role == "part":
            surface: tuple = ("part", pl.object_id)  # mounted, not standing: no neighbours
        elif pl.role == "furniture" or pl.support == FLOOR:
            surface = ("floor",)
        else:
            surface = (ids[pl.support], pl.level)
        support_id = ids[pl.support] if pl.support and pl.support != FLOOR else None
        owner = part_of.get(pl.name, "")
        items.append(Item(object_id=pl.object_id, box_min=pl.world_min, box_max=pl.world_max, surface=surface,
                          support_id=support_id, surface_z_m=pl.surface_z_m, is_container=is_container, rim_z_m=rim,
                          part_of=ids[owner] if owner else None,
                          footprint_xy_m=pl.obb.corners()[:, :2]))  # a turned object blocks only what it covers
    return items
