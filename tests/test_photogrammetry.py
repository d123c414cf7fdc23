"""geoloss.photogrammetry: frames from video, SfM statistics, alignment, export, localiser.

One small real SfM run is shared by the tests that need a model: an orbit round the rich lab's
middle (:func:`~geoloss.scenes.capture.render_capture` ``kind="orbit"``), 40 frames at 480×270 in
two sequences of 20, reconstructed with the book's ``small-frames`` preset on one thread.

Why this capture: COLMAP's result on a small capture differs between machines (SIFT, RANSAC and
bundle adjustment see other floats and thread timings), so a test may only rest on a
reconstruction with room to spare. The earlier fixture, 40 hand-held frames at 320×180 (~460
SIFT features a frame, the walk starting on a close-up of a whiteboard), registered 30/40 frames
in 3 models with one thread and 40/40 with two, on one and the same machine. This orbit sees the
far half of the room at 2-4 m from every frame: ``python benchmarks/sfm_margin.py`` reconstructs
it under ten variations (1, 2 and all threads; COLMAP seeds 0-2; 1024 SIFT features; COLMAP's own
inlier thresholds 100/30; GLOMAP's mapper; sequential matching; ±2 grey levels of noise) and
every run registered 40/40 in one model, the weakest frame with 905 3D points (15 suffice), labels
0.12-0.23 cm / 0.07-0.11° median (0.48 cm / 0.28° at the worst frame), the floor 0.01-0.21° from
level, the camera-height scale within 1 % of the truth; through H.264 (``--runs mp4``, what
``geoloss sfm VIDEO`` sees) 40/40 too, weakest frame 915 points, labels 0.18 cm.

So a full registration is a precondition here (asserted, with a message), and the tolerances are
an order of magnitude above those worst cases but below what a split or folded model gives
(decimetres and degrees: the failure these tests exist to catch).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil

import numpy as np
import pytest
from PIL import Image

from geoloss import datasets, geometry
from geoloss import photogrammetry as pg
from geoloss.errors import DataError, GeolossError
from geoloss.experiments.sfm import sfm_results_table
from geoloss.photogrammetry import cli as pg_cli
from geoloss.scenes.capture import capture_camera, read_ground_truth, render_capture

N_FRAMES = 40  # frames of the shared SfM capture (two sequences of 20), 480×270
FRAME_SIZE = (480, 270)


def _noise_images(folder, n, size=(96, 64), seed=0, blank=False):
    from PIL import Image

    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for i in range(n):
        arr = np.full((size[1], size[0], 3), 128, np.uint8) if blank else \
            rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
        Image.fromarray(arr).save(folder / f"frame-{i:06d}.png")
    return folder


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """An orbit of 40 frames round the rich lab's middle at 480×270, two sequences of 20, with
    ground truth (and each sequence's frames as an MP4, ``walks``)."""
    from geoloss.scenes.writers import write_video

    tmp = tmp_path_factory.mktemp("pg")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("GEOLOSS_CACHE", str(tmp / "cache"))
        root = render_capture("uwa_lab_rich", n_sequences=2, frames=N_FRAMES // 2, kind="orbit",
                              camera_scale=1 / 4, workers=1)
    camera = capture_camera(root)
    frames = sorted(root.glob("seq-*/*.png"))
    walks = [write_video(tmp / f"walk{k}.mp4", (np.asarray(Image.open(f)) for f in frames
                                                 if f.parent.name == f"seq-{k:02d}"), fps=10.0)
             for k in (1, 2)]
    return {"root": root, "camera": camera, "gt": read_ground_truth(root), "walks": walks,
            "tmp": tmp}


@pytest.fixture(scope="module")
def sfm(rendered):
    work = rendered["tmp"] / "sfm"
    # the book's preset for its small frames; one thread: the same model on every run here
    opts = pg.preset("small-frames", camera=rendered["camera"].colmap_params(), num_threads=1)
    stats = pg.run_sfm(rendered["root"], work, options=opts)
    (work / "images").symlink_to(rendered["root"], target_is_directory=True)
    return {"dir": work, "stats": stats, **rendered}


# --- frames ------------------------------------------------------------------------------------------


def _video(path, n=23, size=(64, 48), blur_every=None):
    from scipy import ndimage

    from geoloss.scenes.writers import write_video

    rng = np.random.default_rng(0)
    base = rng.integers(0, 256, (size[1], size[0], 3)).astype(np.uint8)
    frames = []
    for i in range(n):
        img = np.roll(base, i, axis=1)
        if blur_every and i % blur_every == 0:
            img = ndimage.uniform_filter(img, size=(7, 7, 1))
        frames.append(img)
    return write_video(path, frames, fps=50.0)


def test_extract_frames_keeps_every_kth_frame(tmp_path):
    video = _video(tmp_path / "clip.mp4", n=23)
    out = pg.extract_frames(video, tmp_path / "frames", every=5)
    import pandas as pd

    log = pd.read_csv(out / "frames.csv")
    assert log["source_frame"].tolist() == [0, 5, 10, 15, 20]
    assert np.allclose(log["time_s"], np.array([0, 5, 10, 15, 20]) / 50.0)
    files = sorted(p.name for p in out.glob("*.png"))
    assert files == [f"frame-{i:06d}.png" for i in range(5)]
    # finished output is reused, not re-decoded
    (out / "frame-000000.png").unlink()
    assert pg.extract_frames(video, out, every=5) == out and not (out / "frame-000000.png").exists()


def test_extract_frames_sharpest_and_blur_rejection(tmp_path):
    video = _video(tmp_path / "clip.mp4", n=20, blur_every=2)  # even frames are blurred
    out = pg.extract_frames(video, tmp_path / "sharp", every=2, sharpest=True)
    import pandas as pd

    log = pd.read_csv(out / "frames.csv")
    assert (log["source_frame"] % 2 == 1).all() and len(log) == 10
    out2 = pg.extract_frames(video, tmp_path / "reject", every=1, min_sharpness_ratio=0.5)
    log2 = pd.read_csv(out2 / "frames.csv")
    assert log2.loc[log2["rejected"], "source_frame"].tolist() == list(range(0, 20, 2))
    assert len(list(out2.glob("*.png"))) == 10


# --- bad input -----------------------------------------------------------------------------------------


def test_unreadable_video_names_file_and_stage(tmp_path):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"this is not a video" * 10)
    with pytest.raises(DataError, match=r"broken\.mp4.*\[frames\]"):
        pg.extract_frames(bad, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_video_without_frames_names_file_and_stage(tmp_path):
    import av

    empty = tmp_path / "empty.mp4"
    with av.open(str(empty), mode="w") as container:  # a video stream without any frame
        stream = container.add_stream("libx264", rate=10)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        container.start_encoding()
    with pytest.raises(DataError, match=r"empty\.mp4.*\[frames\].*no (video stream|frames)"):
        pg.prepare_images([empty], tmp_path / "images")


def test_frames_of_different_sizes_name_the_image_and_stage(tmp_path):
    _noise_images(tmp_path / "a", 3, size=(96, 64))
    _noise_images(tmp_path / "b", 3, size=(80, 64))
    with pytest.raises(DataError, match=r"frame-000000\.png.*\[images\].*80x64"):
        pg.prepare_images([tmp_path / "a", tmp_path / "b"], tmp_path / "images")


@pytest.mark.colmap
def test_no_reconstruction_raises_and_caches_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("GEOLOSS_CACHE", str(tmp_path / "cache"))
    images = _noise_images(tmp_path / "noise" / "seq-01", 6)
    with pytest.raises(pg.SfmError, match=r"noise.*\[sfm/mapping\].*no model"):
        pg.reconstruct(tmp_path / "noise", pg.SfmOptions(max_features=500))
    assert not list((tmp_path / "cache" / "sfm").glob("*/.complete.json"))
    assert not list((tmp_path / "cache" / "sfm").iterdir())  # no partial entry left either
    # "record" keeps the finished outcome (not a model) with its reason
    folder = pg.reconstruct(images.parent, pg.SfmOptions(max_features=500), on_failure="record")
    stats = pg.SfmStats.read(folder)
    assert stats.n_models == 0 and "no model" in stats.failure
    with pytest.raises(pg.SfmError, match=r"\[model\]"):
        pg.load_model(folder)


@pytest.mark.colmap
@pytest.mark.slow
def test_sequence_that_never_registers_is_named(rendered, tmp_path):
    root = tmp_path / "root"
    (root / "seq-01").mkdir(parents=True)
    for f in sorted((rendered["root"] / "seq-01").glob("*.png"))[:14]:
        shutil.copy(f, root / "seq-01" / f.name)
    _noise_images(root / "seq-02", 4, size=FRAME_SIZE)
    opts = pg.preset("small-frames", camera=rendered["camera"].colmap_params(), max_features=1024,
                     num_threads=1)
    with pytest.raises(pg.SfmError, match=r"root.*\[sfm/mapping\].*sequence seq-02"), \
            pytest.warns(UserWarning, match="registered"):
        pg.run_sfm(root, tmp_path / "work", options=opts)


def test_missing_input_is_named(tmp_path):
    with pytest.raises(DataError, match=r"nowhere.*\[images\] does not exist"):
        pg.prepare_images([tmp_path / "nowhere"], tmp_path / "images")
    with pytest.raises(DataError, match=r"\[sfm/extract\]"):
        pg.run_sfm(tmp_path, tmp_path / "work")


# --- the SfM run and its statistics ---------------------------------------------------------------------


@pytest.mark.colmap
@pytest.mark.slow
def test_sfm_statistics_match_the_database_and_model(sfm):
    import pycolmap

    st, work = sfm["stats"], sfm["dir"]
    # the capture's margin (module docstring) makes a full registration a precondition
    assert st.n_images == N_FRAMES and st.n_registered == N_FRAMES, \
        f"precondition: every frame registers in one model ({st.n_registered}/{st.n_images}, models {st.model_sizes})"
    assert st.registered_per_sequence == {"seq-01": (N_FRAMES // 2,) * 2, "seq-02": (N_FRAMES // 2,) * 2}
    db = pycolmap.Database.open(str(work / "database.db"))
    try:
        assert st.mean_keypoints == pytest.approx(db.num_keypoints() / db.num_images())
        _, inliers = db.read_two_view_geometry_num_inliers()
        good = [n for n in inliers if n >= 15]
        # num_verified_image_pairs would also count pairs that failed verification
        assert st.n_matched_pairs == len(good) <= db.num_verified_image_pairs()
        assert st.mean_matches_per_pair == pytest.approx(np.mean(good))
        assert st.n_tried_pairs == db.num_matched_image_pairs() == N_FRAMES * (N_FRAMES - 1) // 2
        _, raw = db.read_num_matches()
        assert st.n_raw_pairs == sum(n > 0 for n in raw) <= st.n_tried_pairs
    finally:
        db.close()
    rec = pg.load_model(work)
    assert rec.num_reg_images() == st.n_registered and rec.num_points3D() == st.n_points3D > 300
    obs = sum(p.track.length() for p in rec.points3D.values())
    assert st.mean_track_length == pytest.approx(obs / st.n_points3D) and st.mean_track_length > 2
    assert 0 < st.mean_reprojection_error < 1.5
    assert pg.SfmStats.read(work) == st
    assert "Feature extraction" in (work / "colmap.log").read_text() or \
        (work / "colmap.log").stat().st_size > 200
    table = sfm_results_table({"3": ("rich", st), "2": ("plain", None)})
    assert table.loc[0, "reg. img. (thesis)"] == 3228 and math.isnan(table.loc[1, "points"])


@pytest.mark.colmap
@pytest.mark.slow
def test_sfm_labels_match_ground_truth_after_sim3(sfm):
    rec = pg.load_model(sfm["dir"])
    errors = pg.label_accuracy(rec, sfm["gt"])
    summary = pg.accuracy_summary(errors)
    assert len(errors) == N_FRAMES
    # the margin runs' worst medians: 0.23 cm / 0.11° (module docstring)
    assert summary["median_position_cm_registered"] < 3.0
    assert summary["median_rotation_deg_registered"] < 1.0
    assert (~errors["registered"] == np.isinf(errors["position_error_m"])).all()


# --- alignment -------------------------------------------------------------------------------------------


def _random_sim(rng):
    from scipy.spatial.transform import Rotation

    return geometry.Sim3(float(rng.uniform(0.2, 5)), Rotation.random(random_state=1).as_matrix(),
                         rng.normal(0, 3, 3))


def test_sim3_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    sim = _random_sim(rng)
    p = rng.normal(0, 1, (30, 3)) * [1.0, 0.05, 0.02]  # a short, nearly straight path
    q = geometry.canonical_quat(rng.normal(0, 1, (30, 4)))
    p2, q2 = sim.apply_poses(p, q)
    for use_rotations in (True, False):
        est = geometry.sim3_from_poses(p, q, p2, q2, use_rotations=use_rotations)
        assert est.s == pytest.approx(sim.s, rel=1e-9)
        assert np.allclose(est.R, sim.R, atol=1e-8) and np.allclose(est.t, sim.t, atol=1e-8)


def test_consensus_alignment_ignores_a_flipped_block():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(3)
    sim = _random_sim(rng)
    p = rng.uniform(-2, 2, (40, 3))
    q = geometry.canonical_quat(rng.normal(0, 1, (40, 4)))
    p_dst, q_dst = sim.apply_poses(p, q)
    # SfM registered a run of 12 frames nearly upside down and 40 cm off (seen on synthetic video)
    flip = geometry.Sim3(1.0, Rotation.from_euler("x", 175, degrees=True).as_matrix(), np.array([0.4, 0, 0]))
    p_src, q_src = p.copy(), q.copy()
    p_src[:12], q_src[:12] = flip.apply_poses(p[:12], q[:12])
    est, mask = geometry.consensus_sim3(p_src, q_src, p_dst, q_dst)
    assert mask[12:].all() and not mask[:12].any()
    assert est.s == pytest.approx(sim.s, rel=1e-9)
    assert np.allclose(est.R, sim.R, atol=1e-8) and np.allclose(est.t, sim.t, atol=1e-8)
    least_squares = geometry.sim3_from_poses(p_src, q_src, p_dst, q_dst)
    assert not np.allclose(least_squares.R, sim.R, atol=1e-2)  # what the consensus is for


def test_sequential_pairs_stay_in_sequence_and_add_loop_closures():
    names = [f"seq-0{s}/frame-{i:06d}.png" for s in (1, 2) for i in range(6)]
    plain = pg.sequential_pairs(names, overlap=2)
    assert (0, 1) in plain and (0, 2) in plain and (0, 3) not in plain
    assert all(names[i][:6] == names[j][:6] for i, j in plain)
    assert len(plain) == 2 * 9  # 6 frames with the next 2: 2+2+2+2+1 pairs per sequence
    rng = np.random.default_rng(0)
    base = rng.normal(size=(6, 16))
    desc = np.r_[base, base + 0.01 * rng.normal(size=(6, 16))]  # frame k of seq-02 looks like k of seq-01
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    loops = set(pg.sequential_pairs(names, 2, desc, loop_k=1)) - set(plain)
    assert loops == {(k, 6 + k) for k in range(6)}
    with pytest.raises(ValueError, match="mapper"):
        pg.SfmOptions(mapper="hierarchical")


@pytest.mark.colmap
@pytest.mark.slow
def test_gravity_and_metric_scale_on_a_real_model(sfm):
    """On the rendered room (floor at y = 0, y up): the floor the model finds is the true floor
    (within 2°; the margin runs: ≤ 0.21°), and the scale from the camera height (within 10 %; the
    margin runs: ≤ 1 %) or from one known distance (within 5 %) is the true scale."""
    rec = pg.load_model(sfm["dir"])
    truth = pg.align_to_ground_truth(rec, sfm["gt"])
    gravity, info = pg.gravity_alignment(rec)
    rest = truth.R @ gravity.R.T  # what is left after gravity alignment: a turn about y
    assert np.degrees(np.arccos(np.clip((rest @ [0.0, 1.0, 0.0])[1], -1, 1))) < 2.0
    names, p, _ = pg.camera_poses(rec)
    gt = sfm["gt"].loc[names]
    height = float(np.median(gt["py"]))
    assert info["camera_height"] * truth.s == pytest.approx(height, rel=0.1)
    metric = pg.scale_from_camera_height(rec, height, gravity)
    assert metric.s == pytest.approx(truth.s, rel=0.1)
    # a tape measure between the two cameras farthest apart: a 1 cm label error is then < 1 %
    true_p = gt[["px", "py", "pz"]].to_numpy(float)
    gaps = np.linalg.norm(true_p[:, None] - true_p[None], axis=2)
    i, j = np.unravel_index(np.argmax(gaps), gaps.shape)
    a, b, distance = names[i], names[j], float(gaps[i, j])
    assert distance > 0.8
    assert pg.scale_from_distance(rec, a, b, distance).s == pytest.approx(truth.s, rel=0.05)
    with pytest.raises(GeolossError, match="not registered"):
        pg.scale_from_distance(rec, a, "seq-09/nothing.png", 1.0)


def test_gravity_alignment_finds_the_floor():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(1)
    floor = np.c_[rng.uniform(-2, 2, 400), np.zeros(400), rng.uniform(-2, 2, 400)]
    wall = np.c_[rng.uniform(-2, 2, 300), rng.uniform(0, 2.5, 300), np.full(300, 2.0)]
    table = np.c_[rng.uniform(-0.5, 0.5, 100), np.full(100, 0.75), rng.uniform(-0.5, 0.5, 100)]
    pts = np.r_[floor, wall, table]
    cams = np.c_[rng.uniform(-1, 1, 20), rng.uniform(1.4, 1.6, 20), rng.uniform(-1, 1, 20)]
    yaw = rng.uniform(-np.pi, np.pi, 20)
    q = geometry.yaw_pitch_quat(yaw, np.radians(rng.uniform(-15, 15, 20)))
    # an arbitrary SfM frame: rotated, scaled, shifted
    tilt = geometry.Sim3(0.37, Rotation.from_euler("xyz", [30, -50, 80], degrees=True).as_matrix(),
                         np.array([1.0, -2.0, 3.0]))
    pm, qm = tilt.apply_poses(cams, q)
    sim, info = pg.gravity_from_points(tilt.apply_points(pts), pm, qm)
    up = sim.R @ tilt.R @ [0.0, 1.0, 0.0]
    assert np.degrees(np.arccos(up[1])) < 0.5
    assert info["camera_height"] == pytest.approx(1.5 * 0.37, rel=0.05)
    metric = pg.scale_from_camera_height(pm, 1.5, sim)
    assert metric.s == pytest.approx(1 / 0.37, rel=0.05)


@pytest.mark.colmap
@pytest.mark.slow
def test_export_round_trip_through_read_dataset(sfm, tmp_path):
    rec = pg.load_model(sfm["dir"])
    sim = pg.align_to_ground_truth(rec, sfm["gt"])
    out = pg.export_7scenes(sfm["dir"], tmp_path / "export", sim=sim, test_sequences=["seq-02"])
    table = datasets.read_dataset(out)
    assert set(table["split"]) == {"train", "test"}
    assert set(table.loc[table["split"] == "test", "sequence"]) == {"seq-02"}
    assert len(table) == rec.num_reg_images()
    names, p, q = pg.camera_poses(rec)
    p2, q2 = sim.apply_poses(p, q)
    meta = json.loads((out / "export.json").read_text())
    assert meta["sequences"] == {"seq-01": "seq-01", "seq-02": "seq-02"}
    first = table.sort_values("image").iloc[0]
    i = sorted(range(len(names)), key=lambda k: names[k])[0]
    assert np.allclose(first[["px", "py", "pz"]].to_numpy(float), p2[i], atol=1e-6)
    assert geometry.rotation_error_deg(first[["qw", "qx", "qy", "qz"]].to_numpy(float), q2[i]) < 1e-4
    with pytest.raises(GeolossError, match=r"\[export\]"):
        pg.export_7scenes(sfm["dir"], tmp_path / "bad", test_sequences=["seq-01", "seq-02"])


@pytest.mark.colmap
@pytest.mark.slow
def test_point_cloud_and_dense_fallback(sfm, tmp_path, capsys):
    ply = pg.export_point_cloud(sfm["dir"], tmp_path / "sparse.ply")
    head = ply.read_bytes()[:200]
    assert head.startswith(b"ply") and f"element vertex {sfm['stats'].n_points3D}".encode() in head
    import pycolmap

    if not pycolmap.has_cuda:
        assert pg.dense_reconstruction(sfm["dir"]) is None
        assert "no CUDA" in capsys.readouterr().out


# --- localiser -------------------------------------------------------------------------------------------


@pytest.mark.colmap
@pytest.mark.slow
def test_localizer_on_a_model_image_and_a_failure(sfm):
    rec = pg.load_model(sfm["dir"])
    sim = pg.align_to_ground_truth(rec, sfm["gt"])
    loc = pg.StructureLocalizer(sfm["dir"], sim=sim)
    names = ["seq-01/frame-000005.png", "seq-02/frame-000010.png"]
    import pandas as pd

    table = sfm["gt"].loc[names].reset_index()
    table["image"] = [str(sfm["root"] / nm) for nm in names]
    blank = sfm["tmp"] / "blank"
    _noise_images(blank, 1, size=FRAME_SIZE, blank=True)
    fail_row = table.iloc[[0]].copy()
    fail_row["image"] = str(blank / "frame-000000.png")
    res = loc.evaluate(pd.concat([table, fail_row], ignore_index=True))
    assert not res["failed"][:2].any()
    assert (res["position_error_m"][:2] < 0.05).all() and (res["rotation_error_deg"][:2] < 2).all()
    assert res["failed"][2] and math.isinf(res["position_error_m"][2]) and math.isinf(res["rotation_error_deg"][2])


def _build_localizer(sfm_dir: str) -> None:
    pg.StructureLocalizer(sfm_dir)


def test_localizers_of_one_model_in_two_processes_open_its_database_one_at_a_time(sfm):
    """Chapter 3.3's drives build a SIFT + PnP localiser from one SfM run in two processes at
    once; COLMAP's database open takes SQLite's write lock, so the second failed ("database is
    locked"). While the database's lock is held here, another process building a localiser
    waits, and builds it once the lock is released (without the lock it would not wait)."""
    import fcntl
    import multiprocessing as mp
    import time

    from geoloss.photogrammetry.localize import database_lock

    with open(database_lock(sfm["dir"] / "database.db"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        child = mp.get_context("spawn").Process(target=_build_localizer, args=(str(sfm["dir"]),))
        child.start()
        time.sleep(8.0)  # the child's start (imports) and its wait at the lock
        assert child.is_alive() and child.exitcode is None
    child.join(120)
    assert child.exitcode == 0


def test_a_map_at_known_poses_keeps_them_and_localises_the_held_out_frames(rendered, tmp_path):
    # every other frame of the orbit builds the map at its true pose; the others are queries.
    # The tolerances (5 cm, 1°) are ten times the worst label error of a full SfM of this
    # capture (module docstring): PnP against points triangulated from exact poses does better,
    # and a wrong map (another frame's pose, a mirrored point set) misses by decimetres.
    import pandas as pd

    gt = rendered["gt"].reset_index()  # image: the frame's name under the capture root
    gt["image"] = [str(rendered["root"] / nm) for nm in gt["image"]]
    train, test = gt.iloc[::2], gt.iloc[1::2]
    camera = rendered["camera"].colmap_params()
    stats = pg.triangulate_known_poses(train, rendered["root"], tmp_path / "map", camera,
                                       pg.MapOptions(num_threads=1))
    assert stats["n_images"] == len(train) and stats["n_points3D"] > 500
    assert stats["mean_reprojection_error"] < 1.0  # px: the true poses fit the matches
    model = pg.load_model(tmp_path / "map")
    for image in model.images.values():
        p, q = geometry.from_rigid3d(image.cam_from_world())
        row = train[train["image"].str.endswith(image.name)].iloc[0]
        assert np.allclose(p, row[["px", "py", "pz"]].to_numpy(float), atol=1e-6)
        assert geometry.rotation_error_deg(q, row[["qw", "qx", "qy", "qz"]].to_numpy(float)) < 1e-4
    located = pg.StructureLocalizer(tmp_path / "map").evaluate(pd.DataFrame(test))
    assert not located["failed"].any()
    assert located["position_error_m"].max() < 0.05 and located["rotation_error_deg"].max() < 1.0
    with pytest.raises(DataError, match="not under the dataset folder"):
        pg.triangulate_known_poses(train, tmp_path, tmp_path / "other", camera)


def test_a_dataset_without_intrinsics_is_named(tmp_path):
    with pytest.raises(DataError, match="no camera intrinsics") as err:
        pg.dataset_camera(tmp_path)
    assert str(tmp_path) in str(err.value)


# --- command line ----------------------------------------------------------------------------------------


def test_cli_parser():
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    pg_cli.add_subcommand(sub)
    args = parser.parse_args(["sfm", "a.mp4", "folder", "--out", "o", "--matcher", "retrieval",
                              "--camera", "PINHOLE:500,500,320,240"])
    assert args.inputs == ["a.mp4", "folder"] and args.matcher == "retrieval"
    assert pg_cli._parse_camera(args.camera) == ("PINHOLE", (500.0, 500.0, 320.0, 240.0))
    with pytest.raises(GeolossError, match="--camera"):
        pg_cli._parse_camera("PINHOLE:a,b")


@pytest.mark.colmap
@pytest.mark.slow
def test_cli_sfm_on_rendered_videos_exports_a_metric_gravity_aligned_training_set(rendered, tmp_path, capsys):
    """``geoloss sfm WALK1.mp4 WALK2.mp4 --out DIR --export DATASET --camera-height M`` end to
    end, the README's recipe: frames from each MP4 (one sequence each), SIFT, matching, mapping,
    statistics, the point cloud, then the export — labels in metres with the floor at y = 0 (the
    rendered room's own frame up to a turn about y). One SfM run serves both halves (each is
    40 s of this file's time)."""
    from geoloss import cli

    model, params = rendered["camera"].colmap_params()
    out, dataset = tmp_path / "out", tmp_path / "dataset"
    gt = rendered["gt"]
    height = float(np.median(gt["py"]))
    rc = cli.main(["sfm", *map(str, rendered["walks"]), "--out", str(out), "--every", "1", "--threads", "1",
                   "--camera", f"{model}:{','.join(f'{v:.6f}' for v in params)}",
                   "--max-features", "2048", "--ply", "--export", str(dataset), "--camera-height", f"{height:.4f}"])
    assert rc == 0
    printed = capsys.readouterr().out
    stats = pg.SfmStats.read(out)
    # through H.264 the capture still registers 40/40, its weakest frame with 915 points
    # (benchmarks/sfm_margin.py --runs mp4, the 40 frames as one MP4; here two of 20): a full
    # registration is a precondition here too
    assert stats.n_images == N_FRAMES and stats.n_registered == N_FRAMES, \
        f"precondition: every frame registers ({stats.n_registered}/{stats.n_images})"
    assert f'"n_registered": {stats.n_registered}' in printed and (out / "sparse.ply").is_file()
    truth = gt.reset_index()
    # seq-01/frame-000007.png came from walk1.mp4 as its 8th frame: walk1/frame-000007.png
    truth["image"] = [f"walk{int(n.split('/')[0][4:])}/{n.split('/')[1]}" for n in gt.index]
    errors = pg.label_accuracy(pg.load_model(out), truth.set_index("image"))
    assert errors["registered"].sum() == stats.n_registered  # frames are named as their source
    assert pg.accuracy_summary(errors)["median_position_cm_registered"] < 3.0  # the margin run: 0.18 cm
    assert (out / "images" / "walk1" / "frames.csv").is_file()

    # the export: the last walk is the test split, the labels metric and gravity-aligned
    table = datasets.read_dataset(dataset)
    assert set(table["split"]) == {"train", "test"} and len(table) == stats.n_registered
    assert set(json.loads((dataset / "export.json").read_text())["sequences"]) == {"walk1", "walk2"}
    p = table.sort_values("image")[["px", "py", "pz"]].to_numpy(float)
    assert float(np.median(p[:, 1])) == pytest.approx(height, rel=0.01)  # by construction
    true_p = gt.sort_index()[["px", "py", "pz"]].to_numpy(float)
    half = N_FRAMES // 2
    length = np.linalg.norm(np.diff(p[:half], axis=0), axis=1).sum()
    true_length = np.linalg.norm(np.diff(true_p[:half], axis=0), axis=1).sum()
    # the camera-height scale: within 1 % in the margin runs (module docstring)
    assert length == pytest.approx(true_length, rel=0.1)
    assert "scale" in printed
    with pytest.raises(DataError, match="exists"):
        pg.export_training_set(out, dataset)
