"""Procedural scenes: rooms with furniture, a staircase, a building floor, outdoor streets.

The knobs that decide what SfM and pose regression will see:

* ``richness`` (0..1): how visually rich a room is — the thesis' plain 3D-printing lab of
  Experiment 0.3 (low, bare walls, whiteboards) against the same lab with posters, pictures and
  objects of Experiment 1.1 (high). It sets the number of posters/pictures/clutter and the
  texture contrast ``0.2 + 0.8 richness``.
* ``repetition`` (0..1): the chance that a piece of furniture or a wall item is an identical copy
  (same geometry, same texture) of the first of its kind — perceptual aliasing.
* ``specular``: strength of the highlights on whiteboards, glossy floors and metal.

All randomness comes from one ``numpy.random.Generator`` seeded by the scene's seed, and each
texture's seed is drawn from it, so a scene is a pure function of its parameters.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from geoloss.scenes.furniture import (
    UP,
    Ctx,
    Wall,
    bookcase,
    boxes,
    cabinet,
    chair,
    desk,
    footprint,
    hang,
    printer_3d,
)
from geoloss.scenes.mesh import Light, MeshBuilder, Scene
from geoloss.scenes.textures import TextureAtlas

__all__ = ["Room", "build_building_floor", "build_outdoor", "build_room"]

# --- rooms -----------------------------------------------------------------------------------


@dataclass
class Room:
    """Parameters of a procedural room (see :func:`build_room`)."""

    size: tuple[float, float, float] = (5.0, 2.7, 4.0)  # x (width), y (height), z (depth), metres
    origin: tuple[float, float] = (0.0, 0.0)  # floor corner (x, z)
    richness: float = 0.6
    repetition: float = 0.0
    specular: float = 0.5
    style: str = "office"  # office | lab | kitchen | meeting | chess | fire | heads | pumpkin | stairs
    layout: str = "walls"  # walls (furniture along walls) | rows (rows of desks in the middle)
    floor: str = "carpet"
    wall_colour: tuple[int, int, int] = (222, 218, 205)
    windows: int = 1
    doors: int = 1
    lamps: tuple[int, int] = (2, 2)
    light_intensity: float = 0.75
    openings: dict = field(default_factory=dict)  # wall index -> [(s0, s1, bottom, top)]
    # every wall and the floor get their own texture laid once across them (no tile repeats):
    # a tile repeated every 1.5 m on every wall gives SIFT identical features on different walls,
    # and exhaustive matching then verifies false pairs that fold a reconstruction
    unique_surfaces: bool = False


def _room_walls(r: Room) -> list[Wall]:
    x0, z0 = r.origin
    w, _, d = r.size
    pts = [(x0, z0), (x0 + w, z0), (x0 + w, z0 + d), (x0, z0 + d)]
    walls = []
    for i in range(4):
        a, b = np.array(pts[i], float), np.array(pts[(i + 1) % 4], float)
        e = np.array([b[0] - a[0], 0.0, b[1] - a[1]])
        length = float(np.linalg.norm(e))
        e /= length
        n = np.cross(-UP, e)  # the wall's texture side, the room's inside
        walls.append(Wall(np.array([a[0], 0.0, a[1]]), e, n, length, [(0.0, length)]))
    return walls


def _take(free: list, width: float, rng: np.random.Generator, margin: float = 0.05) -> float | None:
    """Reserve ``width`` metres from a list of free intervals; returns the start or None."""
    fits = [k for k, (a, b) in enumerate(free) if b - a >= width + 2 * margin]
    if not fits:
        return None
    k = fits[int(rng.integers(len(fits)))]
    a, b = free[k]
    s = float(rng.uniform(a + margin, b - margin - width))
    free[k:k + 1] = [iv for iv in ((a, s), (s + width, b)) if iv[1] - iv[0] > 0.05]
    return s


def _add_room_shell(ctx: Ctx, r: Room) -> list[Wall]:
    mb = ctx.mb
    x0, z0 = r.origin
    w, h, d = r.size
    floor_kind = {"carpet": ("carpet", (1.0, 1.0)), "wood": ("wood", (1.6, 1.6)),
                  "tiles": ("floor_tiles", (1.2, 1.2)), "plain": ("plain", (1.0, 1.0))}[r.floor]
    spec_floor = 0.25 * r.specular if r.floor in ("tiles", "wood") else 0.0
    floor_tile = (w, d) if r.unique_surfaces else floor_kind[1]
    fmat = ctx.mat(floor_kind[0], floor_tile, seed=ctx.seed_for("floor"), specular=spec_floor, shininess=60)
    mb.quad((x0, 0.0, z0), (w, 0, 0), (0, 0, d), fmat)
    cmat = ctx.mat("ceiling_tiles", (1.2, 1.2), contrast=max(ctx.contrast, 0.5), seed=ctx.seed_for("ceiling"))
    mb.quad((x0, h, z0 + d), (w, 0, 0), (0, 0, -d), cmat)
    wall_kind = "plaster" if r.style != "fire" else "plaster"
    wmat = ctx.mat(wall_kind, (1.5, 1.5), colour=r.wall_colour, seed=ctx.seed_for("wall"))
    walls = _room_walls(r)
    for i, wl in enumerate(walls):
        a, b = wl.a, wl.a + wl.e * wl.length
        if r.unique_surfaces:
            wmat = ctx.mat(wall_kind, (wl.length, h), colour=r.wall_colour, seed=ctx.seed_for(f"wall-{i}"))
        mb.wall((a[0], a[2]), (b[0], b[2]), h, wmat, openings=r.openings.get(i, ()))
        for s0, s1, _, _ in r.openings.get(i, ()):
            _reserve(wl.free, s0 - 0.1, s1 + 0.1)
    # skirting boards: a thin dark strip at the bottom of every wall (a strong horizontal edge)
    skirt = ctx.mat("wood", (1.0, 1.0), colour=(90, 70, 55), seed=ctx.seed_for("skirting"))
    for i, wl in enumerate(walls):
        segs = [(0.0, wl.length)]
        for s0, s1, _, _ in r.openings.get(i, ()):
            _reserve(segs, s0, s1)
        for s0, s1 in segs:
            mb.quad(wl.point(s0, 0.1, 0.005), wl.e * (s1 - s0), -UP * 0.1, skirt)
    # ceiling lamps: emissive panels with a point light under each
    lamp = ctx.mat("plain", (0.6, 0.6), colour=(255, 252, 240), contrast=0.0, emissive=True)
    lights = []
    nx, nz = r.lamps
    for i in range(nx):
        for k in range(nz):
            cx, cz = x0 + w * (i + 0.5) / nx, z0 + d * (k + 0.5) / nz
            mb.quad((cx - 0.3, h - 0.005, cz + 0.3), (0.6, 0, 0), (0, 0, -0.6), lamp)
            lights.append(Light("point", r.light_intensity, (cx, h - 0.15, cz),
                                radius=max(2.0, 0.7 * max(w / nx, d / nz)), shadows=(i + k == 0)))
    ctx._lights = lights  # type: ignore[attr-defined]
    return walls


def _reserve(free: list, s0: float, s1: float) -> None:
    out = []
    for a, b in free:
        if b <= s0 or a >= s1:
            out.append((a, b))
        else:
            if s0 - a > 0.05:
                out.append((a, s0))
            if b - s1 > 0.05:
                out.append((s1, b))
    free[:] = out


def _furnish_walls(ctx: Ctx, r: Room, walls: list[Wall]) -> None:
    """Doors, windows, tall and low furniture along the walls, then posters above them."""
    rng = ctx.rng
    h = r.size[1]
    door_mat = ctx.mat("door", None)
    window_mat = ctx.mat("window", None, contrast=1.0, emissive=True)
    high_free = [list(wl.free) for wl in walls]  # wall space at eye height
    for _ in range(r.doors):
        wi = int(rng.integers(4))
        s = _take(walls[wi].free, 0.9, rng, 0.3)
        if s is not None:
            if rng.random() >= r.repetition:
                door_mat = ctx.mat("door", None)
            hang(ctx, walls[wi], s, 2.05, 0.9, 2.05, door_mat)
            _reserve(high_free[wi], s, s + 0.9)
    for _ in range(r.windows):
        wi = int(rng.integers(4))
        ww = float(rng.uniform(1.0, 1.8))
        s = _take(high_free[wi], ww, rng, 0.2)
        if s is not None:
            hang(ctx, walls[wi], s, min(h - 0.3, 2.1), ww, 1.2, window_mat)
            _reserve(walls[wi].free, s, s + ww) if rng.random() < 0.3 else None
    # furniture against walls
    style = r.style
    n_items = int(round(sum(wl.length for wl in walls) / 2.2))
    kinds = {
        "office": ["desk", "bookcase", "cabinet", "cabinet_tall", "boxes"],
        "lab": ["desk", "printer_bench", "cabinet", "cabinet_tall", "boxes", "whiteboard_stand"],
        "kitchen": ["counter", "counter", "cabinet_tall", "desk"],
        "meeting": ["cabinet", "bookcase", "desk"],
    }.get(style, ["desk", "bookcase", "cabinet", "boxes"])
    for _ in range(n_items):
        kind = str(rng.choice(kinds))
        wi = int(rng.integers(4))
        wl = walls[wi]
        width = {"desk": 1.4, "bookcase": 1.0, "cabinet": 0.6, "cabinet_tall": 0.9, "boxes": 0.6,
                 "printer_bench": 1.6, "counter": 2.0, "whiteboard_stand": 1.2}[kind]
        s = _take(wl.free, width, rng, 0.05)
        if s is None:
            continue
        yaw = wl.yaw_facing_in
        if kind == "desk":
            dd = 0.7
            desk(ctx, wl.point(s + width / 2, 0, dd / 2 + 0.02), yaw, w=width)
            chair(ctx, wl.point(s + width / 2 + rng.uniform(-0.3, 0.3), 0, dd + 0.25), yaw + np.pi + rng.uniform(-0.6, 0.6))
        elif kind == "bookcase":
            bookcase(ctx, wl.point(s + 0.5, 0, 0.18), yaw, h=min(1.9, h - 0.4))
            _reserve(high_free[wi], s, s + width)
        elif kind == "cabinet":
            cabinet(ctx, wl.point(s + 0.3, 0, 0.26), yaw)
        elif kind == "cabinet_tall":
            cabinet(ctx, wl.point(s + 0.45, 0, 0.26), yaw, w=0.9, h=min(1.9, h - 0.4), drawers=2)
            _reserve(high_free[wi], s, s + width)
        elif kind == "boxes":
            boxes(ctx, wl.point(s + 0.3, 0, 0.3), yaw)
        elif kind == "printer_bench":
            top = ctx.mat("plain", (1, 1), colour=(200, 200, 195))
            desk(ctx, wl.point(s + width / 2, 0, 0.4), yaw, w=width, d=0.75, clutter=False, top_mat=top)
            for k in range(2):
                printer_3d(ctx, wl.point(s + 0.4 + 0.8 * k, 0.75, 0.4), yaw)
        elif kind == "counter":
            red = r.style == "kitchen"
            col = (170, 40, 35) if red else (200, 200, 200)
            cabinet(ctx, wl.point(s + width / 2, 0, 0.3), yaw, w=width, h=0.9, d=0.6, colour=col, drawers=2)
            ctx.mb.box(wl.point(s + width / 2, 0.9, 0.3), (width, 0.04, 0.62), yaw,
                       ctx.mat("floor_tiles", (0.6, 0.6), specular=0.5 * ctx.specular))
            cabinet(ctx, wl.point(s + width / 2, 1.5, 0.18), yaw, w=width, h=0.7, d=0.35, colour=col, drawers=1)
            _reserve(high_free[wi], s, s + width)
        elif kind == "whiteboard_stand":
            wb = ctx.mat("whiteboard", None, scribbles=int(3 * ctx.richness) if ctx.richness > 0.3 else 0,
                         specular=0.7 * ctx.specular,
                         shininess=30)
            ctx.mb.box(wl.point(s + 0.6, 0.8, 0.1), (1.2, 0.9, 0.03), yaw, wb)
    # wall items at eye height: posters/pictures (richness) and whiteboards (plain rooms have them)
    rng = ctx.deco
    for wi, wl in enumerate(walls):
        free = high_free[wi]
        n_wb = int(ctx.rng.random() < 0.5)
        for _ in range(n_wb):
            ww = float(ctx.rng.uniform(1.2, 2.2))
            s = _take(free, ww, ctx.rng, 0.2)
            if s is not None:
                wb = ctx.mat("whiteboard", None, scribbles=int(rng.poisson(4 * ctx.richness)) if ctx.richness > 0.3 else 0,
                             specular=0.7 * ctx.specular, shininess=30)
                hang(ctx, wl, s, 2.0, ww, 1.1, wb, off=0.015)
        n_post = int(rng.poisson(0.2 + 1.6 * ctx.richness * wl.length / 2.0))
        for _ in range(n_post):
            kind = "poster" if rng.random() < 0.65 else "picture"
            pw = float(rng.uniform(0.45, 0.9)) if kind == "poster" else float(rng.uniform(0.35, 0.7))
            ph = pw * (1.4 if kind == "poster" else 1.0)
            s = _take(free, pw, rng, 0.1)
            if s is None:
                break
            top = float(rng.uniform(1.5 + ph / 2, min(h - 0.2, 1.6 + ph)))
            hang(ctx, wl, s, top, pw, ph, ctx.mat(kind, None), off=0.012)


def _furnish_rows(ctx: Ctx, r: Room) -> None:
    """Rows of identical desks with chairs in the room's middle (University offices)."""
    x0, z0 = r.origin
    w, _, d = r.size
    nx = max(1, int((w - 2.4) // 1.8))
    nz = max(1, int((d - 2.4) // 2.2))
    top = ctx.mat("wood", (1.2, 1.2), colour=(175, 140, 100))
    fab = ctx.mat("fabric", (0.3, 0.3))
    for i in range(nx):
        for k in range(nz):
            cx = x0 + 1.2 + (w - 2.4) * (i + 0.5) / nx
            cz = z0 + 1.2 + (d - 2.4) * (k + 0.5) / nz
            desk(ctx, (cx, 0, cz), 0.0, w=1.4, d=0.7, clutter=not ctx.repeat(), top_mat=top)
            chair(ctx, (cx, 0, cz + 0.65), np.pi, mat=fab)


def _style_extras(ctx: Ctx, r: Room) -> None:
    """The landmark object of a 7Scenes-like scene, near the room's centre."""
    x0, z0 = r.origin
    w, h, d = r.size
    c = np.array([x0 + w / 2, 0.0, z0 + d / 2])
    mb, rng = ctx.mb, ctx.rng
    if r.style == "chess":
        desk(ctx, c, 0.0, w=1.2, d=0.8, clutter=False)
        mb.box(c + [0, 0.75, 0], (0.5, 0.04, 0.5), 0.0, {"default": ctx.mat("wood", None), "top": ctx.mat("checkerboard", None)})
        for _ in range(12):
            px, pz = rng.uniform(-0.22, 0.22, 2)
            dark = rng.random() < 0.5
            m = ctx.mat("plain", (0.2, 0.2), colour=(30, 25, 20) if dark else (235, 225, 200), specular=0.4)
            mb.box(c + [px, 0.79, pz], (0.035, rng.uniform(0.04, 0.09), 0.035), 0.0, m)
    elif r.style == "heads":
        desk(ctx, c, 0.0, w=1.6, d=0.8, clutter=False)
        for k in range(3):
            skin = ctx.mat("pattern", (0.3, 0.3)) if k % 2 else ctx.mat("plain", None, colour=(210, 180, 150))
            mb.box(c + [-0.5 + 0.5 * k, 0.75, 0], (0.06, 0.2, 0.06), 0.0, ctx.mat("plain", None, colour=(40, 40, 40)))
            mb.sphere(c + [-0.5 + 0.5 * k, 1.05, 0], 0.11, skin)
    elif r.style == "pumpkin":
        cabinet(ctx, c, 0.0, w=1.2, h=0.8, d=0.6, colour=(200, 190, 170), drawers=2)
        for k in range(3):
            mb.sphere(c + [-0.35 + 0.35 * k, 0.93, 0], 0.13,
                      ctx.mat("pattern", None, tint=(1.0, 0.6, 0.25)))
    elif r.style == "fire":
        # a brick fireplace with a dark hearth against the middle of the back wall
        fb = np.array([x0 + w / 2, 0.0, z0 + d - 0.3])
        mb.box(fb, (1.6, 1.1, 0.5), np.pi, {"default": ctx.mat("brick", (1.0, 1.0)),
                                             "back": ctx.mat("brick", (1.0, 1.0))})
        mb.box(fb + [0, 0.1, -0.26], (0.8, 0.6, 0.02), np.pi, ctx.mat("plain", None, colour=(25, 20, 18)))
        mb.box(fb + [0, 1.1, 0], (1.8, 0.06, 0.6), np.pi, ctx.mat("wood", None))
        ctx.targets.append(fb + [0, 0.6, -0.3])
        ctx.obstacles.append(footprint(fb, 1.8, 0.6, 0.0))


def _stairs(ctx: Ctx, r: Room) -> None:
    """A straight staircase up the middle of the room towards the back wall (Stairs)."""
    x0, z0 = r.origin
    w, h, d = r.size
    n = 9
    rise, run, width = 0.17, 0.3, 1.2
    sx = x0 + w / 2
    tread = ctx.mat("wood", (1.0, 1.0), colour=(150, 110, 75))
    riser = ctx.mat("plain", (1.0, 1.0), colour=(230, 228, 220))
    nosing = ctx.mat("plain", (1.0, 1.0), colour=(40, 40, 40))
    zs = z0 + d - 0.05 - n * run
    for k in range(n):
        base = (sx, 0.0, zs + k * run + run / 2)
        ctx.mb.box(base, (width, (k + 1) * rise, run), 0.0,
                   {"default": riser, "top": tread, "front": riser})
        ctx.mb.box((sx, (k + 1) * rise - 0.02, zs + k * run + 0.02), (width, 0.025, 0.04), 0.0, nosing)
    rail = ctx.mat("metal", (0.5, 0.5), drawers=1)
    for side in (-1, 1):
        for k in range(0, n, 2):
            ctx.mb.box((sx + side * width / 2, (k + 1) * rise, zs + k * run + run / 2), (0.03, 0.9, 0.03), 0.0, rail)
    ctx.obstacles.append((sx - width / 2, zs, sx + width / 2, z0 + d))
    ctx.targets.extend([np.array([sx, 0.8, zs + n * run / 2]), np.array([sx, 0.3, zs])])


def build_room(name: str, room: Room, seed: int = 0,
               camera_region: tuple | None = None, extra: Callable[[Ctx], None] | None = None) -> Scene:
    """A closed room with furniture, wall items and ceiling lamps (see :class:`Room`).

    ``camera_region``: ``(min_xyz, max_xyz)`` where cameras go; default: the room shrunk by
    0.9 m from the walls, at heights 1.0–1.8 m.
    """
    rng = np.random.default_rng(seed)
    atlas = TextureAtlas()
    ctx = Ctx(MeshBuilder(atlas, rng), atlas, rng, room.richness, room.repetition, room.specular)
    walls = _add_room_shell(ctx, room)
    if room.style == "stairs":
        _stairs(ctx, room)
    _style_extras(ctx, room)
    if room.layout == "rows":
        _furnish_rows(ctx, room)
    _furnish_walls(ctx, room, walls)
    if extra is not None:
        extra(ctx)
    x0, z0 = room.origin
    w, h, d = room.size
    if camera_region is None:
        m = min(0.9, 0.3 * min(w, d))
        camera_region = (np.array([x0 + m, 1.0, z0 + m]), np.array([x0 + w - m, min(1.8, h - 0.5), z0 + d - m]))
    targets = np.array(ctx.targets) if ctx.targets else None
    return ctx.mb.build(
        name, lights=ctx._lights, ambient=0.4, emissive_gain=1.0, sky=False,  # type: ignore[attr-defined]
        regions={"main": (np.asarray(camera_region[0], float), np.asarray(camera_region[1], float))},
        floor_region=(x0 + 0.3, z0 + 0.3, x0 + w - 0.3, z0 + d - 0.3),
        obstacles=ctx.obstacles, look_targets=targets,
        params={"kind": "room", "size": list(room.size), "richness": room.richness,
                "repetition": room.repetition, "style": room.style, "seed": seed},
    )


# --- a building floor: lobby, symmetric hallway, lab -----------------------------------------


def build_building_floor(name: str = "westwing", seed: int = 0, hallway_length: float = 36.0,
                         richness: float = 0.5) -> Scene:
    """Lobby (10×9 m) — hallway (``hallway_length`` × 2.2 m) — lab (8×6 m), joined by openings.

    The hallway is visually *and* structurally symmetric: identical doors every 4 m on both
    sides, plain low-contrast walls, evenly spaced identical lamps, no posters — the setting in
    which the thesis' SfM (Exp 0.2) and AMCL (Exp 0.4) fail.
    """
    rng = np.random.default_rng(seed)
    atlas = TextureAtlas()
    ctx = Ctx(MeshBuilder(atlas, rng), atlas, rng, richness, 0.0, 0.5)
    H = 2.8
    lobby = Room(size=(10.0, 3.2, 9.0), origin=(0.0, 0.0), richness=richness, floor="tiles",
                 windows=3, doors=1, lamps=(2, 2), openings={1: [(3.4, 5.6, 0.0, 2.4)]})
    hall_z0 = 3.4
    hall = Room(size=(hallway_length, H, 2.2), origin=(10.0, hall_z0), richness=0.05, floor="carpet",
                windows=0, doors=0, lamps=(6, 1), wall_colour=(215, 215, 210),
                openings={3: [(0.0, 2.2, 0.0, 2.4)], 1: [(0.0, 2.2, 0.0, 2.4)]})
    lab = Room(size=(8.0, H, 6.0), origin=(10.0 + hallway_length, 1.5), richness=richness, style="lab",
               floor="plain", windows=2, doors=0, lamps=(2, 2), openings={3: [(6.0 - 1.9 - 2.2, 6.0 - 1.9, 0.0, 2.4)]})
    lights = []
    for room in (lobby, lab):
        walls = _add_room_shell(ctx, room)
        lights += ctx._lights  # type: ignore[attr-defined]
        _furnish_walls(ctx, room, walls)
    # hallway: its own shell, but plain walls and a symmetric door pattern
    ctx.richness = 0.05
    walls = _add_room_shell(ctx, hall)
    lights += ctx._lights  # type: ignore[attr-defined]
    door_mat = ctx.mat("door", None, seed=12345)
    sign = ctx.mat("plain", None, colour=(60, 70, 90))
    for s in np.arange(2.0, hallway_length - 1.5, 4.0):
        for wi in (0, 2):
            wl = walls[wi]
            pos = s if wi == 0 else hallway_length - s - 0.9
            hang(ctx, wl, pos, 2.05, 0.9, 2.05, door_mat)
            hang(ctx, wl, pos + 1.0, 1.6, 0.15, 0.15, sign)
    ctx.richness = richness
    regions = {
        "lobby": (np.array([1.0, 1.1, 1.0]), np.array([9.0, 1.8, 8.0])),
        "hallway": (np.array([10.5, 1.3, hall_z0 + 0.7]), np.array([10.0 + hallway_length - 0.5, 1.7, hall_z0 + 1.5])),
        "lab": (np.array([10.0 + hallway_length + 1.0, 1.1, 2.5]), np.array([10.0 + hallway_length + 7.0, 1.8, 6.5])),
    }
    return ctx.mb.build(
        name, lights=lights, ambient=0.4, regions=regions,
        floor_region=(0.3, 0.3, 18.0 + hallway_length - 0.3, 8.7),
        obstacles=ctx.obstacles, look_targets=np.array(ctx.targets),
        params={"kind": "building", "hallway_length": hallway_length, "richness": richness, "seed": seed},
    )


# --- outdoor ---------------------------------------------------------------------------------


def _building(ctx: Ctx, x0: float, z0: float, w: float, d: float, h: float, yaw: float = 0.0,
              style: str = "stone", module: float = 6.0) -> None:
    rng = ctx.rng
    colour = {"stone": (205, 190, 160), "brick": (150, 80, 60), "render": (225, 220, 205),
              "dark": (120, 110, 100)}[style]
    seed = ctx.seed_for("facade_" + style)
    fac = ctx.mat("facade", (module, module), colour=colour, seed=seed,
                  windows=(2, 2) if style != "dark" else (1, 3))
    roof = ctx.mat("asphalt", (4.0, 4.0), colour=(70, 60, 60))
    base = (x0 + w / 2, 0.0, z0 + d / 2)
    ctx.mb.box(base, (w, h, d), yaw, {"default": fac, "top": roof, "bottom": roof})
    ctx.obstacles.append(footprint(base, w, d, yaw))
    for _ in range(max(1, int(w // 15))):
        ctx.targets.append(np.array([x0 + rng.uniform(0, w), rng.uniform(2, min(h, 12)), z0 + d / 2]))


def build_outdoor(name: str, extent: tuple[float, float], layout: str = "court", seed: int = 0,
                  richness: float = 0.7) -> Scene:
    """Facades around open ground: ``court`` (buildings around a court, a central hall),
    ``facade`` (one long facade and a lawn), ``shops`` (shop fronts with signs), ``church``
    (a church with a tower), ``street`` (a long street lined by both sides). Textures are
    coarse (one facade repeat = 6 m) as in Cambridge Landmarks; the sky is drawn on misses."""
    rng = np.random.default_rng(seed)
    atlas = TextureAtlas()
    ctx = Ctx(MeshBuilder(atlas, rng), atlas, rng, richness, 0.3, 0.3)
    W, D = extent
    mb = ctx.mb
    pad = 60.0
    ground = ctx.mat("paving", (3.0, 3.0)) if layout != "street" else ctx.mat("asphalt", (6.0, 6.0))
    mb.quad((-pad, 0.0, -pad), (W + 2 * pad, 0, 0), (0, 0, D + 2 * pad), ground)
    styles = ["stone", "brick", "render", "dark"]
    if layout == "court":
        t = 12.0
        for x0, z0, w, d in ((-t, -t, W + 2 * t, t), (-t, D, W + 2 * t, t), (-t, 0, t, D), (W, 0, t, D)):
            _building(ctx, x0, z0, w, d, rng.uniform(12, 18), style="stone")
        _building(ctx, W * 0.35, D * 0.35, W * 0.3, D * 0.3, 15.0, style="render")
        mb.sphere((W / 2, 15.0, D / 2), min(W, D) * 0.1, ctx.mat("metal", (2, 2), colour=(120, 130, 140), drawers=1))
        region = (np.array([3.0, 1.5, 3.0]), np.array([W - 3, 1.8, D * 0.3]))
    elif layout == "facade":
        _building(ctx, 0, D * 0.7, W, 12.0, 25.0, style="stone", module=5.0)
        mb.quad((0, 0.01, D * 0.1), (W, 0, 0), (0, 0, D * 0.55), ctx.mat("grass", (4.0, 4.0)))
        region = (np.array([5.0, 1.5, 2.0]), np.array([W - 5, 1.8, D * 0.35]))
    elif layout == "shops":
        x = 0.0
        while x < W:
            w = rng.uniform(5, 9)
            _building(ctx, x, D * 0.75, w, 10, rng.uniform(8, 14), style=str(rng.choice(styles)), module=4.0)
            mb.quad((x + 0.5, 4.2, D * 0.75 - 0.05), (w - 1, 0, 0), (0, -1.0, 0), ctx.mat("poster", None))
            mb.quad((x + 1.0, 3.0, D * 0.75 - 0.05), (w - 2, 0, 0), (0, -2.6, 0),
                    ctx.mat("window", None, emissive=False, specular=0.6))
            x += w
        region = (np.array([2.0, 1.5, 2.0]), np.array([W - 2, 1.8, D * 0.5]))
    elif layout == "church":
        _building(ctx, W * 0.25, D * 0.55, W * 0.5, D * 0.25, 18.0, style="dark", module=5.0)
        _building(ctx, W * 0.2, D * 0.6, 8.0, 8.0, 40.0, style="stone", module=4.0)
        for x0, z0, w, d in ((-12, D, W + 24, 12), (-12, -12, 12, D + 12), (W, -12, 12, D + 12)):
            _building(ctx, x0, z0, w, d, rng.uniform(10, 16), style=str(rng.choice(styles)))
        region = (np.array([3.0, 1.5, 3.0]), np.array([W - 3, 1.8, D * 0.45]))
    elif layout == "street":
        street_w = 16.0
        zc = D / 2
        for side in (-1, 1):
            x = 0.0
            while x < W:
                w = rng.uniform(10, 25)
                z0 = zc + street_w / 2 if side > 0 else zc - street_w / 2 - 15
                _building(ctx, x, z0, w, 15, rng.uniform(9, 22), style=str(rng.choice(styles)),
                          module=float(rng.choice([4.0, 6.0])))
                x += w + rng.uniform(0, 3)
        region = (np.array([2.0, 1.5, zc - street_w / 2 + 2]), np.array([W - 2, 1.8, zc + street_w / 2 - 2]))
    else:
        raise ValueError(f"unknown outdoor layout {layout!r}")
    sun = Light("directional", 0.75, direction=(-0.4, -0.8, 0.45), shadows=True)
    return mb.build(
        name, lights=[sun], ambient=0.5, sky=True, regions={"main": region},
        floor_region=(float(region[0][0]), float(region[0][2]), float(region[1][0]), float(region[1][2])),
        obstacles=ctx.obstacles, look_targets=np.array(ctx.targets),
        params={"kind": "outdoor", "extent": list(extent), "layout": layout, "seed": seed},
    )
