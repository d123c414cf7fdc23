"""The floor map made from a reconstruction, not from the true mesh (issue 23): a LiDAR scan of
the lab (0.1's scanner, two stations) through ``FloorMap.from_points``, compared with the true
map by the IoU of their free space."""

from __future__ import annotations

import numpy as np
import pytest

from geoloss.navigation.floormap import FREE, FloorMap
from geoloss.navigation.simulate import floor_map_from_scene


def test_free_iou_is_one_for_the_same_map_and_falls_with_a_shift():
    cells = np.full((40, 60), FREE, np.uint8)
    cells[:, :5] = 1
    a = FloorMap(cells, 0.05, (0.0, 0.0))
    assert a.free_iou(a) == 1.0
    shifted = FloorMap(cells, 0.05, (1.0, 0.0))  # 1 m of 3 m to the side
    assert a.free_iou(shifted) == pytest.approx(shifted.free_iou(a))
    assert 0.3 < a.free_iou(shifted) < 0.7
    coarse = FloorMap(np.full((20, 30), FREE, np.uint8), 0.1, (0.0, 0.0))  # other resolution
    assert a.free_iou(coarse) == pytest.approx(55 / 60, abs=0.02)


def test_the_lab_mapped_from_a_two_station_scan_matches_the_true_map():
    from geoloss.scenes import build_scene
    from geoloss.scenes.lidar import ScanOptions, scan

    scene = build_scene("uwa_lab_rich")
    truth = floor_map_from_scene(scene, resolution=0.05)
    cloud = scan(scene, ScanOptions(stations=2, face_px=64, photo_px=64)).points
    floor = cloud[np.abs(cloud[:, 1]) < 0.03]  # the scan's own floor points are the free space
    mapped = FloorMap.from_points(cloud, free=floor, resolution=0.05, band=(0.05, 1.0),
                                  free_radius=0.05)
    iou = mapped.free_iou(truth)
    # measured 0.897 (1 station 0.890, 4 stations 0.911: what the scan cannot see under the
    # tables is the loss); the true map moved 0.5 m scores 0.69, so 0.8 separates a map of the
    # right room from a misplaced one with room on both sides
    assert iou > 0.8, iou
    moved = FloorMap(truth.cells, truth.resolution, (truth.origin[0] + 0.5, truth.origin[1]))
    assert mapped.free_iou(moved) < 0.8


def test_an_rgbd_capture_fused_at_its_poses_gives_the_surface_and_the_map():
    """The thesis' Kinect is RGB-D: 48 robot-height frames (6 spots × 8 headings, 160×120) fused
    into a TSDF at their poses. Measured: the surface 5 mm from the truth (median; p90 11 mm at
    3 cm voxels), the floor map's free-space IoU 0.918. The bounds (2 cm, 0.8) leave room for
    another machine's rounding without letting a misplaced surface or map pass."""
    from geoloss.navigation.floormap import FREE
    from geoloss.navigation.simulate import Kinect
    from geoloss.photogrammetry.tsdf import fuse_rgbd
    from geoloss.scenes import build_scene
    from geoloss.scenes.lidar import surface_error

    scene = build_scene("uwa_lab_rich")
    truth = floor_map_from_scene(scene, resolution=0.05)
    cells = np.argwhere(truth.inflate(0.4).cells == FREE)
    spots = truth.to_world(cells[np.random.default_rng(0).choice(len(cells), 6, replace=False)])
    kinect = Kinect(scene, scale=0.25)
    views = []
    for x, z in spots:
        for h in np.linspace(-np.pi, np.pi, 8, endpoint=False):
            frame = kinect.view(np.array([x, z, h]))
            views.append((frame.rgb, frame.depth, frame.p, frame.q))
    mesh = fuse_rgbd(views, kinect.camera, voxel_m=0.03)
    assert len(mesh.triangles) > 10_000 and mesh.colours.shape == mesh.vertices.shape
    assert surface_error(mesh, scene)["median error (m)"] < 0.02
    v = mesh.vertices.astype(float)
    mapped = FloorMap.from_points(v, free=v[np.abs(v[:, 1]) < 0.04], resolution=0.05,
                                  band=(0.05, 1.0), free_radius=0.05)
    assert mapped.free_iou(truth) > 0.8
    with pytest.raises(ValueError, match="a depth map of 8×4 px for a 160×120 camera"):
        fuse_rgbd([(views[0][0], np.zeros((4, 8)), views[0][2], views[0][3])], kinect.camera)
