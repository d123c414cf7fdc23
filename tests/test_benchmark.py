"""Chapter 2.3's tables and verdicts (geoloss.experiments.benchmark) on results made up to test
them, and the Bayesian PoseNet runs' MC-dropout evaluation on a tiny scene."""

import numpy as np
import pandas as pd
import pytest

from geoloss import tables, thesis
from geoloss.config import RunConfig
from geoloss.experiments import benchmark, benchresults
from geoloss.experiments import runs as grid

from conftest import write_tiny_scene

CAMBRIDGE_FOUR = ["kingscollege", "oldhospital", "shopfacade", "stmaryschurch"]


def results(scenes, methods, seeds=(0, 1, 2), value=lambda scene, method, seed: 1.0):
    return pd.DataFrame([{"scene": s, "method": m, "seed": k,
                          "median_position_m": value(s, m, k),
                          "median_rotation_deg": 10 * value(s, m, k)}
                         for s in scenes for m in methods for k in seeds])


def test_suite_scenes_stand_for_the_thesis_scenes_of_its_tables():
    assert benchmark.thesis_scene("uni_coffee") == ("university", "coffeeroom")
    assert benchmark.thesis_scene("uni_office") == ("university", "office")
    assert benchmark.thesis_scene("office") == ("7scenes", "office")
    assert benchmark.thesis_scene("7scenes/chess") == ("7scenes", "chess")
    assert benchmark.thesis_scene("westwing") is None


def test_the_table_has_our_mean_over_seeds_above_the_thesis_cell():
    rows = results(["chess", "fire", *CAMBRIDGE_FOUR], ["posenet", "proposed"],
                   value=lambda s, m, k: {"chess": 1.0, "fire": 2.0}.get(s, 3.0) + k)
    table = benchresults.benchmark_table(rows)
    assert table.loc[("7Scenes", "chess", "ours"), ("posenet", "m")] == pytest.approx(2.0)  # 1+0,1,2
    assert table.loc[("7Scenes", "chess", "ours"), ("proposed", "°")] == pytest.approx(20.0)
    assert table.loc[("7Scenes", "chess", "thesis"), ("posenet", "m")] == 0.32
    assert table.loc[("7Scenes", "Average", "ours"), ("posenet", "m")] == pytest.approx(2.5)
    # the thesis' average over the scenes shown: here Chess and Fire
    assert table.loc[("7Scenes", "Average", "thesis"), ("proposed", "m")] == pytest.approx((0.31 + 0.49) / 2)
    # Average¹: the thesis' four Cambridge scenes are all here, so its printed average comes back
    printed = thesis.THESIS_BENCHMARK_AVERAGES["cambridge"]
    for method in ("posenet", "proposed"):
        assert table.loc[("Cambridge Landmarks", "Average¹", "thesis"), (method, "m")] == \
            pytest.approx(printed[method][0], abs=0.011)
    assert list(table.columns.get_level_values(0).unique()) == ["posenet", "proposed"]
    only_cambridge = benchresults.benchmark_table(rows, ["cambridge"])
    assert set(only_cambridge.index.get_level_values(0)) == {"Cambridge Landmarks"}
    three = benchresults.benchmark_table(rows[rows.scene != "shopfacade"], ["cambridge"])
    assert "Average¹" not in three.index.get_level_values(1)


def test_the_best_cell_of_a_row_is_bold_and_a_baseline_never():
    rows = pd.concat([results(["chess"], ["posenet"], value=lambda *a: 0.5),
                      results(["chess"], ["proposed"], value=lambda *a: 0.4),
                      results(["chess"], ["retrieval"], seeds=[0], value=lambda *a: 0.1)])
    html = tables.styled_benchmark(benchresults.benchmark_table(rows)).to_html()
    styles = tables.styled_benchmark(benchresults.benchmark_table(rows))._compute().ctx
    bold_cells = {(r, c) for (r, c), props in styles.items() if ("font-weight", "bold") in props}
    # row 0 (ours): proposed m and ° (columns 2, 3) — not retrieval (4, 5), which is lower
    assert {c for r, c in bold_cells if r == 0} == {2, 3}
    # row 1 (the thesis): its own best, proposed (0.31 m, 7.04°)
    assert {c for r, c in bold_cells if r == 1} == {2, 3}
    assert "Proposed" in html and "retrieval" in html


def test_the_claim_is_confirmed_refuted_or_inconclusive_from_the_pairs():
    scenes = ["uni_office", "uni_meeting", "uni_kitchen"]
    rng = np.random.default_rng(0)
    noise = {(s, k): rng.normal(0, 0.01) for s in scenes for k in range(3)}

    def made(factor):
        return results(scenes, ["posenet", "proposed"], value=lambda s, m, k: (1 + noise[s, k]) *
                       (factor if m == "proposed" else 1.0) * (1 + scenes.index(s)))

    better = benchresults.claim_test(made(0.9), "university")
    assert list(better["pairs"]) == [9, 9] and list(better["scenes"]) == [3, 3]
    assert better["mean_change_pct"].to_numpy() == pytest.approx([-10, -10], abs=0.5)
    assert better["average_change_pct"].to_numpy() == pytest.approx([-10, -10], abs=0.5)
    assert better["thesis_average_change_pct"].to_numpy() == pytest.approx([-9.64, -2.99], abs=0.01)
    assert benchresults.claim_verdict(better).count("**confirmed") == 2
    assert benchresults.claim_verdict(benchresults.claim_test(made(1.1), "university")).count("**refuted") == 2
    same = results(scenes, ["posenet", "proposed"], value=lambda s, m, k: 1 + rng.normal(0, 0.05))
    assert benchresults.claim_verdict(benchresults.claim_test(same, "university")).count("**inconclusive") == 2
    assert benchresults.claim_test(made(0.9), "7scenes")["pairs"].tolist() == [0, 0]


def test_cumulative_claims_measure_which_curve_lies_left():
    rng = np.random.default_rng(1)
    base = pd.DataFrame({"position_error_m": rng.uniform(0.1, 1, 200), "rotation_error_deg": rng.uniform(1, 10, 200)})
    left = base * 0.5
    claims = benchresults.cumulative_claims({"chess": {"Proposed (ID 6)": left, "PoseNet (default)": base}})
    assert claims.loc["chess", "position: share of percentiles lower"] == 1.0
    assert claims.loc["chess", "rotation: max Proposed (ID 6)"] == pytest.approx(base.rotation_error_deg.max() / 2)
    swapped = benchresults.cumulative_claims({"chess": {"Proposed (ID 6)": base, "PoseNet (default)": left}})
    assert swapped.loc["chess", "position: share of percentiles lower"] == 0.0


def test_a_bayesian_run_is_the_mean_of_mc_passes_with_its_uncertainty(tmp_path, monkeypatch):
    monkeypatch.setenv("GEOLOSS_CACHE", str(tmp_path / "cache"))
    root = tmp_path / "scene"
    write_tiny_scene(root, 4, (64, 48), seed=0)
    base = RunConfig(dataset=str(root), iterations=3, batch_size=4, short_side=40, crop=32)
    ran, failed = benchmark.run_benchmark({"tiny": root}, ["bayesian", "posenet"], [0], base, progress=False)
    assert failed.empty
    bayes = ran[ran.method == "bayesian"].iloc[0]
    frames = pd.read_csv(f"{bayes.folder}/errors.csv")
    assert {"position_uncertainty_m2", "rotation_uncertainty"} <= set(frames.columns)
    assert (frames["position_uncertainty_m2"] > 0).all()  # 40 passes with dropout differ
    posenet = pd.read_csv(f"{ran[ran.method == 'posenet'].iloc[0].folder}/errors.csv")
    assert "position_uncertainty_m2" not in posenet
    # the MC evaluation is seeded: evaluating again gives the same numbers
    from geoloss import regimes

    config = benchmark.METHODS["bayesian"].make(base)
    assert grid.mc_samples(config) == grid.MC_SAMPLES and grid.mc_samples(base) is None
    table = grid.read_table(root)
    model = regimes.build_model(config)
    import torch

    torch.manual_seed(0)
    a = regimes.predict_split(model, config, table, "test", mc_samples=8)
    torch.manual_seed(0)
    b = regimes.predict_split(model, config, table, "test", mc_samples=8)
    pd.testing.assert_frame_equal(a, b)
    one = regimes.predict_split(model, config, table, "test")
    assert not np.allclose(a["px_hat"], one["px_hat"])  # the mean of passes, not one pass
    unc = benchresults.uncertainty_table(ran)
    assert unc.loc["tiny", "frames"] == len(frames) and -1 <= unc.loc["tiny", "position ρ"] <= 1


def test_training_memory_counts_a_step_and_leaves_the_weights(lite0_regressor):
    from geoloss import evaluate

    before = {k: v.clone() for k, v in lite0_regressor.state_dict().items()}
    memory = evaluate.peak_training_memory(lite0_regressor, (2, 3, 64, 64), n_steps=1)
    assert memory["peak_bytes"] > 0 and memory["param_bytes"] > 1e6
    after = lite0_regressor.state_dict()
    assert all(torch_equal(before[k], after[k]) for k in before)


def torch_equal(a, b):
    import torch

    return bool(torch.equal(a, b))
