"""Tests of the renderer's fast paths, the scenes notebook's helpers and the scenes plots."""

from __future__ import annotations

import json
import pickle

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
pytest.importorskip("open3d")

import matplotlib.pyplot as plt  # noqa: E402

from geoloss import viz  # noqa: E402
from geoloss.experiments import scenes as showcase  # noqa: E402
from geoloss.geometry import look_at, yaw_pitch_quat  # noqa: E402
from geoloss.photogrammetry import sift_keypoints  # noqa: E402
from geoloss.scenes import (  # noqa: E402
    KINECT_7SCENES,
    Renderer,
    RenderOptions,
    build_scene,
    camera_for,
    floor_plan,
    plan_sequences,
)

SMALL = KINECT_7SCENES.scaled(0.25)  # 160×120


@pytest.fixture(scope="module")
def lab():
    return build_scene("uwa_lab_rich")


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


# --- the renderer's fast paths -----------------------------------------------------------------


def test_block_interpolation_matches_one_ray_per_pixel():
    """Coarse rays + interpolation on triangles give the per-pixel cast's depth and colour,
    except on a handful of pixels (thin surfaces between coarse rays)."""
    scene = build_scene("uni_office")
    cam = camera_for("uni_office", "smoke")
    jobs = plan_sequences("uni_office", "smoke")[1]["trajectory"].jobs()[:3]
    opts = {"sensor": False, "motion_blur_samples": 0}
    exact = Renderer(scene, cam, RenderOptions(interpolate=False, **opts), threads=1)
    fast = Renderer(scene, cam, RenderOptions(interpolate=True, **opts), threads=1)
    for _, p, q, _, _ in jobs:
        a, b = exact.render(p, q), fast.render(p, q)
        same_depth = np.isclose(a.depth, b.depth, rtol=1e-4, atol=1e-6)
        assert same_depth.mean() > 0.999
        diff = np.abs(a.rgb.astype(int) - b.rgb.astype(int)).max(-1)
        assert (diff > 8).mean() < 0.002  # lighting is interpolated, texture is not
        assert np.median(diff) == 0


def test_motion_blur_smears_only_when_moving(lab):
    cam = camera_for("uwa_lab_rich", "smoke")
    r = Renderer(lab, cam, RenderOptions(sensor=False), threads=1)
    p = np.array([1.6, 1.4, 2.3])
    q = yaw_pitch_quat(np.array(0.3))
    sharp = r.render(p, q).rgb
    assert np.array_equal(r.render(p, q, 0, p, q).rgb, sharp)  # shutter open = close: no blur
    blurred = r.render(p, q, 0, p, yaw_pitch_quat(np.array(0.3 - np.radians(3.0)))).rgb

    def detail(img):  # horizontal gradient energy
        return np.abs(np.diff(img.astype(float), axis=1)).mean()

    assert detail(blurred) < 0.8 * detail(sharp)
    assert abs(blurred.astype(float).mean() - sharp.astype(float).mean()) < 3  # same exposure


def test_renderer_pickles_small_and_renders_the_same(lab):
    r = Renderer(lab, SMALL, RenderOptions(), seed=5, threads=1)
    blob = pickle.dumps(r)
    assert len(blob) < 0.5 * len(pickle.dumps(lab))  # packed texture, no tiles
    r2 = pickle.loads(blob)
    p = np.array([1.0, 1.5, 1.0])
    q = look_at(p, np.array([3.0, 1.0, 4.0]))
    assert r.render(p, q, 3).rgb.tobytes() == r2.render(p, q, 3).rgb.tobytes()


# --- the notebook's helpers ----------------------------------------------------------------------


def test_floor_plan_outlines_the_room(lab):
    segs = floor_plan(lab, 1.0)
    assert segs.ndim == 3 and segs.shape[1:] == (2, 2) and len(segs) > 4
    pts = segs.reshape(-1, 2)
    # the walls of the 3.3 × 4.6 m lab (their inner faces; windows cut at 1 m still leave walls)
    assert pts[:, 0].min() == pytest.approx(0.0, abs=0.05) and pts[:, 0].max() == pytest.approx(3.3, abs=0.05)
    assert pts[:, 1].min() == pytest.approx(0.0, abs=0.05) and pts[:, 1].max() == pytest.approx(4.6, abs=0.05)
    assert len(floor_plan(lab, 10.0)) == 0  # above the ceiling


def test_camera_path_table_is_the_plan(lab):
    table = showcase.camera_path_table("uwa_lab_rich", "smoke", scene=lab)
    plan = plan_sequences("uwa_lab_rich", "smoke", scene=lab)
    assert len(table) == sum(len(i["trajectory"]) for i in plan)
    assert set(table["split"]) == {"train", "test"}
    first = table[table["sequence"] == "seq-01"]
    assert np.allclose(first[["px", "py", "pz"]].to_numpy(), plan[0]["trajectory"].p)


def test_sift_finds_more_on_texture():
    rng = np.random.default_rng(0)
    flat = np.full((120, 160, 3), 128, np.uint8)
    busy = np.repeat(np.kron(rng.integers(0, 255, (15, 20)), np.ones((8, 8))).astype(np.uint8)[..., None], 3, -1)
    kp_flat, kp_busy = sift_keypoints(flat), sift_keypoints(busy)
    assert kp_busy.shape[1] == 4 and len(kp_busy) > 20 and len(kp_flat) < 3
    assert np.all((kp_busy[:, 0] >= 0) & (kp_busy[:, 0] <= 160) & (kp_busy[:, 1] >= 0) & (kp_busy[:, 1] <= 120))
    assert np.all(kp_busy[:, 2] > 0)


@pytest.mark.slow
def test_sample_and_hard_frames():
    images, titles = showcase.sample_frames("smoke", ["heads"])
    assert len(images) == len(titles) == 1 and images[0].shape == (240, 320, 3)
    assert images[0].std() > 10
    images, titles = showcase.hard_frames("smoke")
    assert len(images) == len(titles) == 8
    blur, sharp = images[0].astype(float), images[1].astype(float)
    assert np.abs(np.diff(blur, axis=1)).mean() < np.abs(np.diff(sharp, axis=1)).mean()
    plain, rich = images[4], images[5]  # same pose, before and after the posters
    assert plain.shape == rich.shape and plain.astype(float).std() < rich.astype(float).std()


class _FakeStats:
    """What :func:`geoloss.photogrammetry.run_sfm` returns, as far as sfm_check reads it."""

    def __init__(self, n_images: int, n_registered: int):
        self.n_images, self.n_registered = n_images, n_registered
        self.n_keypoints = 100 * n_images

    def as_dict(self) -> dict:
        return {"n_images": self.n_images, "n_registered": self.n_registered, "n_models": 1,
                "n_points3D": 10 * self.n_registered, "n_matched_pairs": 3 * self.n_registered,
                "mean_reprojection_error": 0.5, "registered_fraction": self.n_registered / self.n_images}


@pytest.mark.colmap
def test_sfm_check_is_cached_and_summarised(tmp_path, monkeypatch):
    from geoloss import photogrammetry

    monkeypatch.setenv("GEOLOSS_CACHE", str(tmp_path / "cache"))
    calls = []

    def fake_run_sfm(image_dir, work_dir, options=None, on_failure="raise", **kw):
        n = len(list(image_dir.glob("seq-*/*.png")))
        calls.append((image_dir, options.camera, options.matcher))
        work_dir.mkdir(parents=True, exist_ok=True)
        return _FakeStats(n, n if "rich" in str(image_dir) else n // 2)

    monkeypatch.setattr(photogrammetry, "run_sfm", fake_run_sfm)
    table = showcase.sfm_check(frames=4, width=64, workers=1)
    assert len(calls) == 2 and all(m == "exhaustive" for _, _, m in calls)
    assert calls[0][1][0] == "PINHOLE"
    assert table.loc["uwa_lab_rich", "n_registered"] == 4 and table.loc["uwa_lab_plain", "n_registered"] == 2
    assert list(table["width"]) == [64, 64]
    again = showcase.sfm_check(frames=4, width=64, workers=1)
    assert len(calls) == 2  # read from the cache
    assert again.equals(table)
    text = showcase.sfm_summary(table)
    assert "registered 4 of 4 frames (100%)" in text and "registers clearly fewer" in text
    folder = next((tmp_path / "cache" / "scene_sfm").glob("uwa_lab_rich-4-64-*"))
    assert json.loads((folder / "sfm_check.json").read_text())["frames"] == 4


def test_sfm_summary_says_when_the_contrast_fails():
    import pandas as pd

    rows = {"uwa_lab_rich": dict(frames=30, n_registered=10, registered_fraction=1 / 3, n_models=2,
                                 n_points3D=100, n_matched_pairs=50),
            "uwa_lab_plain": dict(frames=30, n_registered=10, registered_fraction=1 / 3, n_models=1,
                                  n_points3D=90, n_matched_pairs=45)}
    text = showcase.sfm_summary(pd.DataFrame.from_dict(rows, orient="index"))
    assert "below the 95% target" in text and "does NOT reproduce" in text


# --- the plots -----------------------------------------------------------------------------------


def test_plot_frames_lays_out_a_contact_sheet(tmp_path):
    from PIL import Image

    imgs = [np.full((30, 40, 3), 60 * k, np.uint8) for k in range(3)]
    Image.fromarray(imgs[0]).save(tmp_path / "a.png")
    fig = viz.plot_frames([tmp_path / "a.png", imgs[1], imgs[2]], ["a", "b", "c"], ncols=2)
    axes = fig.axes
    assert len(axes) == 4  # 2 × 2, the last one empty
    assert [ax.get_title() for ax in axes[:3]] == ["a", "b", "c"] and not axes[3].images
    assert np.array_equal(axes[0].images[0].get_array(), imgs[0])
    with pytest.raises(ValueError):
        viz.plot_frames(imgs, ["only one"])


def test_plot_camera_paths_draws_paths_ticks_and_plan(lab):
    from matplotlib.collections import LineCollection

    table = showcase.camera_path_table("uwa_lab_rich", "smoke", scene=lab)
    ax = viz.plot_camera_paths(table, scene=lab)
    n_seq = table["sequence"].nunique()
    labels = ax.get_legend_handles_labels()[1]
    assert len(labels) == n_seq and any("(test)" in s for s in labels)
    tests = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
    assert len(tests) == (table.groupby("sequence")["split"].first() == "test").sum()
    collections = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(collections) == 1 + n_seq  # the floor plan + one set of heading ticks per path
    assert ax.get_xlabel() == "x (m)" and ax.get_ylabel() == "z (m)"
    # also a trajectory, or a mapping of (p, q) pairs, without a scene
    traj = plan_sequences("uwa_lab_rich", "smoke", scene=lab)[0]["trajectory"]
    ax2 = viz.plot_camera_paths({"a": traj, "b": (traj.p + 0.1, traj.q)})
    assert len(ax2.get_legend_handles_labels()[1]) == 2


def test_plot_sift_keypoints_counts():
    img = np.zeros((50, 80, 3), np.uint8)
    kp = np.array([[10.5, 10.5, 2.0, 0.0], [40.5, 20.5, 3.0, 1.0], [70.5, 40.5, 1.5, 2.0]], np.float32)
    ax = viz.plot_sift_keypoints(img, kp, title="test")
    assert ax.get_title() == "test: 3 SIFT keypoints"
    assert len(ax.collections) == 2  # circles and orientation lines
    ax = viz.plot_sift_keypoints(img[..., 0], kp[:, :2])
    assert ax.get_title() == "3 SIFT keypoints"
    assert viz.plot_sift_keypoints(img, np.zeros((0, 4))).get_title() == "0 SIFT keypoints"
