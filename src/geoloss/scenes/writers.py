"""Writers: 7Scenes frames (via :mod:`geoloss.datasets`), MP4 video, PLY meshes, LiDAR scans.

* :class:`PngSink` — a picklable frame sink writing ``folder/frame-XXXXXX.png`` (the frames of a
  capture, :mod:`geoloss.scenes.capture`).
* :class:`SevenScenesSink` — a picklable frame sink for :func:`~geoloss.scenes.render.render_frames`,
  so PNG encoding runs inside the render workers; files follow ``geoloss.datasets``' layout.
* :func:`write_video` — H.264 MP4 through PyAV (``libx264``, one thread: the same frames give
  the same bytes), so photogrammetry can start from a real video file.
* :func:`write_mesh_ply` / :func:`write_points_ply` — binary little-endian PLY.
* :func:`lidar_scan` — a terrestrial laser scanner: rays on a (azimuth, elevation) grid from a
  few stations, ``range + N(0, sigma)`` noise, points where the rays hit (Experiment 0.1).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geoloss.cache import atomic_write_bytes
from geoloss.datasets import write_7scenes_frame
from geoloss.scenes.mesh import Scene
from geoloss.scenes.render import Frame, import_open3d

__all__ = ["PngSink", "SevenScenesSink", "lidar_scan", "write_mesh_ply", "write_points_ply", "write_video"]


@dataclass(frozen=True)
class PngSink:
    """Writes each frame's RGB to ``folder/frame-XXXXXX.png`` (``XXXXXX``: its index); returns
    the file name."""

    folder: str

    def __call__(self, frame: Frame) -> str:
        from PIL import Image

        name = f"frame-{frame.index:06d}.png"
        # zlib level 1: a quarter of the default's time (which is longer than the rendering)
        Image.fromarray(frame.rgb).save(Path(self.folder) / name, compress_level=1)
        return name


@dataclass(frozen=True)
class SevenScenesSink:
    """Writes each frame to ``root/seq-XX/frame-XXXXXX.{color.png,pose.txt,depth.png}``.

    ``sequence_of(index)`` must be resolvable from ``starts``: frame ``index`` belongs to the
    sequence whose start is the largest ``starts[k] <= index`` and is numbered ``index - start``.
    Returns ``(index, sequence, frame_number)``.
    """

    root: str
    starts: tuple[tuple[int, int], ...]  # (first global index, sequence number), ascending
    depth: bool = True

    def __call__(self, frame: Frame) -> tuple[int, int, int]:
        start, seq = max((s for s in self.starts if s[0] <= frame.index), key=lambda s: s[0])
        number = frame.index - start
        write_7scenes_frame(self.root, seq, number, frame.rgb, frame.p, frame.q,
                            depth_m=frame.depth if self.depth else None)
        return frame.index, seq, number


def write_video(path: str | Path, frames: Iterable[np.ndarray], fps: float = 10.0, crf: int = 18) -> Path:
    """Encode H×W×3 uint8 frames (even H and W) as an H.264 MP4 at ``fps``; returns the path."""
    import av  # heavy; only here

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.mp4")
    from fractions import Fraction

    with av.open(str(tmp), mode="w") as container:
        stream = None
        for img in frames:
            img = np.ascontiguousarray(img, dtype=np.uint8)
            if stream is None:
                h, w = img.shape[:2]
                if h % 2 or w % 2:
                    raise ValueError(f"H.264 needs even frame sizes, got {w}x{h}")
                stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1000))
                stream.width, stream.height = w, h
                stream.pix_fmt = "yuv420p"
                stream.options = {"crf": str(crf), "preset": "medium", "threads": "1"}
                stream.codec_context.thread_count = 1
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                container.mux(packet)
        if stream is not None:
            for packet in stream.encode():
                container.mux(packet)
    tmp.replace(path)
    return path


def _ply_header(n_vertices: int, n_faces: int, colours: bool) -> bytes:
    lines = ["ply", "format binary_little_endian 1.0", f"element vertex {n_vertices}",
             "property float x", "property float y", "property float z"]
    if colours:
        lines += ["property uchar red", "property uchar green", "property uchar blue"]
    if n_faces:
        lines += [f"element face {n_faces}", "property list uchar int vertex_indices"]
    return ("\n".join(lines + ["end_header"]) + "\n").encode()


def _vertex_block(xyz: np.ndarray, rgb: np.ndarray | None) -> bytes:
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if rgb is not None:
        fields += [("r", "u1"), ("g", "u1"), ("b", "u1")]
    v = np.zeros(len(xyz), dtype=fields)
    v["x"], v["y"], v["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    if rgb is not None:
        v["r"], v["g"], v["b"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    return v.tobytes()


def write_mesh_ply(path: str | Path, scene: Scene) -> Path:
    """The scene mesh as a binary PLY (world metres, y up) with per-vertex mean texture colours."""
    faces = np.zeros(scene.n_triangles, dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = scene.triangles
    data = (_ply_header(len(scene.vertices), scene.n_triangles, True)
            + _vertex_block(scene.vertices, scene.vertex_colours()) + faces.tobytes())
    return atomic_write_bytes(path, data)


def write_points_ply(path: str | Path, points: np.ndarray, colours: np.ndarray | None = None) -> Path:
    """A point cloud (N×3 metres, optional N×3 uint8 colours) as a binary PLY."""
    points = np.asarray(points, dtype=np.float32)
    rgb = None if colours is None else np.asarray(colours, dtype=np.uint8)
    return atomic_write_bytes(path, _ply_header(len(points), 0, rgb is not None) + _vertex_block(points, rgb))


def lidar_scan(scene: Scene, stations: np.ndarray, rng: np.random.Generator,
               n_azimuth: int = 720, n_elevation: int = 180, elevation_deg: tuple[float, float] = (-60, 80),
               range_noise_m: float = 0.005, max_range_m: float = 80.0) -> tuple[np.ndarray, np.ndarray]:
    """Simulated terrestrial LiDAR: points (M×3) and colours (M×3 uint8) from ``stations`` (K×3).

    Each station casts ``n_azimuth × n_elevation`` rays; a hit at range ``r`` is returned at
    ``r + N(0, range_noise_m)`` along its ray, up to ``max_range_m``. Colours are the hit
    triangles' mean texture colours (a scanner's intensity/RGB channel, coarsely).
    """
    o3d = import_open3d()
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(scene.vertices.astype(np.float32)),
                     o3d.core.Tensor(scene.triangles.astype(np.uint32)))
    az = np.linspace(0, 2 * np.pi, n_azimuth, endpoint=False)
    el = np.radians(np.linspace(elevation_deg[0], elevation_deg[1], n_elevation))
    A, E = np.meshgrid(az, el)
    d = np.stack([np.sin(A) * np.cos(E), np.sin(E), np.cos(A) * np.cos(E)], -1).reshape(-1, 3)
    colours_per_tri = scene.vertex_colours()[scene.triangles[:, 0]]
    pts, cols = [], []
    for st in np.atleast_2d(stations):
        rays = np.concatenate([np.broadcast_to(st, d.shape), d], 1).astype(np.float32)
        hit = rc.cast_rays(o3d.core.Tensor(rays))
        t = hit["t_hit"].numpy()
        ok = np.isfinite(t) & (t < max_range_m)
        r = t[ok] + rng.normal(0.0, range_noise_m, ok.sum())
        pts.append(st + d[ok] * r[:, None])
        cols.append(colours_per_tri[hit["primitive_ids"].numpy()[ok]])
    return np.concatenate(pts).astype(np.float32), np.concatenate(cols).astype(np.uint8)
