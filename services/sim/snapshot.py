"""Render a scene from a few views to PNGs (RGB, colourised depth with a colour bar in metres, segmentation), so a
person can look at it.

``python -m services.sim.snapshot --scenario challenging --out DIR`` (the launcher exposes it as
``scout sim snapshot``).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from common.messages import BasePose
from services.sim.scenario import ScenarioError, load_scenario
from services.sim.world import World


def colorize_depth(depth_m: np.ndarray, *, max_m: float | None = None) -> np.ndarray:
    """Near = warm, far = cool; no return (0) = black. Returns (H, W, 3) uint8."""
    valid = depth_m > 0
    top = max_m or (float(depth_m[valid].max()) if valid.any() else 1.0)
    t = np.clip(depth_m / top, 0.0, 1.0)
    # A short blue-cyan-yellow-red ramp, reversed so that near is red.
    stops = np.array([[180, 20, 20], [250, 200, 40], [60, 200, 200], [30, 40, 150]], dtype=float)
    x = t * (len(stops) - 1)
    i = np.clip(np.floor(x).astype(int), 0, len(stops) - 2)
    f = (x - i)[..., None]
    rgb = stops[i] * (1 - f) + stops[i + 1] * f
    rgb[~valid] = 0
    return rgb.astype(np.uint8)


def _nice_ticks(top: float, *, max_ticks: int = 6) -> list[float]:
    """Round tick values from 0 to at most ``top``: a step of 1, 2, 2.5 or 5 times a power of ten."""
    if top <= 0:
        return [0.0]
    raw = top / max(max_ticks - 1, 1)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * mag >= raw)
    return [round(k * step, 10) for k in range(int(top / step + 1e-9) + 1)]


def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    try:
        return ImageFont.load_default(size=size)  # scalable with FreeType (Pillow >= 10.1)
    except (TypeError, OSError):
        return ImageFont.load_default()


def depth_with_colorbar(depth_m: np.ndarray, *, max_m: float | None = None) -> np.ndarray:
    """``colorize_depth`` with a colour bar in metres on its right (and a swatch for "no return", black).

    Returns (H, W + panel, 3) uint8; the image itself is unchanged in the first W columns."""
    valid = depth_m > 0
    top = max_m or (float(depth_m[valid].max()) if valid.any() else 1.0)
    image = colorize_depth(depth_m, max_m=top)
    h = image.shape[0]
    font = _font(max(8, min(14, h // 12)))
    draw_probe = ImageDraw.Draw(Image.new("RGB", (1, 1)))

    def size(text: str) -> tuple[int, int]:
        x0, y0, x1, y1 = draw_probe.textbbox((0, 0), text, font=font)
        return int(x1 - x0), int(y1 - y0)

    header, none_label = "depth [m]", "no return"
    ticks = _nice_ticks(top, max_ticks=max(2, min(6, h // 30)))
    labels = [f"{t:g}" for t in ticks]
    th = max(size(t)[1] for t in [header, none_label, *labels])
    pad, bar_w = 4, max(6, h // 25)
    bar_top, swatch = pad + th + pad, th
    bar_bottom = h - pad - swatch - pad  # last row of the bar
    if bar_bottom - bar_top < 10:  # too small an image for a readable bar: bar over the full height, no text
        bar_top, bar_bottom, labels, ticks, header, none_label = 0, h - 1, [], [], "", ""
    panel_w = pad + max(bar_w + 4 + max((size(t)[0] for t in labels), default=0),
                        size(header)[0] if header else 0,
                        swatch + 3 + (size(none_label)[0] if none_label else 0)) + pad
    panel = Image.new("RGB", (panel_w, h), (255, 255, 255))
    draw = ImageDraw.Draw(panel)
    # The bar: the same colour ramp as the image, 0 m at the bottom, ``top`` at the top (pixel centres, so never 0).
    rows = bar_bottom - bar_top + 1
    values = (np.arange(rows, 0, -1) - 0.5) / rows * top
    ramp = colorize_depth(values[:, None].repeat(bar_w, axis=1), max_m=top)
    panel.paste(Image.fromarray(ramp), (pad, bar_top))
    draw.rectangle((pad - 1, bar_top - 1, pad + bar_w, bar_bottom + 1), outline=(60, 60, 60))
    for t, label in zip(ticks, labels, strict=True):
        y = round(bar_bottom - t / top * (rows - 1))
        draw.line((pad + bar_w, y, pad + bar_w + 2, y), fill=(40, 40, 40))
        ty = min(max(y, th // 2 + 1), h - th // 2 - 1)
        draw.text((pad + bar_w + 4, ty), label, fill=(20, 20, 20), font=font, anchor="lm")
    if header:
        draw.text((pad, pad), header, fill=(20, 20, 20), font=font, anchor="lt")
        sy = h - pad - swatch
        draw.rectangle((pad, sy, pad + swatch, sy + swatch - 1), fill=(0, 0, 0))
        draw.text((pad + swatch + 3, sy), none_label, fill=(20, 20, 20), font=font, anchor="lt")
    return np.concatenate([image, np.asarray(panel)], axis=1)


def colorize_segmentation(seg: np.ndarray) -> np.ndarray:
    """A fixed colour per object id (golden-angle hues); -1 is dark grey."""
    ids = np.unique(seg)
    out = np.full((*seg.shape, 3), 40, dtype=np.uint8)
    for oid in ids[ids >= 0]:
        h = (oid * 0.618034) % 1.0
        c = np.array([abs(h * 6 - 3) - 1, 2 - abs(h * 6 - 2), 2 - abs(h * 6 - 4)])
        out[seg == oid] = (np.clip(c, 0, 1) * 200 + 55).astype(np.uint8)
    return out


def default_views(world: World) -> dict[str, BasePose]:
    """Front (the start pose), two obliques at 45 degrees and a close-up, aimed at the first furniture piece."""
    f = world.scenario.furniture[0]
    front_yaw = f.yaw_rad
    views: dict[str, BasePose] = {"start": world.start_pose}
    for name, dist_m, side_rad in (("front", 1.6, 0.0), ("left45", 1.5, -math.pi / 4), ("right45", 1.5, math.pi / 4),
                                   ("close", 0.9, 0.0)):
        a = front_yaw + side_rad
        x, y = f.x_m + dist_m * math.cos(a), f.y_m + dist_m * math.sin(a)
        views[name] = BasePose(x_m=x, y_m=y, yaw_rad=math.atan2(f.y_m - y, f.x_m - x))
    return views


def snapshot(*, scenario: str, out_dir: Path, renderer: str = "auto", width: int | None = None,
             height: int | None = None) -> list[Path]:
    """Write ``<view>_rgb.png``, ``<view>_depth.png`` (with its colour bar) and ``<view>_seg.png`` for each default
    view; returns paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    sc = load_scenario(scenario)
    paths: list[Path] = []
    with World.from_scenario(sc, renderer=renderer, width=width, height=height) as world:  # type: ignore[arg-type]
        for name, pose in default_views(world).items():
            r = world.render(world.camera_pose_for(pose))
            for suffix, img in (("rgb", r.rgb), ("depth", depth_with_colorbar(r.depth)),
                                ("seg", colorize_segmentation(r.segmentation))):
                path = out_dir / f"{sc.name}_{name}_{suffix}.png"
                Image.fromarray(img).save(path)
                paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    """CLI: ``--scenario NAME_OR_PATH --out DIR [--renderer auto|egl|tiny] [--width W --height H]``."""
    ap = argparse.ArgumentParser(prog="scout sim snapshot", description="render a scene to PNGs")
    ap.add_argument("--scenario", default="challenging")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--renderer", default="auto", choices=["auto", "egl", "tiny"])
    ap.add_argument("--width", type=int)
    ap.add_argument("--height", type=int)
    args = ap.parse_args(argv)
    try:
        paths = snapshot(scenario=args.scenario, out_dir=args.out, renderer=args.renderer, width=args.width,
                         height=args.height)
    except ScenarioError as exc:
        print(f"snapshot: {exc}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
