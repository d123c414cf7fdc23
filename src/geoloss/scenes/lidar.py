"""A coloured laser scan of a scene, its Poisson mesh, and images rendered from the mesh (Experiment 0.1).

The thesis scanned the building with a terrestrial LiDAR, meshed the cloud by Poisson surface
reconstruction (``fig:pointcloudmesh``), rendered pose-labelled images from the mesh and trained a
localiser on them. Here:

* :func:`scan` — a scanner at each of a few stations: range and colour on a cube of six 90° views
  (what a TLS with a panoramic colour camera records), ranges with Gaussian noise along each ray,
  the cloud voxel-averaged; every point remembers its station (normals point back to it).
* :func:`poisson_mesh` — open3d's screened Poisson reconstruction at an octree ``depth``, low-density
  vertices trimmed (Poisson closes the surface where no point was), colours interpolated from the
  points; :func:`surface_error` measures the mesh against the true surface.
* :class:`SurfaceRenderer` — pinhole images of a triangle mesh whose colour comes from its vertex
  colours or from a function of the hit point (the nearest scan point's colour, the scanner's own
  photos projected on the surface): the training images of the chapter's variants.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from geoloss.geometry import look_at, quat_to_matrix
from geoloss.scenes.cameras import Camera
from geoloss.scenes.mesh import Scene
from geoloss.scenes.render import Renderer, RenderOptions, import_open3d

__all__ = ["Mesh", "Scan", "ScanOptions", "SurfaceRenderer", "nearest_point_colours", "photo_colours",
           "poisson_mesh", "scan", "stations", "surface_error"]

#: the six faces of a scanner's cube of views: (forward, up) in the world (y up)
_FACES = (((1, 0, 0), (0, 1, 0)), ((-1, 0, 0), (0, 1, 0)), ((0, 0, 1), (0, 1, 0)),
          ((0, 0, -1), (0, 1, 0)), ((0, 1, 0), (0, 0, 1)), ((0, -1, 0), (0, 0, -1)))


#: a camera region this many times longer than wide is a corridor (:func:`stations` lines it)
CORRIDOR_ASPECT = 3.0


@dataclass(frozen=True)
class ScanOptions:
    """``stations`` scanner positions at ``height_m``; ``face_px``: each of a station's six
    90° range views is ``face_px`` square (points a station: 6 · face_px²); ``photo_px``: its
    colour camera's six views (a scanner's photos are finer than its point spacing);
    ``range_noise_m``: σ of the range; ``voxel_m``: the cloud is averaged on this grid;
    ``region``: the scene's camera region the stations stand in (:func:`stations`; None: its first)."""

    stations: int = 6
    face_px: int = 160
    photo_px: int = 480
    height_m: float = 1.4
    range_noise_m: float = 0.005
    voxel_m: float = 0.01
    seed: int = 0
    region: str | None = None


@dataclass
class Scan:
    """A coloured cloud: ``points`` (M, 3) m, ``colours`` (M, 3) uint8, ``normals`` (M, 3) unit,
    towards the scanner; ``station_xyz`` (K, 3); ``photos``: per station the six views'
    ``(rgb, depth, p, q)`` (in :data:`_FACES`' order) and their ``camera`` (kept to colour a
    surface from them)."""

    points: np.ndarray
    colours: np.ndarray
    normals: np.ndarray
    station_xyz: np.ndarray
    photos: list[list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]]
    camera: Camera


@dataclass
class Mesh:
    """A triangle mesh with vertex colours: ``vertices`` (V, 3) float32, ``triangles`` (F, 3)
    int32, ``colours`` (V, 3) uint8."""

    vertices: np.ndarray
    triangles: np.ndarray
    colours: np.ndarray


def stations(scene: Scene, n: int, height_m: float = 1.4, region: str | None = None) -> np.ndarray:
    """``n`` scanner positions (n, 3) at ``height_m`` in one of the scene's camera regions
    (``region`` by name; None: the first, a room's free middle): in a room a ring with one
    station at the centre; in a corridor (a region over :data:`CORRIDOR_ASPECT` times longer than
    wide) evenly along its centre line, half a spacing from each end — a surveyor walks a
    hallway's length, and a ring would scan its middle only."""
    if region is not None and region not in scene.regions:
        raise ValueError(f"scene {scene.name!r} has no region {region!r}; its regions: {list(scene.regions)}")
    lo, hi = (np.asarray(v, float) for v in scene.regions[region or next(iter(scene.regions))])
    centre, half = (lo + hi) / 2, (hi - lo) / 2
    (long_axis, short_axis) = (0, 2) if half[0] >= half[2] else (2, 0)
    if n > 1 and half[long_axis] > CORRIDOR_ASPECT * half[short_axis]:
        out = np.tile([centre[0], height_m, centre[2]], (n, 1))
        out[:, long_axis] = lo[long_axis] + (np.arange(n) + 0.5) * (hi[long_axis] - lo[long_axis]) / n
        return out
    out = [np.array([centre[0], height_m, centre[2]])]
    for k in range(n - 1):
        a = 2 * np.pi * k / max(n - 1, 1)
        out.append(np.array([centre[0] + 0.8 * half[0] * np.cos(a), height_m, centre[2] + 0.8 * half[2] * np.sin(a)]))
    return np.array(out[:n])


def _face_camera(px: int) -> Camera:
    f = px / 2.0  # 90° field of view
    return Camera("scanner", px, px, fx=f, fy=f, cx=(px - 1) / 2, cy=(px - 1) / 2)


def _face_pose(station: np.ndarray, forward, up) -> np.ndarray:
    target = station + np.asarray(forward, float)
    return look_at(station, target) if abs(forward[1]) < 0.5 else _vertical(forward, up)


def _vertical(forward, up) -> np.ndarray:
    """A camera looking straight up or down (look_at's y-up convention cannot): z = forward,
    y = −up (OpenCV's y points down in the image)."""
    from geoloss.geometry import matrix_to_quat

    z = np.asarray(forward, float)
    y = -np.asarray(up, float)
    x = np.cross(y, z)
    return matrix_to_quat(np.stack([x, y, z], axis=1))


def scan(scene: Scene, options: ScanOptions | None = None) -> Scan:
    """Scan ``scene`` from :func:`stations` (see the module): the coloured, voxel-averaged cloud."""
    o3d = import_open3d()
    options = options or ScanOptions()
    rng = np.random.default_rng(options.seed)
    cam = _face_camera(options.face_px)
    renderer = Renderer(scene, cam, RenderOptions(motion_blur_samples=0, sensor=False), threads=0)
    photo_cam = _face_camera(options.photo_px)
    photographer = Renderer(scene, photo_cam, RenderOptions(motion_blur_samples=0, sensor=False), threads=0)
    xs = np.arange(cam.width, dtype=float)
    u, v = np.meshgrid(xs, xs)
    rays_c = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], -1).reshape(-1, 3)
    where = stations(scene, options.stations, options.height_m, options.region)
    points, colours, normals, photos = [], [], [], []
    for station in where:
        views = []
        for forward, up in _FACES:
            q = _face_pose(station, forward, up)
            frame = renderer.render(station, q)
            photo = frame if options.photo_px == options.face_px else photographer.render(station, q)
            views.append((photo.rgb, photo.depth, station, q))
            z = frame.depth.reshape(-1)
            ok = z > 0
            R = quat_to_matrix(q)
            d = rays_c[ok] @ R.T  # z-depth 1 along the optical axis
            r = z[ok] * np.linalg.norm(d, axis=1)
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            r += rng.normal(0.0, options.range_noise_m, r.shape)
            points.append(station + d * r[:, None])
            colours.append(frame.rgb.reshape(-1, 3)[ok])
            normals.append(-d)  # placeholder: estimated below, oriented to the station
        photos.append(views)
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.concatenate(points).astype(np.float64))
    pcd.colors = o3d.utility.Vector3dVector(np.concatenate(colours).astype(np.float64) / 255.0)
    pcd.normals = o3d.utility.Vector3dVector(np.concatenate(normals).astype(np.float64))
    pcd = pcd.voxel_down_sample(options.voxel_m)
    sight = np.asarray(pcd.normals).copy()  # averaged directions back to the stations
    # neighbours by count, not radius: a sparse scan's points lie centimetres apart
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.25, max_nn=24))
    n = np.asarray(pcd.normals)
    n[np.einsum("ij,ij->i", n, sight) < 0] *= -1  # towards the scanner that saw the point
    return Scan(points=np.asarray(pcd.points, np.float32), colours=(np.asarray(pcd.colors) * 255).round().astype(np.uint8),
                normals=n.astype(np.float32), station_xyz=where, photos=photos, camera=photo_cam)


def subsample(cloud: Scan, keep: float, seed: int = 0) -> Scan:
    """The scan with a random ``keep`` share of its points (a sparser scanner)."""
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(len(cloud.points), max(1, round(keep * len(cloud.points))), replace=False))
    return Scan(cloud.points[idx], cloud.colours[idx], cloud.normals[idx], cloud.station_xyz, cloud.photos, cloud.camera)


def poisson_mesh(cloud: Scan, depth: int = 8, trim_quantile: float = 0.05) -> Mesh:
    """Screened Poisson reconstruction (open3d) of the oriented cloud at octree ``depth``; the
    vertices whose point density is in the lowest ``trim_quantile`` (surface Poisson invented
    where nothing was scanned) and anything outside the cloud's bounding box are removed."""
    o3d = import_open3d()
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(cloud.points.astype(np.float64))
    pcd.colors = o3d.utility.Vector3dVector(cloud.colours.astype(np.float64) / 255.0)
    pcd.normals = o3d.utility.Vector3dVector(cloud.normals.astype(np.float64))
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=depth, n_threads=1)
    density = np.asarray(density)
    mesh.remove_vertices_by_mask(density < np.quantile(density, trim_quantile))
    mesh = mesh.crop(pcd.get_axis_aligned_bounding_box())
    return Mesh(np.asarray(mesh.vertices, np.float32), np.asarray(mesh.triangles, np.int32),
                (np.clip(np.asarray(mesh.vertex_colors), 0, 1) * 255).round().astype(np.uint8))


def surface_error(mesh: Mesh, scene: Scene) -> dict[str, float]:
    """How far the mesh is from the true surface: distances (m) of its vertices to the scene's
    triangles (median, 90th percentile), its vertex and triangle counts."""
    o3d = import_open3d()
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(scene.vertices.astype(np.float32)), o3d.core.Tensor(scene.triangles.astype(np.uint32)))
    dist = rc.compute_distance(o3d.core.Tensor(mesh.vertices.astype(np.float32))).numpy()
    return {"vertices": len(mesh.vertices), "triangles": len(mesh.triangles),
            "median error (m)": float(np.median(dist)), "p90 error (m)": float(np.percentile(dist, 90))}


def nearest_point_colours(cloud: Scan) -> Callable[[np.ndarray], np.ndarray]:
    """Colour of a surface point = the colour of the nearest scan point (the scan's own colour
    resolution, on whatever surface is rendered)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(cloud.points)

    def colour(X: np.ndarray) -> np.ndarray:
        return cloud.colours[tree.query(X, k=1)[1]]

    return colour


def photo_colours(cloud: Scan, tolerance_m: float = 0.03) -> Callable[[np.ndarray], np.ndarray]:
    """Colour of a surface point from the scanner's photos: projected into every station's six
    views, the nearest station whose depth there agrees within ``tolerance_m`` (it saw this
    point) gives the pixel's colour; a point no station saw falls back to the nearest scan point."""
    fallback = nearest_point_colours(cloud)
    cam = cloud.camera

    def colour(X: np.ndarray) -> np.ndarray:
        out = fallback(X)
        best = np.full(len(X), np.inf)
        for views in cloud.photos:
            D = X - views[0][2]
            axis = np.argmax(np.abs(D), axis=1)
            sign = np.take_along_axis(D, axis[:, None], 1)[:, 0] < 0
            face = np.array([0, 4, 2])[axis] + sign  # the one view a direction falls in
            for k, (rgb, depth, p, q) in enumerate(views):
                idx = np.flatnonzero(face == k)
                Xc = (X[idx] - p) @ quat_to_matrix(q)  # R^T (X - p), row-wise
                z = np.maximum(Xc[:, 2], 1e-6)
                col = np.clip(np.rint(cam.fx * Xc[:, 0] / z + cam.cx).astype(int), 0, cam.width - 1)
                row = np.clip(np.rint(cam.fy * Xc[:, 1] / z + cam.cy).astype(int), 0, cam.height - 1)
                seen = np.abs(depth[row, col] - z) < tolerance_m
                dist = np.linalg.norm(X[idx] - p, axis=1)
                take = seen & (dist < best[idx])
                out[idx[take]] = rgb[row[take], col[take]]
                best[idx[take]] = dist[take]
        return out

    return colour


class SurfaceRenderer:
    """Images of a triangle mesh through ``camera``: each ray's hit coloured by barycentric
    interpolation of ``mesh.colours`` or, with ``colour_at``, by ``colour_at(hit points)``;
    lit by nothing (the colours carry the scan's lighting). Misses are black. ``render(p, q)``
    → (rgb uint8 (H, W, 3), z-depth float32 (H, W), 0 on a miss)."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, camera: Camera,
                 colours: np.ndarray | None = None, colour_at: Callable[[np.ndarray], np.ndarray] | None = None):
        if (colours is None) == (colour_at is None):
            raise ValueError("give the vertex colours or colour_at, one of them")
        o3d = import_open3d()
        self.vertices, self.triangles = np.asarray(vertices, np.float32), np.asarray(triangles, np.int64)
        self.colours = None if colours is None else np.asarray(colours, np.float32)
        self.colour_at, self.camera = colour_at, camera
        self._rc = o3d.t.geometry.RaycastingScene()
        self._rc.add_triangles(o3d.core.Tensor(self.vertices), o3d.core.Tensor(self.triangles.astype(np.uint32)))
        u, v = np.meshgrid(np.arange(camera.width, dtype=np.float32), np.arange(camera.height, dtype=np.float32))
        self._rays_c = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], -1).reshape(-1, 3)

    def render(self, p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        o3d = import_open3d()
        d = self._rays_c @ quat_to_matrix(np.asarray(q, float)).T.astype(np.float32)
        rays = np.concatenate([np.broadcast_to(np.asarray(p, np.float32), d.shape), d], 1).astype(np.float32)
        hit = self._rc.cast_rays(o3d.core.Tensor(rays))
        t = hit["t_hit"].numpy()
        ok = np.isfinite(t)
        rgb = np.zeros((len(t), 3), np.uint8)
        if ok.any():
            if self.colour_at is not None:
                rgb[ok] = self.colour_at(np.asarray(p, np.float32) + d[ok] * t[ok, None])
            else:
                tri = self.triangles[hit["primitive_ids"].numpy()[ok]]
                w = hit["primitive_uvs"].numpy()[ok]
                c = (self.colours[tri[:, 0]] * (1 - w[:, :1] - w[:, 1:]) + self.colours[tri[:, 1]] * w[:, :1]
                     + self.colours[tri[:, 2]] * w[:, 1:])
                rgb[ok] = np.clip(np.rint(c), 0, 255).astype(np.uint8)
        depth = np.where(ok, t, 0.0).astype(np.float32)  # rays have z = 1: t is the z-depth
        h, w_ = self.camera.height, self.camera.width
        return rgb.reshape(h, w_, 3), depth.reshape(h, w_)
