"""Tests of geoloss.datasets: readers/writers, validation, the torch dataset and its cache, fetch."""

from __future__ import annotations

import functools
import hashlib
import io
import os
import tempfile
import threading
import zipfile
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import PIL.Image
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from geoloss import datasets as ds
from geoloss import geometry
from geoloss.errors import DataError

from conftest import tiny_pose as pose
from conftest import tiny_rgb, write_tiny_scene

W, H = 32, 24  # test images are W×H
N_FRAMES = 4  # per sequence


def rgb_image(seed: int, w: int = W, h: int = H) -> np.ndarray:
    return tiny_rgb(seed, w, h)


def write_scene(root: Path, depth_seq: int = 1) -> dict[tuple[int, int], tuple]:
    """A 7Scenes scene: sequences 1 (train) and 2 (test), 4 frames each; depth for one sequence."""
    return write_tiny_scene(root, N_FRAMES, (W, H), depth_seq=depth_seq)


@pytest.fixture
def scene(tmp_path: Path) -> tuple[Path, dict]:
    root = tmp_path / "data" / "7scenes" / "chess"
    return root, write_scene(root)


def frame(root: Path, seq: int, i: int, kind: str) -> Path:
    return root / f"seq-{seq:02d}" / f"frame-{i:06d}.{kind}"


# --- 7Scenes -----------------------------------------------------------------------------------


def test_read_7scenes_roundtrip(scene):
    root, poses = scene
    table = ds.read_7scenes(root)
    assert list(table.columns) == list(ds.TABLE_COLUMNS)
    assert len(table) == 2 * N_FRAMES
    assert table["split"].tolist() == ["train"] * N_FRAMES + ["test"] * N_FRAMES
    assert table["sequence"].tolist() == ["seq-01"] * N_FRAMES + ["seq-02"] * N_FRAMES
    assert table["image"].iloc[5] == str(frame(root, 2, 1, "color.png").absolute())
    assert all(os.path.isabs(x) for x in table["image"])
    assert table["depth"].iloc[0] == str(frame(root, 1, 0, "depth.png").absolute())
    assert table["depth"].iloc[N_FRAMES] is None
    assert table.attrs["image_size"] == (W, H)
    p, q = ds.poses_of(table)
    assert p.shape == (8, 3) and q.shape == (8, 4)
    p_ref = np.array([poses[s, i][0] for s in (1, 2) for i in range(N_FRAMES)])
    q_ref = np.array([poses[s, i][1] for s in (1, 2) for i in range(N_FRAMES)])
    np.testing.assert_allclose(p, p_ref, atol=1e-8)
    assert geometry.rotation_error_deg(q, q_ref).max() < 1e-4


def test_pose_file_is_camera_to_world(tmp_path):
    # 90° about y: the camera looks along world +x; its centre is at (1, 2, 3).
    q = Rotation.from_euler("y", 90, degrees=True).as_quat(scalar_first=True)
    ds.write_7scenes_frame(tmp_path, 1, 0, rgb_image(0), np.array([1.0, 2.0, 3.0]), q)
    T = np.loadtxt(frame(tmp_path, 1, 0, "pose.txt"))
    np.testing.assert_allclose(T[:3, 3], [1, 2, 3], atol=1e-9)
    np.testing.assert_allclose(T[:3, 2], [1, 0, 0], atol=1e-9)  # camera +z in the world
    np.testing.assert_allclose(T[3], [0, 0, 0, 1])


@settings(max_examples=30, deadline=None, derandomize=True, database=None)
@given(
    p=st.lists(st.floats(-100, 100, allow_nan=False), min_size=3, max_size=3),
    q=st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
        lambda v: np.linalg.norm(v) > 0.1),
)
def test_7scenes_pose_roundtrip_property(p, q):
    with tempfile.TemporaryDirectory() as d:
        ds.write_7scenes_frame(d, 3, 7, rgb_image(0, 4, 3), np.array(p), np.array(q))
        p2, q2 = geometry.from_7scenes(ds.read_7scenes_pose(frame(Path(d), 3, 7, "pose.txt")))
    np.testing.assert_allclose(p2, p, atol=1e-6)
    assert geometry.rotation_error_deg(q2, np.array(q)) < 1e-4


def test_depth_png_roundtrip(tmp_path):
    depth = np.full((H, W), 2.345)
    depth[0, 0] = np.nan
    depth[0, 1] = -1.0
    depth[0, 2] = 70.0  # beyond uint16 millimetres
    depth[0, 3] = np.inf
    ds.write_7scenes_frame(tmp_path, 1, 0, rgb_image(0), np.zeros(3), np.array([1.0, 0, 0, 0]),
                           depth_m=depth)
    path = frame(tmp_path, 1, 0, "depth.png")
    raw = np.asarray(PIL.Image.open(path))
    assert raw.dtype == np.uint16 and raw[1, 1] == 2345 and raw[0, 0] == 65535
    d = ds.read_depth(path)
    assert np.isnan(d[0, :4]).all()
    np.testing.assert_allclose(d[1:], 2.345, atol=1e-6)


def test_writers_reject_bad_input(tmp_path):
    with pytest.raises(ValueError, match="uint8"):
        ds.write_7scenes_frame(tmp_path, 1, 0, np.zeros((H, W, 3)), np.zeros(3),
                               np.array([1.0, 0, 0, 0]))
    with pytest.raises(ValueError, match="both splits"):
        ds.write_7scenes_splits(tmp_path, train=[1], test=[])
    with pytest.raises(ValueError, match="two splits"):
        ds.write_7scenes_splits(tmp_path, train=[1, 2], test=[2])
    assert not any(tmp_path.iterdir())


# --- validation, one test each -------------------------------------------------------------------


def test_missing_image(scene):
    root, _ = scene
    img = frame(root, 2, 1, "color.png")
    img.unlink()
    with pytest.raises(DataError) as err:
        ds.read_7scenes(root)
    assert str(img) in str(err.value)


def test_missing_image_cambridge_names_file_and_line(tmp_path):
    txt = write_cambridge_by_hand(tmp_path)
    (tmp_path / "seq2" / "frame00001.png").unlink()
    with pytest.raises(DataError) as err:
        ds.read_cambridge(tmp_path)
    msg = str(err.value)
    assert msg.startswith(f"{txt['test']}:4: ") and "frame00001.png" in msg


def test_corrupt_png(scene):
    root, _ = scene
    img = frame(root, 1, 2, "color.png")
    img.write_bytes(b"this is not a PNG file")
    with pytest.raises(DataError, match="corrupt") as err:
        ds.read_7scenes(root)
    assert str(img) in str(err.value)


def test_truncated_png_needs_decode(scene):
    root, _ = scene
    img = frame(root, 1, 2, "color.png")
    img.write_bytes(img.read_bytes()[:600])  # the header survives, the pixel data does not
    assert len(ds.read_7scenes(root)) == 2 * N_FRAMES  # a header check cannot see it
    with pytest.raises(DataError, match="corrupt") as err:
        ds.read_7scenes(root, decode=True)
    assert str(img) in str(err.value)


def test_wrong_shape_pose(scene):
    root, _ = scene
    pose_path = frame(root, 1, 1, "pose.txt")
    lines = pose_path.read_text().splitlines()
    pose_path.write_text("\n".join(lines[:3]) + "\n")  # 3×4
    with pytest.raises(DataError, match="4x4") as err:
        ds.read_7scenes(root)
    assert str(err.value).startswith(f"{pose_path}:3: ")
    pose_path.write_text("\n".join([lines[0], "1 2 3", *lines[2:]]) + "\n")  # a short row
    with pytest.raises(DataError, match="4 numbers") as err:
        ds.read_7scenes(root)
    assert str(err.value).startswith(f"{pose_path}:2: ")


def test_nan_or_inf_pose(scene, tmp_path):
    root, _ = scene
    pose_path = frame(root, 2, 3, "pose.txt")
    lines = pose_path.read_text().splitlines()
    lines[1] = "0 1 nan 0"
    pose_path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match="NaN") as err:
        ds.read_7scenes(root)
    assert str(err.value).startswith(f"{pose_path}:2: ")
    cam = tmp_path / "cam"
    txt = write_cambridge_by_hand(cam, bad_line="seq1/frame00000.png 1 inf 3 1 0 0 0")
    with pytest.raises(DataError, match="NaN or inf") as err:
        ds.read_cambridge(cam)
    assert str(err.value).startswith(f"{txt['train']}:4: ")


def test_non_orthonormal_rotation(scene):
    root, _ = scene
    pose_path = frame(root, 1, 3, "pose.txt")
    T = np.loadtxt(pose_path)
    T[:3, :3] *= 1.1
    np.savetxt(pose_path, T)
    with pytest.raises(DataError, match="orthonormal") as err:
        ds.read_7scenes(root)
    assert str(err.value).startswith(f"{pose_path}:1: ")


def test_empty_split(scene, tmp_path):
    root, _ = scene
    (root / "TestSplit.txt").write_text("\n")
    with pytest.raises(DataError, match="empty") as err:
        ds.read_7scenes(root)
    assert str(root / "TestSplit.txt") in str(err.value)
    cam = tmp_path / "cam"
    txt = write_cambridge_by_hand(cam)
    txt["test"].write_text("Visual Landmark Dataset V1\nImageFile, Camera Position\n\n")
    with pytest.raises(DataError, match="empty") as err:
        ds.read_cambridge(cam)
    assert str(txt["test"]) in str(err.value)


def test_mixed_image_sizes(scene):
    root, _ = scene
    img = frame(root, 2, 0, "color.png")
    PIL.Image.fromarray(rgb_image(0, W - 2, H)).save(img)
    with pytest.raises(DataError, match="same size") as err:
        ds.read_7scenes(root)
    assert str(err.value).startswith(f"{img}: ")


def test_split_names_missing_sequence(scene):
    root, _ = scene
    split = root / "TrainSplit.txt"
    split.write_text("sequence1\nsequence7\n")
    with pytest.raises(DataError, match="seq-07") as err:
        ds.read_7scenes(root)
    assert str(err.value).startswith(f"{split}:2: ")
    split.write_text("sequence1\nnonsense\n")
    with pytest.raises(DataError, match="nonsense") as err:
        ds.read_7scenes(root)
    assert str(err.value).startswith(f"{split}:2: ")


# --- command line ----------------------------------------------------------------------------------


def test_cli_check_bad_scene(scene, capsys):
    from geoloss.cli import main

    root, _ = scene
    pose_path = frame(root, 1, 0, "pose.txt")
    pose_path.write_text("1 0 0\n")
    assert main(["datasets", "check", str(root)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("geoloss: error: ") and f"{pose_path}:1:" in err[0]


def test_cli_check_and_list(scene, capsys):
    from geoloss.cli import main

    root, _ = scene
    assert main(["datasets", "check", str(root)]) == 0
    out = capsys.readouterr().out
    assert "7scenes" in out and "8 frames (train 4, test 4)" in out and "32x24" in out
    assert main(["datasets", "list", "--root", str(root.parents[1])]) == 0
    out = capsys.readouterr().out
    assert "chess" in out and "7scenes" in out


# --- Cambridge -----------------------------------------------------------------------------------


def write_cambridge_by_hand(root: Path, bad_line: str | None = None) -> dict[str, Path]:
    """A Cambridge scene with a known pose: W P Q R = 30° about y, world-to-camera."""
    for seq in (1, 2):
        for i in range(2):
            path = root / f"seq{seq}" / f"frame{i:05d}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            PIL.Image.fromarray(rgb_image(seq + i)).save(path)
    c, s = np.cos(np.radians(15)), np.sin(np.radians(15))
    head = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n"
    rows = {
        "train": [bad_line or f"seq1/frame00000.png 1 2 3 {c} 0 {s} 0",
                  "seq1/frame00001.png 4 5 6 1 0 0 0"],
        "test": ["seq2/frame00001.png 7 8 9 1 0 0 0", "seq2/frame00000.png 0 0 0 1 0 0 0"],
    }
    out = {}
    for split, lines in rows.items():
        out[split] = root / f"dataset_{split}.txt"
        out[split].write_text(head + "\n".join(lines) + "\n")
    return out


def test_read_cambridge_convention(tmp_path):
    write_cambridge_by_hand(tmp_path)
    table = ds.read_cambridge(tmp_path)
    assert table["split"].tolist() == ["train", "train", "test", "test"]
    assert table["sequence"].tolist() == ["seq1", "seq1", "seq2", "seq2"]
    assert table["image"].iloc[2] == str((tmp_path / "seq2" / "frame00001.png").absolute())
    p, q = ds.poses_of(table)
    np.testing.assert_allclose(p[0], [1, 2, 3])
    # camera-to-world = inverse of the file's world-to-camera rotation: -30° about y
    q_ref = Rotation.from_euler("y", -30, degrees=True).as_quat(scalar_first=True)
    assert geometry.rotation_error_deg(q[0], q_ref) < 1e-4
    assert table["depth"].isna().all()


def test_cambridge_write_read_roundtrip(scene, tmp_path):
    root, _ = scene
    table = ds.read_7scenes(root)
    out = tmp_path / "cambridge" / "Fake"
    ds.write_cambridge(out, table)
    lines = (out / "dataset_train.txt").read_text().splitlines()
    assert len(lines) == 3 + N_FRAMES and lines[3].startswith("seq-01/frame-000000.color.png ")
    back = ds.read_cambridge(out)
    assert back["sequence"].tolist() == table["sequence"].tolist()
    assert back["split"].tolist() == table["split"].tolist()
    assert back["image"].iloc[0] == str((out / "seq-01" / "frame-000000.color.png").absolute())
    p0, q0 = ds.poses_of(table)
    p1, q1 = ds.poses_of(back)
    np.testing.assert_allclose(p1, p0, atol=1e-8)
    assert geometry.rotation_error_deg(q1, q0).max() < 1e-4
    before = sorted(p.relative_to(out) for p in out.rglob("*.png"))
    ds.write_cambridge(out, back)  # images already under the root: referenced, not copied
    assert sorted(p.relative_to(out) for p in out.rglob("*.png")) == before
    again = (out / "dataset_test.txt").read_text().splitlines()
    assert [ln.split()[0] for ln in again[3:]] == [
        f"seq-02/frame-{i:06d}.color.png" for i in range(N_FRAMES)]


# --- COLMAP ----------------------------------------------------------------------------------------


def colmap_project(root: Path, n: int = 5) -> list[tuple[np.ndarray, np.ndarray]]:
    """Images + a hand-written text model ``sparse/0`` of ``n`` known poses (via to_colmap)."""
    model = root / "sparse" / "0"
    model.mkdir(parents=True)
    (model / "cameras.txt").write_text(f"# cameras\n1 PINHOLE {W} {H} 30 30 16 12\n")
    lines = ["# images"]
    poses = []
    for i in range(n):
        p, q = pose(1, i)
        qvec, tvec = geometry.to_colmap(p, q)
        name = f"cam{i % 2}/img{i:03d}.png"
        path = root / "images" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        PIL.Image.fromarray(rgb_image(i)).save(path)
        lines += [" ".join(map(str, [i + 1, *qvec, *tvec, 1, name])), ""]
        poses.append((p, q))
    (model / "images.txt").write_text("\n".join(lines) + "\n")
    (model / "points3D.txt").write_text("")
    return poses


def test_read_colmap_text_model(tmp_path):
    poses = colmap_project(tmp_path)
    table = ds.read_colmap(tmp_path / "sparse" / "0", tmp_path / "images", split="test")
    assert len(table) == 5 and (table["split"] == "test").all()
    assert table["sequence"].tolist() == ["cam0", "cam0", "cam0", "cam1", "cam1"]  # sorted names
    by_name = {Path(img).name: i for i, img in enumerate(table["image"])}
    p, q = ds.poses_of(table)
    for i, (p_ref, q_ref) in enumerate(poses):
        j = by_name[f"img{i:03d}.png"]
        np.testing.assert_allclose(p[j], p_ref, atol=1e-9)
        assert geometry.rotation_error_deg(q[j], q_ref) < 1e-4
    auto = ds.read_dataset(tmp_path)  # project folder with sparse/ and images/
    assert auto.attrs["layout"] == "colmap" and len(auto) == 5


def test_read_colmap_pycolmap_model(tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera.create_from_model_name(1, "PINHOLE", 30.0, W, H))
    poses = []
    for i in range(4):
        p, q = pose(2, i)
        qvec, tvec = geometry.to_colmap(p, q)
        xyzw = np.r_[qvec[1:], qvec[0]]  # pycolmap's Rotation3d takes (x, y, z, w)
        image = pycolmap.Image(name=f"img{i}.png", camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(
            image, pycolmap.Rigid3d(pycolmap.Rotation3d(xyzw), np.asarray(tvec)))
        PIL.Image.fromarray(rgb_image(i)).save(tmp_path / f"img{i}.png")
        # independent check of the convention: COLMAP's own camera centre is p
        np.testing.assert_allclose(rec.images[i + 1].projection_center(), p, atol=1e-9)
        poses.append((p, q))
    model = tmp_path / "model"
    model.mkdir()
    rec.write(str(model))  # binary
    table = ds.read_colmap(model, tmp_path, split={f"img{i}.png": "train" if i < 3 else "test"
                                                   for i in range(4)})
    assert table["split"].tolist() == ["train"] * 3 + ["test"]
    assert table["sequence"].tolist() == [""] * 4
    p, q = ds.poses_of(table)
    for i, (p_ref, q_ref) in enumerate(poses):
        np.testing.assert_allclose(p[i], p_ref, atol=1e-9)
        assert geometry.rotation_error_deg(q[i], q_ref) < 1e-4


def test_read_colmap_errors(tmp_path):
    colmap_project(tmp_path)
    model = tmp_path / "sparse" / "0"
    missing = tmp_path / "images" / "cam1" / "img001.png"
    missing.unlink()
    with pytest.raises(DataError) as err:
        ds.read_colmap(model, tmp_path / "images")
    assert str(missing) in str(err.value)
    (model / "cameras.txt").write_text("1 NOT_A_MODEL 1 2\n")
    with pytest.raises(DataError, match="COLMAP") as err:
        ds.read_colmap(model, tmp_path / "images")
    assert str(model) in str(err.value)


# --- discovery and summaries ---------------------------------------------------------------------


def test_discover_and_read_dataset(scene, tmp_path, monkeypatch):
    root, _ = scene
    data = root.parents[1]
    write_cambridge_by_hand(data / "cambridge" / "Fake")
    (data / "7scenes" / "notascene").mkdir()
    monkeypatch.setenv("GEOLOSS_DATA", str(data))
    found = ds.discover()
    assert found[["dataset", "scene", "layout"]].values.tolist() == [
        ["7scenes", "chess", "7scenes"], ["cambridge", "Fake", "cambridge"]]
    assert ds.read_dataset(found["path"].iloc[1]).attrs["layout"] == "cambridge"
    with pytest.raises(DataError, match="unrecognised") as err:
        ds.read_dataset(data / "7scenes" / "notascene")
    assert "notascene" in str(err.value)
    assert ds.discover(tmp_path / "nowhere").empty


def test_summarize(scene):
    root, poses = scene
    s = ds.summarize(ds.read_7scenes(root))
    p = np.array([v[0] for v in poses.values()])
    np.testing.assert_allclose(s["extent_m"], p.max(0) - p.min(0), atol=1e-8)
    assert (s["n_frames"], s["n_train"], s["n_test"], s["n_sequences"]) == (8, 4, 4, 2)
    assert s["layout"] == "7scenes" and s["image_size"] == (W, H)


def test_table_from_poses_validates():
    p, q = np.zeros((2, 3)), np.array([[-1.0, 0, 0, 0], [0, 0, 0, 2.0]])
    table = ds.table_from_poses(["a.png", "b.png"], p, q, split=["train", "test"])
    np.testing.assert_allclose(ds.poses_of(table)[1], [[1, 0, 0, 0], [0, 0, 0, 1]])
    assert table["image"].iloc[0] == os.path.abspath("a.png")
    with pytest.raises(ValueError, match="split"):
        ds.table_from_poses(["a.png"], p[:1], q[:1], split="val")
    with pytest.raises(ValueError):
        ds.table_from_poses(["a.png"], p, q)


# --- PoseDataset -----------------------------------------------------------------------------------

SHORT, CROP = 16, 12  # 32×24 → 21×16, crops of 12


def test_pose_dataset_centre_crop_and_mean(scene, tmp_path):
    root, poses = scene
    table = ds.read_7scenes(root)
    test = ds.PoseDataset.from_table(table, train=False, short_side=SHORT, crop=CROP,
                          cache_dir=tmp_path / "c")
    assert len(test) == N_FRAMES and (test.width, test.height) == (21, 16)
    img, p, q = test[1]
    assert img.shape == (3, CROP, CROP) and str(img.dtype) == "torch.float32"
    assert tuple(p.shape) == (3,) and tuple(q.shape) == (4,) and str(p.dtype) == "torch.float32"
    np.testing.assert_allclose(p.numpy(), poses[2, 1][0], atol=1e-6)

    def resized(path):
        return np.asarray(PIL.Image.open(path).convert("RGB").resize(
            (21, 16), PIL.Image.Resampling.BILINEAR), dtype=np.float64)

    mean = np.mean([resized(x) for x in table["image"][:N_FRAMES]], axis=0)  # train rows only
    y0, x0 = (16 - CROP) // 2, (21 - CROP) // 2
    ref = (resized(table["image"].iloc[N_FRAMES + 1]) - mean)[y0:y0 + CROP, x0:x0 + CROP]
    np.testing.assert_allclose(img.numpy(), ref.transpose(2, 0, 1), atol=1e-3)
    raw = ds.PoseDataset.from_table(table, train=False, short_side=SHORT, crop=CROP, mean=None,
                         cache_dir=tmp_path / "c")
    assert float(raw[0][0].min()) >= 0 and float(raw[0][0].max()) <= 255


def test_pose_dataset_cache_is_shared_and_skips_decoding(scene, tmp_path, monkeypatch):
    root, _ = scene
    table = ds.read_7scenes(root)
    cache = tmp_path / "c"
    first = ds.PoseDataset.from_table(table, train=True, short_side=SHORT, crop=CROP, cache_dir=cache)
    assert sorted(cache.glob("frames-*.npy")) == [first.cache_path]
    assert np.load(first.cache_path, mmap_mode="r").shape == (N_FRAMES, 16, 21, 3)  # the split's rows
    test = ds.PoseDataset.from_table(table, train=False, short_side=SHORT, crop=CROP, cache_dir=cache)
    frames = sorted(cache.glob("frames-*.npy"))
    assert len(frames) == 2 and test.cache_path != first.cache_path  # one file per split

    def no_decoding(*args, **kwargs):
        raise AssertionError("PIL.Image.open called although the cache exists")

    monkeypatch.setattr(PIL.Image, "open", no_decoding)
    second = ds.PoseDataset.from_table(table, train=True, short_side=SHORT, crop=CROP, cache_dir=cache)
    again = ds.PoseDataset.from_table(table, train=False, short_side=SHORT, crop=CROP, cache_dir=cache)
    assert second.cache_path == first.cache_path and again.cache_path == test.cache_path
    for i in range(len(first)):
        for a, b in zip(first[i], second[i], strict=True):
            assert np.array_equal(a.numpy(), b.numpy())
    assert sorted(cache.glob("frames-*.npy")) == frames and len(list(cache.glob("mean-*"))) == 1


def test_a_test_split_of_another_camera_is_a_dataset(scene, tmp_path):
    """The robot's 4:3 Kinect frames as the test split of a 16:9 hand-held capture (issue 23):
    each split keeps its own image size; a per-pixel mean image cannot serve both, and says so."""
    root, poses = scene
    for i in range(N_FRAMES):  # sequence 2 is the test split
        PIL.Image.fromarray(rgb_image(10 + i, 48, 27)).save(frame(root, 2, i, "color.png"))
    table = ds.read_7scenes(root)
    assert table.attrs["image_size"] == (W, H)  # the training images'
    cache = tmp_path / "c"
    train = ds.PoseDataset.from_table(table, train=True, short_side=SHORT, crop=CROP, mean=None, cache_dir=cache)
    test = ds.PoseDataset.from_table(table, train=False, short_side=SHORT, crop=CROP,
                                     mean=np.array([127.0, 127.0, 127.0]), cache_dir=cache)
    assert (train.width, train.height) == (21, 16) and (test.width, test.height) == (28, 16)
    img, p, _ = test[3]
    assert img.shape == (3, CROP, CROP)
    np.testing.assert_allclose(p.numpy(), poses[2, 3][0], atol=1e-6)
    expected = np.asarray(PIL.Image.open(frame(root, 2, 3, "color.png")).convert("RGB").resize(
        (28, 16), PIL.Image.Resampling.BILINEAR), dtype=np.float32)
    y0, x0 = (16 - CROP) // 2, (28 - CROP) // 2
    np.testing.assert_allclose(img.numpy(), (expected[y0:y0 + CROP, x0:x0 + CROP] - 127.0).transpose(2, 0, 1),
                               atol=1e-4)
    with pytest.raises(DataError, match="per-pixel mean needs one image size") as err:
        ds.PoseDataset.from_table(table, train=False, short_side=SHORT, crop=CROP, cache_dir=cache)
    assert str(err.value).startswith(f"{frame(root, 2, 0, 'color.png').absolute()}: ")


def test_pose_dataset_cache_key_follows_files(scene, tmp_path):
    root, _ = scene
    table = ds.read_7scenes(root)
    a = ds.PoseDataset.from_table(table, train=True, short_side=SHORT, crop=CROP, cache_dir=tmp_path / "c")
    b = ds.PoseDataset.from_table(table, train=True, short_side=SHORT + 2, crop=CROP,
                       cache_dir=tmp_path / "c")
    img = Path(table["image"].iloc[0])
    os.utime(img, ns=(img.stat().st_atime_ns, img.stat().st_mtime_ns + 10**9))
    c = ds.PoseDataset.from_table(table, train=True, short_side=SHORT, crop=CROP, cache_dir=tmp_path / "c")
    assert len({a.cache_path, b.cache_path, c.cache_path}) == 3


def test_pose_dataset_random_crops_are_deterministic(scene, tmp_path):
    root, _ = scene
    table = ds.read_7scenes(root)

    def make(seed):
        return ds.PoseDataset.from_table(table, train=True, short_side=SHORT, crop=CROP, mean=None,
                              cache_dir=tmp_path / "c", seed=seed)

    a, b, c = make(0), make(0), make(1)
    epoch0 = a.offsets_N2.copy()
    assert np.array_equal(epoch0, b.offsets_N2)
    assert not np.array_equal(epoch0, c.offsets_N2)
    assert epoch0[:, 0].max() <= 16 - CROP and epoch0[:, 1].max() <= 21 - CROP
    items = [a[i][0].numpy() for i in reversed(range(len(a)))][::-1]  # reading order is irrelevant
    assert all(np.array_equal(x, b[i][0].numpy()) for i, x in enumerate(items))
    a.set_epoch(1)
    assert not np.array_equal(a.offsets_N2, epoch0)
    a.set_epoch(0)
    assert np.array_equal(a.offsets_N2, epoch0)
    # the crop really is the window at the recorded offset
    frames = np.load(a.cache_path)
    y0, x0 = a.offsets_N2[2]
    np.testing.assert_array_equal(a[2][0].numpy(),
                                  frames[2, y0:y0 + CROP, x0:x0 + CROP].transpose(2, 0, 1))


def test_pose_dataset_corrupt_image_leaves_no_cache(scene, tmp_path):
    root, _ = scene
    table = ds.read_7scenes(root)
    bad = Path(table["image"].iloc[5])  # a test frame: the test split's frames are decoded
    bad.write_bytes(b"garbage")
    cache = tmp_path / "c"
    with pytest.raises(DataError, match="corrupt") as err:
        ds.PoseDataset.from_table(table, train=False, mean=None, short_side=SHORT, crop=CROP, cache_dir=cache)
    assert str(bad) in str(err.value)
    assert list(cache.iterdir()) == []


def test_pose_dataset_interrupted_build_leaves_nothing(scene, tmp_path, monkeypatch):
    root, _ = scene
    table = ds.read_7scenes(root)
    real_open, calls = PIL.Image.open, []

    def interrupt_on_third(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real_open(*args, **kwargs)

    monkeypatch.setattr(PIL.Image, "open", interrupt_on_third)
    cache = tmp_path / "c"
    with pytest.raises(KeyboardInterrupt):
        ds.PoseDataset.from_table(table, train=True, short_side=SHORT, crop=CROP, cache_dir=cache)
    assert list(cache.iterdir()) == []


def test_pose_dataset_with_dataloader(scene, tmp_path):
    torch = pytest.importorskip("torch")
    root, _ = scene
    table = ds.read_7scenes(root)
    data = ds.PoseDataset.from_table(table, train=True, short_side=SHORT, crop=CROP,
                          mean=np.array([127.0, 127.0, 127.0]), cache_dir=tmp_path / "c",
                          scale=1 / 128)
    img, p, q = next(iter(torch.utils.data.DataLoader(data, batch_size=4, shuffle=False)))
    assert tuple(img.shape) == (4, 3, CROP, CROP) and tuple(q.shape) == (4, 4)
    assert float(img.abs().max()) <= 1.0
    with pytest.raises(ValueError, match="crop"):
        ds.PoseDataset.from_table(table, train=True, short_side=SHORT, crop=17, cache_dir=tmp_path / "c")


# --- fetch (local HTTP server on 127.0.0.1 only) ----------------------------------------------------


class _QuietHandler(SimpleHTTPRequestHandler):
    def log_message(self, format, *args):  # noqa: A002 - the base class' name
        pass


@pytest.fixture
def http_server(tmp_path):
    served = tmp_path / "served"
    served.mkdir()
    handler = functools.partial(_QuietHandler, directory=str(served))
    server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield served, f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)


def zip_bytes(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def official_style_zip(scene_root: Path, scene: str = "chess") -> bytes:
    """Like the Microsoft archives: ``chess/TrainSplit.txt`` and nested ``chess/seq-01.zip``."""
    members = {f"{scene}/{n}": (scene_root / n).read_bytes()
               for n in ("TrainSplit.txt", "TestSplit.txt")}
    for seq_dir in sorted(scene_root.glob("seq-*")):
        inner = {f"{seq_dir.name}/{f.name}": f.read_bytes() for f in sorted(seq_dir.iterdir())}
        members[f"{scene}/{seq_dir.name}.zip"] = zip_bytes(inner)
    return zip_bytes(members)


def files_under(path: Path) -> list[Path]:
    return [p for p in path.rglob("*") if p.is_file()] if path.exists() else []


@pytest.mark.network
def test_fetch_good_zip(http_server, tmp_path):
    served, url = http_server
    source = tmp_path / "source"
    write_scene(source)
    archive = official_style_zip(source)
    (served / "chess.zip").write_bytes(archive)
    data = tmp_path / "data"
    out = ds.fetch("7scenes", "chess", root=data, url=f"{url}/chess.zip",
                   sha256=hashlib.sha256(archive).hexdigest(), progress=False)
    assert out == data / "7scenes" / "chess"
    assert sorted(p.name for p in (data / "7scenes").iterdir()) == ["chess"]  # no temp left
    assert not list(out.rglob("*.zip"))
    table = ds.read_7scenes(out)
    assert len(table) == 2 * N_FRAMES and set(table["sequence"]) == {"seq-01", "seq-02"}
    # an existing scene is returned without downloading (this URL would fail)
    assert ds.fetch("7scenes", "chess", root=data, url=f"{url}/missing.zip") == out


@pytest.mark.network
def test_fetch_wrong_sha256(http_server, tmp_path):
    served, url = http_server
    (served / "chess.zip").write_bytes(zip_bytes({"chess/TrainSplit.txt": b"sequence1\n"}))
    data = tmp_path / "data"
    with pytest.raises(DataError, match="SHA-256 mismatch"):
        ds.fetch("7scenes", "chess", root=data, url=f"{url}/chess.zip", sha256="0" * 64,
                 progress=False)
    assert files_under(data) == [] and not (data / "7scenes" / "chess").exists()


@pytest.mark.network
@pytest.mark.parametrize("nested", [False, True])
def test_fetch_zip_slip(http_server, tmp_path, nested):
    served, url = http_server
    evil = {"chess/ok.txt": b"fine", "../evil.txt": b"pwned"}
    if nested:
        evil = {"chess/ok.txt": b"fine",
                "chess/seq-01.zip": zip_bytes({"seq-01/a.txt": b"a", "../../evil.txt": b"x"})}
    (served / "chess.zip").write_bytes(zip_bytes(evil))
    data = tmp_path / "data"
    with pytest.raises(DataError, match="evil.txt") as err:
        ds.fetch("7scenes", "chess", root=data, url=f"{url}/chess.zip", progress=False)
    # the message names what the user asked for, not the deleted temporary download
    assert str(err.value).startswith(f"{url}/chess.zip") and ".tmp-" not in str(err.value)
    assert not [p for p in tmp_path.rglob("evil.txt")]
    assert files_under(data) == []


def test_safe_extract_checks_before_writing(tmp_path):
    archive = tmp_path / "a.zip"
    archive.write_bytes(zip_bytes({"a.txt": b"a", "sub/../../b.txt": b"b"}))
    dest = tmp_path / "dest"
    dest.mkdir()
    with pytest.raises(DataError, match="sub/../../b.txt") as err:
        ds.safe_extract(archive, dest)
    assert str(archive) in str(err.value)
    assert list(dest.iterdir()) == [] and not (tmp_path / "b.txt").exists()
    (tmp_path / "notzip.zip").write_bytes(b"nope")
    with pytest.raises(DataError, match="zip"):
        ds.safe_extract(tmp_path / "notzip.zip", dest)


@pytest.mark.network
def test_fetch_errors(http_server, tmp_path):
    _, url = http_server
    data = tmp_path / "data"
    with pytest.raises(DataError, match="--url"):
        ds.fetch("cambridge", "KingsCollege", root=data)
    with pytest.raises(DataError, match="unknown dataset"):
        ds.fetch("mnist", "x", root=data)
    with pytest.raises(DataError, match="invalid scene"):
        ds.fetch("7scenes", "../x", root=data, url=f"{url}/x.zip")
    with pytest.raises(DataError, match="download failed") as err:
        ds.fetch("7scenes", "chess", root=data, url=f"{url}/missing.zip", progress=False)
    assert f"{url}/missing.zip" in str(err.value)
    assert files_under(data) == []
