"""The scene suite: stand-ins for the thesis' datasets (``tab:datasetsizes``), and rendering them.

=================  =========================  ==========================================
family             scenes                     what they stand in for
=================  =========================  ==========================================
``7scenes``        chess fire heads office    the 7 small 7Scenes scenes, their extents,
                   pumpkin redkitchen stairs  the 7Scenes Kinect (640×480, f = 525 px)
``university``     uni_office uni_meeting     the University rooms: 6-9 m, rows of
                   uni_kitchen ...            identical desks and chairs (aliasing)
``cambridge``      greatcourt kingscollege    outdoor facades and a 500 m street, coarse
                   oldhospital shopfacade     textures, a video camera
                   stmaryschurch street
``uwa``            uwa_lab_plain uwa_lab_rich the thesis' lab, 3.3×2.7×4.6 m, before and
                                              after adding posters (Exp 0.3 vs 1.1)
``building``       westwing                   lobby + symmetric hallway + lab (Exp 0.2/0.4)
=================  =========================  ==========================================

At the ``paper`` profile the train/test counts are the thesis'; ``book`` renders 1/20 of them,
``smoke`` 1/200 (with minimums), at lower resolutions. Rendering goes through the step cache:
the output folder is a pure function of (scene spec, profile, seed, :data:`SCENES_VERSION`).

Render options per profile: block interpolation and motion blur (where the camera has a shutter
time) always; shadow rays only at ``paper`` (they cost about a quarter more time per frame and
change little but the floor under furniture), unless ``shadows=`` says otherwise.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from geoloss.cache import cached_dir
from geoloss.datasets import write_7scenes_splits
from geoloss.errors import GeolossError
from geoloss.profiles import Profile, get_profile
from geoloss.scenes.builders import Room, build_building_floor, build_outdoor, build_room
from geoloss.scenes.cameras import Camera, get_camera
from geoloss.scenes.mesh import Scene
from geoloss.scenes.render import RenderOptions, render_frames
from geoloss.scenes.trajectories import Trajectory, arc_walk, handheld, survey
from geoloss.scenes.writers import SevenScenesSink, write_mesh_ply

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "SCENES",
    "SCENES_VERSION",
    "SceneSpec",
    "build_scene",
    "camera_for",
    "plan_sequences",
    "look_targets_in",
    "planned_poses",
    "render_scene",
    "scene_spec",
    "suite_table",
]

#: bump when a change of the scene code changes rendered bytes (invalidates cached renders)
SCENES_VERSION = 4  # 3: 7Scenes-like arc walks and novel paths, unrepeated room surfaces; 4: arc walks as long as at full scale


@dataclass(frozen=True)
class SceneSpec:
    """One scene of the suite: how to build it, the camera, and the thesis' counts."""

    name: str
    family: str
    extents: str  # as printed in tab:datasetsizes (metres)
    builder: str  # room | outdoor | building
    params: dict = field(default_factory=dict)
    camera: str = "kinect7scenes"
    n_train: int = 1000
    n_test: int = 500
    sequences: tuple[int, int] = (1, 1)  # (train, test) sequences at the paper profile
    speed: float = 0.3  # walking speed of the hand-held camera, m/s
    survey_first: bool = True  # the first training sequence is a full-coverage survey
    #: "7scenes": every sequence an arc walk over the same space, test sequences interleaved
    #: with the training ones, plus "novel" test sequences on independent paths; "independent":
    #: independent hand-held paths (the first training one a survey), test sequences after them
    paths: str = "independent"


def _room(name, size, style, richness, ext, n_train, n_test, seqs, **kw) -> SceneSpec:
    # unrepeated wall and floor textures: identical walls facing different ways would make the
    # rotation ambiguous (and gave SfM false matches in the labs)
    room = dict(size=size, style=style, richness=richness, unique_surfaces=True, **kw)
    return SceneSpec(name, "7scenes", ext, "room", room, "kinect7scenes", n_train, n_test, seqs,
                     survey_first=False, paths="7scenes")


def _uni(name, size, style, ext, n_train, n_test, layout="rows", **kw) -> SceneSpec:
    # the repeated furniture is the point of these rooms (perceptual aliasing); the walls are not
    room = dict(size=size, style=style, richness=0.45, repetition=0.85, layout=layout,
                windows=2, doors=2, lamps=(3, 2), unique_surfaces=True, **kw)
    return SceneSpec(name, "university", ext, "room", room, "kinect7scenes", n_train, n_test, (2, 1),
                     survey_first=False, paths="7scenes")


def _out(name, extent, layout, n_train, n_test) -> SceneSpec:
    ext = f"{extent[0]:g}×{extent[1]:g}"
    return SceneSpec(name, "cambridge", ext, "outdoor", {"extent": extent, "layout": layout}, "dslr",
                     n_train, n_test, (3, 2), speed=1.2, survey_first=False)


SCENES: dict[str, SceneSpec] = {s.name: s for s in [
    _room("chess", (5.0, 2.6, 4.0), "chess", 0.7, "3×2×1", 4000, 2000, (4, 2)),
    _room("fire", (4.5, 2.6, 3.6), "fire", 0.6, "2.5×1×1", 2000, 2000, (2, 2), floor="wood"),
    _room("heads", (4.0, 2.5, 3.5), "heads", 0.6, "2×0.5×1", 1000, 1000, (1, 1)),
    _room("office", (5.0, 2.7, 4.5), "office", 0.8, "2.5×2×1.5", 6000, 4000, (6, 4)),
    _room("pumpkin", (4.5, 2.6, 4.0), "pumpkin", 0.6, "2.5×2×1", 4000, 2000, (4, 2), floor="tiles"),
    _room("redkitchen", (6.0, 2.7, 5.0), "kitchen", 0.7, "4×3×1.5", 7000, 5000, (7, 5), floor="tiles", windows=2),
    _room("stairs", (4.5, 3.2, 5.0), "stairs", 0.4, "2.5×2×1.5", 2000, 1000, (4, 2), floor="wood"),
    _uni("uni_office", (7.0, 2.8, 4.5), "office", "7×4.5", 2196, 1099),
    _uni("uni_meeting", (6.5, 2.8, 3.4), "meeting", "6.5×2", 1701, 945),
    _uni("uni_kitchen", (6.0, 2.8, 7.0), "kitchen", "6×7", 2076, 990, layout="walls"),
    _uni("uni_conference", (5.5, 2.8, 7.5), "meeting", "5.5×7.5", 1838, 949),
    _uni("uni_coffee", (6.0, 2.8, 9.0), "kitchen", "6×9", 2071, 959),
    _out("greatcourt", (95.0, 80.0), "court", 1532, 760),
    _out("kingscollege", (140.0, 40.0), "facade", 1220, 343),
    _out("oldhospital", (50.0, 40.0), "court", 895, 182),
    _out("shopfacade", (35.0, 25.0), "shops", 231, 103),
    _out("stmaryschurch", (80.0, 60.0), "church", 1487, 530),
    _out("street", (500.0, 100.0), "street", 3015, 2923),
    SceneSpec("uwa_lab_plain", "uwa", "3.3×2.7×4.6", "room",
              dict(size=(3.3, 2.7, 4.6), style="lab", richness=0.0, floor="plain", windows=1, doors=1,
                   lamps=(1, 2), wall_colour=(228, 228, 224), unique_surfaces=True), "dslr", 2288, 1000, (10, 5)),
    SceneSpec("uwa_lab_rich", "uwa", "3.3×2.7×4.6", "room",
              dict(size=(3.3, 2.7, 4.6), style="lab", richness=1.0, floor="carpet", windows=1, doors=1,
                   lamps=(1, 2), wall_colour=(228, 228, 224), unique_surfaces=True), "dslr", 2288, 1000, (10, 5)),
    SceneSpec("westwing", "building", "48×9 (floor)", "building", {"hallway_length": 30.0},
              "dslr", 1500, 600, (3, 3), speed=0.6, survey_first=False),
]}


def scene_spec(name: str) -> SceneSpec:
    """The :class:`SceneSpec` of suite scene ``name``; a one-line error for an unknown name."""
    if name not in SCENES:
        raise GeolossError(f"unknown scene {name!r}; `geoloss scenes list` shows the {len(SCENES)} scenes")
    return SCENES[name]


def build_scene(name: str, seed: int = 0) -> Scene:
    """Build suite scene ``name`` (a pure function of name and seed)."""
    spec = scene_spec(name)
    if spec.builder == "room":
        params = dict(spec.params)
        params["size"] = tuple(params["size"])
        if "lamps" in params:
            params["lamps"] = tuple(params["lamps"])
        return build_room(name, Room(**params), seed=seed)
    if spec.builder == "outdoor":
        return build_outdoor(name, tuple(spec.params["extent"]), spec.params["layout"], seed=seed)
    if spec.builder == "building":
        return build_building_floor(name, seed=seed, **spec.params)
    raise ValueError(f"unknown builder {spec.builder!r}")


def camera_for(name: str, profile: str | Profile) -> Camera:
    """The scene's camera at the profile's resolution."""
    spec = scene_spec(name)
    cam = get_camera(spec.camera)
    return cam.scaled(get_profile(profile).image_scale[cam.name])


def _counts(spec: SceneSpec, prof: Profile) -> tuple[int, int]:
    n_tr = max(prof.min_train, round(spec.n_train * prof.frame_scale))
    n_te = max(prof.min_test, round(spec.n_test * prof.frame_scale))
    return n_tr, n_te


def _split_sizes(total: int, n_seq: int, min_len: int) -> list[int]:
    n_seq = max(1, min(n_seq, total // max(min_len, 1)))
    base = [total // n_seq] * n_seq
    for k in range(total - sum(base)):
        base[k] += 1
    return base


def _interleaved(n_train: int, n_test: int) -> list[str]:
    """Splits of ``n_train + n_test`` sequences in recording order, the test ones spread among
    the training ones (4 + 2: train, train, test, train, train, test)."""
    ranks = [((i + 1) / n_train, 0, "train") for i in range(n_train)]
    ranks += [((j + 1) / n_test, 1, "test") for j in range(n_test)]
    return [split for _, _, split in sorted(ranks)]


def plan_sequences(name: str, profile: str | Profile, seed: int = 0,
                   scene: Scene | None = None) -> list[dict]:
    """The sequences to render: ``[{sequence, split, trajectory, region}]``, numbered from 1.

    ``paths="7scenes"`` scenes (the 7Scenes and University stand-ins): every train and test
    sequence is an :func:`~geoloss.scenes.trajectories.arc_walk` over the same space, the test
    ones interleaved with the training ones, as in 7Scenes; then as many frames again of
    ``"novel"`` test sequences on independent hand-held paths that go where no training path
    went (the harder split). Other scenes: independent hand-held paths (the first training
    sequence a survey when ``survey_first``), the test sequences after the training ones.
    Each sequence gets its own generator ``default_rng([seed, sequence])``.
    """
    spec, prof = scene_spec(name), get_profile(profile)
    scene = scene or build_scene(name, seed)
    n_tr, n_te = _counts(spec, prof)
    regions = list(scene.regions.items())
    lengths = {split: _split_sizes(total, n_seq, prof.min_sequence)
               for split, total, n_seq in (("train", n_tr, spec.sequences[0]), ("test", n_te, spec.sequences[1]))}
    if spec.paths == "7scenes":
        order = _interleaved(len(lengths["train"]), len(lengths["test"])) + ["novel"] * len(lengths["test"])
        lengths["novel"] = list(lengths["test"])
    elif spec.paths == "independent":
        order = ["train"] * len(lengths["train"]) + ["test"] * len(lengths["test"])
    else:
        raise ValueError(f"unknown paths {spec.paths!r}")
    taken = dict.fromkeys(lengths, 0)
    plan = []
    for k, split in enumerate(order, start=1):
        length = lengths[split][taken[split]]
        first = taken["train"] == 0 and split == "train"
        taken[split] += 1
        rng = np.random.default_rng([seed, k])
        region_name, region = regions[(k - 1) % len(regions)]
        if spec.paths == "7scenes" and split != "novel":
            # A scaled-down split is the full one subsampled in time: each sequence walks as
            # long as its full-scale sequence (the thesis' count over the sequences, every 5th
            # frame of 50 fps), keeping every k-th frame, so fewer frames still cover the space
            # as 7Scenes' sequences do, instead of shorter walks that cover a part of it.
            full = (spec.n_train if split == "train" else spec.n_test) / max(
                len(lengths["train" if split == "train" else "test"]), 1)
            stride = max(5, round(5 * full / max(length, 1)))
            traj = arc_walk(region, length, rng, speed=spec.speed, stride=stride)
        elif first and spec.survey_first:
            traj = survey(region, length, rng)
        else:
            traj = handheld(region, length, rng, targets=look_targets_in(scene, region), speed=spec.speed)
        plan.append({"sequence": k, "split": split, "trajectory": traj, "region": region_name})
    return plan


def look_targets_in(scene: Scene, region) -> np.ndarray | None:
    """Look targets near a region (for a building floor: those of the room the camera is in)."""
    t = scene.look_targets
    if t is None or len(t) == 0:
        return None
    lo, hi = (np.asarray(a, float) for a in region)
    pad = np.array([3.0, 10.0, 3.0])
    near = np.all((t >= lo - pad) & (t <= hi + pad), axis=1)
    return t[near] if near.sum() >= 3 else t


def _render_into(folder: Path, scene: Scene, camera: Camera, plan: list[dict], seed: int,
                 workers: int | None, progress: bool, shadows: bool, depth: bool = True) -> None:
    jobs, starts, index = [], [], 0
    for item in plan:
        traj: Trajectory = item["trajectory"]
        starts.append((index, item["sequence"]))
        jobs += traj.jobs(index)
        index += len(traj)
    sink = SevenScenesSink(str(folder), tuple(starts), depth=depth)
    it = render_frames(scene, camera, jobs, options=RenderOptions(shadows=shadows), seed=seed,
                       workers=workers, sink=sink)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, total=len(jobs), desc=f"render {scene.name}", unit="frame")
    for _ in it:
        pass
    write_7scenes_splits(folder, *([i["sequence"] for i in plan if i["split"] == split]
                                   for split in ("train", "test", "novel")))


def _meta(name: str, profile: Profile, seed: int, camera: Camera, plan: list[dict]) -> dict:
    spec = scene_spec(name)
    return {
        "scene": name, "family": spec.family, "extents": spec.extents,
        "profile": get_profile(profile).name, "seed": seed,
        "camera": asdict(camera), "K": camera.K.tolist(),
        "sequences": [{"sequence": i["sequence"], "split": i["split"], "kind": i["trajectory"].kind,
                       "region": i["region"], "frames": len(i["trajectory"])} for i in plan],
        "version": SCENES_VERSION,
    }


def render_scene(name: str, profile: str = "smoke", seed: int = 0, out: str | Path | None = None,
                 workers: int | None = None, progress: bool = False, shadows: bool | None = None,
                 mesh: bool = True, overwrite: bool = False,
                 frame_scale: float | None = None) -> Path:
    """Render suite scene ``name`` at ``profile`` into the step cache; returns the folder.

    The folder is a 7Scenes-layout scene (``seq-XX/frame-XXXXXX.{color.png,depth.png,pose.txt}``,
    ``TrainSplit.txt``, ``TestSplit.txt``) plus ``scene.json`` (camera, sequences) and, with
    ``mesh``, ``mesh.ply``. With ``out`` the result is also copied to ``out`` (replacing it).
    ``shadows``: cast shadow rays (default: the profile's, on only at ``paper``).
    ``frame_scale``: override the profile's share of the thesis' image counts (e.g. 1/8 for a
    denser training set than ``book``'s 1/20).
    """
    spec, prof = scene_spec(name), get_profile(profile)
    if frame_scale is not None:  # a denser (or sparser) suite than the profile's
        prof = replace(prof, frame_scale=float(frame_scale))
    shadows = prof.shadows if shadows is None else bool(shadows)
    render_settings = {k: v for k, v in asdict(prof).items() if k != "purpose"}
    config = {"scene": asdict(spec), "profile": render_settings, "seed": int(seed),
              "shadows": bool(shadows), "mesh": bool(mesh), "version": SCENES_VERSION}

    def build(folder: Path) -> None:
        scene = build_scene(name, seed)
        camera = camera_for(name, prof)
        plan = plan_sequences(name, prof, seed, scene)
        _render_into(folder, scene, camera, plan, seed, workers, progress, shadows)
        (folder / "scene.json").write_text(json.dumps(_meta(name, prof, seed, camera, plan), indent=1))
        if mesh:
            write_mesh_ply(folder / "mesh.ply", scene)

    path = cached_dir("scenes", config, build, name=f"{name}-{prof.name}", overwrite=overwrite)
    if out is not None:
        out = Path(out)
        if out.exists():
            shutil.rmtree(out)
        shutil.copytree(path, out)
        return out
    return path


def planned_poses(name: str, profile: str = "smoke", seed: int = 0) -> pd.DataFrame:
    """The pose table (:data:`geoloss.datasets.TABLE_COLUMNS`) that :func:`render_scene` would
    write for ``name`` at ``profile``, without rendering a frame: the planned sequences' poses,
    splits and frame names (``<name>/seq-XX/frame-XXXXXX.color.png``, files that do not exist).
    What a table of sizes, extents or the pose oracle needs, in a second instead of minutes."""
    from geoloss.datasets import table_from_poses

    prof = get_profile(profile)
    plan = plan_sequences(name, prof, seed, build_scene(name, seed))
    images, ps, qs, seqs, splits = [], [], [], [], []
    for item in plan:
        traj: Trajectory = item["trajectory"]
        folder = f"seq-{item['sequence']:02d}"
        images += [f"{name}/{folder}/frame-{i:06d}.color.png" for i in range(len(traj))]
        ps.append(traj.p)
        qs.append(traj.q)
        seqs += [folder] * len(traj)
        splits += [item["split"]] * len(traj)
    return table_from_poses(images, np.concatenate(ps), np.concatenate(qs), seqs, splits)


def suite_table(profile: str | None = None) -> list[dict]:
    """One row per scene: family, extents, the thesis' counts and (with ``profile``) the rendered ones."""
    rows = []
    for s in SCENES.values():
        row = {"scene": s.name, "family": s.family, "extents_m": s.extents, "camera": s.camera,
               "train_paper": s.n_train, "test_paper": s.n_test}
        if profile is not None:
            n_tr, n_te = _counts(s, get_profile(profile))
            cam = camera_for(s.name, profile)
            row.update({f"train_{profile}": n_tr, f"test_{profile}": n_te, "resolution": f"{cam.width}×{cam.height}"})
        rows.append(row)
    return rows


