"""Chapter 3.3: the thesis' chain run as one, from the capture alone (issue 23).

hand-held video of the lab → chapter 1.1's SfM (the same cached run) → its labels → a
reconstruction made from sensors, never the true mesh (a laser scan's Poisson mesh: chapter
0.1's pipeline) → the floor map made from that reconstruction, its free space compared with the
true map's → PoseNet trained on the SfM labels → localisers built only from those: the network,
the network refined by render-and-compare against the reconstruction, SIFT + PnP against the
SfM model, each fused with the wheel odometry in a particle filter that rejects outlier fixes
(:mod:`geoloss.navigation.fusion`), the robot turning on the spot until it is localised → closed-
loop point-to-point drives in the true lab: the robot plans on the reconstructed map and
collides with the true walls, beside perfect localisation and AMCL on the reconstructed map.

Frames: the SfM model is moved into the world by its similarity to the true poses (chapter
1.1's ``Experiment.sim``) — the simulator's knowledge of where the capture's frame lies, which
a real robot gets by building its map in the capture's frame; the labels' own errors stay.
"""

from __future__ import annotations

import hashlib
import io
import shutil
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from geoloss.navigation.floormap import FloorMap
from geoloss.verdicts import Verdict

__all__ = ["LOCALISERS", "SCANNED_LOCALISER", "Fleet", "RenderedRetrieval", "chain_verdicts", "drive", "first_drives",
           "goal_sentence", "localisers", "map_table", "reconstructed_map", "robot_maps", "scanned_localiser", "tasks",
           "with_robot_views"]

#: the chapter's localisers, in table order (``localisers`` builds any subset)
LOCALISERS = ("ground truth", "AMCL (reconstructed map)", "network + odometry (particle filter)",
              "network + refinement + odometry (particle filter)",
              "retrieval + refinement + odometry (particle filter)", "SIFT + PnP + odometry (particle filter)")

#: a floor point: a reconstruction's vertex within this height (m) of the floor
_FLOOR_BAND_M = 0.04


def reconstructed_map(mesh: Any, like: FloorMap | float, free_radius: float = 0.05) -> FloorMap:
    """The floor map of a reconstruction (``mesh.vertices``, world, y up) at ``like``'s
    resolution (a map's, or metres a cell) (:meth:`FloorMap.from_points`): vertices 5 cm – 1 m
    above the floor occupy their cells, floor vertices free theirs and those within
    ``free_radius`` (m); the rest unknown."""
    v = np.asarray(mesh.vertices, float)
    resolution = like.resolution if isinstance(like, FloorMap) else float(like)
    return FloorMap.from_points(v, free=v[np.abs(v[:, 1]) < _FLOOR_BAND_M], resolution=resolution,
                                band=(0.05, 1.0), free_radius=free_radius)


def map_table(mapped: FloorMap, truth: FloorMap) -> pd.DataFrame:
    """Free area (m²) of the reconstructed and the true map, and their free-space IoU."""
    def area(m: FloorMap) -> float:
        from geoloss.navigation.floormap import FREE

        return float((m.cells == FREE).sum()) * m.resolution**2

    return pd.DataFrame([{"map": "from the reconstruction", "free area m²": area(mapped),
                          "free-space IoU with the true map": mapped.free_iou(truth)},
                         {"map": "true (the scene's own surfaces)", "free area m²": area(truth),
                          "free-space IoU with the true map": 1.0}]).set_index("map")


def robot_maps(mapped: FloorMap, truth: FloorMap) -> dict[str, FloorMap]:
    """``{"map", "plan", "robot"}``: the reconstructed map (what AMCL matches scans against),
    it inflated by the Kobuki's radius plus the planner's margin (where the robot plans), and
    the *true* map inflated by the radius (where the robot's centre physically may be)."""
    from geoloss.experiments.navigation import PLAN_MARGIN
    from geoloss.navigation.robot import KOBUKI

    return {"map": mapped, "plan": mapped.inflate(KOBUKI.radius + PLAN_MARGIN),
            "robot": truth.inflate(KOBUKI.radius)}


def tasks(maps: dict[str, FloorMap], n: int, seed: int = 0, min_distance: float = 1.5) -> list[tuple]:
    """``n`` start–goal pairs (start: x, z, heading; goal: x, z) at least ``min_distance`` m
    apart on the planner's map whose start and goal are also free in the true world."""
    from geoloss.navigation.navigate import NoPath, random_tasks

    out: list[tuple] = []
    for k in range(50 * n):
        if len(out) == n:
            break
        try:
            ((start, goal),) = random_tasks(maps["plan"], 1, min_distance=min_distance, seed=seed * 7919 + k)
        except NoPath:
            continue
        if maps["robot"].is_free(np.asarray(start[:2])[None])[0] and maps["robot"].is_free(np.asarray(goal)[None])[0]:
            out.append((start, goal))
    return out


def with_robot_views(dataset: str | Path, mesh: Any, mapped: FloorMap, camera: Any, n: int,
                     scan_key: dict[str, Any], height: float | None = None, seed: int = 0) -> Path:
    """``dataset`` (7Scenes layout) plus ``n`` views rendered from the reconstruction ``mesh``
    at the robot camera's ``height`` (m, level, random headings) at random cells of the
    reconstructed map ``mapped`` at least the robot's radius from anything, through the training
    frames' ``camera`` (one image size a set), as one more training sequence — the robot's
    viewpoint, which the hand-held walks never take. Cached (``scan_key``: what made the mesh);
    ``n = 0`` returns ``dataset``."""
    if n <= 0:
        return Path(dataset)
    from geoloss.cache import cached_dir, file_fingerprint
    from geoloss.datasets.sevenscenes import write_7scenes_frame, write_7scenes_splits
    from geoloss.navigation.simulate import CAMERA_HEIGHT, floor_pose_to_camera
    from geoloss.refinement import MeshRenderer

    dataset = Path(dataset)
    height = CAMERA_HEIGHT if height is None else float(height)
    splits = {name: (dataset / f"{name}Split.txt").read_text().split() for name in ("Train", "Test")}
    key = {"dataset": str(dataset.resolve()), "train": file_fingerprint(dataset / "TrainSplit.txt"),
           "mesh": scan_key, "n": n, "height": height, "seed": seed, "camera": vars(camera), "version": 1}

    def build(folder: Path) -> None:
        for item in dataset.iterdir():  # the SfM-labelled frames, as they are
            (shutil.copytree if item.is_dir() else shutil.copy2)(item, folder / item.name)
        numbers = [int(s.removeprefix("sequence")) for names in splits.values() for s in names]
        views = max(numbers) + 1
        rng = np.random.default_rng(seed)
        floor_xz = _free_floor(mapped, n, rng)
        renderer = MeshRenderer(mesh, camera)
        for k, ((x, z), h) in enumerate(zip(floor_xz, rng.uniform(-np.pi, np.pi, n), strict=True)):
            p, q = floor_pose_to_camera(np.array([x, z, h]), height)
            write_7scenes_frame(folder, views, k, renderer.render(p, q).rgb, p, q)
        train = [int(s.removeprefix("sequence")) for s in splits["Train"]] + [views]
        write_7scenes_splits(folder, train, [int(s.removeprefix("sequence")) for s in splits["Test"]])

    return cached_dir("chain-sets", key, build, name=f"{dataset.name}-robot-views")


def _free_floor(mapped: FloorMap, n: int, rng: np.random.Generator, *, distinct: bool = False) -> np.ndarray:
    """``n`` floor points (x, z, m) at random free cells of ``mapped`` at least the Kobuki's radius
    from anything (where a robot-height view may stand); ``distinct``: no cell twice (so at most
    every such cell)."""
    from geoloss.navigation.floormap import FREE
    from geoloss.navigation.robot import KOBUKI

    cells = np.argwhere(mapped.inflate(KOBUKI.radius).cells == FREE)
    if distinct:
        return mapped.to_world(cells[rng.choice(len(cells), size=min(n, len(cells)), replace=False)])
    return mapped.to_world(cells[rng.integers(len(cells), size=n)])


class RenderedRetrieval:
    """A global localiser that needs no training: the reconstruction ``mesh`` rendered through
    the robot's ``camera`` at ``height`` (m) from ``places`` free cells of the reconstructed map
    (at least the robot's radius from anything) at ``headings`` headings each, every view
    described by EfficientNet-Lite0's pooled features; a frame's floor pose is its most similar
    view's (cosine). ``floor_poses(frames)`` is the network's interface, so it can start the
    refiner (:class:`~geoloss.navigation.fusion.RefinedFixes`): its heading is within half the
    headings' spacing of the view it found, well inside the refiner's reach."""

    def __init__(self, mesh: Any, mapped: FloorMap, camera: Any, height: float, places: int = 60,
                 headings: int = 12, seed: int = 0) -> None:
        from geoloss.cache import atomic_write_bytes, cached_dir

        # cached by what it is made of (the mesh's and the map's arrays, not their names): a
        # chapter's drives split over processes each build their localisers, and the database
        # is the slow part (1440 renders and descriptors at book)
        digest = hashlib.sha1()
        for array in (mesh.vertices, mesh.triangles, mesh.colours, mapped.cells):
            digest.update(np.ascontiguousarray(array).tobytes())
        config = {"mesh_and_map": digest.hexdigest(), "resolution": float(mapped.resolution),
                  "origin": [float(v) for v in mapped.origin], "camera": repr(camera), "height": float(height),
                  "places": int(places), "headings": int(headings), "seed": int(seed), "version": 1}

        def build(folder: Path) -> None:
            poses, descriptors = self._render(mesh, mapped, camera, height, places, headings, seed)
            buffer = io.BytesIO()
            np.savez(buffer, poses=poses, descriptors=descriptors)
            atomic_write_bytes(folder / "views.npz", buffer.getvalue())

        folder = cached_dir("retrieval-views", config, build, name=f"views-{places}x{headings}")
        with np.load(folder / "views.npz") as views:
            self.poses, self.descriptors = views["poses"], views["descriptors"]

    @staticmethod
    def _render(mesh: Any, mapped: FloorMap, camera: Any, height: float, places: int, headings: int,
                seed: int) -> tuple[np.ndarray, np.ndarray]:
        from geoloss.navigation.simulate import floor_pose_to_camera
        from geoloss.photogrammetry.sfm import descriptors_of
        from geoloss.refinement import MeshRenderer

        xz = _free_floor(mapped, places, np.random.default_rng(seed), distinct=True)
        yaws = np.linspace(-np.pi, np.pi, headings, endpoint=False)
        poses = np.array([[x, z, h] for x, z in xz for h in yaws])
        renderer = MeshRenderer(mesh, camera)
        return poses, descriptors_of(renderer.render(*floor_pose_to_camera(pose, height)).rgb for pose in poses)

    def floor_poses(self, frames: list[np.ndarray]) -> np.ndarray:
        """The floor pose (x, z, heading) of each frame's most similar rendered view."""
        from geoloss.photogrammetry.sfm import descriptors_of

        best = np.argmax(descriptors_of(frames) @ self.descriptors.T, axis=1)
        return self.poses[best].copy()


def localisers(names: list[str], *, predictor: Any, network: dict[str, Any], mesh: Any, kinect: Any,
               maps: dict[str, FloorMap], sfm_dir: Any, sim: Any, fix_every: int = 5,
               headings: int = 4, retrieval_places: int = 60, seed: int = 0) -> dict[str, Any]:
    """The localisers of :data:`LOCALISERS` named in ``names``, built from the capture only: the
    network (``predictor``; its σ from its own test split, ``network``), the reconstruction
    (``mesh``, refined against through the robot's camera, started from the network or from
    :class:`RenderedRetrieval` of its own views), the SfM model (``sfm_dir`` moved by ``sim``). Refinement and SIFT + PnP localise every ``fix_every``-th camera frame (they cost
    a large part of a second); the odometry carries the filter between fixes. Until the filter
    has a belief, the refiner tries the network's position at ``headings`` headings (the
    network's and evenly spaced others): refinement fails from more than about 45° off.
    ``retrieval_places``: the floor cells :class:`RenderedRetrieval` renders (12 headings each)."""
    from geoloss.navigation import localisers as loc
    from geoloss.navigation.fusion import (
        CameraParticleFilter,
        NetworkParticleFilter,
        RefinedFixes,
        StructureFixes,
    )
    from geoloss.photogrammetry.localize import StructureLocalizer
    from geoloss.refinement import RefineOptions, Refiner

    unknown = sorted(set(names) - set(LOCALISERS))
    if unknown:
        raise ValueError(f"unknown localiser(s) {unknown}; choose from {list(LOCALISERS)}")
    build = {
        "ground truth": lambda: loc.GroundTruth(),
        "AMCL (reconstructed map)": lambda: _named(loc.AMCLLocaliser(maps["map"], kinect, seed=seed),
                                                   "AMCL (reconstructed map)"),
        "network + odometry (particle filter)": lambda: NetworkParticleFilter(
            predictor, network["sigma_p"], network["sigma_h"], seed=seed),
        "network + refinement + odometry (particle filter)": lambda: CameraParticleFilter(
            RefinedFixes(Refiner(mesh, kinect.camera, RefineOptions(method="match", iterations=2)).prepare(),
                         predictor, height=kinect.height, every=fix_every, headings=headings),
            0.1, 0.1, seed=seed, name="network + refinement + odometry (particle filter)"),
        "retrieval + refinement + odometry (particle filter)": lambda: CameraParticleFilter(
            RefinedFixes(Refiner(mesh, kinect.camera, RefineOptions(method="match", iterations=2)).prepare(),
                         RenderedRetrieval(mesh, maps["map"], kinect.camera, kinect.height, places=retrieval_places,
                                           seed=seed),
                         height=kinect.height, every=fix_every),
            0.1, 0.1, seed=seed, name="retrieval + refinement + odometry (particle filter)"),
        "SIFT + PnP + odometry (particle filter)": lambda: CameraParticleFilter(
            StructureFixes(StructureLocalizer(sfm_dir, sim=sim), camera=kinect.camera, every=fix_every),
            0.1, 0.1, seed=seed, name="SIFT + PnP + odometry (particle filter)"),
    }
    return {name: build[name]() for name in names}


#: :func:`scanned_localiser`'s name in tables and plots
SCANNED_LOCALISER = "retrieval + refinement on a scan, odometry (hypotheses)"


def scanned_localiser(scene_name: str, camera: Any, height: float, floor: FloorMap, *, region: str | None = None,
                      stations: int = 6, face_px: int = 160, photo_px: int = 480, depth: int = 8,
                      places: int = 120, headings: int = 12, fix_every: int = 4, hypotheses: int = 4,
                      seed: int = 0) -> tuple[Any, Any]:
    """A camera localiser made from a laser scan alone, for a place that repeats itself (the West
    Wing's hallway of identical doors, Experiment 0.4): suite scene ``scene_name`` scanned from
    ``stations`` stations in its camera ``region`` (:func:`geoloss.scenes.lidar.stations`: along a
    corridor's centre line), the scan's Poisson mesh (octree ``depth``); every ``fix_every``-th
    frame :class:`RenderedRetrieval` over that mesh (``places`` free cells of ``floor`` ×
    ``headings``) picks a view and render-and-compare refinement against the mesh starts from it
    — never from the belief, so each fix is independent of the others — and a
    :class:`~geoloss.navigation.fusion.CameraParticleFilter` keeps up to ``hypotheses`` places
    the fixes have pointed to, scored by how many agreed lately: in the hallway over a quarter of
    the accepted fixes land a door period or the mirror image off, several in a row. ``camera``, ``height``: the robot's
    camera and its height (m). Returns the localiser (named :data:`SCANNED_LOCALISER`) and the mesh."""
    from geoloss.experiments.lidar import reconstruction_mesh
    from geoloss.navigation.fusion import CameraParticleFilter, RefinedFixes
    from geoloss.refinement import RefineOptions, Refiner
    from geoloss.scenes.lidar import ScanOptions

    mesh = reconstruction_mesh(scene_name, ScanOptions(stations=stations, face_px=face_px, photo_px=photo_px,
                                                       region=region), depth)
    retrieval = RenderedRetrieval(mesh, floor, camera, height, places=places, headings=headings, seed=seed)
    refiner = Refiner(mesh, camera, RefineOptions(method="match", iterations=2)).prepare()
    fixes = RefinedFixes(refiner, retrieval, height=height, every=fix_every, from_belief=False)
    return CameraParticleFilter(fixes, 0.1, 0.1, seed=seed, hypotheses=hypotheses, name=SCANNED_LOCALISER), mesh


def _named(localiser: Any, name: str) -> Any:
    localiser.name = name
    return localiser


@dataclass(frozen=True)
class Fleet:
    """The localisers of :func:`localisers` named ``names`` and the robot's Kinect, as the plain,
    picklable inputs that build them — what :func:`drive` needs to drive in other processes (a
    built localiser holds open3d and pycolmap objects that cannot travel). ``scene``: the true
    scene the robot drives in, built at ``layout`` (the suite's layout seed: the lab the capture
    filmed and the scanner scanned, seed 0 in chapter 3.3); ``seed``: the Kinect's noise and the
    filters' particles — a drive's seed, not another room; ``kinect_scale``: the Kinect's 640×480
    × this; ``checkpoint``: the network's (None when no named localiser needs it); the rest as
    :func:`localisers`' arguments."""

    names: tuple[str, ...]
    scene: str
    seed: int = 0
    kinect_scale: float = 0.25
    checkpoint: str | None = None
    network: dict[str, Any] = field(default_factory=dict)
    mesh: Any = None
    maps: dict[str, FloorMap] = field(default_factory=dict)
    sfm_dir: str | None = None
    sim: Any = None
    fix_every: int = 5
    headings: int = 4
    retrieval_places: int = 60
    layout: int = 0

    def kinect(self) -> Any:
        """The robot's Kinect in the true scene (at ``layout``; its noise drawn from ``seed``)."""
        from geoloss.navigation.simulate import Kinect
        from geoloss.scenes import build_scene

        # the layout is the captured room's: a drive at another seed in another room would be
        # localised against a reconstruction of a room it is not in (every camera fix rejected)
        return Kinect(build_scene(self.scene, self.layout), scale=self.kinect_scale, seed=self.seed)

    def prepare(self) -> None:
        """Compute what the localisers share through the step cache (the rendered retrieval
        database), so that processes building them read it instead of each rendering it."""
        if "retrieval + refinement + odometry (particle filter)" in self.names:
            kinect = self.kinect()
            RenderedRetrieval(self.mesh, self.maps["map"], kinect.camera, kinect.height,
                              places=self.retrieval_places, seed=self.seed)

    def build(self, kinect: Any | None = None, names: Iterable[str] | None = None) -> dict[str, Any]:
        """The localisers (:func:`localisers`) named ``names`` (default all the fleet's), for
        ``kinect`` (default :meth:`kinect`; a :class:`RobotCamera` where there is no simulator)."""
        from geoloss.navigation.localisers import PosePredictor

        predictor = PosePredictor.from_checkpoint(self.checkpoint) if self.checkpoint else None
        return localisers(list(self.names if names is None else names), predictor=predictor, network=self.network, mesh=self.mesh,
                          kinect=kinect if kinect is not None else self.kinect(), maps=self.maps,
                          sfm_dir=self.sfm_dir, sim=self.sim, fix_every=self.fix_every,
                          headings=self.headings, retrieval_places=self.retrieval_places, seed=self.seed)


def drive(chosen: dict[str, Any] | Fleet, kinect: Any, maps: dict[str, FloorMap] | None, pairs: list[tuple], *,
          camera_every: int = 2, localise_first: float = 20.0, seed: int = 0,
          progress: bool = True, workers: int | None = 1, every: Mapping[str, int] | None = None) -> list:
    """Every localiser on every start–goal pair (:func:`~geoloss.navigation.navigate.navigate`:
    planning on ``maps["plan"]``, moving on ``maps["robot"]``, the camera every
    ``camera_every`` control steps; a camera localiser turns on the spot for up to
    ``localise_first`` s until it is localised). Every localiser meets the same sensor noise on
    a pair (the Kinect's frames numbered from the pair's, :meth:`~geoloss.navigation.simulate.Kinect.start_at`)
    and starts each drive afresh (``reset``): the comparison is paired, and a drive does not
    depend on the drives before it. So the drives can be split: ``chosen`` a :class:`Fleet`
    (``kinect`` and ``maps`` then None: the fleet's), the pairs go in contiguous blocks to ``workers``
    processes (:func:`geoloss.parallel.side_by_side`; None: one per core), each building its own
    localisers, with the same episodes as in one process. ``every``: localiser name → k, that
    localiser drives only pairs 0, k, 2k, … (the same drives as with every pair, fewer of them;
    spread over the blocks alike). Returns the episodes, localiser by localiser, each in the
    pairs' order."""
    from tqdm.auto import tqdm

    from geoloss.parallel import default_workers, side_by_side

    if isinstance(chosen, Fleet):
        if kinect is not None or maps is not None:
            raise ValueError("a Fleet drives with its own Kinect and maps: pass kinect=None, maps=None")
        workers = default_workers() if workers is None else max(1, int(workers))
        blocks = np.array_split(np.arange(len(pairs)), min(workers, max(1, len(pairs))))
        if len(blocks) > 1:
            chosen.prepare()  # the slow shared parts once, here, on every core: the workers read them
        steps = [partial(_drive_block, chosen, pairs, [int(k) for k in block], camera_every, localise_first,
                         seed, every) for block in blocks]
        if progress:
            total = sum(len(_driven(name, range(len(pairs)), every)) for name in chosen.names)
            print(f"closed loop: {total} drives on {len(steps)} process(es)", flush=True)
        done = side_by_side(*steps, workers=workers, what="closed-loop drives")
        # each block returns its drives localiser by localiser: join them back, block after block
        return [e for i in range(len(chosen.names)) for block in done for e in block[i]]
    episodes = []
    every_pair = range(len(pairs))
    bar = tqdm(total=sum(len(_driven(name, every_pair, every)) for name in chosen), desc="closed loop",
               unit="drive", disable=not progress)
    for name, localiser in chosen.items():
        episodes += _drive_pairs(localiser, kinect, maps, pairs, _driven(name, every_pair, every), camera_every,
                                 localise_first, seed, bar.update)
    bar.close()
    return episodes


def _driven(name: str, numbers: Iterable[int], every: Mapping[str, int] | None) -> list[int]:
    """The pair numbers of ``numbers`` that localiser ``name`` drives (every k-th of all pairs)."""
    k = max(1, int((every or {}).get(name, 1)))
    return [int(i) for i in numbers if int(i) % k == 0]


def first_drives(episodes: list) -> list:
    """Each localiser's first drive, in the localisers' order (a figure's sample of the drives)."""
    first: dict[str, Any] = {}
    for e in episodes:
        first.setdefault(e.localiser, e)
    return list(first.values())


def _drive_pairs(localiser: Any, kinect: Any, maps: dict[str, FloorMap], pairs: list[tuple], numbers: list[int],
                 camera_every: int, localise_first: float, seed: int, done: Any = None) -> list:
    """One localiser on the pairs ``numbers`` of ``pairs`` (a pair's number: its frame block and seed)."""
    from geoloss.navigation.navigate import navigate
    from geoloss.navigation.simulate import DRIVE_FRAMES

    episodes = []
    for k in numbers:
        start, goal = pairs[k]
        kinect.start_at(k * DRIVE_FRAMES)
        episodes.append(navigate(localiser, kinect, maps["robot"], maps["plan"], start, goal,
                                 camera_every=camera_every, localise_first=localise_first, seed=seed + k))
        if done is not None:
            done()
    return episodes


def _drive_block(fleet: Fleet, pairs: list[tuple], numbers: list[int], camera_every: int, localise_first: float,
                 seed: int, every: Mapping[str, int] | None = None) -> list[list]:
    """A worker's share of :func:`drive`: the fleet built here, each localiser on its pairs of
    ``numbers``; one list of episodes per localiser."""
    kinect = fleet.kinect()
    return [_drive_pairs(localiser, kinect, fleet.maps, pairs, _driven(name, numbers, every), camera_every,
                         localise_first, seed) for name, localiser in fleet.build(kinect).items()]


def chain_verdicts(summary: pd.DataFrame, map_iou: float, video_s: float, camera_localisers: list[str],
                   min_episodes: int = 5) -> list[Verdict]:
    """Claims ``floor-map`` (the map from the reconstruction lets perfect localisation reach
    most goals, and its free space overlaps the true map's: IoU ≥ 0.7 and success ≥ 80 %) and
    ``point-to-point`` — the thesis' claim is about the *network*, so it is judged on the best
    camera localiser that uses the network (its name says so): confirmed when it reaches at
    least half the goals and no more than 25 points fewer than perfect localisation; the
    evidence also names the best camera localiser of all — from the episode table
    (:func:`~geoloss.navigation.navigate.episodes_table`); inconclusive with fewer than
    ``min_episodes`` episodes a localiser."""
    n = int(summary["episodes"].min()) if len(summary) else 0
    truth = float(summary.success_rate.get("ground truth", np.nan))
    n_truth = int(summary["episodes"].get("ground truth", n))
    few = n < min_episodes
    map_text = (f"The floor map made from the reconstruction shares {100 * map_iou:.0f} % of its free space with the "
                f"true map (IoU), and with perfect localisation the robot planning on it reaches "
                f"{100 * truth:.0f} % of {n_truth} goals.")
    if few or not np.isfinite(truth):
        floor = Verdict.of("floor-map", "inconclusive", map_text, why=f"{n} episode(s), fewer than {min_episodes}")
    elif map_iou >= 0.7 and truth >= 0.8:
        floor = Verdict.of("floor-map", "confirmed", map_text, why="IoU ≥ 0.7 and ≥ 80 % of goals reached")
    else:
        floor = Verdict.of("floor-map", "refuted", map_text, why="IoU under 0.7 or fewer than 80 % of goals")
    cams = [c for c in camera_localisers if c in summary.index]
    networks = [c for c in cams if "network" in c]
    if not networks or not np.isfinite(truth):
        return [floor, Verdict.of("point-to-point", "not tested here", why="no network localiser or no ground truth ran")]

    def best(names: list[str]) -> str:
        return max(names, key=lambda c: (summary.success_rate[c], summary.spl[c]))

    net, top = best(networks), best(cams)
    row = summary.loc[net]
    text = (f"From about {video_s:.0f} s of hand-held video and a laser scan, the best localiser that uses the network, "
            f"{net}, reaches {100 * row.success_rate:.0f} % of {int(row.episodes)} goals (SPL {row.spl:.2f}) against "
            f"{100 * truth:.0f} % with perfect localisation; "
            + "; ".join(f"{c}: {100 * summary.success_rate[c]:.0f} %, SPL {summary.spl[c]:.2f}" for c in cams) + ".")
    if top != net:
        text += (f" The best camera localiser built from the same capture, {top}, does not use the network and reaches "
                 f"{100 * summary.success_rate[top]:.0f} %.")
    if few:
        word, why = "inconclusive", f"{n} episode(s), fewer than {min_episodes}"
    elif truth < 0.5:
        word, why = "inconclusive", "even perfect localisation reaches fewer than half the goals"
    elif row.success_rate >= 0.5 and truth - row.success_rate <= 0.25:
        word, why = "confirmed", "a localiser using the network reaches half the goals, within 25 points of perfect"
    else:
        word, why = "refuted", "no localiser using the network reaches half the goals within 25 points of perfect"
    return [floor, Verdict.of("point-to-point", word, text, why=why, extra={"localiser": net, "best_camera": top})]


def goal_sentence(summary: pd.DataFrame, camera_localisers: list[str], success: float = 0.9, spl: float = 0.8,
                  min_pairs: int = 20, max_error_m: float = 0.10, max_heading_deg: float = 3.0) -> str:
    """Issue 23's goal for a camera-only localiser (≥ ``success`` of the goals and SPL ≥ ``spl``
    over ≥ ``min_pairs`` start–goal pairs, its error while driving — the table's median over the
    drives — ≤ ``max_error_m`` m and ≤ ``max_heading_deg`` degrees) against the best camera
    localiser of the table (by success, then SPL): met, or missed and by how much, as a sentence."""
    cams = [c for c in camera_localisers if c in summary.index]
    if not cams:
        return "No camera localiser ran."
    top = max(cams, key=lambda c: (summary.success_rate[c], summary.spl[c]))
    r, n = summary.loc[top], int(summary.loc[top, "episodes"])
    d, theta = float(r.estimate_error_m), float(r.get("estimate_heading_deg", np.nan))
    gaps = [f"{100 * (success - r.success_rate):.0f} points of success"] if r.success_rate < success else []
    gaps += [f"{spl - r.spl:.2f} of SPL"] if r.spl < spl else []
    gaps += [f"{min_pairs - n} start–goal pairs"] if n < min_pairs else []
    gaps += [f"{d - max_error_m:.3f} m of position error" if np.isfinite(d) else "a position error (none measured)"
             ] if not d <= max_error_m else []
    gaps += [f"{theta - max_heading_deg:.1f}° of heading error" if np.isfinite(theta) else "a heading error (none measured)"
             ] if not theta <= max_heading_deg else []
    return (f"The goal for a localiser built from the capture alone — at least {100 * success:.0f} % of the goals and "
            f"SPL {spl:g} over {min_pairs} or more start–goal pairs, with a median error while driving of at most "
            f"{max_error_m:g} m and {max_heading_deg:g}° — is **{'missed' if gaps else 'met'}** by its best, "
            f"{top} ({100 * r.success_rate:.0f} %, SPL {r.spl:.2f}, {n} pairs; while driving {d:.3f} m, {theta:.1f}°)"
            + (f", short by {' and '.join(gaps)}." if gaps else "."))
