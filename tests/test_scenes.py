"""Tests of the scene engine: determinism, camera geometry, 7Scenes round trip, writers, paths."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("open3d")

from geoloss import datasets  # noqa: E402
from geoloss.geometry import look_at, quat_to_matrix, world_to_camera, yaw  # noqa: E402
from geoloss.scenes import (  # noqa: E402
    KINECT_7SCENES,
    MeshBuilder,
    Renderer,
    RenderOptions,
    build_scene,
    camera_for,
    plan_sequences,
    render_frames,
    render_scene,
    survey,
    turtlebot_compound,
    turtlebot_line,
    turtlebot_spin,
)
from geoloss.scenes.mesh import Light, Material  # noqa: E402
from geoloss.scenes.textures import GENERATORS, TextureAtlas, make_texture  # noqa: E402

SMALL = KINECT_7SCENES.scaled(0.25)  # 160×120


def _wall_scene(z: float = 3.0):
    """One textured wall, the plane z = ``z``, facing -z, 8×6 m around the origin."""
    atlas = TextureAtlas()
    mat = Material(atlas.add("brick", 1), (1.0, 1.0))
    mb = MeshBuilder(atlas, np.random.default_rng(0))
    mb.quad((4.0, 4.0, z), (-8.0, 0, 0), (0, -6.0, 0), mat)
    return mb.build("wall", lights=[Light("point", 0.8, (0.0, 2.0, 0.0))])


@pytest.mark.parametrize("kind", sorted(GENERATORS))
def test_textures_are_deterministic_and_not_flat(kind):
    a, b = make_texture(kind, 7, 1.0), make_texture(kind, 7, 1.0)
    assert a.shape == (256, 256, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b)
    assert not np.array_equal(a, make_texture(kind, 8, 1.0)) or kind in ("ceiling_tiles", "checkerboard")
    assert a.std() > 0.5  # even "plain" is not exactly constant


def test_plain_contrast_is_lower():
    rich, plain = make_texture("poster", 3, 1.0), make_texture("poster", 3, 0.0)
    assert plain.astype(float).std() < 0.6 * rich.astype(float).std()


def test_pinhole_projection_and_depth():
    scene = _wall_scene(3.0)
    cam = SMALL
    p = np.array([0.3, 0.2, -0.5])
    q = look_at(p, np.array([0.8, 0.5, 3.0]))  # oblique view: rotation matters
    frame = Renderer(scene, cam, RenderOptions(sensor=False)).render(p, q)
    X = np.array([1.1, 0.7, 3.0])  # a known point on the wall
    Xc = world_to_camera(p, q, X[None])[0]
    u, v = cam.project(Xc[None])[0]
    j, i = int(round(u)), int(round(v))
    assert 0 <= i < cam.height and 0 <= j < cam.width
    # the ray through pixel centre (j, i) hits the plane z = 3 at an exactly predictable depth
    R = quat_to_matrix(q)
    d_cam = np.array([(j - cam.cx) / cam.fx, (i - cam.cy) / cam.fy, 1.0])
    depth_expected = (3.0 - p[2]) / (R @ d_cam)[2]
    assert frame.depth[i, j] == pytest.approx(depth_expected, rel=1e-5)
    # and at the known point's own (sub-pixel) position the depth is its z in the camera frame
    assert frame.depth[i, j] == pytest.approx(Xc[2], abs=0.02 * Xc[2])
    # back-projecting every pixel with its depth lands on the wall
    ii, jj = np.mgrid[0:cam.height, 0:cam.width]
    rays = np.stack([(jj - cam.cx) / cam.fx, (ii - cam.cy) / cam.fy, np.ones_like(jj, float)], -1)
    Xw = (rays * frame.depth[..., None]) @ R.T + p
    hit = frame.depth > 0
    assert hit.mean() > 0.95
    assert np.abs(Xw[hit][:, 2] - 3.0).max() < 1e-4


@pytest.mark.slow
def test_render_is_deterministic_across_builds_and_workers():
    cam = camera_for("uwa_lab_rich", "smoke")
    plan = plan_sequences("uwa_lab_rich", "smoke", seed=3)
    jobs = plan[0]["trajectory"].jobs()[:4]
    s1, s2 = build_scene("uwa_lab_rich", 3), build_scene("uwa_lab_rich", 3)
    assert np.array_equal(s1.vertices, s2.vertices) and np.array_equal(s1.atlas.texels, s2.atlas.texels)
    a = [f.rgb for f in render_frames(s1, cam, jobs, seed=3, workers=1)]
    b = [f.rgb for f in render_frames(s2, cam, jobs, seed=3, workers=2, chunksize=1)]
    for x, y in zip(a, b, strict=True):
        assert x.tobytes() == y.tobytes()
    other = build_scene("uwa_lab_rich", 4)
    assert not np.array_equal(s1.vertices, other.vertices) or not np.array_equal(s1.atlas.texels, other.atlas.texels)


@pytest.mark.slow
def test_sequences_on_one_pool_render_what_a_pool_per_sequence_renders():
    """render_sequences (a capture's sequences on one pool, each with its own seed) gives the
    bytes of one render_frames per sequence: the seed changes only the sensor noise, which
    Renderer.reseeded regenerates. Fails if a reseeded renderer kept the first seed's noise."""
    from geoloss.scenes.render import render_sequences

    cam = camera_for("uwa_lab_rich", "smoke")
    plan = plan_sequences("uwa_lab_rich", "smoke", seed=3)
    jobs = [plan[0]["trajectory"].jobs()[:3], plan[1]["trajectory"].jobs()[:2]]
    scene = build_scene("uwa_lab_rich", 3)
    per_sequence = [f.rgb.tobytes() for seed, js in zip((5, 9), jobs, strict=True)
                    for f in render_frames(scene, cam, js, seed=seed, workers=1)]
    for workers in (1, 2):
        one_pool = [f.rgb.tobytes() for f in render_sequences(
            scene, cam, [(5, jobs[0], None), (9, jobs[1], None)], workers=workers, chunksize=1)]
        assert one_pool == per_sequence
    # the seeds matter (else the test above could not fail): the second sequence under seed 5
    assert [f.rgb.tobytes() for f in render_frames(scene, cam, jobs[1], seed=5, workers=1)] != per_sequence[3:]


def test_plain_and_rich_share_layout():
    plain, rich = build_scene("uwa_lab_plain"), build_scene("uwa_lab_rich")
    # the rich room adds wall items; the furniture (obstacles) is where it was
    assert plain.obstacles == rich.obstacles
    assert rich.n_triangles > plain.n_triangles


@pytest.mark.slow
def test_every_suite_scene_builds_and_renders():
    from geoloss.scenes import SCENES

    cam = SMALL
    for name in SCENES:
        scene = build_scene(name)
        lo, hi = scene.camera_region
        assert np.all(hi > lo), name
        p = (lo + hi) / 2
        f = Renderer(scene, cam, RenderOptions(sensor=False), threads=1).render(p, look_at(p, p + [1.0, -0.1, 0.3]))
        assert f.rgb.std() > 5, name  # not a blank image


def test_7scenes_round_trip(tmp_path, monkeypatch):
    monkeypatch.setenv("GEOLOSS_CACHE", str(tmp_path / "cache"))
    out = render_scene("heads", "smoke", seed=1, workers=1, shadows=False, mesh=True)
    table = datasets.read_7scenes(out)
    plan = plan_sequences("heads", "smoke", seed=1)
    assert len(table) == sum(len(i["trajectory"]) for i in plan)
    assert set(table["split"]) == {"train", "test", "novel"}  # heads is a 7Scenes stand-in
    first = table[table["sequence"] == "seq-01"].sort_values("image").iloc[0]
    traj = plan[0]["trajectory"]
    assert np.allclose(first[["px", "py", "pz"]].to_numpy(float), traj.p[0], atol=1e-6)
    q = first[["qw", "qx", "qy", "qz"]].to_numpy(float)
    assert abs(abs(np.dot(q, traj.q[0])) - 1) < 1e-6
    depth = datasets.read_depth(first["depth"])
    assert np.nanmax(depth) < 10 and np.isfinite(depth).mean() > 0.9
    assert (out / "mesh.ply").read_bytes().startswith(b"ply\nformat binary_little_endian")
    # cached: a second call returns the same folder without rendering
    assert render_scene("heads", "smoke", seed=1, workers=1, shadows=False, mesh=True) == out


def test_turtlebot_paths_are_level_at_fixed_height():
    for traj in (turtlebot_line((0, 0), (2, 1), 20), turtlebot_spin((1, 1), 36),
                 turtlebot_compound([(0, 0), (2, 0), (2, 2)], 40)):
        assert np.allclose(traj.p[:, 1], 0.45)
        fwd = quat_to_matrix(traj.q)[:, :, 2]
        assert np.allclose(fwd[:, 1], 0.0, atol=1e-9)  # yaw only
    spin = turtlebot_spin((0, 0), 36)
    hd = np.unwrap(yaw(spin.q))
    assert hd[-1] - hd[0] == pytest.approx(2 * np.pi * 35 / 36)
    line = turtlebot_line((0, 0), (2, 1), 5)
    assert yaw(line.q)[0] == pytest.approx(np.arctan2(2, 1))


def test_survey_sees_every_direction():
    region = (np.array([0.5, 1.0, 0.5]), np.array([2.5, 1.8, 3.5]))
    traj = survey(region, 60, np.random.default_rng(0))
    bins = np.histogram(yaw(traj.q), bins=8, range=(-np.pi, np.pi))[0]
    assert np.all(bins > 0)
    assert np.all((traj.p >= region[0] - 1e-9) & (traj.p <= region[1] + 1e-9))


def test_video_and_lidar(tmp_path):
    av = pytest.importorskip("av")
    from geoloss.scenes.writers import lidar_scan, write_points_ply, write_video

    frames = [np.full((48, 64, 3), 20 * k, np.uint8) for k in range(6)]
    path = write_video(tmp_path / "v.mp4", frames, fps=10)
    with av.open(str(path)) as c:
        assert sum(1 for _ in c.decode(video=0)) == 6
    scene = build_scene("uwa_lab_plain")
    pts, cols = lidar_scan(scene, np.array([[1.6, 1.2, 2.3]]), np.random.default_rng(0), 90, 30)
    lo, hi = scene.bounds()
    assert len(pts) > 0.9 * 90 * 30 and np.all(pts > lo - 0.05) and np.all(pts < hi + 0.05)
    ply = write_points_ply(tmp_path / "scan.ply", pts, cols).read_bytes()
    assert f"element vertex {len(pts)}".encode() in ply[:300]


def test_cli_list(capsys):
    from geoloss.cli import main

    assert main(["scenes", "list"]) == 0
    assert "uwa_lab_rich" in capsys.readouterr().out
    assert main(["scenes", "render", "nosuchscene"]) == 2
