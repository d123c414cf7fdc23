"""Verdicts as records: the record type, its display, the reader of executed chapters, the list
of the thesis' claims, and the verdict rules the issue found wrong (each on a constructed table)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import nbformat
import numpy as np
import pandas as pd
import pytest

from geoloss import verdicts
from geoloss.config import RunConfig
from geoloss.errors import DataError
from geoloss.experiments import lidar, navigation, sfm, stats
from geoloss.experiments import regression as ex
from geoloss.verdicts import MIME, STATUSES, Verdict

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"

#: the issue's list of claims to cover (issue 22, "Claims to cover") → the claim ids that cover them
ISSUE_CLAIMS = {
    "the geometric loss beats PoseNet indoors (-9.64 % / -2.99 %)": ["benchmark-indoor"],
    "ID 6 beats ID 0 on Chess": ["lossforms-id6"],
    "θ's reading": ["theta-reading"],
    "rotation factor 1.5 best (and its position half)": ["factor-rotation", "factor-position"],
    "the lab's 0.11 m / 0.89°": ["lab-accuracy"],
    "rich vs plain room (SfM and network)": ["rich-sfm", "rich-network"],
    "photo-by-photo plain room fails": ["plain-photos-fail"],
    "the West Wing fails from symmetry": ["westwing-symmetry"],
    "LiDAR/mesh renders are not enough (0.1)": ["lidar-renders"],
    "AMCL fails in symmetric hallways": ["amcl-hallway"],
    "depth + odometry is not enough there": ["depth-odometry-insufficient"],
    "the tab:cumhists reading": ["cumhists"],
    "Stairs' repetitive structure": ["stairs"],
    "tab:benchresults2's consistently outperforms": ["benchmark-consistent"],
    "training and test cost unchanged": ["cost-unchanged"],
    "the simple-path σ, yaw-bin and line readings": ["spin-sigma", "spin-yaw-bins", "line-fit"],
    "compound paths consistent with the robot's speed": ["compound-speed"],
    "point-to-point navigation works": ["point-to-point"],
    "the pipeline from ~330 s of video": ["video-pipeline"],
    "render-and-compare as future work": ["render-compare"],
}


def executed_notebook(path: Path, outputs: list, profile: str = "smoke", reads_chapters: bool = False) -> Path:
    """An executed chapter as ``geoloss book`` writes it: a code cell with ``outputs``, the
    book's metadata (key, parameters)."""
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_markdown_cell("# a chapter"),
                nbformat.v4.new_code_cell("show(record)", outputs=outputs, execution_count=1)]
    nb.metadata["geoloss"] = {"key": "abc", "parameters": {"profile": profile}}
    if reads_chapters:
        nb.metadata["geoloss"]["reads_chapters"] = True
    nbformat.validate(nb)
    path.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, path)
    return path


def display_output(record: Verdict) -> dict:
    """The output IPython's display machinery makes of ``record`` (what a kernel sends)."""
    from IPython.core.formatters import DisplayFormatter

    data, metadata = DisplayFormatter().format(record)
    # the kernel's messages are strict JSON: a NaN in a record would not travel
    json.dumps(data, allow_nan=False)
    return nbformat.v4.new_output("display_data", data=data, metadata=metadata)


# -- the record -------------------------------------------------------------------------------------

def test_a_verdict_displays_as_markdown_and_carries_its_record():
    v = Verdict.of("lossforms-id6", "inconclusive", "the numbers", why="an interval includes zero",
                   extra={"ci95": float("nan")})
    out = display_output(v)
    assert out["data"]["text/markdown"].startswith("The thesis' claim that on 7Scenes Chess")
    assert "**inconclusive**" in out["data"]["text/markdown"] and "`tab:lossforms`" in out["data"]["text/markdown"]
    record = out["data"][MIME]
    assert record["status"] == "inconclusive" and record["claim_id"] == "lossforms-id6"
    assert record["label"] == "tab:lossforms" and record["section"] == "ch:resdis:s:lossfunctionform"
    assert record["chapter"] == "2.1-loss-formulations" and record["extra"] == {"ci95": None}
    assert Verdict.from_dict(record).status == "inconclusive"


def test_every_status_word_is_one_of_the_four():
    assert STATUSES == ("confirmed", "refuted", "inconclusive", "not tested here")
    for word in ("reproduced", "partly reproduced", "not met", "Confirmed", ""):
        with pytest.raises(ValueError, match="is not one of"):
            Verdict("a claim", word)
    table = verdicts.claims_table([], {})
    assert set(table["status"]) <= set(STATUSES)


def test_records_on_one_claim_combine():
    assert verdicts.combine(["confirmed", "confirmed"]) == "confirmed"
    assert verdicts.combine(["confirmed", "inconclusive"]) == "confirmed"
    assert verdicts.combine(["confirmed", "refuted"]) == "inconclusive"
    assert verdicts.combine(["inconclusive", "not tested here"]) == "inconclusive"
    assert verdicts.combine(["not tested here"]) == "not tested here"


# -- the reader -------------------------------------------------------------------------------------

def test_the_reader_finds_the_record_of_an_executed_notebook(tmp_path):
    chapters = tmp_path / "book" / "chapters"
    record = Verdict.of("amcl-hallway", "confirmed", "AMCL ends 3.1 m off", why="it fails in the hallway")
    executed_notebook(chapters / "0.4-amcl-baseline.ipynb",
                      [nbformat.v4.new_output("stream", text="profile: smoke\n"), display_output(record),
                       nbformat.v4.new_output("display_data", data={"text/markdown": "**refuted** prose, not a record"})],
                      profile="book")
    executed_notebook(chapters / "0.2-building-photogrammetry.ipynb", [])  # executed, no record
    executed_notebook(chapters / "results.ipynb", [display_output(record)])  # the results chapter itself
    found = verdicts.read_chapter(chapters / "0.4-amcl-baseline.ipynb")
    assert len(found) == 1 and found[0].status == "confirmed" and found[0].claim_id == "amcl-hallway"
    assert found[0].profile == "book" and found[0].chapter == "0.4-amcl-baseline"

    records, executed = verdicts.read_chapters(chapters)
    assert [r.claim_id for r in records] == ["amcl-hallway"]  # the results copy is not read
    assert executed == {"0.2-building-photogrammetry": "smoke", "0.4-amcl-baseline": "book"}
    table = verdicts.claims_table(records, executed).set_index("claim")
    assert table.loc["amcl-hallway", "status"] == "confirmed" and table.loc["amcl-hallway", "profile"] == "book"
    assert table.loc["westwing-symmetry", "status"] == "not tested here"
    assert "no record from chapter 0.2-building-photogrammetry" in table.loc["westwing-symmetry", "why"]
    assert table.loc["lossforms-id6", "why"] == "chapter 2.1-loss-formulations was not executed in this build"
    text = verdicts.claims_markdown(records, executed)
    assert "AMCL ends 3.1 m off" in text and text.count("### ") == len(verdicts.CLAIMS)


def test_the_reader_defaults_to_the_books_chapters_folder(tmp_path, monkeypatch):
    executed_notebook(tmp_path / "0.3-room-photogrammetry-plain.ipynb",
                      [display_output(Verdict.of("plain-photos-fail", "refuted", "registered 40 of 40"))])
    monkeypatch.setenv("GEOLOSS_CHAPTERS", str(tmp_path))
    records, executed = verdicts.read_chapters()
    assert [(r.claim_id, r.status) for r in records] == [("plain-photos-fail", "refuted")]


def test_a_broken_executed_notebook_is_one_line_naming_it(tmp_path):
    bad = tmp_path / "2.1-loss-formulations.ipynb"
    bad.write_text('{"cells": [')
    with pytest.raises(DataError) as err:
        verdicts.read_chapters(tmp_path)
    assert str(bad) in str(err.value) and "\n" not in str(err.value)


def test_a_claim_that_no_chapter_tests_says_why(tmp_path):
    executed = {"2.3-benchmark": "smoke"}
    table = verdicts.claims_table([], executed).set_index("claim")
    # Stairs: chapter 2.3 records no verdict on it (the claim's own reason); the cumulative
    # histograms' reading has a record, so an executed 2.3 without one says so
    assert table.loc["stairs", "status"] == "not tested here"
    assert "records no verdict" in table.loc["stairs", "why"]
    assert table.loc["cumhists", "why"] == "no record from chapter 2.3-benchmark at profile smoke"


# -- the list of claims -----------------------------------------------------------------------------

def test_the_claim_list_covers_the_issues_list():
    ids = {c.id for c in verdicts.CLAIMS}
    for claim, wanted in ISSUE_CLAIMS.items():
        assert set(wanted) <= ids, claim
    chapters = {p.stem for p in NOTEBOOKS.glob("*.ipynb")}
    for c in verdicts.CLAIMS:
        assert c.chapter in chapters, c
        assert re.fullmatch(r"ch:[a-z:]+( \(future work\))?", c.section), c
        assert c.label == "" or re.fullmatch(r"(tab|fig|eq):[a-z0-9]+", c.label), c
        # our words: no thesis line numbers, no file paths
        assert not re.search(r"\blines? \d|shared/|\.txt", c.claim), c
    assert len(ids) == len(verdicts.CLAIMS)  # ids are unique
    with pytest.raises(KeyError, match="no thesis claim"):
        verdicts.claim("nope")


#: the chapters' functions that return verdict records
RECORD_FUNCTIONS = ("gap_verdict", "structure_verdict", "factor_verdict", "building_verdict", "photos_summary",
                    "amcl_verdict", "feature_rich_verdict", "rich_sfm_verdict", "video_pipeline_verdict",
                    "claim_verdict", "theta_verdict", "factor_verdicts", "spin_verdict", "yaw_bins_verdict",
                    "line_verdict", "compound_verdict", "closed_loop_verdict", "refinement_verdict")


def test_every_verdict_cell_of_the_chapters_shows_records():
    """The chapters display their verdict records (``show``), none as bare Markdown (2.3 is
    its owner's)."""
    seen = set()
    for path in NOTEBOOKS.glob("*.ipynb"):
        if path.stem == "2.3-benchmark":
            continue
        for cell in json.loads(path.read_text())["cells"]:
            src = "".join(cell["source"])
            called = set(re.findall(rf"\b({'|'.join(RECORD_FUNCTIONS)})\(", src))
            if cell["cell_type"] == "code" and called:
                seen |= called
                assert "show(" in src and "Markdown(" not in src, (path.name, src)
    assert set(RECORD_FUNCTIONS) <= seen  # every one is shown by some chapter


# -- the rules the issue found wrong ----------------------------------------------------------------

def test_rich_vs_plain_with_one_seed_is_inconclusive_not_refuted(monkeypatch):
    """1.1 said "not reproduced" when every comparison "cannot be judged" (one seed)."""
    def runs(configs, progress=False):
        return pd.DataFrame([{"loss_id": c.loss_id, "seed": c.seed, "median_position_m": 1.0,
                              "median_rotation_deg": 20.0 if c.dataset == "rich" else 40.0} for c in configs])

    base = pd.DataFrame({"median_position_m": [1.3, 0.6], "median_rotation_deg": [80.0, 25.0]},
                        index=["mean training pose", "retrieval (nearest image)"])
    monkeypatch.setattr(ex, "run_study", runs)
    monkeypatch.setattr(ex, "baseline_table", lambda config: base)
    network, lab = sfm.feature_rich_verdict({"UWA-lab (rich)": "rich", "UWA-lab (plain)": "plain"}, [0], RunConfig())
    assert network.claim_id == "rich-network" and network.status == "inconclusive"
    assert "fewer than two seeds" in network.why and "cannot be judged" in network.evidence
    assert lab.claim_id == "lab-accuracy" and lab.status == "inconclusive"


def test_rich_vs_plain_over_seeds_judges_each_error(monkeypatch):
    def runs(configs, progress=False):
        return pd.DataFrame([{"loss_id": c.loss_id, "seed": c.seed, "median_position_m": (0.05 if c.dataset == "rich"
                                                                                          else 1.0) + 0.01 * c.seed,
                              "median_rotation_deg": (0.5 if c.dataset == "rich" else 40.0) + 0.1 * c.seed}
                             for c in configs])

    base = pd.DataFrame({"median_position_m": [1.3, 0.6], "median_rotation_deg": [80.0, 25.0]},
                        index=["mean training pose", "retrieval (nearest image)"])
    monkeypatch.setattr(ex, "run_study", runs)
    monkeypatch.setattr(ex, "baseline_table", lambda config: base)
    network, lab = sfm.feature_rich_verdict({"UWA-lab (rich)": "rich", "UWA-lab (plain)": "plain"}, [0, 1, 2],
                                            RunConfig())
    assert network.status == "confirmed" and network.extra["rich_id6_beats_mean_pose"] is True
    assert lab.status == "confirmed"  # 0.06 ± 0.025 m, 0.6 ± 0.25° against the thesis' 0.11 m / 0.89°
    assert lab.extra["position_m"] == pytest.approx(0.06)


def comparison_frame(mesh_minus_photoreal: list[tuple[float, float]]) -> pd.DataFrame:
    """Seeds of the photoreal network and of the mesh one, with the given (position, rotation)
    differences per seed."""
    rows = []
    for seed, (dp, dr) in enumerate(mesh_minus_photoreal):
        rows.append({"source": "photo", "seed": seed, "median_position_m": 0.3, "median_rotation_deg": 8.0})
        rows.append({"source": "mesh", "seed": seed, "median_position_m": 0.3 + dp, "median_rotation_deg": 8.0 + dr})
    return pd.DataFrame(rows)


def test_a_gap_that_is_not_significant_is_inconclusive_not_refuted():
    """0.1's gap_verdict called a non-significant difference "refuted"."""
    noisy = comparison_frame([(0.2, 2.0), (-0.1, -1.0), (0.05, 0.5)])
    v = lidar.gap_verdict(noisy, "photo", "mesh", mean_pose_m=1.0)
    assert v.claim_id == "lidar-renders" and v.status == "inconclusive" and "includes zero" in v.why
    worse = comparison_frame([(0.5, 5.0), (0.6, 5.5), (0.55, 6.0)])
    assert lidar.gap_verdict(worse, "photo", "mesh", mean_pose_m=1.0).status == "confirmed"
    better = comparison_frame([(-0.1, 0.1), (-0.12, -0.1), (-0.11, 0.0)])
    assert lidar.gap_verdict(better, "photo", "mesh", mean_pose_m=1.0).status == "refuted"
    one_seed = comparison_frame([(0.5, 5.0)])
    assert lidar.gap_verdict(one_seed, "photo", "mesh").status == "inconclusive"
    # a photoreal network at the mean pose's level learned nothing: no evidence either way
    assert lidar.gap_verdict(worse, "photo", "mesh", mean_pose_m=0.31).status == "inconclusive"


def spin_table(sigma_m: float) -> pd.DataFrame:
    rows = [{"ID": k, "source": "ours", "sigma_xz_aggstd": sigma_m, "empty_bins": 2, "uniform_p": 0.01,
             "median_position_error_m": 0.3, "median_yaw_error_deg": 10.0} for k in "abcd"]
    rows += [{"ID": k, "source": "thesis", **v} for k, v in navigation.thesis.THESIS_SPIN_STATS.items()]
    return pd.DataFrame(rows).set_index(["ID", "source"])


def test_spin_sigma_is_judged_as_a_share_of_the_scenes_extent():
    """3.1 compared our metres with the thesis' reconstruction units."""
    # 0.12 m is below the thesis' largest 0.153 (units), yet 4 % of a 3 m scene, against the
    # thesis' 0.153 of 8 units (1.9 %): refuted
    v = navigation.spin_verdict(spin_table(0.12), extent_m=3.0)
    assert v.claim_id == "spin-sigma" and v.status == "refuted"
    assert v.extra["thesis_share"] == pytest.approx(0.153 / 8)
    assert navigation.spin_verdict(spin_table(0.12), extent_m=10.0).status == "confirmed"  # 1.2 %
    assert navigation.spin_verdict(spin_table(0.01)).status == "inconclusive"  # no extent: no units
    assert navigation.yaw_bins_verdict(spin_table(0.1)).status == "confirmed"  # 34 of 36 bins


def test_floor_extent_is_the_longer_side_of_the_free_floor():
    from geoloss.navigation.floormap import FREE, OCCUPIED, FloorMap

    cells = np.full((40, 60), OCCUPIED, dtype=np.uint8)
    cells[5:25, 10:50] = FREE  # 20 × 40 cells
    floor = FloorMap(cells=cells, resolution=0.1, origin=(0.0, 0.0))
    assert navigation.floor_extent_m(floor) == pytest.approx(4.0)


def experiment(registered: int, cm: float, n: int = 20, models: int = 1) -> sfm.Experiment:
    from geoloss.photogrammetry import SfmStats

    st = SfmStats(n_images=n, n_registered=registered, n_models=models if registered else 0, n_points3D=10,
                  mean_keypoints=1.0, n_matched_pairs=registered * 3, mean_matches_per_pair=1.0, n_raw_pairs=1,
                  mean_track_length=2.0, mean_reprojection_error=0.5)
    acc = {"median_position_cm_registered": cm, "median_rotation_deg_registered": 1.0} if registered else None
    return sfm.Experiment(Path("."), Path("."), st, acc, None)


def test_the_west_wing_verdict_is_generated_from_the_runs():
    """0.2's conclusion was typed prose that its own smoke table contradicted."""
    def runs(full, lobby, hallway, lab):
        return {"0": ("WW, full", full), "1a": ("WW, lobby", lobby), "1b": ("WW, hallway", hallway),
                "1c": ("WW, lab", lab)}

    good, bad = experiment(20, 1.0), experiment(6, 40.0)
    v = sfm.building_verdict(runs(bad, good, bad, good))
    assert v.claim_id == "westwing-symmetry" and v.status == "confirmed"
    assert "WW, hallway (row 1b) registered 6 of 20 frames" in v.evidence
    assert sfm.building_verdict(runs(good, good, good, good)).status == "refuted"  # the hallway reconstructs
    assert sfm.building_verdict(runs(bad, bad, bad, bad)).status == "inconclusive"  # nothing does
    assert sfm.building_verdict(runs(bad, good, experiment(20, 30.0), good)).status == "confirmed"  # wrong labels


def test_the_plain_photos_and_the_rich_room_verdicts():
    assert sfm.photos_summary(experiment(8, 50.0), experiment(20, 1.0)).status == "confirmed"
    assert sfm.photos_summary(experiment(20, 1.0), experiment(20, 1.0)).status == "refuted"
    assert sfm.rich_sfm_verdict(experiment(20, 1.0), experiment(10, 9.0)).status == "confirmed"
    assert sfm.rich_sfm_verdict(experiment(8, 1.0), experiment(10, 9.0)).status == "refuted"
    assert sfm.video_pipeline_verdict(experiment(20, 1.0), 18.0, True).status == "confirmed"
    assert sfm.video_pipeline_verdict(experiment(20, 1.0), 18.0, False).status == "inconclusive"  # less video
    assert sfm.video_pipeline_verdict(experiment(20, 1.0), 400.0, False).status == "refuted"


def test_claim_verdict_is_a_record_of_the_claim():
    comp = pd.DataFrame({"metric": ["median_position_m", "median_rotation_deg"], "a": "6", "b": "0", "n_seeds": 3,
                         "mean_difference": [-0.2, -1.0], "ci95": [0.1, 0.5], "p_value": 0.01, "a_wins": 3})
    v = stats.claim_verdict(comp, "lossforms-id6")
    assert isinstance(v, Verdict) and v.status == "confirmed" and v.label == "tab:lossforms"
    assert "ID 6 is better" in v.evidence and "3 seeds" in v.why
    free = stats.claim_verdict(comp, "a claim of my own")
    assert free.claim == "a claim of my own" and free.claim_id == ""


def test_the_rotation_factor_verdicts_pair_the_grid_cells():
    rows = []
    for seed in range(3):
        for loss_id, pos, rot in (("6", 0.30, 7.0), ("7", 0.25, 9.0), ("8", 0.26, 9.5)):
            rows.append({"cell": f"ID {loss_id}", "loss_id": loss_id, "seed": seed,
                         "median_position_m": pos + 0.01 * seed, "median_rotation_deg": rot + 0.1 * seed})
    records = ex.factor_verdicts(pd.DataFrame(rows))
    assert [(r.claim_id, r.status) for r in records] == [
        ("factor-rotation", "confirmed"), ("factor-rotation", "confirmed"),
        ("factor-position", "confirmed"), ("factor-position", "confirmed")]
    assert {r.claim_id for r in ex.factor_verdicts(pd.DataFrame(rows[:1]))} == {"factor-rotation", "factor-position"}


def test_the_navigation_verdicts():
    summary = pd.DataFrame({"final_error_m": [3.0, 0.1], "final_clusters": [2, 1],
                            "network_median_error_m": [0.3, np.nan]}, index=["hallway", "lab"])
    amcl, visual = navigation.amcl_verdict(summary, "hallway", "lab")
    assert (amcl.status, visual.status) == ("confirmed", "confirmed")
    # the network 5 m off along the hallway: images' verdict rests on the camera localiser's trace
    lost = summary.assign(network_median_error_m=[5.0, np.nan])
    assert navigation.amcl_verdict(lost, "hallway", "lab")[1].status == "inconclusive"
    camera = pd.DataFrame({"final_error_m": [0.1], "first_converged_s": [4.0]}, index=["hallway (camera)"])
    amcl, visual = navigation.amcl_verdict(pd.concat([lost, camera]), "hallway", "lab", camera="hallway (camera)")
    assert (amcl.status, visual.status) == ("confirmed", "confirmed")
    assert "camera localiser's final error" in visual.why and "0.10 m" in visual.evidence
    far = pd.concat([lost, camera.assign(final_error_m=4.0)])
    assert navigation.amcl_verdict(far, "hallway", "lab", camera="hallway (camera)")[1].status == "inconclusive"
    never = pd.concat([lost, camera.assign(final_error_m=np.nan, first_converged_s=np.nan)])
    visual = navigation.amcl_verdict(never, "hallway", "lab", camera="hallway (camera)")[1]
    assert visual.status == "inconclusive" and "never localises" in visual.evidence
    assert navigation.amcl_verdict(summary.drop(columns="network_median_error_m"), "hallway", "lab")[1].status \
        == "not tested here"
    episodes = pd.DataFrame({"success_rate": [1.0, 0.9], "spl": [0.9, 0.8], "collisions": [0, 1], "episodes": [2, 2]},
                            index=["ground truth", "network"])
    assert navigation.closed_loop_verdict(episodes).status == "inconclusive"  # 2 episodes
    assert navigation.closed_loop_verdict(episodes.assign(episodes=10)).status == "confirmed"
    compound = pd.DataFrame({"too_fast_share": [0.2], "too_quick_turn_share": [0.0], "median_jump_m": [0.3],
                             "median_position_error_m": [0.2], "median_yaw_error_deg": [5.0]})
    speed, average = navigation.compound_verdict(compound)
    assert (speed.status, average.status) == ("refuted", "confirmed")


def test_the_refinement_verdict_reads_the_best_refinement():
    from geoloss.experiments import refinement as rf

    table = pd.DataFrame({"position cut (×)": [np.nan, 0.9, 3.0], "rotation cut (×)": [np.nan, 1.0, 2.0],
                          "worse (%)": [np.nan, 10.0, 5.0]}, index=["network", "sample", "match"])
    v = rf.refinement_verdict(table)
    assert v.claim_id == "render-compare" and v.status == "confirmed" and "**match**" in v.evidence
    assert rf.refinement_verdict(table.drop(index="match")).status == "refuted"
    assert rf.refinement_verdict(table.iloc[:1]).status == "not tested here"


# --- chapter 2.3's records ------------------------------------------------------------------------


def _claim_rows(position, rotation, dataset="university", pairs=12):
    """claim_test's rows: (mean change %, CI half-width %) per metric."""
    import pandas as pd

    return pd.DataFrame([
        {"metric": m, "a": "proposed", "b": "posenet", "dataset": dataset, "pairs": pairs, "scenes": 4,
         "mean_change_pct": mean, "ci95_pct": half, "p_value": 0.01, "a_wins": 3,
         "average_change_pct": mean, "thesis_average_change_pct": -9.64}
        for m, (mean, half) in (("median_position_m", position), ("median_rotation_deg", rotation))])


def test_the_indoor_claim_needs_both_intervals_below_zero():
    from geoloss.experiments import benchresults as br

    assert br.indoor_verdict(_claim_rows((-10, 3), (-4, 2))).status == "confirmed"
    assert br.indoor_verdict(_claim_rows((-10, 3), (-1, 2))).status == "inconclusive"
    worse = br.indoor_verdict(_claim_rows((+16.7, 4.5), (-1.7, 5.1)))
    assert worse.status == "refuted" and worse.claim_id == "benchmark-indoor"
    assert "+16.7 %" in worse.evidence  # claim_verdict's sentences are the evidence
    assert br.indoor_verdict(_claim_rows((-10, 3), (-4, 2), dataset="7scenes")).status == "not tested here"
    assert br.indoor_verdict(_claim_rows((-10, 3), (-4, 2), pairs=1)).status == "not tested here"


def test_the_cumhists_reading_is_judged_on_the_indoor_scenes_but_conference():
    import pandas as pd

    from geoloss.experiments import benchresults as br

    col = "position: share of percentiles lower"

    def claims(**shares):
        return pd.DataFrame({col: shares}).rename_axis("scene")

    left = dict(uni_meeting=0.95, uni_kitchen=1.0, uni_coffee=0.92, chess=0.9)
    assert br.cumhists_verdict(claims(**left, uni_conference=0.0, kingscollege=0.0)).status == "confirmed"
    assert br.cumhists_verdict(claims(**{**left, "chess": 0.7})).status == "inconclusive"
    refuted = br.cumhists_verdict(claims(uni_meeting=0.0, uni_kitchen=0.08, uni_coffee=0.0, chess=0.95))
    assert refuted.status == "refuted" and "university meeting: 0%" in refuted.evidence
    assert br.cumhists_verdict(claims(kingscollege=1.0)).status == "not tested here"


def test_the_cost_claim_is_judged_on_training_time_with_the_thesis_beside_it():
    import pandas as pd

    from geoloss.experiments import benchresults as br

    def cost(proposed_s):
        return pd.DataFrame({"thesis name": ["PoseNet", "Proposed"], "training s (mean)": [30.0, proposed_s],
                             "model MB": [37.0, 37.0]}, index=pd.Index(["posenet", "proposed"], name="method"))

    same = br.cost_verdict(cost(33.0))
    assert same.status == "confirmed" and "1.10" in same.evidence and "1.003" in same.evidence
    assert br.cost_verdict(cost(45.0)).status == "refuted"
    assert br.cost_verdict(cost(float("nan"))).status == "not tested here"
