"""A tiny textured-mesh builder: boxes, cylinders/frusta, ellipsoids and tori merged into ONE mesh per object.

One mesh with one square power-of-two texture atlas per body is what renders identically under TinyRenderer and
EGL (see shared/notes/pybullet.md: EGL ignores per-shape texture ids and vertex-array meshes). Object frame: +x is
the object's front, +y its left (the right of a viewer facing it), +z up; the origin is the centre of the bottom.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from PIL import Image

UVRect = tuple[float, float, float, float]  # u0, v0, u1, v1 in OBJ texture coordinates (v up)


class Atlas:
    """A square texture split into a grid of cells; ``add`` pastes an image over ``span`` cells, returns its UV rect."""

    def __init__(self, *, size_px: int = 512, grid: int = 4) -> None:
        if size_px & (size_px - 1):
            raise ValueError("atlas size must be a power of two (EGL renders other sizes grey)")
        self.size_px, self.grid = size_px, grid
        self.image = Image.new("RGB", (size_px, size_px), (128, 128, 128))
        self._used = np.zeros((grid, grid), dtype=bool)

    def add(self, img: Image.Image, span: tuple[int, int] = (1, 1)) -> UVRect:
        """Paste ``img`` resized to ``span`` = (cols, rows) cells at the first free place."""
        cols, rows = span
        for r in range(self.grid - rows + 1):
            for c in range(self.grid - cols + 1):
                if not self._used[r : r + rows, c : c + cols].any():
                    self._used[r : r + rows, c : c + cols] = True
                    cell = self.size_px // self.grid
                    x0, y0 = c * cell, r * cell
                    self.image.paste(img.convert("RGB").resize((cols * cell, rows * cell)), (x0, y0))
                    inset = 1.5  # texels, so that bilinear sampling never bleeds from the neighbouring cell
                    u0 = (x0 + inset) / self.size_px
                    u1 = (x0 + cols * cell - inset) / self.size_px
                    v1 = 1.0 - (y0 + inset) / self.size_px
                    v0 = 1.0 - (y0 + rows * cell - inset) / self.size_px
                    return (u0, v0, u1, v1)
        raise ValueError("texture atlas is full")


def _rot_z(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(angle_rad: float) -> np.ndarray:
    """Rotation about +y (positive tilts +z toward +x)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


#: Rotation taking a z-axis part to face +x (front), with the part's local +y pointing up (clock dials).
FACE_FRONT = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
#: Rotation taking a z-axis part to lie along +y (lateral), e.g. a lying cylinder.
ALONG_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@dataclass
class Mesh:
    """Triangle soup with per-vertex UVs and normals (same index for v, vt and vn)."""

    v: list[np.ndarray] = field(default_factory=list)
    vt: list[np.ndarray] = field(default_factory=list)
    vn: list[np.ndarray] = field(default_factory=list)
    f: list[np.ndarray] = field(default_factory=list)
    _n: int = 0

    def _append(self, v: np.ndarray, vt: np.ndarray, vn: np.ndarray, f: np.ndarray) -> None:
        self.v.append(v)
        self.vt.append(vt)
        self.vn.append(vn)
        self.f.append(f + self._n)
        self._n += len(v)

    def _place(self, pts: np.ndarray, normals: np.ndarray, R: np.ndarray | None, center: np.ndarray) -> tuple:
        R = np.eye(3) if R is None else R
        return pts @ R.T + center, normals @ R.T

    # -- primitives -----------------------------------------------------------------------------------------------
    def box(self, size: tuple[float, float, float], center: tuple[float, float, float], uv: UVRect | dict[str, UVRect],
            *, R: np.ndarray | None = None) -> None:
        """Axis box of ``size`` at ``center`` (then rotated by R about center). ``uv``: one rect, or per face
        ('+x', '-x', '+y', '-y', '+z', '-z'). Side faces show their image upright; the top's image up is -x."""
        h = np.asarray(size, dtype=float) / 2.0
        up_of = {"+z": np.array([-1.0, 0, 0]), "-z": np.array([1.0, 0, 0])}
        for name, axis in (("+x", (1, 0, 0)), ("-x", (-1, 0, 0)), ("+y", (0, 1, 0)), ("-y", (0, -1, 0)),
                           ("+z", (0, 0, 1)), ("-z", (0, 0, -1))):
            n = np.asarray(axis, dtype=float)
            u = up_of.get(name, np.array([0.0, 0, 1]))
            r = np.cross(-n, u)
            hn, hr, hu = abs(n @ h), abs(r @ h), abs(u @ h)
            c = n * hn
            pts = np.array([c - r * hr - u * hu, c + r * hr - u * hu, c + r * hr + u * hu, c - r * hr + u * hu])
            rect = uv[name] if isinstance(uv, dict) else uv
            u0, v0, u1, v1 = rect
            tex = np.array([[u0, v0], [u1, v0], [u1, v1], [u0, v1]])
            pts, nrm = self._place(pts, np.repeat(n[None], 4, axis=0), R, np.asarray(center, dtype=float))
            self._append(pts, tex, nrm, np.array([[0, 1, 2], [0, 2, 3]]))

    def frustum(self, *, r_bottom: float, r_top: float, height: float, center: tuple[float, float, float],
                side_uv: UVRect, top_uv: UVRect | None = None, bottom_uv: UVRect | None = None,
                R: np.ndarray | None = None, segments: int = 24, u_offset: float = 0.5) -> None:
        """Cylinder or cone frustum along local z, centred at ``center``. The side image wraps once around with
        its centre facing local +x (``u_offset``); caps map the inscribed disc of their rect."""
        c = np.asarray(center, dtype=float)
        th = np.linspace(-math.pi, math.pi, segments + 1)
        z0, z1 = -height / 2, height / 2
        slope = (r_bottom - r_top) / height
        u0, v0, u1, v1 = side_uv
        # Per-quad UVs, so the wrap seam (where u jumps from 1 back to 0) never smears the label.
        faces = []
        P, T, N = [], [], []
        for i in range(segments):
            ta, tb = th[i], th[i + 1]
            fa = ((ta / (2 * math.pi)) + u_offset) % 1.0
            fb = fa + (tb - ta) / (2 * math.pi)
            for (t, fu) in ((ta, fa), (tb, fb)):
                ct, st = math.cos(t), math.sin(t)
                n = np.array([ct, st, slope])
                n /= np.linalg.norm(n)
                for z, r, vv in ((z0, r_bottom, v0), (z1, r_top, v1)):
                    P.append([r * ct, r * st, z])
                    T.append([u0 + (u1 - u0) * min(fu, 1.0), vv])
                    N.append(n)
            k = 4 * i
            faces += [[k, k + 2, k + 3], [k, k + 3, k + 1]]
        pts_w, nrm_w = self._place(np.array(P), np.array(N), R, c)
        self._append(pts_w, np.array(T), nrm_w, np.array(faces))
        for cap_uv, z, r, sign in ((top_uv, z1, r_top, 1.0), (bottom_uv, z0, r_bottom, -1.0)):
            if cap_uv is None or r <= 0:
                continue
            cu0, cv0, cu1, cv1 = cap_uv
            cu, cv, hu, hv = (cu0 + cu1) / 2, (cv0 + cv1) / 2, (cu1 - cu0) / 2, (cv1 - cv0) / 2
            ring = [[r * math.cos(t), r * math.sin(t), z] for t in th[:-1]]
            cp = np.array([[0.0, 0.0, z], *ring])
            cap_t = np.array([[cu, cv]] + [[cu + hu * math.cos(t), cv + hv * math.sin(t)] for t in th[:-1]])
            cap_n = np.repeat(np.array([[0.0, 0.0, sign]]), len(cp), axis=0)
            fan = []
            for i in range(segments):
                a, b = 1 + i, 1 + (i + 1) % segments
                fan.append([0, a, b] if sign > 0 else [0, b, a])
            pw, nw = self._place(cp, cap_n, R, c)
            self._append(pw, cap_t, nw, np.array(fan))

    def ellipsoid(self, *, radii: tuple[float, float, float], center: tuple[float, float, float], uv: UVRect,
                  R: np.ndarray | None = None, lat: int = 10, lon: int = 16) -> None:
        """UV-sphere scaled by ``radii``; the whole image wraps around it."""
        rx, ry, rz = radii
        u0, v0, u1, v1 = uv
        P, T, N = [], [], []
        for i in range(lat + 1):
            phi = math.pi * i / lat - math.pi / 2
            for j in range(lon + 1):
                th = 2 * math.pi * j / lon - math.pi
                d = np.array([math.cos(phi) * math.cos(th), math.cos(phi) * math.sin(th), math.sin(phi)])
                P.append(d * (rx, ry, rz))
                n = d / np.array([rx, ry, rz])
                N.append(n / np.linalg.norm(n))
                T.append([u0 + (u1 - u0) * j / lon, v0 + (v1 - v0) * i / lat])
        faces = []
        for i in range(lat):
            for j in range(lon):
                a = i * (lon + 1) + j
                b = a + lon + 1
                faces += [[a, a + 1, b + 1], [a, b + 1, b]]
        pw, nw = self._place(np.array(P), np.array(N), R, np.asarray(center, dtype=float))
        self._append(pw, np.array(T), nw, np.array(faces))

    def torus_arc(self, *, major_r: float, minor_r: float, center: tuple[float, float, float], uv: UVRect,
                  start_rad: float, end_rad: float, R: np.ndarray | None = None, seg: int = 12, ring: int = 8) -> None:
        """Part of a torus in the local x-z plane (a mug handle), from ``start_rad`` to ``end_rad`` around +y."""
        u0, v0, u1, v1 = uv
        P, T, N = [], [], []
        for i in range(seg + 1):
            a = start_rad + (end_rad - start_rad) * i / seg
            cdir = np.array([math.cos(a), 0.0, math.sin(a)])
            for j in range(ring + 1):
                b = 2 * math.pi * j / ring
                n = cdir * math.cos(b) + np.array([0.0, 1.0, 0.0]) * math.sin(b)
                P.append(cdir * major_r + n * minor_r)
                N.append(n)
                T.append([u0 + (u1 - u0) * i / seg, v0 + (v1 - v0) * j / ring])
        faces = []
        for i in range(seg):
            for j in range(ring):
                a = i * (ring + 1) + j
                b = a + ring + 1
                faces += [[a, b, b + 1], [a, b + 1, a + 1]]
        pw, nw = self._place(np.array(P), np.array(N), R, np.asarray(center, dtype=float))
        self._append(pw, np.array(T), nw, np.array(faces))

    # -- output ---------------------------------------------------------------------------------------------------
    def vertices(self) -> np.ndarray:
        """All vertices, (N, 3), in the object frame."""
        return np.concatenate(self.v, axis=0) if self.v else np.zeros((0, 3))

    def obj_text(self, *, mtl_name: str, material: str = "m") -> str:
        """Wavefront OBJ text referring to ``mtl_name``."""
        V = self.vertices()
        VT = np.concatenate(self.vt, axis=0)
        VN = np.concatenate(self.vn, axis=0)
        F = np.concatenate(self.f, axis=0) + 1
        lines = [f"mtllib {mtl_name}", "o body"]
        lines += [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in V]
        lines += [f"vt {u:.5f} {v:.5f}" for u, v in VT]
        lines += [f"vn {x:.4f} {y:.4f} {z:.4f}" for x, y, z in VN]
        lines.append(f"usemtl {material}")
        lines += [f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}" for a, b, c in F]
        return "\n".join(lines) + "\n"


def mtl_text(*, texture_file: str, material: str = "m") -> str:
    """MTL naming the texture in ``map_Kd`` (what both renderers read)."""
    return (f"newmtl {material}\nKa 1.0 1.0 1.0\nKd 1.0 1.0 1.0\nKs 0.1 0.1 0.1\nNs 10\nd 1.0\nillum 2\n"
            f"map_Kd {texture_file}\n")


def yaw_matrix(yaw_rad: float) -> np.ndarray:
    """Rotation about +z."""
    return _rot_z(yaw_rad)
