"""Textured triangle meshes built from quads, boxes, walls with openings and spheres.

Every triangle carries its texture tile (an index into the scene's :class:`TextureAtlas`), the
texture coordinates of its three corners in *tile units* (a value of 2.5 is half-way through the
third repeat), the size of one texel in metres (for the renderer's mip-map choice), a tint and
its material flags. The renderer interpolates the coordinates with the barycentric coordinates
that ``RaycastingScene`` returns.

Geometry is in the project's world frame: metres, y up, floor at ``y = 0``. A quad is given by
its top-left corner and two edge vectors ``u`` (rightwards as seen by a viewer facing it) and
``v`` (downwards); texture rows follow ``v``, so text on a poster reads correctly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from geoloss.geometry import yaw_matrix
from geoloss.scenes.textures import TILE_SIZE, TextureAtlas

__all__ = ["Light", "Material", "MeshBuilder", "Scene", "floor_plan"]

_UP = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class Material:
    """How a surface looks: a texture tile and how it is laid on the surface.

    ``tile_m``: metres covered by one repeat of the tile along (u, v); ``None`` stretches the tile
    once over the whole quad (posters, doors). ``specular``: strength (0..1) of a Blinn-Phong
    highlight with exponent ``shininess`` (whiteboards, glossy floors, metal). ``emissive``: drawn
    at the texture's colour times the scene's ``emissive_gain``, unshaded (windows, lamps).
    """

    texture: int
    tile_m: tuple[float, float] | None = (1.0, 1.0)
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    specular: float = 0.0
    shininess: float = 40.0
    emissive: bool = False


@dataclass(frozen=True)
class Light:
    """A light: ``kind='point'`` at ``position`` with falloff ``1 / (1 + (d / radius)^2)``, or
    ``kind='directional'`` shining along ``direction``. ``intensity`` multiplies the albedo."""

    kind: str
    intensity: float
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    direction: tuple[float, float, float] = (0.0, -1.0, 0.0)
    radius: float = 3.0
    shadows: bool = True


@dataclass
class Scene:
    """A renderable scene: a textured triangle mesh, its atlas, lights and metadata.

    ``regions``: named axis-aligned boxes ``(min_xyz, max_xyz)`` where cameras may go (a room's
    free middle; a building floor has ``lobby``, ``hallway``, ``lab``); ``floor_region``: 2D ``(xmin, zmin, xmax, zmax)`` of walkable floor for
    robots; ``obstacles``: 2D footprints ``(xmin, zmin, xmax, zmax)`` that robot paths avoid.
    """

    name: str
    vertices: np.ndarray  # (V, 3) float32
    triangles: np.ndarray  # (F, 3) int32
    uv: np.ndarray  # (F, 3, 2) float32, tile units
    tile: np.ndarray  # (F,) int32
    texel_m: np.ndarray  # (F,) float32, metres per texel at mip level 0
    tint: np.ndarray  # (F, 3) float32
    specular: np.ndarray  # (F,) float32
    shininess: np.ndarray  # (F,) float32
    emissive: np.ndarray  # (F,) bool
    normal: np.ndarray  # (F, 3) float32
    atlas: TextureAtlas
    lights: list[Light]
    ambient: float = 0.35
    emissive_gain: float = 1.0
    sky: bool = False
    regions: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    floor_region: tuple[float, float, float, float] | None = None
    obstacles: list[tuple[float, float, float, float]] = field(default_factory=list)
    look_targets: np.ndarray | None = None  # (K, 3) points worth looking at (walls, furniture)
    params: dict = field(default_factory=dict)

    @property
    def camera_region(self) -> tuple[np.ndarray, np.ndarray]:
        """The first of :attr:`regions` (a room has just one, ``main``)."""
        return next(iter(self.regions.values()))

    @property
    def n_triangles(self) -> int:
        return int(len(self.triangles))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounding box of the mesh (min, max) in metres."""
        return self.vertices.min(0), self.vertices.max(0)

    def vertex_colours(self) -> np.ndarray:
        """Per-vertex RGB (uint8): the mean colour of the tile of a triangle using that vertex."""
        col = np.zeros((len(self.vertices), 3), np.float32)
        per_tri = self.atlas.mean_colour[self.tile] * self.tint
        col[self.triangles.reshape(-1)] = np.repeat(per_tri, 3, axis=0)
        return np.clip(col, 0, 255).astype(np.uint8)


class MeshBuilder:
    """Accumulates textured quads into arrays; :meth:`build` returns a :class:`Scene`."""

    def __init__(self, atlas: TextureAtlas, rng: np.random.Generator):
        self.atlas = atlas
        self.rng = rng  # texture offsets on tiled surfaces, so walls do not all start in phase
        self._v: list[np.ndarray] = []
        self._f: list[np.ndarray] = []
        self._uv: list[np.ndarray] = []
        self._attr: list[tuple] = []
        self._n = 0

    def quad(self, corner, u_vec, v_vec, mat: Material, uv_offset: tuple[float, float] | None = None) -> None:
        """Quad ``corner + a u + b v`` (a, b in [0, 1]): corner top-left, u right, v down."""
        c, u, v = (np.asarray(x, dtype=float) for x in (corner, u_vec, v_vec))
        lu, lv = np.linalg.norm(u), np.linalg.norm(v)
        if lu < 1e-9 or lv < 1e-9:
            return
        pts = np.array([c, c + u, c + u + v, c + v])
        if mat.tile_m is None:
            su, sv = 1.0, 1.0
            off = (0.0, 0.0)
            texel = max(lu, lv) / TILE_SIZE
        else:
            su, sv = lu / mat.tile_m[0], lv / mat.tile_m[1]
            off = uv_offset if uv_offset is not None else tuple(self.rng.random(2))
            texel = 0.5 * (mat.tile_m[0] + mat.tile_m[1]) / TILE_SIZE
        tex = np.array([[0, 0], [su, 0], [su, sv], [0, sv]], float) + np.asarray(off)
        faces = np.array([[0, 1, 2], [0, 2, 3]])
        self._v.append(pts)
        self._f.append(faces + self._n)
        self._uv.append(tex[faces])
        normal = np.cross(v, u)
        normal /= np.linalg.norm(normal)
        for _ in range(2):
            self._attr.append((mat, texel, normal))
        self._n += 4

    def box(self, base_centre, size, yaw: float, mats: Material | dict[str, Material],
            skip: tuple[str, ...] = ()) -> None:
        """Box of ``size=(w, h, d)`` (local x, y, z) standing on ``base_centre``, turned by ``yaw``.

        ``mats``: one material, or per face ``front`` (+z local), ``back``, ``left`` (-x),
        ``right`` (+x), ``top``, ``bottom``; missing faces use ``mats['default']``.
        """
        w, h, d = (float(s) for s in size)
        R = yaw_matrix(yaw)
        b = np.asarray(base_centre, dtype=float)

        def world(x, y, z):
            return b + R @ np.array([x, y, z])

        def dirn(x, y, z):
            return R @ np.array([x, y, z])

        def m(face):
            if isinstance(mats, Material):
                return mats
            return mats.get(face, mats.get("default"))

        hw, hd = w / 2, d / 2
        faces = {
            # name: (top-left corner, u, v) seen from outside
            "front": (world(-hw, h, hd), dirn(w, 0, 0), dirn(0, -h, 0)),
            "back": (world(hw, h, -hd), dirn(-w, 0, 0), dirn(0, -h, 0)),
            "right": (world(hw, h, hd), dirn(0, 0, -d), dirn(0, -h, 0)),
            "left": (world(-hw, h, -hd), dirn(0, 0, d), dirn(0, -h, 0)),
            "top": (world(-hw, h, -hd), dirn(w, 0, 0), dirn(0, 0, d)),
            "bottom": (world(-hw, 0, hd), dirn(w, 0, 0), dirn(0, 0, -d)),
        }
        for name, (c, u, v) in faces.items():
            if name not in skip:
                self.quad(c, u, v, m(name))

    def wall(self, p0, p1, height: float, mat: Material, openings=(), y0: float = 0.0) -> None:
        """Vertical wall from floor point ``p0`` to ``p1`` (x, z) with rectangular holes; its
        texture faces the right-hand side of someone walking from p0 to p1 (list a room's
        corners so that its inside is on the right).

        ``openings``: ``(s0, s1, bottom, top)`` along the wall (metres from p0) and heights.
        """
        a = np.array([p0[0], y0, p0[1]], float)
        e = np.array([p1[0] - p0[0], 0.0, p1[1] - p0[1]])
        length = float(np.linalg.norm(e))
        e /= length
        down = np.array([0.0, -1.0, 0.0])
        off = tuple(self.rng.random(2))
        cuts = sorted((max(0.0, s0), min(length, s1), b, t) for s0, s1, b, t in openings)
        s = 0.0

        def strip(s_a, s_b, bottom, top):
            if s_b - s_a < 1e-6 or top - bottom < 1e-6:
                return
            corner = a + e * s_a + np.array([0.0, top, 0.0])
            # keep the texture phase continuous across strips (one wall, one pattern)
            o = (off[0] + (s_a / mat.tile_m[0] if mat.tile_m else 0.0),
                 off[1] + ((height - top) / mat.tile_m[1] if mat.tile_m else 0.0))
            self.quad(corner, e * (s_b - s_a), down * (top - bottom), mat, uv_offset=o)

        for s0, s1, b, t in cuts:
            strip(s, s0, 0.0, height)
            strip(s0, s1, 0.0, b)
            strip(s0, s1, t, height)
            s = s1
        strip(s, length, 0.0, height)

    def sphere(self, centre, radius: float, mat: Material, n_lon: int = 16, n_lat: int = 10) -> None:
        """A latitude-longitude sphere; the tile wraps once around it."""
        c = np.asarray(centre, dtype=float)
        for i in range(n_lat):
            t0, t1 = np.pi * i / n_lat, np.pi * (i + 1) / n_lat
            for k in range(n_lon):
                f0, f1 = 2 * np.pi * k / n_lon, 2 * np.pi * (k + 1) / n_lon

                def pt(t, f):
                    return c + radius * np.array([np.sin(t) * np.sin(f), np.cos(t), np.sin(t) * np.cos(f)])

                corner = pt(t0, f0)
                # a small quad patch approximated by its corner + two edges (fine for small patches)
                self._v.append(np.array([corner, pt(t0, f1), pt(t1, f1), pt(t1, f0)]))
                faces = np.array([[0, 1, 2], [0, 2, 3]])
                self._f.append(faces + self._n)
                tex = np.array([[k / n_lon, i / n_lat], [(k + 1) / n_lon, i / n_lat],
                                [(k + 1) / n_lon, (i + 1) / n_lat], [k / n_lon, (i + 1) / n_lat]])
                self._uv.append(tex[faces])
                mid = pt((t0 + t1) / 2, (f0 + f1) / 2) - c
                texel = 2 * np.pi * radius / TILE_SIZE
                for _ in range(2):
                    self._attr.append((mat, texel, mid / np.linalg.norm(mid)))
                self._n += 4

    def build(self, name: str, lights: list[Light], **kwargs) -> Scene:
        """Freeze the accumulated geometry into a :class:`Scene` (packs the atlas)."""
        if self.atlas.texels is None:
            self.atlas.pack()
        mats = [a[0] for a in self._attr]
        return Scene(
            name=name,
            vertices=np.concatenate(self._v).astype(np.float32),
            triangles=np.concatenate(self._f).astype(np.int32),
            uv=np.concatenate(self._uv).astype(np.float32),
            tile=np.array([m.texture for m in mats], np.int32),
            texel_m=np.array([a[1] for a in self._attr], np.float32),
            tint=np.array([m.tint for m in mats], np.float32),
            specular=np.array([m.specular for m in mats], np.float32),
            shininess=np.array([m.shininess for m in mats], np.float32),
            emissive=np.array([m.emissive for m in mats], bool),
            normal=np.array([a[2] for a in self._attr], np.float32),
            atlas=self.atlas,
            lights=lights,
            **kwargs,
        )


def floor_plan(scene: Scene, height: float = 1.0) -> np.ndarray:
    """The scene cut by the horizontal plane ``y = height`` (m): (M, 2, 2) segments in x–z,
    walls and everything taller than ``height``."""
    v = scene.vertices.astype(np.float64)[scene.triangles]  # (F, 3, 3)
    y = v[:, :, 1] - height
    segs = []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        ya, yb = y[:, a], y[:, b]
        cross = (ya * yb < 0)
        t = np.where(cross, ya / np.where(cross, ya - yb, 1.0), 0.0)
        pts = v[:, a, :] + t[:, None] * (v[:, b, :] - v[:, a, :])
        segs.append((cross, pts[:, [0, 2]]))
    # a triangle crossing the plane crosses it on exactly two edges
    masks = np.stack([s[0] for s in segs], 1)
    pts = np.stack([s[1] for s in segs], 1)  # (F, 3, 2)
    keep = masks.sum(1) == 2
    out = [pts[f][masks[f]] for f in np.flatnonzero(keep)]
    return np.array(out, dtype=np.float64).reshape(-1, 2, 2)
