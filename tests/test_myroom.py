"""The "your own room" chapter's label check: extracted video frames are matched to the frames
they were rendered as, and the SfM labels are compared with those true poses."""

from __future__ import annotations

import numpy as np
import pytest

from geoloss.experiments import myroom


@pytest.fixture(scope="module")
def walks(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("GEOLOSS_CACHE", str(tmp_path_factory.mktemp("cache")))
    yield myroom.input_videos(None, "uwa_lab_rich", n_sequences=3, frames=15, camera_scale=1 / 6)
    mp.undo()


def test_each_extracted_frame_gets_the_pose_it_was_rendered_at(walks, monkeypatch):
    """With every 2nd video frame kept, frame k of a walk's folder is rendered frame 2k of that
    walk: the truth follows the video's hash and ``frames.csv``, not the folder's order."""
    from geoloss.photogrammetry import prepare_images
    from geoloss.scenes.capture import read_ground_truth

    images = prepare_images(walks[::-1], walks[0].parent.parent / "frames-every-2", every=2)
    run = myroom.RoomRun(tuple(walks), images, images, every=2)
    truth = myroom._truth_by_frame(run)
    rendered = read_ground_truth(walks[0].parent.parent)
    assert len(truth) == 3 * 8  # frames 0, 2, …, 14 of each walk
    for walk in walks:
        folder = next(d.name for d in images.iterdir() if d.name.startswith(walk.parent.name))
        got = truth.loc[f"{folder}/frame-000003.png", ["px", "py", "pz"]].to_numpy(float)
        want = rendered.loc[f"{walk.parent.name}/frame-000006.png", ["px", "py", "pz"]].to_numpy(float)
        np.testing.assert_array_equal(got, want)


@pytest.mark.slow
def test_the_label_check_measures_the_sfm_labels_against_the_truth(walks):
    """Three rendered walks of the lab, sequential matching, both mappers. The labels are about
    1–2 cm from the truth on this machine (GLOMAP registers 44 of 45 frames, COLMAP's
    incremental mapper 34); the bounds (≤ 10 cm median, ≥ 60 % registered) leave a factor five
    for COLMAP's machine-to-machine differences on a capture this small."""
    run = myroom.reconstruct(walks, mapper="global")
    check = myroom.label_check(run, compare_with="incremental")
    assert set(check.index.get_level_values("mapper")) == {"global", "incremental"}
    overall = check.xs("all walks", level="walk")
    for mapper, row in overall.iterrows():
        registered, total = map(int, row["registered"].split("/"))
        assert total == 45 and registered >= 27, (mapper, row["registered"])
        assert row["median position cm"] <= 10 and row["median rotation °"] <= 3, (mapper, row.to_dict())
    sentence = myroom.label_sentence(check)
    assert "global mapper" in sentence and "incremental mapper" in sentence
    assert "no true pose" in myroom.label_sentence(None)
