"""ROS map_server maps (PGM + YAML) to and from ``OccupancyMap``.

map_server semantics (trinary mode, ``negate: 0``): a pixel's occupancy probability is ``(255 - value) / 255``;
above ``occupied_thresh`` it is occupied (100), below ``free_thresh`` free (0), otherwise unknown (-1). The image's
first row is the top of the map (largest y), so rows are flipped against ``OccupancyMap.grid`` (row 0 = lowest y).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import yaml

from common.messages import DecodeError, OccupancyMap, validate


class MapError(ValueError):
    """A map file that cannot be read; the message names the file and the field."""


def save_ros_map(map_msg: OccupancyMap, yaml_path: str | Path) -> None:
    """Write ``<name>.pgm`` (binary P5) and ``<name>.yaml`` next to each other."""
    yaml_path = Path(yaml_path)
    pgm_path = yaml_path.with_suffix(".pgm")
    grid = np.asarray(map_msg.grid)
    img = np.full(grid.shape, 205, dtype=np.uint8)  # map_server's unknown grey
    img[(grid >= 0) & (grid < map_msg.occupied_threshold)] = 254
    img[grid >= map_msg.occupied_threshold] = 0
    img = img[::-1]
    h, w = img.shape
    with open(pgm_path, "wb") as fh:
        fh.write(f"P5\n# SCOUT occupancy map\n{w} {h}\n255\n".encode("ascii"))
        fh.write(img.tobytes())
    meta = {"image": pgm_path.name, "resolution": float(map_msg.resolution_m),
            "origin": [float(map_msg.origin_x_m), float(map_msg.origin_y_m), 0.0], "negate": 0,
            "occupied_thresh": 0.65, "free_thresh": 0.196, "mode": "trinary"}
    yaml_path.write_text(yaml.safe_dump(meta, sort_keys=False))


def _read_pgm(path: Path) -> np.ndarray:
    data = path.read_bytes()
    tokens: list[bytes] = []
    pos = 0
    while len(tokens) < 4:
        while pos < len(data) and data[pos : pos + 1].isspace():
            pos += 1
        if data[pos : pos + 1] == b"#":
            while pos < len(data) and data[pos : pos + 1] not in (b"\n", b"\r"):
                pos += 1
            continue
        start = pos
        while pos < len(data) and not data[pos : pos + 1].isspace():
            pos += 1
        if start == pos:
            raise MapError(f"{path}: truncated PGM header")
        tokens.append(data[start:pos])
    magic, w, h, maxval = tokens[0], int(tokens[1]), int(tokens[2]), int(tokens[3])
    pos += 1  # the single whitespace after maxval
    if magic == b"P5":
        if maxval > 255:
            raise MapError(f"{path}: 16-bit PGM is not supported")
        raw = np.frombuffer(data, dtype=np.uint8, count=w * h, offset=pos) if len(data) - pos >= w * h else None
        if raw is None:
            raise MapError(f"{path}: PGM data shorter than {w}x{h}")
        return raw.reshape(h, w).astype(np.float64) * (255.0 / maxval)
    if magic == b"P2":
        values = np.array(data[pos:].split(), dtype=np.float64)
        if values.size < w * h:
            raise MapError(f"{path}: PGM data shorter than {w}x{h}")
        return values[: w * h].reshape(h, w) * (255.0 / maxval)
    raise MapError(f"{path}: not a PGM file (magic {magic!r}); only P2/P5 are read")


def load_ros_map(yaml_path: str | Path) -> OccupancyMap:
    """Read a map_server YAML and its image (PGM; PNG via Pillow when installed) into an ``OccupancyMap``."""
    yaml_path = Path(yaml_path)
    try:
        meta = yaml.safe_load(yaml_path.read_text())
    except OSError as exc:
        raise MapError(f"{yaml_path}: cannot read: {exc.strerror}") from exc
    except yaml.YAMLError as exc:
        raise MapError(f"{yaml_path}: not valid YAML: {exc}") from exc
    if not isinstance(meta, dict):
        raise MapError(f"{yaml_path}: top level must be a mapping")
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise MapError(f"{yaml_path}: {key}: missing (required)")
    res = meta["resolution"]
    if isinstance(res, bool) or not isinstance(res, (int, float)) or not res > 0 or not math.isfinite(res):
        raise MapError(f"{yaml_path}: resolution: must be a positive number, got {res!r}")
    origin = meta["origin"]
    if not isinstance(origin, list) or len(origin) < 2 or not all(isinstance(v, (int, float)) for v in origin):
        raise MapError(f"{yaml_path}: origin: expected [x, y, yaw], got {origin!r}")
    if len(origin) > 2 and abs(float(origin[2])) > 1e-9:
        raise MapError(f"{yaml_path}: origin: rotated maps (yaw {origin[2]}) are not supported")
    img_path = (yaml_path.parent / str(meta["image"])).resolve()
    if not img_path.is_file():
        raise MapError(f"{yaml_path}: image: file {img_path} not found")
    if img_path.suffix.lower() == ".pgm":
        pix = _read_pgm(img_path)
    else:
        try:
            from PIL import Image
        except ImportError as exc:
            raise MapError(f"{yaml_path}: image: only PGM is readable without Pillow") from exc
        pix = np.asarray(Image.open(img_path).convert("L"), dtype=np.float64)
    negate = int(meta.get("negate", 0))
    occ_t = float(meta.get("occupied_thresh", 0.65))
    free_t = float(meta.get("free_thresh", 0.196))
    prob = pix / 255.0 if negate else (255.0 - pix) / 255.0
    grid = np.full(pix.shape, -1, dtype=np.int8)
    grid[prob > occ_t] = 100
    grid[prob < free_t] = 0
    msg = OccupancyMap(resolution_m=float(res), origin_x_m=float(origin[0]), origin_y_m=float(origin[1]),
                       grid=np.ascontiguousarray(grid[::-1]))
    try:
        validate(msg)
    except DecodeError as exc:
        raise MapError(f"{yaml_path}: {exc.reason}") from exc
    return msg
