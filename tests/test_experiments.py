"""Statistics over seeds and the cached training runs behind chapters 2.1 and 2.2."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from geoloss.config import RunConfig
from geoloss.experiments import regression as ex
from geoloss.experiments import stats

from conftest import write_tiny_scene


def test_t_interval_matches_hand_computation():
    mean, half = stats.t_interval([1.0, 2.0, 3.0])
    # s = 1, n = 3, t_{0.975, 2} = 4.3027
    assert mean == pytest.approx(2.0)
    assert half == pytest.approx(4.302653 / np.sqrt(3), rel=1e-5)
    assert np.isnan(stats.t_interval([5.0])[1])


def results_frame():
    rows = []
    for seed, (a, b) in enumerate([(0.30, 0.40), (0.32, 0.41), (0.29, 0.38)]):
        rows.append({"loss_id": "6", "seed": seed, "median_position_m": a, "median_rotation_deg": 7.0 + seed})
        rows.append({"loss_id": "0", "seed": seed, "median_position_m": b, "median_rotation_deg": 7.0 + seed})
    return pd.DataFrame(rows)


def test_paired_comparison_and_verdict():
    comparison = stats.paired_comparison(results_frame(), "6", "0")
    pos = comparison.set_index("metric").loc["median_position_m"]
    assert pos.mean_difference == pytest.approx(-0.0933333, rel=1e-5)
    assert pos.a_wins == 3 and pos.n_seeds == 3
    assert pos.p_value < 0.05
    text = stats.verdict(comparison)
    assert "ID 6 is better" in text  # position: every seed improved
    assert "no significant difference" in text  # rotation: identical


def test_aggregate_groups_and_counts_seeds():
    agg = stats.aggregate(results_frame(), "loss_id").set_index("loss_id")
    assert agg.loc["6", "n_seeds"] == 3
    assert agg.loc["0", "median_position_m_mean"] == pytest.approx(0.3966667, rel=1e-5)


def test_hyperparameter_grid_reuses_the_ids_of_the_rotation_factor():
    base = RunConfig(dataset="scene", iterations=600, head="spatial")
    runs = ex.hyperparameter_grid(base, [0], factors=(1.2, 1.5, 1.8), scales=(2.0,))
    ids = [s.loss_id for s in runs]
    assert ids[:3] == ["7", "6", "8"]
    assert ex.loss_run(base, "6", 0, gamma=(2.0, 1.0)) in runs
    assert len(runs) == 3 + 2 + 1 + 2
    assert all(r.head == "spatial" and r.iterations == 600 and r.dataset == "scene" for r in runs)
    # ω and β scaled apart from γ (the book profile scales γ alone); ID 0 itself stays
    alone = ex.hyperparameter_grid(base, [0], scales=(0.5, 2.0), default_scales=())
    assert len(alone) == 3 + 4 + 1 and ex.loss_run(base, "0", 0) in alone
    assert not any(r.loss_id == "0" and r.loss_options for r in alone)


def test_a_run_config_is_its_own_description():
    base = RunConfig(dataset="scene", iterations=600, lr=1e-3, head="spatial")
    star = ex.loss_run(base, "6*", 2, theta="position")
    assert star.iterations == 900 and star.seed == 2  # 6* trains 1.5x as long, as in the thesis
    assert star.label() == "ID 6* (theta=position)"
    assert RunConfig.from_dict(star.to_dict()) == star  # run.json round trip
    assert "dataset" not in star.key() and "checkpoint_every" not in star.key()
    assert replace(star, checkpoint_every=7).key() == star.key()  # how it runs, not what
    assert replace(star, device="cuda").same_run(star) == []
    assert replace(star, lr=1e-4).same_run(star) == ["lr"]
    with pytest.raises(ValueError, match="not RunConfig fields: nope"):
        RunConfig.from_dict({"nope": 1})
    with pytest.raises(ValueError, match="RunConfig.head"):
        RunConfig(head="resnet")


def tiny_scene(root, frames_per_sequence, seed):
    write_tiny_scene(root, frames_per_sequence, (64, 48), seed=seed)
    return root


@pytest.mark.slow
def test_a_run_is_cached_and_evaluated(tmp_path, monkeypatch):
    monkeypatch.setenv("GEOLOSS_CACHE", str(tmp_path / "cache"))
    root = tiny_scene(tmp_path / "scene", 4, seed=0)
    base = RunConfig(dataset=str(root), iterations=3, batch_size=4, short_side=40, crop=32)
    results = ex.run_study(ex.study(base, ["6", "6*"], [0]), progress=False)
    assert list(results.loss_id) == ["6", "6*"]
    assert (results.n_frames == 4).all()
    errors = ex.run_errors(results)
    assert len(errors[0]) == 4 and {"position_error_m", "rotation_error_deg"} <= set(errors[0])
    logs = [len((Path(f) / "log.jsonl").read_text().splitlines()) for f in results.folder]
    assert logs == [3, round(3 * 1.5)]  # ID 6* trains 1.5× as long
    assert not (Path(results.folder[0]) / "checkpoint.pt").exists()
    again = ex.run_study(ex.study(base, ["6"], [0]), progress=False)
    assert again.folder[0] == results.folder[0]  # cached: not retrained


def test_a_finetune_run_trains_end_to_end(tmp_path, monkeypatch):
    monkeypatch.setenv("GEOLOSS_CACHE", str(tmp_path / "cache"))
    root = tiny_scene(tmp_path / "scene", 3, seed=1)
    base = RunConfig(dataset=str(root), regime="finetune", iterations=2, batch_size=3,
                     short_side=40, crop=32)
    results = ex.run_study(ex.study(base, ["0"], [0]), progress=False)
    assert results.n_frames[0] == 3 and np.isfinite(results.median_position_m[0])
    assert len((Path(results.folder[0]) / "log.jsonl").read_text().splitlines()) == 2
    with pytest.raises(ValueError, match="regime"):
        replace(base, regime="nope")


def test_mean_pose_baseline(tmp_path):
    from geoloss import datasets

    root = tmp_path / "scene"
    rgb = np.zeros((8, 8, 3), np.uint8)
    quarter = np.array([np.cos(np.pi / 8), 0, np.sin(np.pi / 8), 0])  # 45° about y
    for i, (p, q) in enumerate([([0, 0, 0], [1.0, 0, 0, 0]), ([2, 0, 0], [1.0, 0, 0, 0])]):
        datasets.write_7scenes_frame(root, 1, i, rgb, np.array(p, float), np.array(q))
    datasets.write_7scenes_frame(root, 2, 0, rgb, np.array([1.0, 3, 0]), quarter)
    datasets.write_7scenes_splits(root, [1], [2])
    baseline = ex.mean_pose_baseline(root)
    assert baseline["median_position_m"] == pytest.approx(3.0)
    assert baseline["median_rotation_deg"] == pytest.approx(45.0)


def test_the_photos_summary_says_which_room_failed():
    from geoloss.experiments import sfm
    from geoloss.photogrammetry import SfmStats

    def exp(registered, cm):
        stats = SfmStats(n_images=120, n_registered=registered, n_models=1, n_points3D=10, mean_keypoints=1.0,
                         n_matched_pairs=1, mean_matches_per_pair=1.0, n_raw_pairs=1, mean_track_length=2.0,
                         mean_reprojection_error=0.5)
        return sfm.Experiment(Path("."), Path("."), stats, {"median_position_cm_registered": cm,
                                                            "median_rotation_deg_registered": 1.0}, None)

    text = sfm.photos_summary(exp(45, 87.2), exp(120, 0.25))
    assert "plain room registered 45 of 120 photos" in text and "a failed reconstruction, as in the thesis" in text
    assert "rich room photographed the same way registered 120 of 120 photos" in text and "failed too" not in text
    text = sfm.photos_summary(exp(118, 1.0), exp(60, 0.2))
    assert "ours did **not**" in text and "(it failed too)" in text


def test_the_video_summary_states_the_runs_numbers():
    from geoloss.experiments import sfm
    from geoloss.photogrammetry import SfmStats

    def exp(registered, models, sizes, cm):
        stats = SfmStats(n_images=120, n_registered=registered, n_models=models, n_points3D=10,
                         mean_keypoints=1.0, n_matched_pairs=1, mean_matches_per_pair=1.0, n_raw_pairs=1,
                         mean_track_length=2.0, mean_reprojection_error=0.5, model_sizes=sizes)
        return sfm.Experiment(Path("."), Path("."), stats, {"median_position_cm_registered": cm,
                                                            "median_rotation_deg_registered": 0.9}, None)

    localized = pd.DataFrame([{"test frames": 36, "median cm": 2.1, "median °": 0.8, "failed": 0.0}])
    text = sfm.video_summary(exp(63, 3, (63, 20, 7), 2.6), exp(90, 1, (90,), 1.0), exp(63, 3, (63,), 1.1),
                             localized)
    assert "rich room registered 63 of 120 frames in 3 model(s), the largest holding 63" in text
    assert "plain room 90 of 120 frames in 1 model(s)" in text
    assert "Short video sequences" in text  # split into 3 models: the explanation is given
    assert "2.6 cm / 0.9°" in text and "incremental mapper on the same frames: 1.1 cm" in text
    assert "36 held-out test frames a median 2.1 cm / 0.8°" in text
    assert "Short video" not in sfm.video_summary(exp(120, 1, (120,), 0.3), exp(120, 1, (120,), 0.3))


def test_against_baselines_and_its_verdict():
    results = results_frame()
    baselines = pd.DataFrame({"median_position_m": [2.0, 0.35], "median_rotation_deg": [90.0, 5.0]},
                             index=["mean training pose", "retrieval (nearest image)"])
    comparison = stats.against_baselines(results, baselines, ["6"])
    assert len(comparison) == 4  # 2 baselines × 2 metrics
    row = comparison.set_index(["baseline", "metric"]).loc[("mean training pose", "median_position_m")]
    assert row.mean_difference == pytest.approx(np.mean([0.30, 0.32, 0.29]) - 2.0)
    text = stats.baseline_verdict(comparison)
    # ID 6 beats the mean pose in both errors but is worse than retrieval in rotation (7–9° vs 5°)
    assert "beats mean training pose in both errors, but not retrieval (nearest image)" in text


def test_grid_verdicts_compare_each_cell_with_its_centre():
    rows = []
    for seed in range(3):
        rows.append({"cell": "ID 6", "loss_id": "6", "seed": seed, "median_position_m": 0.30 + 0.01 * seed,
                     "median_rotation_deg": 7.0 + seed})
        rows.append({"cell": "ID 7", "loss_id": "7", "seed": seed, "median_position_m": 0.50 + 0.01 * seed,
                     "median_rotation_deg": 7.0 + seed + 0.1 * (seed - 1)})
    cells = ex.grid_verdicts(pd.DataFrame(rows))
    verdicts = cells.set_index("metric")["verdict"]
    assert cells["against"].unique().tolist() == ["ID 6"]
    assert verdicts["median_position_m"] == "worse"
    assert verdicts["median_rotation_deg"] == "no significant difference"
    text = ex.grid_summary(cells)
    assert "1 significantly worse (ID 7)" in text


def test_option_verdict_pairs_the_same_seeds():
    main = results_frame()
    other = main[main.loss_id == "6"].assign(theta="position")
    other["median_position_m"] += 0.2
    text = ex.option_verdict(main, other, "theta", "view", ["6"])
    assert text.startswith("ID 6: ") and "theta = position is worse" in text


@pytest.mark.slow
def test_parallel_runs_give_the_numbers_of_serial_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("GEOLOSS_CACHE", str(tmp_path / "serial"))
    root = tiny_scene(tmp_path / "scene", 4, seed=0)
    base = RunConfig(dataset=str(root), iterations=4, batch_size=4, short_side=40, crop=32,
                     head="spatial", lr=1e-3, lr_schedule="cosine", start_at_mean=True)
    runs = [ex.loss_run(base, "0", 0), ex.loss_run(base, "6", 1)]
    serial = ex.run_study(runs, progress=False, workers=1)
    monkeypatch.setenv("GEOLOSS_CACHE", str(tmp_path / "parallel"))
    parallel = ex.run_study(runs, progress=False, workers=2)
    cols = ["median_position_m", "median_rotation_deg"]
    # a worker computes with one thread, the serial path with torch's default (2 here): matrix
    # products split differently, so the last bits differ and grow over the steps (≤ 0.1 %)
    pd.testing.assert_frame_equal(serial[cols], parallel[cols], rtol=1e-3)


def test_feature_rich_verdict_judges_each_error(monkeypatch):
    from geoloss.experiments import sfm

    def runs(configs, progress=False):
        return pd.DataFrame([{"loss_id": c.loss_id, "seed": c.seed,
                              "median_position_m": 1.1 + 0.01 * c.seed,  # same in both rooms
                              "median_rotation_deg": (25.0 if c.dataset == "rich" else 45.0) + c.seed}
                             for c in configs])

    base = pd.DataFrame({"median_position_m": [1.3, 0.6], "median_rotation_deg": [80.0, 25.0]},
                        index=["mean training pose", "retrieval (nearest image)"])
    monkeypatch.setattr(ex, "run_study", runs)
    monkeypatch.setattr(ex, "baseline_table", lambda config: base)
    network, _lab = sfm.feature_rich_verdict({"UWA-lab (rich)": "rich", "UWA-lab (plain)": "plain"},
                                             [0, 1, 2], RunConfig())
    assert "rotation -20 ° (± 0): the rich room is better" in network.evidence
    assert "position +0 m" in network.evidence and "no significant difference" in network.evidence
    assert network.status == "inconclusive"  # better in one error, no difference in the other
    assert "cannot be made" in sfm.feature_rich_verdict({"UWA-lab (rich)": None}, [0], None)[0]


def test_claim_verdict_needs_every_interval_below_zero():
    import pandas as pd

    from geoloss.experiments import stats

    def comparison(means, halves):
        return pd.DataFrame({"metric": ["median_position_m", "median_rotation_deg"], "a": "6", "b": "0",
                             "n_seeds": 3, "mean_difference": means, "ci95": halves, "p_value": 0.1, "a_wins": 2})

    assert "**confirmed**" in stats.claim_verdict(comparison([-0.2, -1.0], [0.1, 0.5]), "6 beats 0")
    assert "**refuted**" in stats.claim_verdict(comparison([-0.2, 1.0], [0.1, 0.5]), "6 beats 0")
    assert "**inconclusive**" in stats.claim_verdict(comparison([-0.2, -0.1], [0.1, 0.5]), "6 beats 0")
    # judged on rotation alone
    assert "**confirmed**" in stats.claim_verdict(comparison([0.5, -1.0], [0.1, 0.5]), "r", metrics=["median_rotation_deg"])
    assert "**inconclusive**" in stats.claim_verdict(comparison([-0.2, -1.0], [float("nan"), 0.5]), "x")


def test_split_difficulty_retrieves_only_on_the_named_datasets():
    # the book profile names the scenes whose retrieval it computes: a suite key
    # "synthetic/<name>" matches by its name, a real dataset by its whole key
    from geoloss.experiments.data import _wanted

    assert _wanted(True, "synthetic/chess") and not _wanted(False, "synthetic/chess")
    assert _wanted(["chess"], "synthetic/chess")
    assert _wanted(["7scenes/chess"], "7scenes/chess")
    assert not _wanted(["chess"], "synthetic/fire")
    assert not _wanted([], "synthetic/chess")


def test_paper_profile_uses_the_thesis_iterations():
    """`paper` means the thesis' settings: Experiment 2.1 trains 30 000 iterations a run
    (`tab:lossforms`' caption), Experiment 2.3 300 000 (its setup paragraph)."""
    from geoloss import book

    assert book.notebook_parameters("paper", "2.1-loss-formulations")["iterations"] == 30_000
    assert book.notebook_parameters("paper", "2.3-benchmark")["iterations"] == 300_000


def test_a_planned_scene_has_the_poses_and_splits_its_render_would_have(tmp_path, monkeypatch):
    """The book renders only the scenes later chapters train on; the others enter the datasets
    chapter's tables by ``suite.planned_poses``. Those must be the render's poses exactly (the
    pose files hold 4×4 matrices printed to 1e-8 or so: 1e-6 is float printing, not another path),
    so the sizes, extents and oracle rows are the ones the render gives."""
    import numpy as np
    import pandas as pd

    from geoloss import datasets, tables
    from geoloss.errors import DataError
    from geoloss.experiments import data
    from geoloss.scenes import suite

    monkeypatch.setenv("GEOLOSS_CACHE", str(tmp_path / "cache"))
    folder = suite.render_scene("uni_office", "smoke")  # a 7Scenes-like scene: train, test and novel
    rendered = datasets.read_dataset(folder).reset_index(drop=True)
    planned = suite.planned_poses("uni_office", "smoke")
    assert list(planned["sequence"]) == list(rendered["sequence"])
    assert list(planned["split"]) == list(rendered["split"]) and set(planned["split"]) == {"train", "test", "novel"}
    assert [p.split("uni_office/", 1)[1] for p in planned["image"]] == \
        [str(Path(p).relative_to(folder)) for p in rendered["image"]]
    cols = list(datasets.POSE_COLUMNS)
    assert np.abs(planned[cols].to_numpy(float) - rendered[cols].to_numpy(float)).max() < 1e-6

    suite_map = data.render_suite("smoke", ["uni_office", "chess"], render=["chess"], progress=False)
    assert isinstance(suite_map["synthetic/uni_office"], pd.DataFrame)
    assert Path(suite_map["synthetic/chess"]).is_dir()
    sizes = tables.dataset_sizes(tmp_path / "no-data", extra=suite_map).set_index("source")
    alone = tables.dataset_sizes(tmp_path / "no-data", extra={"synthetic/uni_office": folder}).set_index("source")
    assert sizes.loc["synthetic/uni_office"].equals(alone.loc["synthetic/uni_office"])
    planned_rows = data.split_difficulty({"x/uni_office": planned}, retrieval=False, progress=False)
    rendered_rows = data.split_difficulty({"x/uni_office": folder}, retrieval=False, progress=False)
    pd.testing.assert_frame_equal(planned_rows, rendered_rows)
    with pytest.raises(DataError, match="uni_office.*not rendered"):
        data.split_difficulty({"x/uni_office": planned}, retrieval=["uni_office"], progress=False)
    with pytest.raises(DataError, match="unknown suite scene"):
        data.render_suite("smoke", ["chess"], render=["no_such_scene"], progress=False)
