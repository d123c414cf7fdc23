"""A room's surface from an RGB-D capture: depth frames fused at their poses into a TSDF.

The thesis' robot carries a Kinect, an RGB-D camera; with the poses photogrammetry gives its
frames (or any other source of poses), the depth maps can be fused into one surface, the way
KinectFusion does (Newcombe et al. 2011; Curless & Levoy 1996's truncated signed distance):
each voxel keeps a weighted running mean of its signed distance to the nearest observed surface,
truncated at ``truncation_m``, and the surface is the field's zero crossing, extracted by
marching cubes with the colours averaged the same way. :func:`fuse_rgbd` does it with open3d's
scalable (hashed) volume and returns a :class:`geoloss.scenes.lidar.Mesh` — the reconstruction a
floor map (:meth:`geoloss.navigation.floormap.FloorMap.from_points` of its vertices) and a
render-and-compare refiner (:class:`geoloss.refinement.Refiner`) can be made from, with no true
mesh involved.

Poses are the project's (camera-to-world ``p``, ``q``, the camera looking along +z with y down:
:mod:`geoloss.geometry`); depth is metres along the optical axis, 0 where nothing was measured.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from geoloss.geometry import quat_to_matrix
from geoloss.scenes.cameras import Camera
from geoloss.scenes.lidar import Mesh
from geoloss.scenes.render import import_open3d

__all__ = ["fuse_rgbd"]


def _world_to_camera(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The 4×4 extrinsic open3d integrates with: the inverse of the camera-to-world pose."""
    R = quat_to_matrix(np.asarray(q, float))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R.T, -R.T @ np.asarray(p, float)
    return T


def fuse_rgbd(views: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], camera: Camera,
              voxel_m: float = 0.02, truncation_voxels: float = 4.0, max_depth_m: float = 6.0,
              min_weight: float = 2.0, block_count: int = 100_000) -> Mesh:
    """The TSDF fusion (module docs) of ``views`` — ``(rgb, depth, p, q)``: an H×W×3 uint8 image,
    its H×W depth (m, 0 = no measurement), the camera-to-world pose — seen through ``camera``
    (the depth's intrinsics), in open3d's hashed voxel-block grid. ``voxel_m``: the resolution;
    ``truncation_voxels``: the signed distance's truncation in voxels; depths beyond
    ``max_depth_m`` are ignored (a Kinect's range); ``min_weight``: views a voxel needs to be
    kept (1 keeps surfaces one frame saw once); ``block_count``: the hash map's initial size
    (blocks of 8³ voxels; it grows). Returns the zero surface as a vertex-coloured mesh (world
    frame, m)."""
    o3d = import_open3d()
    if voxel_m <= 0:
        raise ValueError(f"voxel_m must be > 0, got {voxel_m}")
    core = o3d.core
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"), attr_dtypes=(core.float32, core.float32, core.float32),
        attr_channels=((1), (1), (3)), voxel_size=float(voxel_m), block_resolution=8,
        block_count=int(block_count), device=core.Device("CPU:0"))
    K = core.Tensor(camera.K, core.float64)
    trunc = float(truncation_voxels)
    fused = 0
    for rgb, depth, p, q in views:
        depth = np.ascontiguousarray(depth, np.float32)
        if depth.shape != (camera.height, camera.width):
            raise ValueError(f"a depth map of {depth.shape[1]}×{depth.shape[0]} px for a "
                             f"{camera.width}×{camera.height} camera")
        extrinsic = core.Tensor(_world_to_camera(p, q), core.float64)
        depth_t = o3d.t.geometry.Image(core.Tensor(depth))
        colour_t = o3d.t.geometry.Image(core.Tensor(np.ascontiguousarray(rgb, np.float32) / 255.0))
        blocks = grid.compute_unique_block_coordinates(depth_t, K, extrinsic, 1.0, float(max_depth_m),
                                                       trunc_voxel_multiplier=trunc)
        grid.integrate(blocks, depth_t, colour_t, K, extrinsic, 1.0, float(max_depth_m),
                       trunc_voxel_multiplier=trunc)
        fused += 1
    if not fused:
        raise ValueError("no RGB-D view to fuse")
    mesh = grid.extract_triangle_mesh(weight_threshold=float(min_weight))
    vertices = mesh.vertex.positions.numpy().astype(np.float32)
    colours = mesh.vertex.colors.numpy() if "colors" in mesh.vertex else np.zeros_like(vertices)
    triangles = mesh.triangle.indices.numpy().astype(np.int32) if "indices" in mesh.triangle else np.zeros((0, 3), np.int32)
    return Mesh(vertices, triangles, (np.clip(colours, 0, 1) * 255).round().astype(np.uint8))
