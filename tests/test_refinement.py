"""Render-and-compare refinement (:mod:`geoloss.refinement`, chapter 4.1).

The refiners are tested on the suite's Chess with queries rendered by the scene's own renderer
(sensor noise, blur and exposure on; the refiner renders without them), so the truth is exact.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from geoloss import geometry
from geoloss.errors import DataError
from geoloss.refinement import RefineOptions, Refiner, ncc, perturb, ssim
from geoloss.scenes import suite
from geoloss.scenes.render import Renderer, RenderOptions


@pytest.fixture(scope="module")
def chess():
    """Chess, its camera at 320×240, and three test-like queries rendered with the sensor on."""
    scene = suite.build_scene("chess")
    camera = suite.camera_for("chess", "smoke")
    camera = camera.scaled(320 / camera.width)
    plan = suite.plan_sequences("chess", "smoke")
    jobs = plan[-1]["trajectory"].jobs()
    renderer = Renderer(scene, camera, RenderOptions(motion_blur_samples=0), seed=1)
    queries = []
    for index, p, q, *_ in jobs[:: max(1, len(jobs) // 3)][:3]:
        queries.append((renderer.render(p, q, index).rgb, np.asarray(p, float), np.asarray(q, float)))
    return scene, camera, queries


def _offset(p, q, metres: float, degrees: float, seed: int):
    """``(p, q)`` moved ``metres`` in a random direction and turned ``degrees`` about a random axis."""
    rng = np.random.default_rng(seed)
    d, axis = rng.normal(size=3), rng.normal(size=3)
    return perturb(p, q, metres * d / np.linalg.norm(d), np.deg2rad(degrees) * axis / np.linalg.norm(axis))


def test_ncc_is_invariant_to_gain_and_offset_and_batches():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 255, (30, 40))
    assert ncc(a, 0.5 * a + 20) == pytest.approx(1.0)
    assert ncc(a, -a) == pytest.approx(-1.0)
    batch = ncc(a, np.stack([a, rng.uniform(0, 255, (30, 40))]))
    assert batch.shape == (2,) and batch[0] == pytest.approx(1.0) and abs(batch[1]) < 0.1


def test_ssim_is_one_for_the_same_image_and_falls_with_noise():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 255, (30, 40))
    assert ssim(a, a) == pytest.approx(1.0)
    noise = rng.normal(0, 1, a.shape)
    assert 1.0 > ssim(a, a + 10 * noise) > ssim(a, a + 40 * noise)
    assert abs(ssim(a, rng.permutation(a.ravel()).reshape(a.shape))) < 0.1


def test_perturb_moves_in_the_world_and_turns_in_the_camera_frame():
    p, q = np.array([1.0, 2.0, 3.0]), geometry.yaw_pitch_quat(0.7, 0.2)
    p2, q2 = perturb(p, q, np.array([0.1, 0, 0]), np.array([0, np.deg2rad(10), 0]))
    assert np.allclose(p2, [1.1, 2.0, 3.0])
    assert geometry.rotation_error_deg(q2, q) == pytest.approx(10.0, abs=1e-6)
    # a turn about the camera's own y axis leaves the camera's y axis where it was
    assert np.allclose(geometry.quat_to_matrix(q2)[:, 1], geometry.quat_to_matrix(q)[:, 1])


def test_options_reject_unknown_methods_and_scores():
    with pytest.raises(ValueError, match="method"):
        RefineOptions(method="gradient")
    with pytest.raises(ValueError, match="score"):
        RefineOptions(score="mse")


@pytest.mark.slow
def test_matching_recovers_the_true_pose_from_a_regressor_sized_error(chess):
    """From 0.25 m / 12° off (the book's network: about 0.22 m / 11°) matching lands within 2 cm
    and 1°: the model is exact, so the error left is SIFT's sub-pixel noise (about 2 mm / 0.2° in
    the chapter); the 10× margin absorbs another machine's rounding in SIFT and RANSAC."""
    scene, camera, queries = chess
    refiner = Refiner(scene, camera, RefineOptions(method="match", iterations=2))
    for k, (image, p, q) in enumerate(queries):
        p0, q0 = _offset(p, q, 0.25, 12.0, seed=k)
        out = refiner.refine(image, p0, q0)
        assert out["accepted"] and out["score"] > out["score_initial"]
        assert geometry.position_error(out["p"], p) < 0.02
        assert geometry.rotation_error_deg(out["q"], q) < 1.0


@pytest.mark.slow
def test_a_failed_refinement_returns_the_estimate_unchanged(chess):
    """A query unlike anything in the scene (noise): nothing may replace the estimate."""
    scene, camera, queries = chess
    _, p, q = queries[0]
    noise = np.random.default_rng(0).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    for method in ("match", "sample"):
        refiner = Refiner(scene, camera, RefineOptions(method=method, iterations=2, candidates=8))
        out = refiner.refine(noise, p, q)
        assert not out["accepted"]
        assert np.array_equal(out["p"], p) and geometry.rotation_error_deg(out["q"], q) < 1e-6


@pytest.mark.slow
def test_sampling_never_lowers_the_score_and_is_seeded(chess):
    scene, camera, queries = chess
    image, p, q = queries[1]
    p0, q0 = _offset(p, q, 0.2, 10.0, seed=5)
    refiner = Refiner(scene, camera, RefineOptions(method="sample", iterations=3, candidates=8))
    rounds = list(refiner.rounds(image, p0, q0, index=7))
    scores = [r["score"] for r in rounds]
    assert len(rounds) == 4 and all(b >= a for a, b in zip(scores, scores[1:], strict=False))
    again = refiner.refine(image, p0, q0, index=7)
    assert np.array_equal(again["p"], rounds[-1]["p"])
    other = refiner.refine(image, p0, q0, index=8)
    assert not np.array_equal(other["p"], rounds[-1]["p"]) or not rounds[-1]["accepted"]


def test_a_dataset_without_a_scene_model_is_named(tmp_path):
    with pytest.raises(DataError, match="scene.json") as err:
        Refiner.from_dataset(tmp_path)
    assert str(tmp_path) in str(err.value)
    (tmp_path / "scene.json").write_text(json.dumps({"scene": "chess"}))
    with pytest.raises(DataError, match="not a suite scene"):
        Refiner.from_dataset(tmp_path)


def test_refiner_pickles_without_its_renderers(chess):
    import pickle

    scene, camera, _ = chess
    refiner = Refiner(scene, camera, RefineOptions(score_width=40)).prepare()
    clone = pickle.loads(pickle.dumps(refiner))
    assert clone.options == refiner.options and clone._renderers == {}


@pytest.mark.slow
def test_chapter_refinement_is_cached_and_tabulated(chess, tmp_path, monkeypatch):
    """:func:`experiments.refinement.refine` on a folder with a suite ``scene.json``: the rounds
    of every query (a stopped query carried forward), the table, and the cache's second answer."""
    from geoloss.experiments import refinement as rf

    monkeypatch.setenv("GEOLOSS_CACHE", str(tmp_path / "cache"))
    scene, camera, queries = chess
    folder = tmp_path / "chess"
    folder.mkdir()
    (folder / "scene.json").write_text(json.dumps({"scene": "chess", "seed": 0, "camera": camera.__dict__}))
    rows = []
    for k, (image, p, q) in enumerate(queries):
        path = folder / f"q{k}.png"
        from PIL import Image

        Image.fromarray(image).save(path)
        p0, q0 = _offset(p, q, 0.2, 10.0, seed=k)
        err = rf.evaluate.errors(p0, q0, p, q)
        rows.append({"image": str(path), **dict(zip(rf._HAT, [*p0, *q0], strict=True)),
                     **dict(zip(rf._POSE, [*p, *q], strict=True)),
                     "position_error_m": float(err["position_error_m"][0]),
                     "rotation_error_deg": float(err["rotation_error_deg"][0])})
    frames = pd.DataFrame(rows)
    options = RefineOptions(method="match", iterations=2)
    rounds = rf.refine(folder, frames, options, workers=1, progress=False)
    assert len(rounds) == len(frames) * 3 and set(rounds["round"]) == {0, 1, 2}
    table = rf.refinement_table(frames, {"match": rounds})
    assert table.loc["match", "position cut (×)"] > 5 and table.loc["match", "worse (%)"] == 0
    assert "met" in rf.goal_verdict(table)
    # against a reconstruction (a small scan's Poisson mesh): a step of its own, not the true
    # scene's answer; the refiner renders the mesh
    from geoloss.scenes.lidar import Mesh

    scanned = rf.scanned_model(stations=2, face_px=48, photo_px=96, depth=6)
    assert isinstance(rf._refiner(folder, options, scanned).scene, Mesh)
    against = rf.refine(folder, frames, options, workers=1, progress=False, model=scanned)
    assert len(against) == len(rounds)
    assert {d.name.split("-")[0:3] == ["chess", "match", "poisson"] for d in (tmp_path / "cache" / "refinements").iterdir()} == {True, False}
    both = rf.refinement_table(frames, {"match, true scene (ID 0)": rounds, "match, mesh (ID 0)": against},
                               network="network (ID 0)")
    assert "% of the queries within 5 cm" in rf.reconstruction_sentence(both, "match, true scene", "match, mesh")

    def boom(*args, **kwargs):
        raise AssertionError("refined again instead of read from the cache")

    monkeypatch.setattr(Refiner, "rounds", boom)
    again = rf.refine(folder, frames, options, workers=1, progress=False)
    pd.testing.assert_frame_equal(again, rounds)


def test_render_is_the_view_a_query_is_scored_against(chess):
    # the public render: the query's own pose gives its view (NCC near 1, the sensor's noise and
    # exposure apart), a pose 0.5 m and 20° off a different one; its width is the one asked for
    scene, camera, queries = chess
    image, p, q = queries[0]
    refiner = Refiner(scene, camera, RefineOptions())
    grey = image.astype(np.float32).mean(axis=2)
    at_truth = refiner.render(p, q, camera.width)
    assert at_truth.shape == image.shape and at_truth.dtype == np.uint8
    off = refiner.render(*_offset(p, q, 0.5, 20, seed=0), camera.width)
    assert ncc(grey, at_truth.astype(np.float32).mean(axis=2)) > 0.9
    assert ncc(grey, off.astype(np.float32).mean(axis=2)) < 0.7
    assert refiner.render(p, q, 160).shape[1] == 160


@pytest.mark.slow
def test_matching_refines_against_a_reconstructed_mesh_too(chess):
    """Issue 23: a robot has no true mesh, only a reconstruction. A Poisson mesh of a three-station
    scan of Chess (128 px faces, octree depth 8; 13 s to build) rendered by ``MeshRenderer``
    replaces the scene: from 0.25 m / 12° off, matching lands within 5 cm and 2° on every query
    (measured 0.9–2.0 cm / 0.2–0.6°; at depth 7 one of the three is not accepted): the mesh's
    colours and shape are coarse, not wrong."""
    from geoloss.refinement import MeshRenderer
    from geoloss.scenes.lidar import ScanOptions, poisson_mesh, scan

    scene, camera, queries = chess
    mesh = poisson_mesh(scan(scene, ScanOptions(stations=3, face_px=128, photo_px=128)), depth=8)
    view = MeshRenderer(mesh, camera).render(queries[0][1], queries[0][2])
    assert view.rgb.shape == (camera.height, camera.width, 3) and (view.depth > 0).mean() > 0.9
    refiner = Refiner(mesh, camera, RefineOptions(method="match", iterations=3))
    for k, (image, p, q) in enumerate(queries):
        p0, q0 = _offset(p, q, 0.25, 12.0, seed=k)
        out = refiner.refine(image, p0, q0)
        assert out["accepted"], k
        assert geometry.position_error(out["p"], p) < 0.05, k
        assert geometry.rotation_error_deg(out["q"], q) < 2.0, k
