"""Captures: rendered image sets of a suite scene as SfM takes them, with exact ground truth.

One writer and one schema for every capture (the photogrammetry chapters, the scenes
chapter's SfM check, the tests)::

    <root>/camera.json            {"schema": 1, "scene", "kind", "camera": {...}, "colmap": [model, params]}
    <root>/seq-01/frame-000000.png
    <root>/seq-01/poses.csv       image,px,py,pz,qw,qx,qy,qz (the pose convention of geometry)
    <root>/seq-01/video.mp4       with video=True: the sequence's frames at 10 fps
    <root>/seq-02/...

A capture is an image root for :func:`geoloss.photogrammetry.prepare_images` /
:func:`~geoloss.photogrammetry.run_sfm` (each ``seq-XX`` is one sequence) and its ground truth
is read back by :func:`read_ground_truth`, which checks the folder against this schema.
Rendering goes through the step cache (step ``captures``): the folder is a pure function of
the scene spec, the capture's parameters and :data:`~geoloss.scenes.SCENES_VERSION`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from geoloss.cache import cached_dir
from geoloss.errors import DataError
from geoloss.scenes.cameras import Camera, get_camera
from geoloss.scenes.render import RenderOptions, render_sequences
from geoloss.scenes.suite import SCENES_VERSION, build_scene, look_targets_in, scene_spec
from geoloss.scenes.trajectories import handheld, orbit, photos, survey
from geoloss.scenes.writers import PngSink, write_video

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["CAPTURE_KINDS", "CAPTURE_SCHEMA", "capture_camera", "merge_captures", "read_ground_truth",
           "render_capture"]

#: version of the folder schema above (``camera.json``'s ``schema``)
CAPTURE_SCHEMA = 1
#: how the camera moves: see :func:`render_capture`
CAPTURE_KINDS = ("handheld", "survey", "orbit", "photos")
_POSE_HEADER = "image,px,py,pz,qw,qx,qy,qz"


def _trajectory(kind: str, scene, spec, region, frames: int, k: int, n_sequences: int, seed: int,
                stride: int, turns: float):
    rng = np.random.default_rng([seed, 2000 + k])
    if kind == "handheld":
        return handheld(region, frames, rng, targets=look_targets_in(scene, region), speed=spec.speed,
                        stride=stride)
    if kind == "survey":
        return survey(region, frames, rng, turns=turns, stride=stride)
    if kind == "orbit":  # the sequences walk consecutive stretches of one 150° arc
        arc = 150.0 / n_sequences
        return orbit(region, frames, arc_deg=arc * (frames - 1) / frames, start_deg=k * arc, stride=stride)
    if kind == "photos":
        return photos(region, frames, rng, look_targets_in(scene, region))
    raise ValueError(f"unknown capture kind {kind!r}; choose one of {', '.join(CAPTURE_KINDS)}")


def render_capture(scene: str, n_sequences: int = 1, frames: int = 40, kind: str = "handheld",
                   camera_scale: float = 1 / 6, seed: int = 0, region: str | None = None,
                   stride: int = 5, turns: float = 2.0, video: bool = False, shadows: bool = False,
                   workers: int | None = None, progress: bool = False) -> Path:
    """Render ``n_sequences`` sequences of ``frames`` frames of suite scene ``scene``; returns the
    capture's folder (cached, the schema of this module).

    ``kind``: ``handheld`` (video walked through the room, every ``stride``-th frame of 50 fps;
    the thesis: 5), ``survey`` (circling the middle while turning ``turns`` times all the way
    round), ``orbit`` (an arc round the room's middle looking at it, the sequences one after the
    other: the capture with the most SfM margin) or ``photos`` (individually taken, independent
    random poses). ``region``: one of the scene's regions (e.g. ``lobby``, ``hallway``, ``lab``
    of ``westwing``; default the whole camera region). ``camera_scale``: of the scene's camera
    (the DSLR's 1920×1080 at 1/6 is 320×180). ``video``: also an MP4 per sequence (10 fps).
    """
    if kind not in CAPTURE_KINDS:
        raise ValueError(f"unknown capture kind {kind!r}; choose one of {', '.join(CAPTURE_KINDS)}")
    spec = scene_spec(scene)
    config = {"scene": scene, "spec": asdict(spec), "n": n_sequences, "frames": frames, "kind": kind,
              "scale": camera_scale, "seed": seed, "region": region, "stride": stride, "turns": turns,
              "video": video, "shadows": shadows, "version": SCENES_VERSION,
              "schema": CAPTURE_SCHEMA}

    def build(folder: Path) -> None:
        sc = build_scene(scene, seed)
        camera = get_camera(spec.camera).scaled(camera_scale)
        reg = sc.regions[region] if region is not None else sc.camera_region
        trajectories = [_trajectory(kind, sc, spec, reg, frames, k, n_sequences, seed, stride, turns)
                        for k in range(n_sequences)]
        folders = [folder / f"seq-{k + 1:02d}" for k in range(n_sequences)]
        for d in folders:
            d.mkdir()
        # every sequence on one pool of processes (a pool's start costs more than a short sequence)
        it = render_sequences(sc, camera, [(seed + k, traj.jobs(), PngSink(str(d)))
                                           for k, (traj, d) in enumerate(zip(trajectories, folders, strict=True))],
                              options=RenderOptions(shadows=shadows), workers=workers)
        if progress:
            from tqdm.auto import tqdm

            it = tqdm(it, total=sum(len(t) for t in trajectories),
                      desc=f"render {scene} {region or ''} ({n_sequences} sequences)", unit="frame")
        for traj, d in zip(trajectories, folders, strict=True):
            rows = [_POSE_HEADER]
            for i in range(len(traj)):
                name = next(it)
                rows.append(",".join([name] + [f"{v:.9g}" for v in (*traj.p[i], *traj.q[i])]))
            (d / "poses.csv").write_text("\n".join(rows) + "\n")
            if video:
                from PIL import Image

                files = sorted(d.glob("frame-*.png"))
                write_video(d / "video.mp4", (np.asarray(Image.open(f)) for f in files), fps=10.0)
        for _ in it:  # the generator's end: its pool of processes shuts down here
            raise RuntimeError("the renderer returned more frames than the capture has poses")
        meta = {"schema": CAPTURE_SCHEMA, "scene": scene, "kind": kind, "region": region,
                "camera": asdict(camera), "colmap": list(camera.colmap_params())}
        (folder / "camera.json").write_text(json.dumps(meta, indent=1))

    name = f"{scene}-{region or 'all'}-{kind}-{n_sequences}x{frames}"
    return cached_dir("captures", config, build, name=name)


def _meta(root: Path) -> dict:
    path = root / "camera.json"
    if not path.is_file():
        raise DataError("not a capture folder: no camera.json (see geoloss.scenes.capture)", path=root)
    try:
        meta = json.loads(path.read_text())
    except ValueError as err:
        raise DataError(f"invalid JSON ({err})", path=path) from None
    if not isinstance(meta, dict) or meta.get("schema") != CAPTURE_SCHEMA:
        raise DataError(f"capture schema {meta.get('schema') if isinstance(meta, dict) else None!r}, "
                        f"expected {CAPTURE_SCHEMA}: re-render the capture", path=path)
    for key in ("camera", "colmap"):
        if key not in meta:
            raise DataError(f"no {key!r} entry", path=path)
    return meta


def capture_camera(root: str | Path) -> Camera:
    """The :class:`~geoloss.scenes.cameras.Camera` of a capture (its COLMAP parameters:
    ``capture_camera(root).colmap_params()``)."""
    return Camera(**_meta(Path(root))["camera"])


def read_ground_truth(root: str | Path) -> pd.DataFrame:
    """The true poses of a capture's frames, indexed by image name relative to the root
    (``seq-01/frame-000000.png``), columns ``px, py, pz, qw, qx, qy, qz``.

    Checked on load: ``camera.json`` of this schema, and in every ``seq-*`` folder a
    ``poses.csv`` that lists exactly the folder's PNG frames (a DataError names the file).
    """
    import pandas as pd

    root = Path(root)
    _meta(root)
    frames = []
    seqs = sorted(d for d in root.iterdir() if d.is_dir() and d.name.startswith("seq-"))
    if not seqs:
        raise DataError("a capture without seq-* folders", path=root)
    for d in seqs:
        csv = d / "poses.csv"
        if not csv.is_file():
            raise DataError("no poses.csv in the sequence folder", path=d)
        df = pd.read_csv(csv)
        if ",".join(df.columns) != _POSE_HEADER:
            raise DataError(f"header {','.join(df.columns)!r}, expected {_POSE_HEADER!r}", path=csv, line=1)
        listed, present = set(df["image"]), {f.name for f in d.glob("frame-*.png")}
        if listed != present:
            odd = sorted(listed ^ present)[:3]
            raise DataError(f"lists {len(listed)} frames, the folder has {len(present)} "
                            f"(e.g. {', '.join(odd)})", path=csv)
        df["image"] = [f"{d.name}/{nm}" for nm in df["image"]]
        frames.append(df)
    return pd.concat(frames, ignore_index=True).set_index("image")


def merge_captures(captures: Sequence[str | Path], first_frames: int | None = None) -> Path:
    """One capture whose sequences are those of several captures, renumbered ``seq-01, seq-02,
    ...`` in order (links, cached); ``first_frames`` keeps only the first frames of each sequence
    (subsets for a timing study). The camera is the first capture's."""
    captures = [Path(c).resolve() for c in captures]
    for c in captures:
        _meta(c)
    seqs = [d for c in captures for d in sorted(c.iterdir()) if d.is_dir() and d.name.startswith("seq-")]

    def build(folder: Path) -> None:
        gt = {c: read_ground_truth(c) for c in captures}
        for k, d in enumerate(seqs):
            out = folder / f"seq-{k + 1:02d}"
            out.mkdir()
            files = sorted(d.glob("frame-*.png"))[:first_frames]
            for f in files:
                (out / f.name).symlink_to(f)
            rows = gt[d.parent].loc[[f"{d.name}/{f.name}" for f in files]].reset_index()
            rows["image"] = [f.name for f in files]
            rows.to_csv(out / "poses.csv", index=False, float_format="%.9g")
        (folder / "camera.json").write_text((captures[0] / "camera.json").read_text())

    config = {"captures": [str(c) for c in captures], "first_frames": first_frames,
              "schema": CAPTURE_SCHEMA}
    return cached_dir("captures", config, build, name=f"merged-{len(seqs)}seq")
