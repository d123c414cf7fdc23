"""The scenes chapter, one call per result: sample frames, hard cases, camera paths, SIFT
keypoints and the SfM check (rich vs plain lab), the last one cached.

Everything renders straight from the scene engine (no 7Scenes folders); :func:`sfm_check`
renders a survey capture (:func:`~geoloss.scenes.capture.render_capture`) and runs
:func:`geoloss.photogrammetry.run_sfm` on it, cached under the step ``scene_sfm`` (key: scene,
frames, image width, seed, the SfM options and the bytes of the images).
"""

from __future__ import annotations

import json
import time
import warnings
from dataclasses import asdict
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd

from geoloss import photogrammetry
from geoloss.cache import cached_dir
from geoloss.datasets import table_from_poses
from geoloss.geometry import look_at, yaw_pitch_quat
from geoloss.parallel import side_by_side
from geoloss.photogrammetry import sift_keypoints
from geoloss.profiles import get_profile
from geoloss.scenes import build_scene
from geoloss.scenes.cameras import Camera, get_camera
from geoloss.scenes.capture import capture_camera, render_capture
from geoloss.scenes.mesh import Scene
from geoloss.scenes.render import Renderer, RenderOptions
from geoloss.scenes.suite import SCENES, SCENES_VERSION, camera_for, plan_sequences, suite_table
from geoloss.scenes.trajectories import turtlebot_spin

__all__ = ["SFM_SCENES", "build_scene", "camera_path_table", "hard_frames", "sample_frames",
           "sfm_check", "sfm_summary", "sift_samples", "suite_overview"]

#: the SfM check's pair: the thesis' lab before and after adding posters (Exp 0.3 vs 1.1)
SFM_SCENES = ("uwa_lab_rich", "uwa_lab_plain")


def _render_one(scene: Scene, camera: Camera, p, q, index: int = 0, p_open=None, q_open=None,
                options: RenderOptions | None = None) -> np.ndarray:
    r = Renderer(scene, camera, options or RenderOptions(), seed=0)
    return r.render(p, q, index, p_open, q_open).rgb


def _median_depth(renderer: Renderer, job: tuple) -> float:
    """Median depth (m) of the rays that hit something, from pose ``job[1:3]``."""
    t = renderer.cast(job[1], job[2])["t"]
    t = t[np.isfinite(t)]
    return float(np.median(t)) if len(t) else 0.0


def suite_overview(profile: str = "smoke", scenes: list[str] | None = None) -> pd.DataFrame:
    """The suite table (:func:`~geoloss.scenes.suite.suite_table`) as a DataFrame: family,
    extents (m), camera, the thesis' train/test counts and those rendered at ``profile``."""
    rows = [r for r in suite_table(profile) if scenes is None or r["scene"] in scenes]
    return pd.DataFrame(rows).set_index("scene")


def sample_frames(profile: str = "smoke", scenes: list[str] | None = None,
                  seed: int = 0, candidates: int = 8) -> tuple[list[np.ndarray], list[str]]:
    """One frame of each suite scene (default: all) at ``profile``'s resolution: of
    ``candidates`` frames spread over its sequences (train and test), the one with the largest
    median depth (the widest view, not a close-up of a poster). Returns ``(images, titles)``
    for :func:`geoloss.viz.plot_frames`."""
    images, titles = [], []
    for name in scenes or list(SCENES):
        scene = build_scene(name, seed)
        camera = camera_for(name, profile)
        plan = plan_sequences(name, profile, seed, scene)
        jobs = [j for item in plan for j in item["trajectory"].jobs()]
        renderer = Renderer(scene, camera, RenderOptions(), seed=seed)
        picks = jobs[len(jobs) // (2 * candidates):: max(1, len(jobs) // candidates)][:candidates]

        job = max(picks, key=lambda j, r=renderer: _median_depth(r, j))
        images.append(renderer.render(job[1], job[2], job[0], job[3], job[4]).rgb)
        titles.append(f"{name} ({SCENES[name].family}, {camera.width}×{camera.height})")
    return images, titles


def hard_frames(profile: str = "smoke", seed: int = 0) -> tuple[list[np.ndarray], list[str]]:
    """The suite's hard cases, as ``(images, titles)``:

    * motion blur — a hand-held Kinect panning at 200°/s in ``chess`` (2° during the 10 ms
      exposure), with and without blur, and the TurtleBot's low, dark, noisy Kinect turning
      on the spot at 90°/s in ``uni_office``;
    * repetition — ``uni_office``'s rows of identical desks and chairs;
    * texture-less walls — the plain lab (``uwa_lab_plain``) and the rich one, same pose;
    * the symmetric hallway of ``westwing``, seen from both ends.
    """
    images: list[np.ndarray] = []
    titles: list[str] = []

    def mid(region):
        lo, hi = region
        return (np.asarray(lo) + np.asarray(hi)) / 2

    # motion blur: a fast pan of the hand-held camera
    scene = build_scene("chess", seed)
    cam = camera_for("chess", profile)
    p = mid(scene.camera_region)
    yaw = np.radians(200.0)
    q, q_open = yaw_pitch_quat(np.array(yaw), -0.2), yaw_pitch_quat(np.array(yaw - np.radians(2.0)), -0.2)
    for blur in (True, False):
        opts = RenderOptions(motion_blur_samples=6 if blur else 0)
        images.append(_render_one(scene, cam, p, q, 0, p, q_open, options=opts))
        titles.append(f"chess, hand-held pan at 200°/s: {'motion blur' if blur else 'no blur'}")
    # repetition: along the rows of desks, from the end wall
    scene = build_scene("uni_office", seed)
    cam = camera_for("uni_office", profile)
    lo, hi = scene.camera_region
    zc = (lo[2] + hi[2]) / 2
    p = np.array([lo[0], hi[1], zc])
    images.append(_render_one(scene, cam, p, look_at(p, np.array([hi[0] + 1.0, 0.5, zc]))))
    titles.append("uni_office: rows of identical desks")
    # the TurtleBot's camera turning on the spot
    tb = get_camera("kinect_turtlebot").scaled(get_profile(profile).image_scale["kinect_turtlebot"])
    spin = turtlebot_spin((lo[0] + 0.3, lo[2]), 120, turns=1.0, start_yaw=np.pi / 4 - 0.3)  # 3°/frame, 30 fps
    j = spin.jobs()[5]
    images.append(_render_one(scene, tb, *j[1:3], j[0], *j[3:]))
    titles.append("uni_office, TurtleBot Kinect turning at 90°/s")
    # texture-less: the same pose in the plain and the rich lab
    for name in ("uwa_lab_plain", "uwa_lab_rich"):
        scene = build_scene(name, seed)
        cam = camera_for(name, profile)
        lo, hi = scene.camera_region
        p = np.array([(lo[0] + hi[0]) / 2, 1.5, hi[2]])
        q = look_at(p, np.array([hi[0] + 0.8, 1.3, lo[2] - 0.5]))
        images.append(_render_one(scene, cam, p, q))
        titles.append(f"{name}: {'texture-less walls' if name.endswith('plain') else 'posters'}")
    # the symmetric hallway, from both ends
    scene = build_scene("westwing", seed)
    cam = camera_for("westwing", profile)
    lo, hi = scene.regions["hallway"]
    zc = (lo[2] + hi[2]) / 2
    for x0, x1, label in ((lo[0] + 2.0, hi[0], "looking east"), (hi[0] - 2.0, lo[0], "looking west")):
        p = np.array([x0, 1.5, zc])
        images.append(_render_one(scene, cam, p, look_at(p, np.array([x1, 1.4, zc]))))
        titles.append(f"westwing hallway, {label}")
    return images, titles


def camera_path_table(name: str, profile: str = "smoke", seed: int = 0,
                      scene: Scene | None = None) -> pd.DataFrame:
    """The planned camera paths of a suite scene at ``profile`` as a pose table (the columns
    of :func:`geoloss.datasets.table_from_poses`: ``sequence``, ``split``, ``px..qz``; image
    names are placeholders) — what :func:`~geoloss.scenes.suite.render_scene` would render."""
    parts = []
    for item in plan_sequences(name, profile, seed, scene):
        traj = item["trajectory"]
        seq = f"seq-{item['sequence']:02d}"
        images = [f"{seq}/frame-{k:06d}.color.png" for k in range(len(traj))]
        parts.append(table_from_poses(images, traj.p, traj.q, seq, item["split"]))
    return pd.concat(parts, ignore_index=True)


def sift_samples(profile: str = "smoke", seed: int = 0, width: int | None = None) -> list[dict]:
    """SIFT on the same view of the plain and the rich lab (the thesis' ``tab:siftsamples``):
    ``[{scene, image, keypoints, count}]``. ``width``: image width in pixels (default: the
    profile's DSLR resolution)."""
    out = []
    for name in ("uwa_lab_plain", "uwa_lab_rich"):
        scene = build_scene(name, seed)
        cam = camera_for(name, profile) if width is None else get_camera("dslr").scaled(width / 1920)
        lo, hi = scene.camera_region
        p = np.array([hi[0], 1.4, hi[2]])
        q = look_at(p, np.array([lo[0] - 0.5, 1.2, lo[2] - 0.8]))
        img = _render_one(scene, cam, p, q)
        kp = sift_keypoints(img)
        out.append({"scene": name, "image": img, "keypoints": kp, "count": len(kp)})
    return out


def _sfm_dir(name: str, frames: int, width: int, seed: int, workers: int | None) -> Path:
    """Render the survey and run SfM on it, through the step cache; returns the folder."""
    cam0 = get_camera(SCENES[name].camera)
    scale = width / cam0.width
    t0 = time.perf_counter()
    images = render_capture(name, 1, frames, "survey", camera_scale=scale, seed=seed, workers=workers)
    render_s = time.perf_counter() - t0
    options = photogrammetry.SfmOptions(matcher="exhaustive", camera=capture_camera(images).colmap_params())
    config = {"scene": name, "frames": int(frames), "width": int(width), "seed": int(seed),
              "options": asdict(options), "version": SCENES_VERSION}

    def build(folder: Path) -> None:
        t = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "fewer than 80 % registered"
            # a plain room may give no model: that is a result, recorded
            stats = photogrammetry.run_sfm(images, folder / "sfm", options=options, on_failure="record")
        info = {"scene": name, "frames": frames, "width": width, "seed": seed, **stats.as_dict(),
                "n_keypoints": int(stats.n_keypoints), "sfm_s": time.perf_counter() - t,
                "render_s": render_s}
        (folder / "sfm_check.json").write_text(json.dumps(info, indent=1, default=str))
        (folder / "sfm" / "database.db").unlink(missing_ok=True)  # large; the counts are kept

    return cached_dir("scene_sfm", config, build, inputs=[images], name=f"{name}-{frames}-{width}")


def sfm_check(frames: int = 150, width: int = 480, seed: int = 0, scenes: tuple[str, ...] = SFM_SCENES,
              workers: int | None = None) -> pd.DataFrame:
    """SfM (pycolmap, exhaustive matching) on a ``frames``-frame survey of each of ``scenes``
    at ``width`` pixels wide: one row per scene with registered images, models, 3D points,
    keypoints, verified pairs, reprojection error and the seconds it took (when computed).

    Cached: a second call with the same arguments reads the stored result. The scenes' SfM runs
    go side by side (:func:`geoloss.parallel.side_by_side`: deterministic SfM runs SIFT and the
    mapper on one thread), each rendering on ``workers`` processes (default: one per core; 1:
    everything in this process).
    """
    folders = side_by_side(*(partial(_sfm_dir, name, frames, width, seed, workers) for name in scenes),
                           workers=workers, what="the scenes' SfM check")
    rows = [json.loads((folder / "sfm_check.json").read_text()) for folder in folders]
    table = pd.DataFrame(rows).set_index("scene")
    cols = ["frames", "width", "n_registered", "registered_fraction", "n_models", "n_points3D",
            "n_keypoints", "n_matched_pairs", "mean_reprojection_error", "render_s", "sfm_s"]
    return table[cols]


def sfm_summary(table: pd.DataFrame, rich: str = "uwa_lab_rich", plain: str = "uwa_lab_plain",
                target: float = 0.95) -> str:
    """A plain-language verdict on :func:`sfm_check`'s table: does the rich lab register at
    least ``target`` of its frames, and does the plain one register clearly fewer (at most
    90 % of the rich count) or match far fewer pairs (at most half)?"""
    r, p = table.loc[rich], table.loc[plain]
    ok_rich = r["registered_fraction"] >= target
    fewer = p["n_registered"] <= 0.9 * r["n_registered"]
    fewer_pairs = p["n_matched_pairs"] <= 0.5 * r["n_matched_pairs"]
    lines = [
        f"The rich lab registered {int(r['n_registered'])} of {int(r['frames'])} frames "
        f"({r['registered_fraction']:.0%}) in {int(r['n_models'])} model(s) with "
        f"{int(r['n_points3D'])} points; {'at least' if ok_rich else 'below'} the {target:.0%} target.",
        f"The plain lab registered {int(p['n_registered'])} of {int(p['frames'])} "
        f"({p['registered_fraction']:.0%}) in {int(p['n_models'])} model(s) with "
        f"{int(p['n_points3D'])} points, from {int(p['n_matched_pairs'])} verified pairs "
        f"against the rich lab's {int(r['n_matched_pairs'])}.",
    ]
    if ok_rich and (fewer or fewer_pairs):
        what = []
        if fewer:
            what.append("registers clearly fewer frames")
        if fewer_pairs:
            what.append("matches far fewer pairs")
        lines.append("As in the thesis, texture is what SfM needs: the plain room " + " and ".join(what) + ".")
    else:
        lines.append("This run does NOT reproduce the thesis' contrast (see the numbers above).")
    return " ".join(lines)
