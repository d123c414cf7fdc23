"""The baselines beside every pose-regression result, and the 7Scenes-like split of the suite."""

from __future__ import annotations

import numpy as np
import pytest

from geoloss import baselines, datasets, geometry

from conftest import tiny_pose, write_tiny_scene


def _table(tmp_path, novel=False):
    root = tmp_path / "scene"
    write_tiny_scene(root, 4, (16, 12))
    if novel:  # a third sequence as the "novel" split
        rgb = np.zeros((12, 16, 3), np.uint8)
        for i in range(3):
            p, q = tiny_pose(3, i)
            datasets.write_7scenes_frame(root, 3, i, rgb, p, q)
        datasets.write_7scenes_splits(root, [1], [2], novel=[3])
    return datasets.read_dataset(root)


def test_a_novel_split_round_trips_through_the_7scenes_layout(tmp_path):
    table = _table(tmp_path, novel=True)
    assert table.groupby("split").size().to_dict() == {"novel": 3, "test": 4, "train": 4}
    assert (tmp_path / "scene" / "NovelSplit.txt").read_text() == "sequence3\n"
    assert datasets.summarize(table)["n_novel"] == 3
    with pytest.raises(ValueError, match="two splits"):
        datasets.write_7scenes_splits(tmp_path / "x", [1], [2], novel=[2])


def test_mean_pose_and_the_pose_oracle(tmp_path):
    table = _table(tmp_path)
    p, q = datasets.poses_of(table)
    train, test = (table.split == "train").to_numpy(), (table.split == "test").to_numpy()
    mean = baselines.mean_pose(table)
    assert np.allclose(mean.position_error_m, np.linalg.norm(p[test] - p[train].mean(0), axis=1))
    oracle = baselines.pose_oracle(table)
    # by hand: the training pose minimising ‖Δp‖ + angle for each test pose
    cost = (np.linalg.norm(p[test][:, None] - p[train][None], axis=2)
            + np.radians(geometry.rotation_error_deg(q[test][:, None], q[train][None])))
    best = cost.argmin(1)
    assert np.allclose(oracle.position_error_m, np.linalg.norm(p[test] - p[train][best], axis=1))
    assert (oracle.position_error_m + np.radians(oracle.rotation_error_deg)
            <= mean.position_error_m + np.radians(mean.rotation_error_deg) + 1e-9).all()
    # a test frame that repeats a training pose is found exactly
    cols = list(datasets.POSE_COLUMNS)
    dup = table.copy()
    dup.loc[dup.index[-1], cols] = dup.loc[dup.index[0], cols].to_numpy()
    again = baselines.pose_oracle(dup)
    assert again.position_error_m.iloc[-1] == 0 and again.rotation_error_deg.iloc[-1] < 1e-5


def test_retrieval_returns_the_pose_of_the_most_similar_image():
    rng = np.random.default_rng(0)
    p_tr, q_tr = rng.normal(size=(5, 3)), geometry.canonical_quat(rng.normal(size=(5, 4)))
    d_tr = rng.normal(size=(5, 8))
    d_te = d_tr[[3, 1]] + 0.01 * rng.normal(size=(2, 8))  # test images look like train 3 and 1
    e = baselines.retrieval(d_tr, d_te, p_tr, q_tr, p_tr[[3, 1]], q_tr[[3, 1]])
    assert np.allclose(e.position_error_m, 0) and np.allclose(e.rotation_error_deg, 0, atol=1e-5)
    both = baselines.retrieval(np.r_[d_tr[:1], d_tr[:1]], d_tr[:1], np.array([[0.0, 0, 0], [2.0, 0, 0]]),
                               np.tile([1.0, 0, 0, 0], (2, 1)), np.array([[1.0, 0, 0]]),
                               np.array([[1.0, 0, 0, 0]]), k=2)
    assert both.position_error_m.iloc[0] == pytest.approx(0.0, abs=1e-9)  # equal weights: the middle
    # the estimate comes with the error (a localiser's input: a pose to refine or to filter)
    far = baselines.retrieval(d_tr, d_te, p_tr, q_tr, np.zeros((2, 3)), q_tr[[3, 1]])
    assert list(far.columns[-7:]) == list(baselines.ESTIMATE_COLUMNS)
    assert np.allclose(far[["px_hat", "py_hat", "pz_hat"]], p_tr[[3, 1]])
    assert np.allclose(far[["qw_hat", "qx_hat", "qy_hat", "qz_hat"]], q_tr[[3, 1]])
    assert np.allclose(far.position_error_m, np.linalg.norm(p_tr[[3, 1]], axis=1))


def test_the_7scenes_stand_ins_interleave_test_among_training_paths_and_add_novel_ones():
    from geoloss.scenes import plan_sequences
    from geoloss.scenes.suite import _interleaved

    assert _interleaved(4, 2) == ["train", "train", "test", "train", "train", "test"]
    plan = plan_sequences("chess", "smoke", seed=0)
    splits = [item["split"] for item in plan]
    assert splits[-1] == "novel" and "test" in splits[:-1] and splits[0] == "train"
    kinds = {item["split"]: item["trajectory"].kind for item in plan}
    assert kinds == {"train": "arc", "test": "arc", "novel": "handheld"}
    n = {s: sum(len(i["trajectory"]) for i in plan if i["split"] == s) for s in ("train", "test", "novel")}
    assert n["novel"] == n["test"] > 0
    # the Cambridge-like and lab scenes keep independent paths and have no novel split
    assert {item["split"] for item in plan_sequences("shopfacade", "smoke")} == {"train", "test"}


def test_an_arc_walk_stays_in_its_region_and_faces_the_scene():
    from geoloss.scenes.trajectories import arc_walk

    region = (np.array([0.0, 1.0, 0.0]), np.array([3.0, 1.8, 2.0]))
    traj = arc_walk(region, 300, np.random.default_rng(0))
    lo, hi = region
    assert (traj.p >= lo - 0.05).all() and (traj.p <= hi + 0.05).all()
    forward = geometry.quat_to_matrix(traj.q)[:, :, 2]
    assert (forward[:, 2] > -0.2).mean() > 0.9  # it films the +z side of the middle
    steps = np.linalg.norm(np.diff(traj.p, axis=0), axis=1)
    assert np.median(steps) < 0.06  # walking pace at 10 kept frames a second
