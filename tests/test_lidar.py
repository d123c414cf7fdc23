"""The simulated laser scan, its Poisson mesh and the mesh renders of chapter 0.1."""

from __future__ import annotations

import numpy as np
import pytest

from geoloss import geometry
from geoloss.scenes import lidar, suite
from geoloss.scenes.render import Renderer, RenderOptions


@pytest.fixture(scope="module")
def lab():
    scene = suite.build_scene("uwa_lab_rich")
    cloud = lidar.scan(scene, lidar.ScanOptions(stations=2, face_px=64, photo_px=128))
    return scene, cloud


def test_stations_lie_in_the_room_at_the_scanner_height(lab):
    scene, _ = lab
    where = lidar.stations(scene, 5, height_m=1.3)
    lo, hi = (np.asarray(v) for v in next(iter(scene.regions.values())))
    assert where.shape == (5, 3) and np.allclose(where[:, 1], 1.3)
    assert (where[:, [0, 2]] >= lo[[0, 2]]).all() and (where[:, [0, 2]] <= hi[[0, 2]]).all()


def test_a_corridors_stations_line_its_length_and_a_rooms_ring_its_middle():
    """The West Wing's hallway (29 m × 0.8 m of camera region) is scanned along its centre line,
    evenly, half a spacing from each end — a ring there would scan its middle only; its lobby
    (a room) gets the ring; an unknown region is one line naming the scene's regions."""
    scene = suite.build_scene("westwing")
    lo, hi = (np.asarray(v, float) for v in scene.regions["hallway"])
    where = lidar.stations(scene, 12, region="hallway")
    spacing = (hi[0] - lo[0]) / 12
    assert np.allclose(where[:, 2], (lo[2] + hi[2]) / 2) and np.allclose(where[:, 1], 1.4)
    assert np.allclose(np.diff(where[:, 0]), spacing)
    assert where[0, 0] == pytest.approx(lo[0] + spacing / 2) and where[-1, 0] == pytest.approx(hi[0] - spacing / 2)
    ring = lidar.stations(scene, 5)  # the first region, the lobby: a ring about its centre
    assert np.ptp(ring[:, 2]) > 1.0 and np.ptp(ring[:, 0]) > 1.0
    with pytest.raises(ValueError, match="regions.*lobby"):
        lidar.stations(scene, 3, region="attic")


def test_the_scan_lies_on_the_true_surface_within_its_noise(lab):
    """Ranges have σ = 5 mm of noise and the cloud is averaged on a 1 cm grid: the points sit on
    the true triangles to within a few mm (3σ bounds the 90th percentile with room to spare)."""
    scene, cloud = lab
    from geoloss.scenes.render import import_open3d

    o3d = import_open3d()
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(scene.vertices.astype(np.float32)), o3d.core.Tensor(scene.triangles.astype(np.uint32)))
    dist = rc.compute_distance(o3d.core.Tensor(cloud.points)).numpy()
    assert len(cloud.points) > 10_000
    assert np.percentile(dist, 90) < 0.015
    # the estimated normals are the surface's (up to sign) ...
    nearest = rc.compute_closest_points(o3d.core.Tensor(cloud.points))["primitive_ids"].numpy()
    true_n = scene.normal[nearest] / np.linalg.norm(scene.normal[nearest], axis=1, keepdims=True)
    assert np.mean(np.abs(np.einsum("ij,ij->i", cloud.normals, true_n)) > 0.9) > 0.9
    # ... and face a scanner: the nearest station for most points (a point seen only from a
    # farther station, behind furniture, may face away from the nearest one)
    to_station = cloud.station_xyz[np.argmin(np.linalg.norm(cloud.points[:, None] - cloud.station_xyz[None], axis=2), axis=1)] - cloud.points
    assert np.mean(np.einsum("ij,ij->i", cloud.normals, to_station) > 0) > 0.8


def test_poisson_mesh_is_close_to_the_surface_and_renders_like_the_scene(lab):
    scene, cloud = lab
    mesh = lidar.poisson_mesh(cloud, depth=7)
    err = lidar.surface_error(mesh, scene)
    assert err["triangles"] > 1000 and err["median error (m)"] < 0.02
    cam = suite.camera_for("uwa_lab_rich", "smoke")
    lo, hi = (np.asarray(v, float) for v in next(iter(scene.regions.values())))
    p = (lo + hi) / 2
    q = geometry.look_at(p, p + np.array([1.0, -0.2, 0.3]))
    truth = Renderer(scene, cam, RenderOptions(sensor=False, motion_blur_samples=0)).render(p, q)
    rgb, depth = lidar.SurfaceRenderer(mesh.vertices, mesh.triangles, cam, colours=mesh.colours).render(p, q)
    hit = (depth > 0) & (truth.depth > 0)
    assert hit.mean() > 0.95
    # the mesh's depth agrees with the true depth (Poisson smooths the corners)
    assert np.median(np.abs(depth[hit] - truth.depth[hit])) < 0.03
    # and its colours are the scene's (coarser): the images correlate
    a, b = rgb.astype(float).mean(2)[hit], truth.rgb.astype(float).mean(2)[hit]
    assert np.corrcoef(a, b)[0, 1] > 0.6


def test_photo_colours_reproduce_a_rendered_view(lab):
    """The true surface coloured from the scanner's photos looks like the scene's own render
    from a station (both unlit by the query camera's sensor)."""
    scene, cloud = lab
    cam = suite.camera_for("uwa_lab_rich", "smoke")
    p = cloud.station_xyz[0]
    q = geometry.look_at(p, p + np.array([0.3, -0.1, 1.0]))
    truth = Renderer(scene, cam, RenderOptions(sensor=False, motion_blur_samples=0)).render(p, q)
    rgb, _ = lidar.SurfaceRenderer(scene.vertices, scene.triangles, cam, colour_at=lidar.photo_colours(cloud)).render(p, q)
    diff = np.abs(rgb.astype(float) - truth.rgb.astype(float)).mean()
    assert diff < 20  # grey levels: resampling and the photos' resolution


def test_surface_renderer_needs_one_colouring():
    cam = suite.camera_for("chess", "smoke")
    tri = np.array([[0, 1, 2]])
    v = np.eye(3, dtype=np.float32)
    with pytest.raises(ValueError, match="one of them"):
        lidar.SurfaceRenderer(v, tri, cam)


def test_sparser_scan_has_fewer_points(lab):
    _, cloud = lab
    half = lidar.subsample(cloud, 0.5)
    assert abs(len(half.points) - len(cloud.points) / 2) <= 1


@pytest.mark.slow
def test_a_source_dataset_renders_training_frames_and_links_the_test_frames(isolated_cache):
    from geoloss import datasets
    from geoloss.experiments import data
    from geoloss.experiments import lidar as exp

    source = exp.Source(scan=lidar.ScanOptions(stations=1, face_px=48, photo_px=96), depth=6)
    folder = exp.source_dataset("uwa_lab_rich", "smoke", source, progress=False)
    base = data.resolve_dataset("uwa_lab_rich", "smoke")
    mine, theirs = datasets.read_dataset(folder), datasets.read_dataset(base)
    for split in ("train", "test"):
        a, b = mine[mine["split"] == split], theirs[theirs["split"] == split]
        assert len(a) == len(b)
        assert np.allclose(a[["px", "py", "pz"]].to_numpy(), b[["px", "py", "pz"]].to_numpy(), atol=1e-6)
    import filecmp

    test_a = sorted(mine.loc[mine["split"] == "test", "image"])
    test_b = sorted(theirs.loc[theirs["split"] == "test", "image"])
    assert all(filecmp.cmp(x, y, shallow=False) for x, y in zip(test_a, test_b, strict=True))
    train_a = mine.loc[mine["split"] == "train", "image"].iloc[0]
    train_b = theirs.loc[theirs["split"] == "train", "image"].iloc[0]
    assert not filecmp.cmp(train_a, train_b, shallow=False)  # rendered from the mesh
    assert (folder / "lidar.json").is_file()
    assert exp.source_dataset("uwa_lab_rich", "smoke", source, progress=False) == folder  # cached
