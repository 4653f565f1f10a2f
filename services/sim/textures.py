"""Procedural textures drawn with PIL, so that rendered objects look like what they are (no third-party artwork).

Every function returns a square RGB ``PIL.Image``; ``rng`` makes noise deterministic. Images are drawn upright
(row 0 at the top); the mesh builder maps them so that "up" on the image is "up" on the object.
"""

from __future__ import annotations

import math

import numpy as np
from PIL import Image, ImageDraw, ImageFilter, ImageFont

RGB = tuple[int, int, int]


def font(size_px: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """Pillow's bundled scalable font (no system fonts needed)."""
    return ImageFont.load_default(size=size_px)


def _centered_text(draw: ImageDraw.ImageDraw, xy: tuple[float, float], text: str, *, size_px: int, fill: RGB,
                   stroke: RGB | None = None, stroke_px: int = 0) -> None:
    f = font(size_px)
    draw.text(xy, text, font=f, fill=fill, anchor="mm", stroke_width=stroke_px, stroke_fill=stroke)


def solid(color: RGB, size_px: int = 64) -> Image.Image:
    """A flat colour."""
    return Image.new("RGB", (size_px, size_px), color)


def noise(color: RGB, *, amplitude: float, rng: np.random.Generator, size_px: int = 256, blur_px: float = 1.0,
          streak: bool = False) -> Image.Image:
    """A colour with per-pixel noise (fur, cardboard, paint); ``streak`` stretches it horizontally (wood grain)."""
    h = size_px
    w = size_px
    base = rng.normal(0.0, 1.0, (h, w if not streak else max(4, w // 16)))
    if streak:
        base = np.repeat(base, 16, axis=1)[:, :w]
        base += 0.6 * np.sin(np.linspace(0, 40 * math.pi, h))[:, None]
    arr = np.asarray(color, dtype=float)[None, None, :] * (1.0 + amplitude * base[..., None])
    img = Image.fromarray(np.clip(arr, 0, 255).astype(np.uint8))
    return img.filter(ImageFilter.GaussianBlur(blur_px)) if blur_px > 0 else img


def wood(rng: np.random.Generator, *, color: RGB = (150, 105, 60), size_px: int = 256) -> Image.Image:
    """Wood grain for shelves and trays."""
    return noise(color, amplitude=0.12, rng=rng, size_px=size_px, blur_px=0.8, streak=True)


def floor_tiles(rng: np.random.Generator, size_px: int = 512, tiles: int = 4) -> Image.Image:
    """Light grey floor tiles with grout lines (gives the depth/colour scene some texture)."""
    img = noise((185, 180, 172), amplitude=0.04, rng=rng, size_px=size_px, blur_px=1.0)
    draw = ImageDraw.Draw(img)
    step = size_px // tiles
    for i in range(tiles + 1):
        draw.line([(i * step, 0), (i * step, size_px)], fill=(120, 118, 112), width=3)
        draw.line([(0, i * step), (size_px, i * step)], fill=(120, 118, 112), width=3)
    return img


def wall_paint(rng: np.random.Generator, size_px: int = 256) -> Image.Image:
    """Off-white wall paint."""
    return noise((225, 222, 210), amplitude=0.02, rng=rng, size_px=size_px, blur_px=2.0)


def clock_face(size_px: int = 512, *, rim: RGB = (25, 25, 30)) -> Image.Image:
    """An analog clock dial: dark rim, white face, hour ticks, numerals 12/3/6/9, two hands and a red second hand."""
    img = Image.new("RGB", (size_px, size_px), rim)
    d = ImageDraw.Draw(img)
    c = size_px / 2
    r = size_px / 2
    face_r = r * 0.86
    d.ellipse([c - face_r, c - face_r, c + face_r, c + face_r], fill=(248, 248, 242))
    for k in range(60):
        a = 2 * math.pi * k / 60
        outer = face_r * 0.95
        inner = face_r * (0.80 if k % 5 == 0 else 0.89)
        w = max(2, size_px // 90) if k % 5 == 0 else max(1, size_px // 256)
        d.line([(c + inner * math.sin(a), c - inner * math.cos(a)), (c + outer * math.sin(a), c - outer * math.cos(a))],
               fill=(20, 20, 20), width=w)
    for num in range(1, 13):
        a = 2 * math.pi * num / 12
        rr = face_r * 0.66
        _centered_text(d, (c + rr * math.sin(a), c - rr * math.cos(a)), str(num), size_px=int(size_px * 0.10),
                       fill=(15, 15, 15))

    def hand(angle: float, length: float, width: int, color: RGB) -> None:
        d.line([(c - 0.12 * length * math.sin(angle), c + 0.12 * length * math.cos(angle)),
                (c + length * math.sin(angle), c - length * math.cos(angle))], fill=color, width=width)

    hand(2 * math.pi * (10 + 8 / 60) / 12, face_r * 0.45, max(3, size_px // 40), (10, 10, 10))  # 10:08
    hand(2 * math.pi * 8 / 60, face_r * 0.70, max(2, size_px // 60), (10, 10, 10))
    hand(2 * math.pi * 35 / 60, face_r * 0.78, max(1, size_px // 170), (200, 20, 20))
    d.ellipse([c - size_px * 0.02, c - size_px * 0.02, c + size_px * 0.02, c + size_px * 0.02], fill=(10, 10, 10))
    return img


def cereal_front(rng: np.random.Generator, size_px: int = 512, *, brand: str = "CORN FLAKES",
                 color: RGB = (235, 150, 20)) -> Image.Image:
    """Front of a cereal box: bright panel, brand name, a bowl of flakes with milk and a spoon."""
    img = noise(color, amplitude=0.03, rng=rng, size_px=size_px, blur_px=1.0)
    d = ImageDraw.Draw(img)
    s = size_px
    d.rectangle([0, 0, s, int(s * 0.06)], fill=(200, 30, 30))
    d.rounded_rectangle([s * 0.08, s * 0.08, s * 0.92, s * 0.34], radius=int(s * 0.05), fill=(210, 25, 30))
    words = brand.split()
    for i, word in enumerate(words):
        _centered_text(d, (s / 2, s * (0.15 + 0.12 * i)), word, size_px=int(s * 0.11), fill=(255, 255, 255),
                       stroke=(120, 0, 0), stroke_px=max(1, s // 200))
    # Bowl: white ellipse rim, blue body, golden flakes.
    bowl_top = s * 0.58
    d.chord([s * 0.14, s * 0.46, s * 0.86, s * 0.92], 0, 180, fill=(40, 90, 190))
    d.ellipse([s * 0.14, bowl_top - s * 0.08, s * 0.86, bowl_top + s * 0.08], fill=(250, 250, 245))
    for _ in range(70):
        x = rng.uniform(0.2, 0.8) * s
        y = bowl_top + rng.uniform(-0.10, 0.03) * s
        rx, ry = rng.uniform(0.02, 0.04) * s, rng.uniform(0.012, 0.025) * s
        shade = int(rng.uniform(170, 230))
        d.ellipse([x - rx, y - ry, x + rx, y + ry], fill=(shade, int(shade * 0.7), 30), outline=(150, 90, 20))
    d.line([(s * 0.62, bowl_top - s * 0.05), (s * 0.86, s * 0.40)], fill=(200, 200, 205), width=max(3, s // 40))
    d.rectangle([s * 0.70, s * 0.93, s * 0.95, s * 0.99], fill=(255, 255, 255))
    _centered_text(d, (s * 0.825, s * 0.96), "500 g", size_px=int(s * 0.04), fill=(0, 0, 0))
    return img


def cereal_side(rng: np.random.Generator, size_px: int = 256, *, color: RGB = (235, 150, 20)) -> Image.Image:
    """Side of a cereal box: the brand colour with a white nutrition-facts panel."""
    img = noise(color, amplitude=0.03, rng=rng, size_px=size_px, blur_px=1.0)
    d = ImageDraw.Draw(img)
    s = size_px
    d.rectangle([s * 0.15, s * 0.25, s * 0.85, s * 0.9], fill=(250, 250, 250), outline=(0, 0, 0), width=2)
    _centered_text(d, (s / 2, s * 0.32), "Nutrition", size_px=int(s * 0.09), fill=(0, 0, 0))
    for i in range(8):
        y = s * (0.42 + 0.06 * i)
        d.line([(s * 0.2, y), (s * 0.8, y)], fill=(60, 60, 60), width=1)
    _centered_text(d, (s / 2, s * 0.12), "CEREAL", size_px=int(s * 0.12), fill=(200, 30, 30))
    return img


def label_band(rng: np.random.Generator, *, text: str, color: RGB, text_color: RGB = (255, 255, 255),
               size_px: int = 512, stripe: RGB | None = None, wave: bool = False) -> Image.Image:
    """A wrap-around label (cans, canisters, bottles): coloured band, brand text in the middle, optional stripes."""
    img = noise(color, amplitude=0.02, rng=rng, size_px=size_px, blur_px=1.0)
    d = ImageDraw.Draw(img)
    s = size_px
    if stripe is not None:
        d.rectangle([0, s * 0.10, s, s * 0.16], fill=stripe)
        d.rectangle([0, s * 0.84, s, s * 0.90], fill=stripe)
    if wave:
        pts = [(x, s * (0.62 + 0.06 * math.sin(2 * math.pi * x / s * 2))) for x in range(0, s + 1, 8)]
        d.line(pts, fill=(255, 255, 255), width=max(4, s // 30))
    # Text only around the front half (u in [0.25, 0.75] faces forward after wrapping).
    _centered_text(d, (s / 2, s * 0.45), text, size_px=int(s * 0.13), fill=text_color, stroke=(0, 0, 0),
                   stroke_px=max(1, s // 256))
    return img


def metal(color: RGB = (190, 192, 196), *, size_px: int = 128, rng: np.random.Generator) -> Image.Image:
    """Brushed metal (vertical brushing highlights)."""
    arr = np.ones((size_px, size_px, 3)) * np.asarray(color, dtype=float)
    cols = rng.normal(0, 12, size_px)[None, :, None]
    shade = 18 * np.cos(np.linspace(-math.pi, math.pi, size_px))[None, :, None]
    img = Image.fromarray(np.clip(arr + cols + shade, 0, 255).astype(np.uint8))
    return img.filter(ImageFilter.GaussianBlur(0.6))


def mug_side(rng: np.random.Generator, *, color: RGB, size_px: int = 256, text: str = "") -> Image.Image:
    """Glazed ceramic mug body, with an optional small print on the front."""
    img = noise(color, amplitude=0.015, rng=rng, size_px=size_px, blur_px=1.5)
    d = ImageDraw.Draw(img)
    s = size_px
    d.rectangle([0, 0, s, s * 0.05], fill=tuple(min(255, c + 40) for c in color))
    if text:
        _centered_text(d, (s / 2, s * 0.5), text, size_px=int(s * 0.13), fill=(255, 255, 255))
    return img


def coffee_top(size_px: int = 128, *, rim: RGB = (240, 240, 240)) -> Image.Image:
    """Top of a mug: a rim ring around dark coffee."""
    img = Image.new("RGB", (size_px, size_px), rim)
    d = ImageDraw.Draw(img)
    m = size_px * 0.08
    d.ellipse([m, m, size_px - m, size_px - m], fill=(60, 35, 20))
    return img


def book_cover(rng: np.random.Generator, *, title: str, color: RGB, size_px: int = 512) -> Image.Image:
    """A hardback cover: coloured board, title block, author line, spine shadow on the left."""
    img = noise(color, amplitude=0.03, rng=rng, size_px=size_px, blur_px=1.0)
    d = ImageDraw.Draw(img)
    s = size_px
    d.rectangle([0, 0, s * 0.06, s], fill=tuple(max(0, c - 50) for c in color))
    d.rectangle([s * 0.14, s * 0.12, s * 0.92, s * 0.42], fill=(245, 235, 200), outline=(40, 30, 20), width=3)
    for i, word in enumerate(title.split()[:2]):
        _centered_text(d, (s * 0.53, s * (0.21 + 0.12 * i)), word, size_px=int(s * 0.10), fill=(40, 30, 20))
    _centered_text(d, (s * 0.53, s * 0.85), "J. A. AUTHOR", size_px=int(s * 0.06), fill=(245, 235, 200))
    return img


def pages(size_px: int = 128) -> Image.Image:
    """Page edges of a book (fine horizontal lines)."""
    img = Image.new("RGB", (size_px, size_px), (242, 238, 225))
    d = ImageDraw.Draw(img)
    for y in range(0, size_px, 3):
        d.line([(0, y), (size_px, y)], fill=(215, 210, 195), width=1)
    return img


def lampshade(rng: np.random.Generator, size_px: int = 256, *, color: RGB = (235, 220, 180)) -> Image.Image:
    """Fabric lampshade: warm linen with a darker trim at the top and bottom."""
    img = noise(color, amplitude=0.04, rng=rng, size_px=size_px, blur_px=0.7)
    d = ImageDraw.Draw(img)
    trim = tuple(max(0, c - 70) for c in color)
    d.rectangle([0, 0, size_px, size_px * 0.05], fill=trim)
    d.rectangle([0, size_px * 0.95, size_px, size_px], fill=trim)
    return img


def fur(rng: np.random.Generator, *, color: RGB = (150, 95, 45), size_px: int = 256) -> Image.Image:
    """Teddy-bear plush: brown with fine fibre noise."""
    return noise(color, amplitude=0.18, rng=rng, size_px=size_px, blur_px=0.5)
