"""Chapter 3.3's chain (issue 23): the floor map from a reconstruction, training views at the
robot's height rendered from it, the start–goal pairs, the verdicts, and the reuse of chapter
1.1's SfM run (the same capture parameters under every profile)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from geoloss.experiments import chain

CAPTURE = ("n_sequences", "frames", "camera_scale", "stride", "matcher", "mapper", "max_features", "test_sequences")


@pytest.mark.parametrize("profile", ["smoke", "book", "paper"])
def test_the_chain_reads_chapter_1_1s_sfm_run_under_every_profile(profile, monkeypatch):
    """3.3 calls ``sfm.video_experiment`` with 1.1's capture parameters, so that the step cache
    hands it 1.1's run: the two chapters must resolve the same values under each profile."""
    from geoloss.book import BookLayout, notebook_parameters
    from geoloss.chapter_params import declared, resolved_parameters

    monkeypatch.delenv("GEOLOSS_PROFILE", raising=False)
    layout = BookLayout.default()

    def resolved(chapter):
        defaults = {n: d.default for n, d in declared(layout.notebooks / f"{chapter}.ipynb").items()}
        return resolved_parameters(chapter, {**defaults, **notebook_parameters(profile, chapter, layout)}, layout)

    rich, chained = resolved("1.1-room-photogrammetry-rich"), resolved("3.3-video-to-robot")
    assert {k: chained[k] for k in CAPTURE} == {k: rich[k] for k in CAPTURE}


@pytest.fixture(scope="module")
def lab():
    """The lab's true floor map and a small scan's Poisson mesh (2 stations, 64 px, depth 7:
    chapter 3.3's smoke reconstruction)."""
    from geoloss.experiments.lidar import reconstruction_mesh
    from geoloss.experiments.refinement import scanned_model
    from geoloss.navigation.simulate import floor_map_from_scene
    from geoloss.scenes import build_scene

    scanned = scanned_model(2, 64, 160, 7)
    mesh = reconstruction_mesh("uwa_lab_rich", scanned.scan, scanned.depth)
    return floor_map_from_scene(build_scene("uwa_lab_rich")), mesh, scanned


def test_the_map_from_a_scan_matches_the_true_map_and_the_robot_moves_on_the_truth(lab):
    """Measured: free-space IoU 0.91 with the true map from this scan. The bound 0.75 leaves room
    for another machine's rounding without passing a misplaced map (a 0.5 m shift gives < 0.8,
    ``tests/test_reconstruction_map.py``)."""
    truth, mesh, _ = lab
    mapped = chain.reconstructed_map(mesh, truth)
    table = chain.map_table(mapped, truth)
    assert table.iloc[0]["free-space IoU with the true map"] > 0.75
    assert 0.7 < table.iloc[0]["free area m²"] / table.iloc[1]["free area m²"] < 1.3
    maps = chain.robot_maps(mapped, truth)
    assert maps["map"] is mapped and maps["robot"].resolution == truth.resolution
    pairs = chain.tasks(maps, 4, seed=3)
    assert len(pairs) == 4
    for start, goal in pairs:
        for m in (maps["plan"], maps["robot"]):  # planned on the reconstruction, free in the world
            assert m.is_free(start[None, :2])[0] and m.is_free(goal[None])[0]
        assert np.hypot(*(start[:2] - goal)) > 0.5


def test_drives_split_over_two_processes_give_the_episodes_of_one(lab):
    """Chapter 3.3 sends its start–goal pairs in blocks to two processes, each building its own
    localisers from a :class:`chain.Fleet`: since every drive starts afresh (its own frame block,
    robot seed and localiser reset), the episodes must be those of one process, in the same
    order — to the bit, or a split would change the chapter's numbers."""
    truth, _, _ = lab
    maps = chain.robot_maps(truth, truth)
    fleet = chain.Fleet(("ground truth", "AMCL (reconstructed map)"), "uwa_lab_rich", maps=maps)
    pairs = chain.tasks(maps, 3, seed=2)
    one = chain.drive(fleet, None, None, pairs, progress=False, workers=1)
    two = chain.drive(fleet, None, None, pairs, progress=False, workers=2)
    assert [e.localiser for e in one] == ["ground truth"] * 3 + ["AMCL (reconstructed map)"] * 3
    assert [e.localiser for e in two] == [e.localiser for e in one]
    for a, b in zip(one, two, strict=True):
        np.testing.assert_array_equal(a.start, b.start)
        np.testing.assert_array_equal(a.truth, b.truth)
        np.testing.assert_array_equal(a.estimate, b.estimate)
    with pytest.raises(ValueError, match="its own Kinect"):
        chain.drive(fleet, fleet.kinect(), None, pairs, progress=False)


def test_a_fleets_robot_drives_in_the_captured_room_whatever_the_drives_seed(lab):
    """Chapter 3.3's ``seed`` draws the drives (pairs, sensor noise, particles), not another room:
    the capture and the scan film the lab at layout 0, so the robot must drive there. (At seed 1
    the robot once drove in the lab built at layout 1 — other textures than its reconstruction
    shows — and retrieval + refinement never accepted a fix: 0 % of 20 goals.)"""
    from geoloss.navigation.simulate import Kinect
    from geoloss.scenes import build_scene

    truth, _, _ = lab
    maps = chain.robot_maps(truth, truth)
    (start, _), = chain.tasks(maps, 1, seed=0)
    seen = chain.Fleet(("ground truth",), "uwa_lab_rich", seed=1, maps=maps).kinect().view(start).rgb
    captured = Kinect(build_scene("uwa_lab_rich", 0), scale=0.25, seed=1).view(start).rgb
    other_room = Kinect(build_scene("uwa_lab_rich", 1), scale=0.25, seed=1).view(start).rgb
    np.testing.assert_array_equal(seen, captured)
    assert np.abs(seen.astype(int) - other_room).mean() > 5  # the layouts differ: the test could fail


def test_a_localiser_driving_every_second_pair_drives_those_pairs_as_with_every_pair(lab):
    """``every`` (chapter 3.3 at book: the localisers the goal is not judged by drive every
    second pair) keeps each drive what it is with every pair — the same pair, frame block and
    seed — split over two processes too; only the episodes' count changes."""
    truth, _, _ = lab
    maps = chain.robot_maps(truth, truth)
    fleet = chain.Fleet(("ground truth", "AMCL (reconstructed map)"), "uwa_lab_rich", maps=maps)
    pairs = chain.tasks(maps, 4, seed=2)
    full = chain.drive(fleet, None, None, pairs, progress=False, workers=1)
    every = {"AMCL (reconstructed map)": 2}
    for workers in (1, 2):
        some = chain.drive(fleet, None, None, pairs, progress=False, workers=workers, every=every)
        assert [e.localiser for e in some] == ["ground truth"] * 4 + ["AMCL (reconstructed map)"] * 2
        expected = full[:4] + [full[4], full[6]]  # AMCL on pairs 0 and 2
        for a, b in zip(expected, some, strict=True):
            np.testing.assert_array_equal(a.start, b.start)
            np.testing.assert_array_equal(a.estimate, b.estimate)
    assert [e.localiser for e in chain.first_drives(some)] == ["ground truth", "AMCL (reconstructed map)"]


def test_the_rendered_retrieval_database_is_cached_by_what_it_is_made_of(lab, tmp_path, monkeypatch):
    """Chapter 3.3's drives split over processes each build their localisers; the retrieval
    database (1440 renders at book) is made once, before the split, and read back."""
    from geoloss.scenes.cameras import get_camera

    monkeypatch.setenv("GEOLOSS_CACHE", str(tmp_path))
    truth, mesh, _ = lab
    camera = get_camera("kinect_turtlebot").scaled(0.1)
    first = chain.RenderedRetrieval(mesh, truth, camera, 0.45, places=2, headings=2)
    assert first.poses.shape == (4, 3) and first.descriptors.shape == (4, 1280)

    def no_render(*args, **kwargs):
        raise AssertionError("rendered again")

    monkeypatch.setattr(chain.RenderedRetrieval, "_render", staticmethod(no_render))
    again = chain.RenderedRetrieval(mesh, truth, camera, 0.45, places=2, headings=2)
    np.testing.assert_array_equal(again.poses, first.poses)
    np.testing.assert_array_equal(again.descriptors, first.descriptors)
    with pytest.raises(AssertionError, match="rendered again"):  # another database: built
        chain.RenderedRetrieval(mesh, truth, camera, 0.45, places=2, headings=2, seed=1)


def test_robot_views_are_added_as_one_training_sequence_at_the_robots_height(lab, tmp_path, monkeypatch):
    from dataclasses import asdict

    from geoloss.datasets import read_dataset
    from geoloss.datasets.sevenscenes import write_7scenes_frame, write_7scenes_splits
    from geoloss.navigation.simulate import CAMERA_HEIGHT
    from geoloss.scenes.cameras import get_camera

    monkeypatch.setenv("GEOLOSS_CACHE", str(tmp_path / "cache"))
    truth, mesh, scanned = lab
    camera = get_camera("dslr").scaled(1 / 12)  # 160×90
    labelled = tmp_path / "labelled"
    rng = np.random.default_rng(0)
    for seq in (1, 2):
        for k in range(3):
            write_7scenes_frame(labelled, seq, k, rng.integers(0, 255, (camera.height, camera.width, 3), np.uint8),
                                np.array([1.0, 1.5, 2.0]), np.array([1.0, 0.0, 0.0, 0.0]))
    write_7scenes_splits(labelled, [1], [2])
    mapped = chain.reconstructed_map(mesh, truth)
    out = chain.with_robot_views(labelled, mesh, mapped, camera, 5, scan_key=asdict(scanned), seed=0)
    table = read_dataset(out)
    views = table[table["sequence"] == table["sequence"].max()] if "sequence" in table else table.iloc[-5:]
    assert len(table) == 11 and (table["split"] == "train").sum() == 8
    assert np.allclose(views["py"], CAMERA_HEIGHT)
    from PIL import Image

    with Image.open(views["image"].iloc[0]) as im:
        assert im.size == (camera.width, camera.height) and np.asarray(im).std() > 5  # the mesh, not black
    assert chain.with_robot_views(labelled, mesh, mapped, camera, 5, scan_key=asdict(scanned), seed=0) == out
    assert chain.with_robot_views(labelled, mesh, mapped, camera, 0, scan_key={}) == labelled


def _summary(rates: dict[str, float], n: int = 20, d: float = 0.05, theta: float = 1.0) -> pd.DataFrame:
    return pd.DataFrame([{"localiser": k, "episodes": n, "success_rate": v, "spl": 0.9 * v, "estimate_error_m": d,
                          "estimate_heading_deg": theta} for k, v in rates.items()]).set_index("localiser")


def test_the_chain_verdicts_follow_the_drive_table():
    cams = ["network + odometry (particle filter)", "network + refinement + odometry (particle filter)"]
    good = chain.chain_verdicts(_summary({"ground truth": 1.0, cams[0]: 0.1, cams[1]: 0.9}), 0.9, 330, cams)
    assert [v.status for v in good] == ["confirmed", "confirmed"]
    assert good[1].extra["localiser"] == cams[1]
    # the claim is the network's: a better localiser without it is named, not credited
    other = "retrieval + refinement + odometry (particle filter)"
    split = chain.chain_verdicts(_summary({"ground truth": 1.0, cams[0]: 0.05, cams[1]: 0.4, other: 0.85}), 0.92, 24,
                                 [*cams, other])
    assert split[1].status == "refuted" and split[1].extra == {"localiser": cams[1], "best_camera": other}
    assert "does not use the network and reaches 85 %" in split[1].evidence
    bad = chain.chain_verdicts(_summary({"ground truth": 1.0, cams[0]: 0.1, cams[1]: 0.3}), 0.5, 330, cams)
    assert [v.status for v in bad] == ["refuted", "refuted"]
    few = chain.chain_verdicts(_summary({"ground truth": 1.0, cams[0]: 1.0}, n=2), 0.9, 14, cams)
    assert [v.status for v in few] == ["inconclusive", "inconclusive"]
    none = chain.chain_verdicts(_summary({"ground truth": 1.0}), 0.9, 14, cams)
    assert none[1].status == "not tested here"


def test_unknown_localisers_are_named():
    with pytest.raises(ValueError, match="unknown localiser"):
        chain.localisers(["telepathy"], predictor=None, network={}, mesh=None, kinect=None, maps={},
                         sfm_dir=None, sim=None)


def test_the_goal_sentence_says_by_how_much_a_goal_is_missed():
    cams = ["retrieval + refinement + odometry (particle filter)"]
    missed = chain.goal_sentence(_summary({"ground truth": 1.0, cams[0]: 0.85}), cams)
    assert "**missed**" in missed and "short by 5 points of success" in missed
    met = chain.goal_sentence(_summary({cams[0]: 0.95}), cams)
    assert "**met**" in met
    few = chain.goal_sentence(_summary({cams[0]: 1.0}, n=10), cams)
    assert "**missed**" in few and "10 start–goal pairs" in few
    # the error while driving is half the goal: position and heading
    turned = chain.goal_sentence(_summary({cams[0]: 0.95}, theta=4.5), cams)
    assert "**missed**" in turned and "short by 1.5° of heading error" in turned
    off = chain.goal_sentence(_summary({cams[0]: 0.95}, d=0.25), cams)
    assert "**missed**" in off and "short by 0.150 m of position error" in off
    unmeasured = chain.goal_sentence(_summary({cams[0]: 0.95}, theta=float("nan")), cams)
    assert "**missed**" in unmeasured and "a heading error (none measured)" in unmeasured
