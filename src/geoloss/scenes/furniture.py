"""Furniture and wall items of the procedural scenes: the shared building context, walls, and
desks, chairs, bookcases, cabinets, 3D printers, boxes (each appends to the scene's mesh and
look targets)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from geoloss.geometry import yaw_matrix
from geoloss.scenes.mesh import Material, MeshBuilder
from geoloss.scenes.textures import TextureAtlas

__all__ = ["UP", "Ctx", "Wall", "bookcase", "boxes", "cabinet", "chair", "desk", "footprint", "hang", "local_point",
           "printer_3d"]

UP = np.array([0.0, 1.0, 0.0])


@dataclass
class Ctx:
    """State shared by the furniture helpers of one scene."""

    mb: MeshBuilder
    atlas: TextureAtlas
    rng: np.random.Generator  # layout: where furniture goes (the same for plain and rich)
    richness: float
    repetition: float
    specular: float
    canonical: dict[str, int] = field(default_factory=dict)
    obstacles: list = field(default_factory=list)
    targets: list = field(default_factory=list)
    tex_rng: np.random.Generator | None = None  # texture seeds
    deco: np.random.Generator | None = None  # posters, clutter (richness-dependent draws)

    def __post_init__(self):
        # separate streams, so a richer room keeps the plain room's furniture layout
        seeds = self.rng.integers(1 << 31, size=2)
        self.tex_rng = self.tex_rng or np.random.default_rng(seeds[0])
        self.deco = self.deco or np.random.default_rng(seeds[1])

    @property
    def contrast(self) -> float:
        return float(np.clip(0.2 + 0.8 * self.richness, 0.0, 1.0))

    def seed_for(self, kind: str) -> int:
        """A texture seed; with probability ``repetition`` the canonical one of ``kind``."""
        if kind not in self.canonical:
            self.canonical[kind] = int(self.tex_rng.integers(1 << 31))
            return self.canonical[kind]
        if self.tex_rng.random() < self.repetition:
            return self.canonical[kind]
        return int(self.tex_rng.integers(1 << 31))

    def mat(self, kind: str, tile_m=(1.0, 1.0), contrast: float | None = None, seed: int | None = None,
            tint=(1.0, 1.0, 1.0), specular: float = 0.0, shininess: float = 40.0,
            emissive: bool = False, **style) -> Material:
        c = self.contrast if contrast is None else contrast
        s = self.seed_for(kind) if seed is None else seed
        return Material(self.atlas.add(kind, s, c, **style), tile_m, tint, specular, shininess, emissive)

    def repeat(self) -> bool:
        return self.tex_rng.random() < self.repetition


@dataclass
class Wall:
    """A straight wall: floor point ``a``, unit direction ``e``, inward normal ``n``, length."""

    a: np.ndarray
    e: np.ndarray
    n: np.ndarray
    length: float
    free: list = field(default_factory=list)  # free (s0, s1) intervals for tall items

    def point(self, s: float, y: float, off: float = 0.0) -> np.ndarray:
        return self.a + self.e * s + UP * y + self.n * off

    @property
    def yaw_facing_in(self) -> float:
        """Yaw of furniture standing against this wall with its front (+z) facing the room."""
        return float(np.arctan2(self.n[0], self.n[2]))


def hang(ctx: Ctx, wall: Wall, s: float, top: float, w: float, h: float, mat: Material,
          off: float = 0.01) -> None:
    """A flat item (poster, whiteboard, window, door) on a wall: left edge at ``s``, top at y."""
    corner = wall.point(s, top, off)
    ctx.mb.quad(corner, wall.e * w, -UP * h, mat)
    ctx.targets.append(wall.point(s + w / 2, top - h / 2, off))


# --- furniture -------------------------------------------------------------------------------


def footprint(base, w, d, yaw) -> tuple[float, float, float, float]:
    R = yaw_matrix(yaw)
    corners = np.array([[sx * w / 2, 0, sz * d / 2] for sx in (-1, 1) for sz in (-1, 1)]) @ R.T
    c = corners + np.asarray(base)
    return (float(c[:, 0].min()), float(c[:, 2].min()), float(c[:, 0].max()), float(c[:, 2].max()))


def local_point(base, yaw, x, y, z) -> np.ndarray:
    return np.asarray(base, float) + yaw_matrix(yaw) @ np.array([x, y, z], float)


def desk(ctx: Ctx, base, yaw: float, w: float = 1.4, d: float = 0.7, h: float = 0.75,
         clutter: bool = True, top_mat: Material | None = None) -> None:
    """A desk (wooden top, metal legs) with a monitor, keyboard, books and papers on it."""
    mb = ctx.mb
    top = top_mat or ctx.mat("wood", (1.2, 1.2), colour=(170, 130, 90))
    legs = ctx.mat("metal", (0.5, 0.5), colour=(60, 60, 65), drawers=1)
    mb.box(local_point(base, yaw, 0, h - 0.03, 0), (w, 0.03, d), yaw, top)
    for sx in (-1, 1):
        for sz in (-1, 1):
            mb.box(local_point(base, yaw, sx * (w / 2 - 0.04), 0, sz * (d / 2 - 0.04)), (0.04, h - 0.03, 0.04), yaw, legs)
    mb.box(local_point(base, yaw, 0, 0.25, -d / 2 + 0.03), (w - 0.1, 0.45, 0.02), yaw, legs)  # modesty panel
    ctx.obstacles.append(footprint(base, w, d, yaw))
    ctx.targets.append(local_point(base, yaw, 0, h + 0.2, 0))
    if not clutter:
        return
    rng = ctx.deco
    if rng.random() < 0.5 + 0.5 * ctx.richness:  # monitor on a stand
        scr = ctx.mat("screen", None)
        dark = ctx.mat("plain", (0.5, 0.5), colour=(30, 30, 32), specular=0.3 * ctx.specular)
        mx = rng.uniform(-0.3, 0.3) * w
        mb.box(local_point(base, yaw, mx, h, -d / 2 + 0.2), (0.2, 0.02, 0.15), yaw, dark)
        mb.box(local_point(base, yaw, mx, h, -d / 2 + 0.2), (0.04, 0.2, 0.04), yaw, dark)
        mb.box(local_point(base, yaw, mx, h + 0.12, -d / 2 + 0.17), (0.55, 0.34, 0.03), yaw,
               {"default": dark, "front": scr})
        kb = ctx.mat("pattern", (0.1, 0.1), contrast=0.3)
        mb.box(local_point(base, yaw, mx, h, -d / 2 + 0.45), (0.45, 0.02, 0.15), yaw, kb)
    n_items = int(rng.poisson(0.5 + 3.5 * ctx.richness))
    for _ in range(n_items):
        kind = rng.choice(["books", "box", "papers", "mug", "pattern"])
        x, z = rng.uniform(-0.45, 0.45) * w, rng.uniform(-0.35, 0.35) * d
        rot = yaw + rng.uniform(-0.5, 0.5)
        b = local_point(base, yaw, x, h, z)
        if kind == "books":
            mb.box(b, (0.22, rng.uniform(0.05, 0.2), 0.3), rot,
                   {"default": ctx.mat("bookshelf", None, shelves=1), "top": ctx.mat("pattern", None)})
        elif kind == "box":
            s = rng.uniform(0.15, 0.35, 3)
            mb.box(b, s, rot, ctx.mat("cardboard", None))
        elif kind == "papers":
            mb.box(b, (0.21, 0.005, 0.297), rot, ctx.mat("poster", None, contrast=0.4 * ctx.contrast))
        elif kind == "mug":
            mb.box(b, (0.08, 0.1, 0.08), rot, ctx.mat("pattern", (0.2, 0.2)))
        else:
            mb.box(b, rng.uniform(0.1, 0.3, 3), rot, ctx.mat("pattern", None))


def chair(ctx: Ctx, base, yaw: float, mat: Material | None = None) -> None:
    """An office chair: seat, backrest, a post and a five-star-ish base (boxes)."""
    mb = ctx.mb
    fab = mat or ctx.mat("fabric", (0.3, 0.3))
    blk = ctx.mat("plain", (0.5, 0.5), colour=(35, 35, 38))
    mb.box(local_point(base, yaw, 0, 0.42, 0), (0.46, 0.07, 0.46), yaw, fab)
    mb.box(local_point(base, yaw, 0, 0.55, -0.22), (0.44, 0.45, 0.05), yaw, fab)
    mb.box(local_point(base, yaw, 0, 0.05, 0), (0.05, 0.37, 0.05), yaw, blk)
    mb.box(local_point(base, yaw, 0, 0.0, 0), (0.55, 0.05, 0.06), yaw, blk)
    mb.box(local_point(base, yaw, 0, 0.0, 0), (0.06, 0.05, 0.55), yaw, blk)
    ctx.obstacles.append(footprint(base, 0.55, 0.55, yaw))


def bookcase(ctx: Ctx, base, yaw: float, w: float = 1.0, h: float = 1.9, d: float = 0.35) -> None:
    """A bookcase: wooden carcass, its front a stretched tile of book spines."""
    side = ctx.mat("wood", (1.0, 1.0), colour=(140, 100, 65))
    books = ctx.mat("bookshelf", None, shelves=max(2, round(h / 0.45)))
    ctx.mb.box(base, (w, h, d), yaw, {"default": side, "front": books})
    ctx.obstacles.append(footprint(base, w, d, yaw))
    ctx.targets.append(local_point(base, yaw, 0, h * 0.6, d / 2))


def cabinet(ctx: Ctx, base, yaw: float, w: float = 0.6, h: float = 1.0, d: float = 0.5,
            colour=(150, 155, 160), drawers: int = 3) -> None:
    """A metal filing cabinet; its top can hold boxes."""
    front = ctx.mat("metal", None, colour=colour, drawers=drawers, specular=0.3 * ctx.specular)
    body = ctx.mat("metal", (0.5, 0.5), colour=colour, drawers=1)
    ctx.mb.box(base, (w, h, d), yaw, {"default": body, "front": front})
    ctx.obstacles.append(footprint(base, w, d, yaw))
    ctx.targets.append(local_point(base, yaw, 0, h * 0.7, d / 2))
    if h < 1.3 and ctx.deco.random() < ctx.richness:
        ctx.mb.box(local_point(base, yaw, 0, h, 0), ctx.deco.uniform(0.2, 0.45, 3), yaw + ctx.deco.uniform(-0.3, 0.3),
                   ctx.mat("cardboard", None))


def printer_3d(ctx: Ctx, base, yaw: float) -> None:
    """A 3D printer (the UWA lab is a 3D-printing lab): a box with a dark window and a screen."""
    s = ctx.rng.uniform(0.4, 0.6)
    body = ctx.mat("plain", (0.5, 0.5), colour=(225, 225, 222), specular=0.4 * ctx.specular)
    glass = ctx.mat("plain", (0.5, 0.5), colour=(40, 45, 50), specular=0.8 * ctx.specular, shininess=80)
    ctx.mb.box(base, (s, s * 1.1, s), yaw, {"default": body, "front": glass})
    ctx.mb.box(local_point(base, yaw, s * 0.3, s * 0.1, s / 2 + 0.01), (0.1, 0.06, 0.01), yaw, ctx.mat("screen", None))


def boxes(ctx: Ctx, base, yaw: float) -> None:
    """A stack of cardboard or patterned boxes."""
    y = 0.0
    for _ in range(int(ctx.rng.integers(1, 4))):
        s = ctx.rng.uniform(0.25, 0.5, 3)
        kind = "cardboard" if ctx.rng.random() < 0.6 else "pattern"
        ctx.mb.box(local_point(base, yaw, 0, y, 0), s, yaw + ctx.rng.uniform(-0.2, 0.2), ctx.mat(kind, None))
        y += s[1]
    ctx.obstacles.append(footprint(base, 0.5, 0.5, yaw))
    ctx.targets.append(local_point(base, yaw, 0, y / 2, 0))


