"""The simulated world: a pybullet scene built from a ``Scenario``, its RGB-D camera, prior map and ground truth.

``World`` is the sim's core. It never touches the bus; the only files it writes are the generated meshes and
textures pybullet must load from disk (in a private temporary folder that ``close`` removes).

Camera maths (verified to mm, shared/notes/pybullet.md): with ``P`` the column-major projection matrix and buffer
depth ``d``, metric depth is ``z = far*near / (far - (far - near) d)`` (0 where ``d >= 1``);
``fx = P[0,0] W/2``, ``fy = P[1,1] H/2``, ``cx = W (1 - P[0,2])/2``, ``cy = H (1 + P[1,2])/2``; and the view matrix
is ``inv(T_world_cam diag(1, -1, -1, 1))`` (OpenCV camera to OpenGL camera).
"""

from __future__ import annotations

import ctypes
import logging
import math
import pkgutil
import shutil
import tempfile
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pybullet as p
import pybullet_data

from common.geometry import PinholeIntrinsics, camera_pose
from common.messages import BasePose, GroundTruth, GroundTruthObject, OccupancyMap, RobotDescription
from services.sim import catalog, layout
from services.sim.meshes import mtl_text
from services.sim.relations import compute_relations
from services.sim.scenario import Scenario, ScenarioError

log = logging.getLogger("scout.sim.world")

RendererName = Literal["auto", "egl", "tiny"]
FAR_AWAY = (100.0, 100.0, -50.0)  # where bodies are parked while measuring another body's unoccluded silhouette


@dataclass(frozen=True, kw_only=True)
class RenderResult:
    """One rendered RGB-D view. ``segmentation`` holds object ids (-1: walls, floor, nothing)."""

    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres, 0 = no return
    segmentation: np.ndarray  # (H, W) int32
    intrinsics: PinholeIntrinsics
    T_world_cam: np.ndarray  # (4, 4) float64, OpenCV camera convention
    render_s: float = 0.0


@dataclass(frozen=True, kw_only=True)
class Entity:
    """One ground-truth object as built: its id, body, true box and placement."""

    object_id: int
    name: str
    label: str
    kind: str  # "object" | "furniture"
    body: int
    box_min: np.ndarray
    box_max: np.ndarray
    yaw_rad: float
    x_m: float
    y_m: float
    z_m: float


def intrinsics_from_projection(P: list[float] | np.ndarray, *, width: int, height: int) -> PinholeIntrinsics:
    """Pinhole intrinsics of pybullet's column-major projection matrix ``P`` for a W x H image."""
    M = np.asarray(P, dtype=float).reshape(4, 4, order="F")
    return PinholeIntrinsics(width=width, height=height, fx=M[0, 0] * width / 2.0, fy=M[1, 1] * height / 2.0,
                             cx=width * (1.0 - M[0, 2]) / 2.0, cy=height * (1.0 + M[1, 2]) / 2.0)


def view_matrix(T_world_cam: np.ndarray) -> list[float]:
    """pybullet view matrix (column-major list) of an OpenCV-convention camera pose."""
    T_gl = np.asarray(T_world_cam, dtype=float) @ np.diag([1.0, -1.0, -1.0, 1.0])
    return list(np.linalg.inv(T_gl).flatten(order="F"))


def depth_from_buffer(buf: np.ndarray, *, near_m: float, far_m: float) -> np.ndarray:
    """Metric depth from the [0, 1] depth buffer; 0 where nothing was hit (``d >= 1``)."""
    d = np.asarray(buf, dtype=np.float64)
    z = far_m * near_m / (far_m - (far_m - near_m) * d)
    z[d >= 1.0 - 1e-7] = 0.0
    return z.astype(np.float32)


def _quat_yaw(yaw_rad: float) -> list[float]:
    return list(p.getQuaternionFromEuler([0.0, 0.0, yaw_rad]))


def quat_from_matrix(R: np.ndarray) -> list[float]:
    """pybullet quaternion (x, y, z, w) of a rotation matrix."""
    m = np.asarray(R, dtype=float)
    w = math.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2.0
    x = math.copysign(math.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2.0, m[2, 1] - m[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2.0, m[0, 2] - m[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2.0, m[1, 0] - m[0, 1])
    return [x, y, z, w]


def _rot2(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s], [s, c]])


class World:
    """A built scene in its own pybullet DIRECT client. Not thread-safe: use it from one thread at a time."""

    def __init__(self, scenario: Scenario, *, renderer: Literal["egl", "tiny"], width: int | None = None,
                 height: int | None = None, dynamic_objects: bool = False) -> None:
        self.scenario = scenario
        self._dynamic_objects = dynamic_objects
        cam = scenario.camera
        self.width = int(width or cam.width)
        self.height = int(height or cam.height)
        if self.width < 16 or self.height < 16:
            raise ValueError(f"image size {self.width}x{self.height} is too small")
        self._dir = Path(tempfile.mkdtemp(prefix="scout-sim-"))
        self.client = p.connect(p.DIRECT)
        self._egl_plugin = -1
        self.renderer_name = renderer
        try:
            if renderer == "egl":
                self._load_egl()  # before any body: bodies created earlier come back blank under EGL
            p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self.client)
            self._build()
        except BaseException:
            self.close()
            raise
        self._proj = p.computeProjectionMatrixFOV(fov=cam.fov_y_deg, aspect=self.width / self.height,
                                                  nearVal=cam.near_m, farVal=cam.far_m, physicsClientId=self.client)
        self.intrinsics = intrinsics_from_projection(self._proj, width=self.width, height=self.height)

    # -- construction ---------------------------------------------------------------------------------------------
    @classmethod
    def from_scenario(cls, scenario: Scenario, *, renderer: RendererName = "auto", width: int | None = None,
                      height: int | None = None, dynamic_objects: bool = False) -> World:
        """Build the scene. ``renderer="auto"`` uses EGL when it loads and renders, else TinyRenderer."""
        if renderer not in ("auto", "egl", "tiny"):
            raise ValueError(f"renderer must be auto, egl or tiny, got {renderer!r}")
        if renderer in ("auto", "egl"):
            try:
                world = cls(scenario, renderer="egl", width=width, height=height, dynamic_objects=dynamic_objects)
            except RuntimeError as exc:
                if renderer == "egl":
                    raise
                log.info("EGL renderer unavailable, using TinyRenderer", extra={"fields": {"reason": str(exc)}})
            else:
                if world._probe_ok():
                    return world
                world.close()
                if renderer == "egl":
                    raise RuntimeError("EGL renderer loaded but renders blank frames")
                log.info("EGL renders blank frames, using TinyRenderer")
        return cls(scenario, renderer="tiny", width=width, height=height, dynamic_objects=dynamic_objects)

    def _load_egl(self) -> None:
        loader = pkgutil.get_loader("eglRenderer")
        if loader is None:
            raise RuntimeError("pybullet's eglRenderer plugin is not installed")
        path = loader.get_filename()  # type: ignore[attr-defined]
        # Without libEGL the plugin does not fail, it ends the whole process ("failed to EGL with glad", exit 1):
        # check first, so that "auto" falls back to TinyRenderer (the slim sim image ships no EGL/Mesa).
        try:
            ctypes.CDLL("libEGL.so.1")
        except OSError as exc:
            raise RuntimeError(f"libEGL.so.1 cannot be loaded: {exc}") from exc
        self._egl_plugin = p.loadPlugin(path, "_eglRendererPlugin", physicsClientId=self.client)
        if self._egl_plugin < 0:
            raise RuntimeError(f"loading the EGL plugin {path} failed")

    def _probe_ok(self) -> bool:
        r = self.render(self.camera_pose_for(self.start_pose))
        return bool(r.rgb.std() > 1.0 and (r.depth > 0).any())

    def _write_model(self, stem: str, model: catalog.Model) -> Path:
        tex = f"{stem}.png"
        image = model.atlas.image
        image.save(self._dir / tex)
        (self._dir / f"{stem}.mtl").write_text(mtl_text(texture_file=tex))
        obj = self._dir / f"{stem}.obj"
        obj.write_text(model.mesh.obj_text(mtl_name=f"{stem}.mtl"))
        return obj

    def _body_from_model(self, stem: str, model: catalog.Model, pos: tuple[float, float, float] | np.ndarray,
                         R: np.ndarray, *, mass_kg: float = 0.0) -> int:
        obj = str(self._write_model(stem, model))
        cid = self.client
        vis = p.createVisualShape(p.GEOM_MESH, fileName=obj, physicsClientId=cid)
        # Static bodies collide as their exact triangles; a dynamic one (the physics check) needs a convex hull.
        flags = p.GEOM_FORCE_CONCAVE_TRIMESH if mass_kg == 0 else 0
        col = p.createCollisionShape(p.GEOM_MESH, fileName=obj, flags=flags, physicsClientId=cid)
        if vis < 0:
            raise RuntimeError(f"pybullet could not load the generated mesh {obj}")
        # A dynamic body's centre of mass is its box centre (pybullet's default is the frame origin, the bottom).
        V = model.mesh.vertices()
        com = ((V.min(axis=0) + V.max(axis=0)) / 2.0).tolist() if mass_kg > 0 else [0.0, 0.0, 0.0]
        return p.createMultiBody(baseMass=mass_kg, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
                                 basePosition=[float(v) for v in pos], baseOrientation=quat_from_matrix(R),
                                 baseInertialFramePosition=com, physicsClientId=cid)

    def _build(self) -> None:
        sc = self.scenario
        rng_for = lambda name: np.random.default_rng(zlib.crc32(name.encode()))  # noqa: E731  (stable textures)
        room = sc.room
        self.static_bodies: list[int] = []
        floor = catalog.floor_slab((room.size_x_m + 2 * room.wall_thickness_m,
                                    room.size_y_m + 2 * room.wall_thickness_m), rng_for("floor"))
        self.static_bodies.append(self._body_from_model("floor", floor, (0.0, 0.0, 0.0), np.eye(3)))
        for i, wall in enumerate(layout.wall_boxes(sc)):
            size = tuple(float(v) for v in 2 * wall.half)
            model = catalog.wall_slab(size, rng_for(f"wall{i}"))  # type: ignore[arg-type]
            base = (float(wall.center[0]), float(wall.center[1]), 0.0)
            self.static_bodies.append(self._body_from_model(f"wall{i}", model, base, wall.R))

        models = layout.build_models(sc, rng_for)
        placed = {pl.name: pl for pl in layout.place_scene(sc, models)}
        self.entities: list[Entity] = []
        self._placed: list[layout.Placed] = []
        self._dynamic: list[int] = []
        for f in sc.furniture:
            pl = placed[f.name]
            body = self._body_from_model(f"f_{pl.object_id}", models[f.name], pl.position, pl.R)
            self._add_entity(pl, f.label, "furniture", body)
        n_f = len(sc.furniture)
        for i, o in enumerate(sc.objects):
            oid = n_f + i
            if o.kind == "urdf":
                host = next((e for e in self.entities if e.name == o.on), None)
                z = layout.surface_height_m(placed.get(o.on), models.get(o.on), o.level) if host else 0.0
                xy = (np.array([o.lateral_m, o.depth_m]) if host is None
                      else np.array([host.x_m, host.y_m]) + _rot2(host.yaw_rad) @ np.array([o.depth_m, o.lateral_m]))
                yaw = o.yaw_rad + (host.yaw_rad if host else 0.0)
                body, lo, hi = self._load_urdf(o.asset, o.scale, (float(xy[0]), float(xy[1]), z), yaw)
                R = layout.rot_z(yaw)
                pl = layout.Placed(object_id=oid, name=o.name, role="object", support=o.on, level=o.level,
                                   position=np.array([xy[0], xy[1], z]), R=R, local_min=lo - [xy[0], xy[1], z],
                                   local_max=hi - [xy[0], xy[1], z], surface_z_m=z, world_min=lo, world_max=hi)
            else:
                pl = placed[o.name]
                dynamic = self._dynamic_objects and pl.role == "object"
                body = self._body_from_model(f"o_{oid}", models[o.name], pl.position, pl.R,
                                             mass_kg=0.2 if dynamic else 0.0)
                if dynamic:
                    self._dynamic.append(body)
            self._add_entity(pl, o.label, "object", body)
        self._items = layout.relation_items(sc, self._placed, models)
        top = max(int(b) for b in [*self.static_bodies, *(e.body for e in self.entities)])
        self._lut = np.full(top + 2, -1, dtype=np.int32)  # body uid -> object id; index -1 (no body) -> -1
        for e in self.entities:
            self._lut[e.body] = e.object_id

    def _add_entity(self, pl: layout.Placed, label: str, kind: str, body: int) -> None:
        self._placed.append(pl)
        self.entities.append(Entity(object_id=pl.object_id, name=pl.name, label=label, kind=kind, body=body,
                                    box_min=pl.world_min.copy(), box_max=pl.world_max.copy(), yaw_rad=pl.yaw_rad,
                                    x_m=float(pl.position[0]), y_m=float(pl.position[1]),
                                    z_m=float(pl.position[2])))

    def settle(self, *, steps: int = 120, dt_s: float = 1.0 / 240.0) -> dict[str, float]:
        """Physics check (world built with ``dynamic_objects=True``): let gravity act for ``steps`` steps and
        return how far (m) each object's centre of mass moved; a scene at rest moves nothing."""
        if not self._dynamic_objects:
            raise ValueError("settle() needs a world built with dynamic_objects=True")
        cid = self.client
        before = {b: np.array(p.getBasePositionAndOrientation(b, physicsClientId=cid)[0]) for b in self._dynamic}
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(dt_s, physicsClientId=cid)
        for _ in range(steps):
            p.stepSimulation(physicsClientId=cid)
        names = {e.body: e.name for e in self.entities}
        return {names[b]: float(np.linalg.norm(np.array(p.getBasePositionAndOrientation(b, physicsClientId=cid)[0])
                                               - x0)) for b, x0 in before.items()}

    def _load_urdf(self, asset: str, scale: float, pos: tuple[float, float, float],
                   yaw_rad: float) -> tuple[int, np.ndarray, np.ndarray]:
        path = asset
        if asset.startswith("pybullet_data:"):
            path = str(Path(pybullet_data.getDataPath()) / asset.split(":", 1)[1])
        if not Path(path).is_file():
            raise ScenarioError(f"{self.scenario.path}: asset {asset!r} not found")
        body = p.loadURDF(path, basePosition=list(pos), baseOrientation=_quat_yaw(yaw_rad), globalScaling=scale,
                          useFixedBase=True, physicsClientId=self.client)
        lo, hi = (np.array(v) for v in p.getAABB(body, physicsClientId=self.client))
        # Rest it on the surface: shift by the gap between its lowest point and the surface.
        shifted = (pos[0], pos[1], pos[2] + (pos[2] - lo[2]))
        p.resetBasePositionAndOrientation(body, shifted, _quat_yaw(yaw_rad), physicsClientId=self.client)
        lo, hi = (np.array(v) for v in p.getAABB(body, physicsClientId=self.client))
        return body, lo, hi

    # -- rendering ------------------------------------------------------------------------------------------------
    @property
    def start_pose(self) -> BasePose:
        r = self.scenario.robot
        return BasePose(x_m=r.start_x_m, y_m=r.start_y_m, yaw_rad=r.start_yaw_rad)

    def camera_pose_for(self, pose: BasePose) -> np.ndarray:
        """``T_world_cam`` of the robot camera when the base is at ``pose``."""
        cam = self.scenario.camera
        return camera_pose(x_m=pose.x_m, y_m=pose.y_m, yaw_rad=pose.yaw_rad, height_m=cam.height_m,
                           pitch_rad=cam.pitch_rad)

    def render(self, T_world_cam: np.ndarray) -> RenderResult:
        """Render RGB, metric depth and object-id segmentation from a camera pose (OpenCV convention)."""
        t0 = time.perf_counter()
        cam = self.scenario.camera
        renderer = p.ER_BULLET_HARDWARE_OPENGL if self.renderer_name == "egl" else p.ER_TINY_RENDERER
        _, _, rgba, depth_buf, seg = p.getCameraImage(
            self.width, self.height, viewMatrix=view_matrix(T_world_cam), projectionMatrix=self._proj,
            renderer=renderer, shadow=0, lightDirection=[0.4, -0.6, 1.0], lightAmbientCoeff=0.55,
            lightDiffuseCoeff=0.5, lightSpecularCoeff=0.05, physicsClientId=self.client)
        h, w = self.height, self.width
        rgb = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3])
        depth = depth_from_buffer(np.asarray(depth_buf, dtype=np.float32).reshape(h, w), near_m=cam.near_m,
                                  far_m=cam.far_m)
        seg_raw = np.asarray(seg, dtype=np.int64).reshape(h, w)
        body = np.where(seg_raw >= 0, seg_raw & 0xFFFFFF, -1)
        body = np.clip(body, -1, len(self._lut) - 2)
        segmentation = self._lut[body].astype(np.int32)
        return RenderResult(rgb=rgb, depth=depth, segmentation=segmentation, intrinsics=self.intrinsics,
                            T_world_cam=np.array(T_world_cam, dtype=np.float64), render_s=time.perf_counter() - t0)

    def visible_fraction(self, object_id: int, T_world_cam: np.ndarray) -> float:
        """Share of the object's own silhouette (rendered alone, same view) that is visible in the full scene."""
        full = int((self.render(T_world_cam).segmentation == object_id).sum())
        alone = int((self.render_alone(object_id, T_world_cam).segmentation == object_id).sum())
        return full / alone if alone else 0.0

    def render_alone(self, object_id: int, T_world_cam: np.ndarray) -> RenderResult:
        """Render with every other object and furniture parked far away (floor and walls stay)."""
        others = [e for e in self.entities if e.object_id != object_id]
        poses = [p.getBasePositionAndOrientation(e.body, physicsClientId=self.client) for e in others]
        try:
            for e in others:
                p.resetBasePositionAndOrientation(e.body, FAR_AWAY, [0, 0, 0, 1], physicsClientId=self.client)
            return self.render(T_world_cam)
        finally:
            for e, (pos, orn) in zip(others, poses, strict=True):
                p.resetBasePositionAndOrientation(e.body, pos, orn, physicsClientId=self.client)

    # -- messages -------------------------------------------------------------------------------------------------
    def ground_truth(self) -> GroundTruth:
        """Every object (label, world axis-aligned box, yaw) and the relations by the rules in ``relations``."""
        objects = [GroundTruthObject(object_id=e.object_id, label=e.label, kind=e.kind, box_min=e.box_min.copy(),
                                     box_max=e.box_max.copy(), yaw_rad=float(e.yaw_rad)) for e in self.entities]
        rel = compute_relations(self._items, max_gap_m=self.scenario.next_to_max_gap_m,
                                on_tolerance_m=self.scenario.on_tolerance_m)
        return GroundTruth(scenario=self.scenario.name, objects=objects, relations=rel)

    def robot_description(self) -> RobotDescription:
        """The camera and footprint a planner needs to predict views."""
        cam, rob = self.scenario.camera, self.scenario.robot
        return RobotDescription(intrinsics=self.intrinsics, camera_height_m=cam.height_m,
                                camera_pitch_rad=cam.pitch_rad, footprint_radius_m=rob.footprint_radius_m,
                                max_range_m=cam.max_range_m, start_pose=self.start_pose)

    def occupancy_map(self, resolution_m: float = 0.05, *, z_min_m: float = 0.03,
                      z_max_m: float | None = None) -> OccupancyMap:
        """A prior 2D map as a LiDAR map would show it: a cell is occupied (100) when any geometry lies between
        ``z_min_m`` and ``z_max_m`` (default: above the walls) over it (the floor is below ``z_min_m``), else free
        (0). Rays are cast both down and up, because a ray that starts inside a solid reports no hit."""
        if resolution_m <= 0:
            raise ValueError(f"resolution_m must be positive, got {resolution_m}")
        room = self.scenario.room
        # Start above the walls: a ray that starts on or inside a solid does not report it.
        z_max_m = z_max_m if z_max_m is not None else room.wall_height_m + 0.3
        half_x = room.size_x_m / 2 + room.wall_thickness_m
        half_y = room.size_y_m / 2 + room.wall_thickness_m
        ncols = math.ceil(2 * half_x / resolution_m - 1e-9)
        nrows = math.ceil(2 * half_y / resolution_m - 1e-9)
        xs = -half_x + (np.arange(ncols) + 0.5) * resolution_m
        ys = -half_y + (np.arange(nrows) + 0.5) * resolution_m
        gx, gy = np.meshgrid(xs, ys)  # (rows, cols)
        top = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z_max_m)], axis=1)
        bottom = top.copy()
        bottom[:, 2] = z_min_m
        hit = np.zeros(gx.size, dtype=bool)
        chunk = 8000
        for a, b in ((top, bottom), (bottom, top)):
            for s in range(0, len(a), chunk):
                res = p.rayTestBatch(a[s : s + chunk].tolist(), b[s : s + chunk].tolist(), physicsClientId=self.client)
                hit[s : s + chunk] |= np.array([r[0] >= 0 for r in res])
        grid = np.where(hit.reshape(nrows, ncols), 100, 0).astype(np.int8)
        return OccupancyMap(resolution_m=float(resolution_m), origin_x_m=-half_x, origin_y_m=-half_y, grid=grid,
                            stamp_s=time.time())

    def entity(self, name_or_id: str | int) -> Entity:
        """Look an object up by its scene-file name or id."""
        for e in self.entities:
            if e.object_id == name_or_id or e.name == name_or_id:
                return e
        raise KeyError(name_or_id)

    def close(self) -> None:
        """Disconnect pybullet and delete the generated assets; safe to call twice."""
        if getattr(self, "client", -1) >= 0:
            try:
                if self._egl_plugin >= 0:
                    p.unloadPlugin(self._egl_plugin, physicsClientId=self.client)
                p.disconnect(physicsClientId=self.client)
            except p.error as exc:
                log.debug("pybullet disconnect failed", extra={"fields": {"error": str(exc)}})
            self.client = -1
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
