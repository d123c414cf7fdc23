"""Procedural textures that look like an office at several scales, and the texture atlas.

Every generator is ``f(rng, size, contrast, **style) -> (size, size, 3) uint8`` and draws with a
``numpy.random.Generator`` only, so a seed gives the same bytes every time. The textures are made
for SIFT: they carry corners and blobs at several scales (plank seams and knots, brick joints,
carpet tiles and flecks, poster shapes and text, book spines), not smooth noise. ``contrast``
(0..1) scales how far the pattern departs from the mean colour: the thesis' plain room is a
low-contrast version of its visually rich one.

Repeating textures (wood, carpet, plaster, brick, tiles, ...) are periodic: their noise is
filtered white noise in the Fourier domain and their layouts fit the tile, so a wall tiled with
them shows no seams. Posters, pictures and book shelves are stretched over one quad.

:class:`TextureAtlas` holds all tiles of a scene with their mip-map pyramids in one flat array,
so the renderer looks up every pixel of a frame with one vectorised gather.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from PIL import Image, ImageDraw, ImageFont

__all__ = [
    "GENERATORS",
    "TextureAtlas",
    "periodic_noise",
    "make_texture",
]

#: edge length of every atlas tile in texels (a power of two, for the mip-map pyramid)
TILE_SIZE = 256

_WORDS = (
    "LAB EXIT ROBOT VISION SEMINAR 3D PRINT SAFETY FIRST DEEP LEARNING POSE CAMERA MAP "
    "OPEN DAY UWA CSSE NOTICE MEETING ROOM 2.14 KEEP CLEAR WELCOME SCIENCE SIFT COLMAP "
    "NETWORK LOSS TRAIN TEST DATA GRAPH NODE EDGE CONFERENCE 2019 POSTER SESSION"
).split()


def _rgb(c: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    return np.asarray(c, dtype=np.float32).reshape(1, 1, 3)


def _to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def periodic_noise(rng: np.random.Generator, size: int, beta: float = 2.0,
                   low: float = 1.0, high: float | None = None) -> np.ndarray:
    """Periodic fractal noise (size×size, zero mean, unit std): white noise filtered by ``1/f^(beta/2)``.

    ``low``/``high`` limit the spatial frequencies (cycles per tile). Periodic by construction,
    so tiles repeat without seams.
    """
    white = rng.standard_normal((size, size))
    fy = np.fft.fftfreq(size)[:, None] * size
    fx = np.fft.rfftfreq(size)[None, :] * size
    f = np.hypot(fx, fy)
    gain = np.where(f >= low, np.maximum(f, 1e-9) ** (-beta / 2.0), 0.0)
    if high is not None:
        gain = np.where(f <= high, gain, 0.0)
    out = np.fft.irfft2(np.fft.rfft2(white) * gain, s=(size, size))
    return (out - out.mean()) / (out.std() + 1e-12)


def _fleck(rng: np.random.Generator, size: int, density: float, sigma_px: float = 1.5) -> np.ndarray:
    """Sparse random points blurred into small blobs of ``sigma_px`` texels (0..1), periodic."""
    pts = (rng.random((size, size)) < density).astype(float)
    k = np.fft.rfft2(pts)
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    blur = np.exp(-2 * np.pi**2 * sigma_px**2 * (fx**2 + fy**2))
    out = np.fft.irfft2(k * blur, s=(size, size))
    return np.clip(out / (out.max() + 1e-12), 0, 1)


def _font(px: int) -> ImageFont.ImageFont:
    return ImageFont.load_default(size=max(6, int(px)))


def _random_colour(rng: np.random.Generator, saturation: float = 0.8) -> np.ndarray:
    """A random saturated colour (0..255)."""
    hue = rng.random()
    i = int(hue * 6) % 6
    f = hue * 6 - int(hue * 6)
    v, s = rng.uniform(0.55, 1.0), saturation * rng.uniform(0.5, 1.0)
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    rgb = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]
    return np.array(rgb) * 255


# --- repeating surface textures -------------------------------------------------------------


def plaster(rng: np.random.Generator, size: int, contrast: float,
            colour=(222, 218, 205)) -> np.ndarray:
    """Painted plaster: a faint large-scale stain, spackle speckle and a few small marks."""
    stain = periodic_noise(rng, size, beta=3.0, low=1, high=8)
    speck = periodic_noise(rng, size, beta=0.5, low=20)
    marks = _fleck(rng, size, 0.0008 + 0.002 * contrast)
    lum = 1.0 + contrast * (0.025 * stain + 0.045 * speck) - (0.1 + 0.4 * contrast) * marks
    return _to_u8(_rgb(colour) * lum[..., None])


def wood(rng: np.random.Generator, size: int, contrast: float,
         colour=(150, 100, 60), planks: int = 4) -> np.ndarray:
    """Wood planks (running along x): grain lines warped by noise, knots, dark seams."""
    y, x = np.mgrid[0:size, 0:size] / size
    warp = periodic_noise(rng, size, beta=3.0, low=1, high=6)
    img = np.zeros((size, size))
    edges = np.linspace(0, 1, planks + 1)
    for k in range(planks):
        band = (y >= edges[k]) & (y < edges[k + 1])
        freq = rng.uniform(25, 45)
        phase = rng.uniform(0, 2 * np.pi)
        shift = rng.integers(0, size)
        grain = np.sin(2 * np.pi * (freq * (y - edges[k]) + 0.6 * np.roll(warp, shift, 1)) + phase)
        img[band] = (0.12 * grain + rng.uniform(-0.12, 0.12))[band]
    # knots: dark elliptical blobs
    for _ in range(rng.integers(1, 4)):
        cx, cy = rng.random(2)
        dx = np.minimum(np.abs(x - cx), 1 - np.abs(x - cx))
        dy = np.minimum(np.abs(y - cy), 1 - np.abs(y - cy))
        img -= 0.35 * np.exp(-((dx / 0.03) ** 2 + (dy / 0.012) ** 2))
    seam = np.zeros(size)
    for e in edges[:-1]:
        seam[int(e * size) % size] = 1
    img -= 0.5 * seam[:, None]
    # plank ends: one butt joint per plank at a random position
    for k in range(planks):
        xs = int(rng.integers(0, size))
        r0, r1 = int(edges[k] * size), int(edges[k + 1] * size)
        img[r0:r1, xs] -= 0.5
    return _to_u8(_rgb(colour) * (1.0 + contrast * img)[..., None])


def carpet(rng: np.random.Generator, size: int, contrast: float,
           colour=(85, 90, 105), tiles: int = 2) -> np.ndarray:
    """Carpet tiles: per-tile pile shading (alternating direction), multi-colour flecks, seams."""
    base = _rgb(colour)
    fleck_colours = [_random_colour(rng, 0.35) * 0.8 for _ in range(3)]
    img = np.broadcast_to(base, (size, size, 3)).copy()
    pile = periodic_noise(rng, size, beta=0.2, low=30)
    img *= (1.0 + 0.12 * contrast * pile)[..., None]
    for c in fleck_colours:
        m = (_fleck(rng, size, 0.006) > 0.25)[..., None] * (0.8 * contrast)
        img = img * (1 - m) + c.reshape(1, 1, 3) * m
    n = size // tiles
    for i in range(tiles):
        for j in range(tiles):
            img[i * n:(i + 1) * n, j * n:(j + 1) * n] *= 1.0 + contrast * (0.08 if (i + j) % 2 else -0.08)
    img[::n, :] *= 1 - 0.25 * contrast
    img[:, ::n] *= 1 - 0.25 * contrast
    return _to_u8(img)


def brick(rng: np.random.Generator, size: int, contrast: float,
          colour=(150, 70, 50), rows: int = 8, per_row: int = 4,
          mortar=(190, 185, 175)) -> np.ndarray:
    """Running-bond brickwork: per-brick colour jitter, speckle, mortar joints."""
    img = np.zeros((size, size, 3))
    h = size // rows
    w = size // per_row
    speck = periodic_noise(rng, size, beta=0.8, low=10)
    for r in range(rows):
        off = (w // 2) * (r % 2)
        for b in range(per_row):
            c = _rgb(colour)[0, 0] * (1 + contrast * rng.uniform(-0.25, 0.25, 3).mean()
                                      + contrast * rng.uniform(-0.06, 0.06, 3))
            cols = (np.arange(w) + b * w + off) % size
            img[r * h:(r + 1) * h][:, cols] = c
    img *= (1 + 0.12 * contrast * speck)[..., None]
    j = max(2, size // 64)
    mort = _rgb(mortar)[0, 0]
    for r in range(rows):
        img[r * h:r * h + j] = mort
        off = (w // 2) * (r % 2)
        for b in range(per_row):
            x0 = (b * w + off) % size
            img[r * h:(r + 1) * h, x0:x0 + j] = mort
    return _to_u8(img)


def floor_tiles(rng: np.random.Generator, size: int, contrast: float,
                colour=(200, 195, 185), tiles: int = 4) -> np.ndarray:
    """Square floor/wall tiles with grout, per-tile shade and marble-like veins."""
    n = size // tiles
    vein = np.abs(periodic_noise(rng, size, beta=2.5, low=2, high=40))
    img = np.broadcast_to(_rgb(colour), (size, size, 3)).copy()
    for i in range(tiles):
        for k in range(tiles):
            img[i * n:(i + 1) * n, k * n:(k + 1) * n] *= 1 + contrast * rng.uniform(-0.08, 0.08)
    img *= (1 - 0.25 * contrast * np.exp(-vein * 8))[..., None]
    g = max(2, size // 100)
    for i in range(tiles):
        img[i * n:i * n + g] *= 0.6
        img[:, i * n:i * n + g] *= 0.6
    return _to_u8(img)


def ceiling_tiles(rng: np.random.Generator, size: int, contrast: float,
                  colour=(232, 232, 228)) -> np.ndarray:
    """Suspended-ceiling tiles: perforation dots, a metal grid."""
    img = np.broadcast_to(_rgb(colour), (size, size, 3)).copy()
    holes = _fleck(rng, size, 0.01)
    img *= (1 - 0.25 * contrast * holes)[..., None]
    g = max(2, size // 64)
    img[:g] = (150, 150, 150)
    img[:, :g] = (150, 150, 150)
    return _to_u8(img)


def metal(rng: np.random.Generator, size: int, contrast: float,
          colour=(150, 155, 160), drawers: int = 3) -> np.ndarray:
    """Cabinet front: brushed metal, drawer gaps and dark handles."""
    brushed = periodic_noise(rng, size, beta=1.0, low=2)
    brushed = np.repeat(brushed.mean(1, keepdims=True), size, 1) * 0.5 + 0.5 * brushed * 0.3
    img = _rgb(colour) * (1 + 0.15 * contrast * brushed)[..., None]
    h = size // drawers
    for d in range(drawers):
        img[d * h:d * h + 3] *= 0.35
        y0 = d * h + h // 5
        img[y0:y0 + max(3, size // 40), size // 2 - size // 8:size // 2 + size // 8] *= 0.25
    img[:, :3] *= 0.4
    return _to_u8(img)


def fabric(rng: np.random.Generator, size: int, contrast: float, colour=(40, 45, 60)) -> np.ndarray:
    """Woven chair fabric: a fine periodic weave plus noise."""
    y, x = np.mgrid[0:size, 0:size]
    weave = np.sin(2 * np.pi * x / 8) * np.sin(2 * np.pi * y / 8)
    noise = periodic_noise(rng, size, beta=1.0, low=4)
    return _to_u8(_rgb(colour) * (1 + contrast * (0.15 * weave + 0.15 * noise))[..., None])


def asphalt(rng: np.random.Generator, size: int, contrast: float, colour=(85, 85, 88)) -> np.ndarray:
    """Road or pavement: gravel speckle, dark patches, a painted line on one edge."""
    img = _rgb(colour) * (1 + contrast * (0.18 * periodic_noise(rng, size, beta=0.3, low=20)
                                           + 0.12 * periodic_noise(rng, size, beta=3, low=1, high=6)))[..., None]
    img = img * (1 - 0.5 * contrast * _fleck(rng, size, 0.003)[..., None])
    return _to_u8(img)


def paving(rng: np.random.Generator, size: int, contrast: float, colour=(170, 160, 145)) -> np.ndarray:
    """Paving slabs (a brick-like bond of large light slabs)."""
    return brick(rng, size, contrast, colour=colour, rows=4, per_row=3, mortar=(110, 105, 95))


def grass(rng: np.random.Generator, size: int, contrast: float, colour=(70, 120, 50)) -> np.ndarray:
    """Lawn: green noise at two scales with lighter mowing stripes."""
    y, _ = np.mgrid[0:size, 0:size] / size
    stripes = np.where((y * 4) % 1 < 0.5, 0.08, -0.08)
    img = _rgb(colour) * (1 + contrast * (stripes + 0.2 * periodic_noise(rng, size, beta=0.5, low=16)
                                          + 0.1 * periodic_noise(rng, size, beta=3, low=1)))[..., None]
    return _to_u8(img)


def facade(rng: np.random.Generator, size: int, contrast: float, colour=(205, 190, 160),
           windows: tuple[int, int] = (2, 2), glass=(60, 75, 95)) -> np.ndarray:
    """One repeat of a building facade: stone courses with window openings, sills and frames."""
    img = stone = np.broadcast_to(_rgb(colour), (size, size, 3)).copy()
    stone *= (1 + contrast * 0.1 * periodic_noise(rng, size, beta=1.5, low=2))[..., None]
    course = size // 16
    img[::course] *= 0.85
    ny, nx = windows
    ch, cw = size // ny, size // nx
    for i in range(ny):
        for k in range(nx):
            y0, y1 = i * ch + ch // 5, i * ch + ch * 4 // 5
            x0, x1 = k * cw + cw // 4, k * cw + cw * 3 // 4
            img[y0 - 4:y1 + 4, x0 - 4:x1 + 4] = (235, 232, 225)  # frame
            pane = _rgb(glass)[0, 0] * (1 + 0.25 * rng.uniform(-1, 1))
            img[y0:y1, x0:x1] = pane
            img[y0:y1, (x0 + x1) // 2 - 1:(x0 + x1) // 2 + 2] = (235, 232, 225)  # mullion
            img[(y0 + y1) // 2 - 1:(y0 + y1) // 2 + 2, x0:x1] = (235, 232, 225)  # transom
            img[y1 + 4:y1 + 10, x0 - 8:x1 + 8] = (180, 170, 150)  # sill
    return _to_u8(img)


# --- stretched (one per quad) textures -------------------------------------------------------


def poster(rng: np.random.Generator, size: int, contrast: float) -> np.ndarray:
    """A poster: a coloured background, bold shapes, a headline and lines of small text."""
    bg = _random_colour(rng, 0.4) * 0.4 + 150
    im = Image.new("RGB", (size, size), tuple(int(c) for c in bg))
    d = ImageDraw.Draw(im)
    for _ in range(int(rng.integers(3, 9))):
        c = tuple(int(v) for v in _random_colour(rng))
        x0, y0 = rng.uniform(0, 0.8, 2) * size
        w, h = rng.uniform(0.08, 0.45, 2) * size
        kind = rng.integers(0, 4)
        if kind == 0:
            d.ellipse([x0, y0, x0 + w, y0 + w], fill=c)
        elif kind == 1:
            d.rectangle([x0, y0, x0 + w, y0 + h], fill=c)
        elif kind == 2:
            pts = [tuple(rng.uniform(0, 1, 2) * size) for _ in range(3)]
            d.polygon(pts, fill=c)
        else:
            for s in range(int(rng.integers(3, 7))):
                d.rectangle([x0, y0 + s * h / 6, x0 + w, y0 + s * h / 6 + h / 14], fill=c)
    ink = (20, 20, 25) if bg.mean() > 120 else (245, 245, 245)
    title = " ".join(rng.choice(_WORDS, 2))
    d.text((size * 0.06, size * 0.05), title, fill=ink, font=_font(size * 0.09))
    small = _font(size * 0.035)
    y = size * 0.7
    while y < size * 0.95:
        d.text((size * 0.06, y), " ".join(rng.choice(_WORDS, 4)).lower(), fill=ink, font=small)
        y += size * 0.05
    img = np.asarray(im, dtype=np.float32)
    mean = img.mean((0, 1), keepdims=True)
    return _to_u8(mean + (0.35 + 0.65 * contrast) * (img - mean))


def picture(rng: np.random.Generator, size: int, contrast: float) -> np.ndarray:
    """A framed landscape picture: frame, passe-partout, sky, hills, a sun, trees."""
    im = Image.new("RGB", (size, size), (40, 30, 20))
    d = ImageDraw.Draw(im)
    f = size // 14
    d.rectangle([f, f, size - f, size - f], fill=(235, 230, 220))
    m = f + size // 14
    sky = tuple(int(v) for v in (_random_colour(rng, 0.4) * 0.3 + np.array([120, 160, 210]) * 0.7))
    d.rectangle([m, m, size - m, size - m], fill=sky)
    horizon = rng.uniform(0.45, 0.65) * size
    for k in range(3):
        c = tuple(int(v) for v in np.array([40 + 30 * k, 90 + 30 * k, 40]) * rng.uniform(0.7, 1.2))
        xs = np.linspace(m, size - m, 8)
        ys = horizon + k * size * 0.06 - rng.uniform(0, 0.12, 8) * size
        d.polygon([(m, size - m)] + list(zip(xs, ys, strict=True)) + [(size - m, size - m)], fill=c)
    sx, sy = rng.uniform(0.25, 0.75) * size, rng.uniform(0.22, 0.35) * size
    d.ellipse([sx - size * 0.05, sy - size * 0.05, sx + size * 0.05, sy + size * 0.05], fill=(250, 230, 120))
    for _ in range(int(rng.integers(2, 6))):
        tx = rng.uniform(m + 10, size - m - 10)
        ty = horizon + rng.uniform(0.05, 0.2) * size
        d.polygon([(tx, ty - size * 0.12), (tx - size * 0.03, ty), (tx + size * 0.03, ty)], fill=(20, 60, 25))
    img = np.asarray(im, dtype=np.float32)
    mean = img.mean((0, 1), keepdims=True)
    return _to_u8(mean + (0.35 + 0.65 * contrast) * (img - mean))


def bookshelf(rng: np.random.Generator, size: int, contrast: float, shelves: int = 4) -> np.ndarray:
    """Book spines on shelves: varying widths, heights, colours, bands and titles."""
    im = Image.new("RGB", (size, size), (70, 50, 35))
    d = ImageDraw.Draw(im)
    h = size / shelves
    font = _font(size * 0.025)
    for s in range(shelves):
        x = 2.0
        base = (s + 1) * h - size * 0.02
        while x < size - 6:
            w = rng.uniform(0.015, 0.045) * size
            top = base - rng.uniform(0.55, 0.9) * h
            c = tuple(int(v) for v in _random_colour(rng, 0.7) * rng.uniform(0.5, 1.0))
            if rng.random() < 0.1:  # a gap or a leaning stack
                x += w
                continue
            d.rectangle([x, top, x + w - 1, base], fill=c)
            for b in range(int(rng.integers(0, 3))):
                yb = top + (b + 1) * (base - top) / 4
                d.rectangle([x, yb, x + w - 1, yb + 2], fill=(230, 200, 90))
            if w > size * 0.025:
                tx = Image.new("RGB", (int(base - top), int(w)), c)
                ImageDraw.Draw(tx).text((3, 0), str(rng.choice(_WORDS)), fill=(240, 240, 230), font=font)
                im.paste(tx.rotate(90, expand=True), (int(x), int(top)))
            x += w
        d.rectangle([0, base, size, base + size * 0.02], fill=(120, 90, 60))
    img = np.asarray(im, dtype=np.float32)
    mean = img.mean((0, 1), keepdims=True)
    return _to_u8(mean + (0.35 + 0.65 * contrast) * (img - mean))


def whiteboard(rng: np.random.Generator, size: int, contrast: float, scribbles: int = 0) -> np.ndarray:
    """A whiteboard: a bright, nearly texture-less surface; ``scribbles`` marker strokes."""
    img = np.full((size, size, 3), 245.0)
    img *= (1 + 0.01 * periodic_noise(rng, size, beta=3, low=1, high=4))[..., None]
    im = Image.fromarray(_to_u8(img))
    d = ImageDraw.Draw(im)
    f = size // 40
    d.rectangle([0, 0, size - 1, size - 1], outline=(160, 160, 165), width=f)
    for _ in range(scribbles):
        c = [(30, 30, 160), (160, 30, 30), (20, 120, 40), (20, 20, 20)][int(rng.integers(0, 4))]
        x, y = rng.uniform(0.1, 0.7, 2) * size
        if rng.random() < 0.5:
            d.text((x, y), " ".join(rng.choice(_WORDS, 2)), fill=c, font=_font(size * 0.06))
        else:
            pts = [(x + i * size * 0.03, y + rng.uniform(-1, 1) * size * 0.05) for i in range(8)]
            d.line(pts, fill=c, width=max(1, size // 120))
    return np.asarray(im)


def door(rng: np.random.Generator, size: int, contrast: float, colour=(120, 80, 50)) -> np.ndarray:
    """A panelled wooden door (stretched over the door quad): panels, a handle, a sign."""
    img = wood(rng, size, 0.6 * contrast + 0.2, colour=colour, planks=1).astype(np.float32)
    img = np.swapaxes(img, 0, 1).copy()  # grain runs vertically on a door
    im = Image.fromarray(_to_u8(img))
    d = ImageDraw.Draw(im)
    for y0, y1 in ((0.08, 0.45), (0.55, 0.92)):
        d.rectangle([size * 0.15, size * y0, size * 0.85, size * y1], outline=(70, 45, 25), width=size // 50)
    d.rectangle([size * 0.78, size * 0.48, size * 0.9, size * 0.52], fill=(200, 200, 190))
    return np.asarray(im)


def window(rng: np.random.Generator, size: int, contrast: float) -> np.ndarray:
    """A bright window (drawn emissive): sky with clouds, a frame and mullions."""
    y, _ = np.mgrid[0:size, 0:size] / size
    sky = np.stack([150 + 80 * y, 190 + 50 * y, 250 - 5 * y], -1)
    clouds = np.clip(periodic_noise(rng, size, beta=3.0, low=1, high=16), 0, None)[..., None]
    img = sky * (1 - 0.4 * np.minimum(clouds, 1)) + 255 * 0.4 * np.minimum(clouds, 1)
    f = size // 20
    img[:f], img[-f:], img[:, :f], img[:, -f:] = 240, 240, 240, 240
    img[size // 2 - f // 2:size // 2 + f // 2] = 240
    img[:, size // 2 - f // 2:size // 2 + f // 2] = 240
    return _to_u8(img)


def checkerboard(rng: np.random.Generator, size: int, contrast: float, squares: int = 8) -> np.ndarray:
    """A chess board with a wooden rim (the 7Scenes Chess scene's landmark)."""
    n = size // (squares + 1)
    off = (size - n * squares) // 2
    img = wood(rng, size, 0.5, colour=(110, 70, 40), planks=2).astype(np.float32)
    for i in range(squares):
        for k in range(squares):
            c = 230 if (i + k) % 2 == 0 else 40
            img[off + i * n:off + (i + 1) * n, off + k * n:off + (k + 1) * n] = c
    return _to_u8(img)


def screen(rng: np.random.Generator, size: int, contrast: float) -> np.ndarray:
    """A monitor screen: dark bezel, windows of a desktop with text lines."""
    im = Image.new("RGB", (size, size), (25, 25, 30))
    d = ImageDraw.Draw(im)
    b = size // 20
    d.rectangle([b, b, size - b, size - b], fill=tuple(int(v) for v in _random_colour(rng, 0.4) * 0.5))
    font = _font(size * 0.04)
    for _ in range(int(rng.integers(1, 4))):
        x0, y0 = rng.uniform(0.1, 0.5, 2) * size
        x1, y1 = x0 + rng.uniform(0.25, 0.45) * size, y0 + rng.uniform(0.2, 0.4) * size
        d.rectangle([x0, y0, x1, y1], fill=(235, 235, 235), outline=(90, 90, 90))
        d.rectangle([x0, y0, x1, y0 + size * 0.04], fill=(60, 90, 160))
        for r in range(int((y1 - y0) / (size * 0.05)) - 1):
            d.text((x0 + 4, y0 + size * 0.05 * (r + 1)), " ".join(rng.choice(_WORDS, 3)).lower(),
                   fill=(30, 30, 30), font=font)
    return np.asarray(im)


def plain(rng: np.random.Generator, size: int, contrast: float, colour=(200, 200, 200)) -> np.ndarray:
    """A flat colour with almost invisible noise: the texture-less regions the thesis fights."""
    n = periodic_noise(rng, size, beta=3.0, low=1, high=4)
    return _to_u8(_rgb(colour) * (1 + 0.01 * n)[..., None])


def pattern(rng: np.random.Generator, size: int, contrast: float) -> np.ndarray:
    """A patterned object (a box, a cushion): stripes, dots or a checker in two colours."""
    a, b = _random_colour(rng), _random_colour(rng, 0.3) * 0.5 + 100
    y, x = np.mgrid[0:size, 0:size] / size
    kind = int(rng.integers(0, 3))
    k = int(rng.integers(3, 8))
    if kind == 0:
        m = ((x + y) * k) % 1 < 0.5
    elif kind == 1:
        m = (((x * k) % 1 - 0.5) ** 2 + ((y * k) % 1 - 0.5) ** 2) < 0.09
    else:
        m = ((np.floor(x * k) + np.floor(y * k)) % 2) == 0
    img = np.where(m[..., None], a.reshape(1, 1, 3), b.reshape(1, 1, 3))
    mean = img.mean((0, 1), keepdims=True)
    return _to_u8(mean + (0.35 + 0.65 * contrast) * (img - mean))


def cardboard(rng: np.random.Generator, size: int, contrast: float) -> np.ndarray:
    """A cardboard box side: brown fibre noise, tape strip and a printed label."""
    img = _rgb((175, 135, 90)) * (1 + contrast * 0.1 * periodic_noise(rng, size, beta=1, low=3))[..., None]
    img[size // 2 - size // 16:size // 2 + size // 16] *= 1.15
    im = Image.fromarray(_to_u8(img))
    d = ImageDraw.Draw(im)
    x0, y0 = rng.uniform(0.1, 0.5, 2) * size
    d.rectangle([x0, y0 + size * 0.15, x0 + size * 0.35, y0 + size * 0.35], fill=(240, 240, 235))
    d.text((x0 + 4, y0 + size * 0.18), str(rng.choice(_WORDS)), fill=(20, 20, 20), font=_font(size * 0.07))
    d.text((x0 + 4, y0 + size * 0.27), "THIS SIDE UP", fill=(20, 20, 20), font=_font(size * 0.04))
    return np.asarray(im)


#: name -> generator; the scene builders refer to textures by these names
GENERATORS: dict[str, Callable[..., np.ndarray]] = {
    "plaster": plaster, "wood": wood, "carpet": carpet, "brick": brick, "floor_tiles": floor_tiles,
    "ceiling_tiles": ceiling_tiles, "metal": metal, "fabric": fabric, "asphalt": asphalt,
    "paving": paving, "grass": grass, "facade": facade, "poster": poster, "picture": picture,
    "bookshelf": bookshelf, "whiteboard": whiteboard, "door": door, "window": window,
    "checkerboard": checkerboard, "screen": screen, "plain": plain, "pattern": pattern,
    "cardboard": cardboard,
}


def make_texture(kind: str, seed: int, contrast: float = 1.0, size: int = TILE_SIZE,
                 **style) -> np.ndarray:
    """One texture tile (size×size×3 uint8) of generator ``kind``; same arguments → same bytes."""
    if kind not in GENERATORS:
        raise KeyError(f"unknown texture {kind!r}; known: {', '.join(sorted(GENERATORS))}")
    rng = np.random.default_rng(seed)
    img = GENERATORS[kind](rng, size, float(np.clip(contrast, 0.0, 1.0)), **style)
    return np.ascontiguousarray(img, dtype=np.uint8)


# --- the atlas ------------------------------------------------------------------------------


def _mip_pyramid(tile: np.ndarray) -> list[np.ndarray]:
    """Box-filtered mip levels of a square power-of-two tile, down to 4×4 texels."""
    levels = [tile.astype(np.float32)]
    while levels[-1].shape[0] > 4:
        t = levels[-1]
        levels.append(0.25 * (t[0::2, 0::2] + t[1::2, 0::2] + t[0::2, 1::2] + t[1::2, 1::2]))
    return levels


@dataclass
class TextureAtlas:
    """All texture tiles of a scene, with mip levels, packed into one flat texel array.

    ``texels``: (M, 3) float32, every tile's every mip level row-major one after the other;
    ``offset[tile, level]`` is where a level starts and ``TILE_SIZE >> level`` its edge length.
    """

    tiles: list[np.ndarray] = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    _index: dict[tuple, int] = field(default_factory=dict)
    texels: np.ndarray | None = None
    offset: np.ndarray | None = None
    mean_colour: np.ndarray | None = None

    @property
    def n_levels(self) -> int:
        return int(np.log2(TILE_SIZE)) - 1

    def add(self, kind: str, seed: int, contrast: float = 1.0, **style) -> int:
        """Index of the tile for these arguments (generated once: identical copies share a tile)."""
        key = (kind, int(seed), round(float(contrast), 4), tuple(sorted(style.items())))
        if key not in self._index:
            self._index[key] = len(self.tiles)
            self.tiles.append(make_texture(kind, seed, contrast, **style))
            self.names.append(kind)
            self.texels = None
        return self._index[key]

    def add_image(self, name: str, img: np.ndarray) -> int:
        """Add a ready-made tile (TILE_SIZE×TILE_SIZE×3 uint8)."""
        img = np.asarray(img, dtype=np.uint8)
        if img.shape != (TILE_SIZE, TILE_SIZE, 3):
            raise ValueError(f"tile must be {TILE_SIZE}x{TILE_SIZE}x3, got {img.shape}")
        self.tiles.append(img)
        self.names.append(name)
        self.texels = None
        return len(self.tiles) - 1

    def pack(self) -> TextureAtlas:
        """Build ``texels``/``offset`` (call after the last :meth:`add`)."""
        chunks, offsets, pos = [], [], 0
        for tile in self.tiles:
            row = []
            for level in _mip_pyramid(tile):
                row.append(pos)
                chunks.append(level.reshape(-1, 3))
                pos += level.shape[0] * level.shape[1]
            offsets.append(row)
        self.texels = np.concatenate(chunks).astype(np.float32) if chunks else np.zeros((1, 3), np.float32)
        self.offset = np.asarray(offsets, dtype=np.int64).reshape(len(self.tiles), -1)
        self.mean_colour = np.array([t.reshape(-1, 3).mean(0) for t in self.tiles], dtype=np.float32)
        return self
