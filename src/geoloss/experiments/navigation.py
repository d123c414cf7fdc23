"""Experiments 3.1, 3.2 and 0.4: the simulated TurtleBot localised by the network, by AMCL.

* :func:`floor_maps` — a scene's floor map (:func:`~geoloss.navigation.simulate.floor_map_from_scene`,
  cached as ROS ``map_server`` files) and its inflations for the robot and the planner;
* :func:`localiser_network` — PoseNet trained on the scene in the regime of the pose-regression
  chapters (loss ID 6, the thesis' network), its checkpoint kept (step ``nav-models``);
* :func:`simple_paths` / :func:`compound_paths` — the thesis' 4 in-place rotations (a)–(d),
  4 straight lines (e)–(h) and 2 compound paths, as TurtleBot trajectories on the map;
* :func:`record_drives` — drives rendered by the Kinect and written as ROS bags (cached);
* :func:`regress_recording` — every image of a bag (simulated or a real TurtleBot's) regressed;
* :func:`path_tables` — ``tab:simplepathstatsspin`` / ``tab:simplepathstatsline`` with the
  ground-truth errors the thesis could not measure;
* :func:`closed_loop` — point-to-point episodes per localiser (success, SPL);
* :func:`amcl_trace` — AMCL on a recording's scans and odometry: pose error and particle spread
  over time (Experiment 0.4); :func:`kidnapped` — a drive whose robot is carried away.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from geoloss import regimes, thesis
from geoloss.cache import cached_dir
from geoloss.config import RunConfig

# the simple paths' verdicts live in their own module; chapters call them from here
from geoloss.experiments.pathverdicts import (  # noqa: F401
    SPIN_AT_ROBOT_M,
    THESIS_SCENE_EXTENT_UNITS,
    _uniform_p,
    floor_extent_m,
    line_verdict,
    spin_verdict,
    yaw_bins_verdict,
)
from geoloss.experiments.runs import read_table, run_key
from geoloss.navigation import KOBUKI, FloorMap, pathstats, read_map_server
from geoloss.navigation.localisers import relative_motion
from geoloss.navigation.robot import wrap
from geoloss.navigation.simulate import Drive, Kinect, drive_from_trajectory, floor_map_from_scene
from geoloss.scenes import trajectories
from geoloss.verdicts import Verdict

__all__ = ["NAV_SCENE", "amcl_summary", "amcl_trace", "camera_trace", "amcl_verdict", "hallway_centre", "kidnap_verdict", "kidnapped", "closed_loop", "compound_paths", "floor_maps",
           "closed_loop_verdict", "compound_table", "find_recordings", "compound_verdict", "localiser_network", "network_table", "path_tables", "record_drives", "regress_recording", "simple_paths", "line_verdict", "mean_training_pose", "spin_verdict", "uniform_scan",
           "floor_extent_m", "yaw_bins_verdict", "THESIS_SCENE_EXTENT_UNITS"]

#: the thesis' lab (Experiment 1.1's rich room): the network's scene and the robot's
NAV_SCENE = "uwa_lab_rich"
_NAV_VERSION = 1
#: the planner keeps this much (m) clear of the inflated obstacles: pure pursuit (0.3 m ahead) cuts
#: a right-angled corner of the path by up to about this much
PLAN_MARGIN = 0.1
#: the share of consecutive regressed poses allowed to imply more than the Kobuki's speeds
PLAUSIBLE_SHARE = 0.05


def floor_maps(scene_name: str, seed: int = 0) -> dict[str, FloorMap]:
    """``{"map", "robot", "plan"}``: the scene's floor map at 62.197 px/m (cached as
    ``map_server`` PGM + YAML), inflated by the Kobuki's radius (where the robot's centre may
    be) and by the radius plus :data:`PLAN_MARGIN` (where the planner routes it)."""
    from geoloss.scenes.suite import SCENES_VERSION, build_scene

    def build(folder: Path) -> None:
        floor_map_from_scene(build_scene(scene_name, seed)).write_map_server(folder / "map.yaml")

    folder = cached_dir("floor-maps", {"scene": scene_name, "seed": seed, "scenes": SCENES_VERSION,
                                       "version": _NAV_VERSION}, build, name=scene_name)
    floor = read_map_server(folder / "map.yaml")
    return {"map": floor, "robot": floor.inflate(KOBUKI.radius),
            "plan": floor.inflate(KOBUKI.radius + PLAN_MARGIN)}


def localiser_network(dataset: str | Path, base: RunConfig, loss_id: str = "6",
                      seed: int = 0, progress: bool = False) -> dict[str, Any]:
    """PoseNet trained on ``dataset`` (a scene folder) with ``base``'s regime and ``loss_id``;
    its checkpoint is kept (step ``nav-models``), unlike the benchmark runs'. Returns
    ``{"checkpoint", "config", "median_m", "median_deg", "sigma_p", "sigma_h"}``: the test
    split's median errors, and the per-axis σ (m, rad) of a Gaussian with that median
    distance (median / √(2 ln 2)) and that median yaw error (median / 0.6745), which the EKF
    takes as the network's measurement noise."""
    from geoloss import evaluate
    from geoloss.experiments.regression import loss_run

    table = read_table(dataset)
    config = replace(loss_run(replace(base, dataset=str(dataset)), loss_id, seed),
                     checkpoint_every=base.iterations)
    key, name = run_key(config, table)

    def build(folder: Path) -> None:
        checkpoint = regimes.train_run(config, folder, table, progress=progress)
        model, _ = regimes.load_run(checkpoint)
        frames = regimes.predict_split(model, config, table, "test")
        summary = evaluate.summary(frames).to_dict()
        (folder / "test.json").write_text(json.dumps(summary, indent=1))

    folder = cached_dir("nav-models", {**key, "nav": _NAV_VERSION}, build, name=name)
    summary = json.loads((folder / "test.json").read_text())
    m, deg = summary["median_position_m"], summary["median_rotation_deg"]
    return {"checkpoint": folder / regimes.CHECKPOINT, "config": config, "median_m": m, "median_deg": deg,
            "sigma_p": m / math.sqrt(2 * math.log(2)), "sigma_h": math.radians(deg) / 0.6745}


def network_table(network: dict[str, Any], dataset: str | Path) -> pd.DataFrame:
    """The navigation network's median test errors beside the mean training pose's."""
    from geoloss.experiments.regression import mean_pose_baseline

    base = mean_pose_baseline(dataset)
    return pd.DataFrame({
        "median position (m)": [network["median_m"], base["median_position_m"]],
        "median rotation (°)": [network["median_deg"], base["median_rotation_deg"]]},
        index=pd.Index([f"PoseNet, loss ID {network['config'].loss_id}", "mean training pose"], name="test split"))


def mean_training_pose(dataset: str | Path) -> tuple[float, float, float]:
    """The mean training pose on the floor: (x, z) of the mean position (m) and the yaw (°) of
    the chordal mean rotation — what a regressor that learned nothing returns."""
    from geoloss.geometry import chordal_mean, yaw

    table = read_table(dataset)
    train = table[table["split"] == "train"]
    p = train[["px", "py", "pz"]].to_numpy(float).mean(0)
    q = chordal_mean(train[["qw", "qx", "qy", "qz"]].to_numpy(float))
    return float(p[0]), float(p[2]), float(np.degrees(yaw(q)) % 360)


def _free_segment(floor: FloorMap, a, b) -> bool:
    t = np.linspace(0, 1, 200)[:, None]
    return bool(floor.is_free(np.asarray(a) + t * (np.asarray(b) - np.asarray(a))).all())


def simple_paths(floor: FloorMap, fps: float = 30.0, spin_s: float = 9.0,
                 line_speed: float = 0.2) -> dict[str, Any]:
    """The thesis' simple paths in the lab (Experiment 3.1): (a)–(d) a full turn on the spot at
    four places (``spin_s`` s each: its 260–284 samples at 30 frames/s), (e)–(h) straight drives
    at ``line_speed`` m/s across at least 70 % of the free floor's extent in their direction
    (the thesis' rule), two along z, two diagonal, each checked free on ``floor`` (the map the
    robot's centre may use)."""
    free = np.argwhere(floor.cells == 0)
    lo, hi = floor.to_world(free.min(0)), floor.to_world(free.max(0))
    span = hi - lo
    at = lambda fx, fz: lo + span * np.array([fx, fz])  # noqa: E731 - a point of the free box
    spins = {"a": at(0.3, 0.3), "b": at(0.5, 0.7), "c": at(0.5, 0.45), "d": at(0.7, 0.25)}
    lines = {"e": (at(0.3, 0.13), at(0.3, 0.87)), "f": (at(0.7, 0.87), at(0.7, 0.13)),
             "g": (at(0.25, 0.15), at(0.75, 0.85)), "h": (at(0.75, 0.15), at(0.25, 0.85))}
    out: dict[str, Any] = {}
    for key, c in spins.items():
        out[key] = trajectories.turtlebot_spin(c, int(round(spin_s * fps)), fps=fps,
                                               start_yaw=np.radians(45 * (ord(key) - ord("a"))))
    for key, (a, b) in lines.items():
        if not _free_segment(floor, a, b):
            raise ValueError(f"simple path ({key}) from {a.round(2)} to {b.round(2)} crosses an obstacle")
        n = int(round(np.linalg.norm(b - a) / line_speed * fps))
        out[key] = trajectories.turtlebot_line(a, b, n, fps=fps)
    return out


def compound_paths(floor: FloorMap, fps: float = 30.0, speed: float = 0.2) -> dict[str, Any]:
    """Experiment 3.2's two compound paths (straight legs and turns on the spot), a loop round
    the lab and a zig-zag, each leg checked free."""
    free = np.argwhere(floor.cells == 0)
    lo, hi = floor.to_world(free.min(0)), floor.to_world(free.max(0))
    at = lambda fx, fz: lo + (hi - lo) * np.array([fx, fz])  # noqa: E731
    routes = {"loop": [at(0.3, 0.15), at(0.3, 0.85), at(0.7, 0.85), at(0.7, 0.15), at(0.35, 0.2)],
              "zigzag": [at(0.25, 0.1), at(0.75, 0.3), at(0.25, 0.5), at(0.75, 0.7), at(0.3, 0.9)]}
    out = {}
    for key, points in routes.items():
        for a, b in zip(points[:-1], points[1:], strict=True):
            if not _free_segment(floor, a, b):
                raise ValueError(f"compound path {key!r}: the leg {a.round(2)} → {b.round(2)} crosses an obstacle")
        length = sum(np.linalg.norm(b - a) for a, b in zip(points[:-1], points[1:], strict=True))
        n = int(round((length / speed) * fps / 0.75))  # a quarter of the time turning
        out[key] = trajectories.turtlebot_compound(points, n, fps=fps)
    return out


def record_drives(scene_name: str, drives: dict[str, Drive], camera_scale: float = 0.5,
                  seed: int = 0, image_format: str = "png") -> dict[str, Path]:
    """Each drive rendered by the Kinect (``camera_scale`` × 640×480; motion blur from the
    previous pose) and written as a ROS bag (:func:`geoloss.navigation.bags.write_drive_bag`:
    images, ``/odom``, ``/tf``, ``/ground_truth``, ``/scan``), a cached step (``nav-drives``);
    returns ``{key: bag path}``. A real TurtleBot's bags go through the same reading code."""
    from geoloss.navigation import bags
    from geoloss.scenes.suite import SCENES_VERSION, build_scene

    key = {"scene": scene_name, "scenes": SCENES_VERSION, "camera_scale": camera_scale, "seed": seed,
           "format": image_format, "version": _NAV_VERSION,
           "drives": {k: [d.t.tolist(), d.truth.round(9).tolist(), d.odometry.round(9).tolist()]
                      for k, d in drives.items()}}

    def build(folder: Path) -> None:
        kinect = Kinect(build_scene(scene_name, seed), scale=camera_scale, seed=seed)
        for name, drive in drives.items():
            frames = [kinect.view(pose, drive.truth[i - 1] if i else None) for i, pose in enumerate(drive.truth)]
            scans = [uniform_scan(*kinect.scan(frame)) for frame in frames]
            bags.write_drive_bag(folder / f"{name}.bag", drive.t, drive.truth, drive.odometry,
                                 images=(f.rgb for f in frames), scans=scans, image_format=image_format)

    folder = cached_dir("nav-drives", key, build, name=scene_name)
    return {name: folder / f"{name}.bag" for name in drives}


def uniform_scan(ranges: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, float, float]:
    """A depth-image scan as ROS' ``LaserScan`` holds one: beams from the right (``angle_min``,
    negative) to the left at a constant ``angle_increment`` (rad) — a depth image's columns
    are evenly spaced in tan(angle), not in angle, so each beam takes its nearest column."""
    order = np.argsort(angles)
    a, r = angles[order], ranges[order]
    grid = np.linspace(a[0], a[-1], len(a))
    nearest = np.clip(np.searchsorted(a, grid), 1, len(a) - 1)
    nearest -= (grid - a[nearest - 1]) < (a[nearest] - grid)
    return r[nearest].astype(np.float32), float(grid[0]), float(grid[1] - grid[0])


def find_recordings(folder: str | Path, keys) -> dict[str, Path]:
    """A user's bags for the chapter's paths: ``<folder>/<key>.bag`` (ROS 1) or ``<folder>/<key>``
    (a rosbag2 folder) per key; a one-line error naming the folder lists what is missing."""
    from geoloss.errors import DataError

    folder = Path(folder).expanduser()
    found, missing = {}, []
    for key in keys:
        for candidate in (folder / f"{key}.bag", folder / key):
            if candidate.exists():
                found[key] = candidate
                break
        else:
            missing.append(f"{key}.bag")
    if missing:
        raise DataError(f"no recording {', '.join(missing)} (ROS 1 bags, or rosbag2 folders named by the path)",
                        path=folder)
    return found


def regress_recording(predictor, recording, batch: int = 16) -> pd.DataFrame:
    """Every image of a recording (:func:`geoloss.navigation.bags.read_drive_bag`, simulated or
    real) regressed: per frame ``t``, the regressed ``x_hat, z_hat, yaw_hat_deg``; where the
    bag has ground truth (a simulated drive) also the true ``x, z, yaw_deg`` at the image's
    time and the errors ``position_error_m`` (on the floor) and ``yaw_error_deg``."""
    from geoloss.navigation import bags

    images = list(recording.images)
    hat = np.concatenate([predictor.floor_poses(images[i:i + batch]) for i in range(0, len(images), batch)])
    df = pd.DataFrame({"t": recording.image_times_s, "x_hat": hat[:, 0], "z_hat": hat[:, 1],
                       "yaw_hat_deg": np.degrees(hat[:, 2]) % 360})
    if recording.ground_truth is not None:
        truth = bags.poses_at(recording, recording.image_times_s, "ground_truth")
        df["x"], df["z"], df["yaw_deg"] = truth[:, 0], truth[:, 1], np.degrees(truth[:, 2]) % 360
        df = _with_errors(df)
    return df


def _with_errors(df: pd.DataFrame) -> pd.DataFrame:
    """Regressed poses against the truth: the floor distance (m) and the yaw error (°)."""
    return df.assign(position_error_m=np.hypot(df.x_hat - df.x, df.z_hat - df.z),
                     yaw_error_deg=np.abs((df.yaw_hat_deg - df.yaw_deg + 180) % 360 - 180))


def path_tables(regressed: dict[str, pd.DataFrame],
                mean_pose: tuple[float, float, float] | None = None) -> dict[str, pd.DataFrame]:
    """``{"spin", "line"}``: ``tab:simplepathstatsspin`` / ``tab:simplepathstatsline`` for the
    regressed drives keyed (a)–(h), ours (``source="ours"``) beside the thesis', with the
    ground-truth errors (median position error m, median yaw error °) the thesis could not
    measure. ``mean_pose`` (x, z, yaw°: the mean training pose) adds the row of a network that
    learned nothing and returns it for every frame (``source="mean pose"``)."""
    spin, line = [], []
    for key, df in regressed.items():
        variants = [("ours", df)]
        if mean_pose is not None:
            const = df.assign(x_hat=mean_pose[0], z_hat=mean_pose[1], yaw_hat_deg=mean_pose[2] % 360)
            if "x" in const:
                const = _with_errors(const)
            variants.append(("mean pose", const))
        for source, d in variants:
            xz, yaw = d[["x_hat", "z_hat"]].to_numpy(), d["yaw_hat_deg"].to_numpy()
            truth = ({"median_position_error_m": float(d.position_error_m.median()),
                      "median_yaw_error_deg": float(d.yaw_error_deg.median())} if "x" in d else {})
            if key in thesis.THESIS_SPIN_STATS:
                spin.append({"ID": key, "source": source, **pathstats.spin_stats(xz, yaw), **truth,
                             "uniform_p": _uniform_p(yaw)})
            elif key in thesis.THESIS_LINE_STATS:
                line.append({"ID": key, "source": source, **pathstats.line_stats(xz, yaw), **truth})
        if key in thesis.THESIS_SPIN_STATS:
            spin.append({"ID": key, "source": "thesis", **thesis.THESIS_SPIN_STATS[key]})
        elif key in thesis.THESIS_LINE_STATS:
            line.append({"ID": key, "source": "thesis", **thesis.THESIS_LINE_STATS[key]})
    return {name: pd.DataFrame(rows).set_index(["ID", "source"]) if rows else pd.DataFrame()
            for name, rows in (("spin", spin), ("line", line))}


def compound_table(regressed: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Per compound path: samples, median errors against the truth (where known), and the
    thesis' line-1226 check that consecutive regressed poses "are consistent with the
    TurtleBot's maximum operational velocity and angular velocity": the share of consecutive
    pairs whose implied speed exceeds the Kobuki's 0.7 m/s or 180 °/s."""
    rows = {}
    for key, df in regressed.items():
        dt = np.diff(df.t.to_numpy())
        dt = np.where(dt > 0, dt, np.nan)
        speed = np.hypot(np.diff(df.x_hat), np.diff(df.z_hat)) / dt
        turn = np.abs((np.diff(df.yaw_hat_deg) + 180) % 360 - 180) / dt
        row = {"samples": len(df), "too_fast_share": float(np.nanmean(speed > KOBUKI.v_max)),
               "too_quick_turn_share": float(np.nanmean(turn > math.degrees(KOBUKI.w_max))),
               "median_jump_m": float(np.nanmedian(np.hypot(np.diff(df.x_hat), np.diff(df.z_hat))))}
        if "x" in df:
            row.update(median_position_error_m=float(df.position_error_m.median()),
                       median_yaw_error_deg=float(df.yaw_error_deg.median()),
                       true_median_step_m=float(np.median(np.hypot(np.diff(df.x), np.diff(df.z)))))
        rows[key] = row
    return pd.DataFrame.from_dict(rows, orient="index").rename_axis("path")


def compound_verdict(table: pd.DataFrame) -> list[Verdict]:
    """The thesis' readings of the compound paths checked on ours: ``compound-speed``
    (**confirmed** when at most :data:`PLAUSIBLE_SHARE` of the steps imply more than the
    Kobuki's speeds, else **refuted**) and ``compound-on-average`` (the median error within
    :data:`SPIN_AT_ROBOT_M`; *not tested here* without the truth)."""
    plausible = max(table.too_fast_share.mean(), table.too_quick_turn_share.mean()) <= PLAUSIBLE_SHARE
    speed = Verdict.of(
        "compound-speed", "confirmed" if plausible else "refuted",
        f"Between consecutive frames the regressed position moves {table.median_jump_m.median():.3f} m "
        f"(median) and faster than 0.7 m/s in {100 * table.too_fast_share.mean():.0f} % of the "
        f"steps, faster than 180 °/s in yaw in {100 * table.too_quick_turn_share.mean():.0f} %.",
        why=f"at most {100 * PLAUSIBLE_SHARE:.0f} % of the steps too fast")
    if "median_position_error_m" not in table:
        return [speed, Verdict.of("compound-on-average", "not tested here", why="the recordings carry no true poses")]
    correct = table.median_position_error_m.median() <= SPIN_AT_ROBOT_M
    average = Verdict.of(
        "compound-on-average", "confirmed" if correct else "refuted",
        f"The regressed poses lie a median {table.median_position_error_m.median():.2f} m and "
        f"{table.median_yaw_error_deg.median():.0f}° from the truth.", why=f"median error within {SPIN_AT_ROBOT_M} m")
    return [speed, average]


#: a closed-loop verdict needs at least this many episodes per localiser
MIN_EPISODES = 5


def closed_loop_verdict(summary: pd.DataFrame) -> Verdict:
    """The closed-loop table (claim ``point-to-point``): each localiser's success rate and SPL.
    **confirmed** when the network reaches at least half the goals and no more than 25
    percentage points fewer than perfect localisation; **refuted** when it falls short of
    either while perfect localisation reaches half; **inconclusive** when perfect localisation
    itself fails or fewer than :data:`MIN_EPISODES` episodes ran; *not tested here* without
    the network or the ground-truth localiser."""
    parts = [f"{name}: success {100 * row.success_rate:.0f} %, SPL {row.spl:.2f}, "
             f"{row.collisions:.0f} blocked steps" for name, row in summary.iterrows()]
    n = int(summary.episodes.iloc[0])
    text = f"Over {n} start–goal pairs per localiser — " + "; ".join(parts) + "."
    if "network" not in summary.index or "ground truth" not in summary.index:
        return Verdict.of("point-to-point", "not tested here", text, why="the network or the ground truth was not run")
    net, truth = summary.success_rate["network"], summary.success_rate["ground truth"]
    gap = truth - net
    text += (f" With the network as its only localiser the robot reaches {100 * gap:.0f} percentage "
             "points fewer goals than with perfect localisation.")
    if n < MIN_EPISODES:
        word, why = "inconclusive", f"{n} episode(s), fewer than {MIN_EPISODES}"
    elif truth < 0.5:
        word, why = "inconclusive", "even perfect localisation reaches fewer than half the goals"
    elif net >= 0.5 and gap <= 0.25:
        word, why = "confirmed", "the network reaches at least half the goals, within 25 points of perfect localisation"
    else:
        word, why = "refuted", "the network reaches fewer than half the goals, or 25 points fewer than perfect localisation"
    return Verdict.of("point-to-point", word, text, why=why, extra={"network_success": net, "truth_success": truth})


def closed_loop(localisers: list, kinect: Kinect, maps: dict[str, FloorMap], n_tasks: int,
                seed: int = 0, progress: bool = True, **options: Any) -> tuple[pd.DataFrame, list]:
    """Every localiser on the same ``n_tasks`` random start–goal pairs (≥ 1.5 m apart on the
    planner's map), each pair with the same sensor noise for every localiser (the Kinect's
    frames numbered from the pair's); returns the per-episode table and the episodes (their traces)."""
    from tqdm.auto import tqdm

    from geoloss.navigation.navigate import navigate, random_tasks
    from geoloss.navigation.simulate import DRIVE_FRAMES

    tasks = random_tasks(maps["plan"], n_tasks, seed=seed)
    episodes, rows = [], []
    bar = tqdm(total=len(tasks) * len(localisers), desc="closed loop", unit="drive", disable=not progress)
    for loc in localisers:
        for k, (start, goal) in enumerate(tasks):
            kinect.start_at(k * DRIVE_FRAMES)
            ep = navigate(loc, kinect, maps["robot"], maps["plan"], start, goal, seed=seed + k, **options)
            episodes.append(ep)
            rows.append({"task": k, **ep.row()})
            bar.update()
    bar.close()
    return pd.DataFrame(rows), episodes


def amcl_trace(floor: FloorMap, recording, initial: str = "uniform", regressed: pd.DataFrame | None = None,
               seed: int = 0, **amcl_options: Any) -> pd.DataFrame:
    """AMCL (:class:`~geoloss.navigation.amcl.AMCL`) run on a recording's ``/odom`` and
    ``/scan`` — a simulated bag or a real robot's — from ``initial="uniform"`` (global
    localisation) or ``"start"`` (around the true start). Per scan: ``t``, the pose error (m,
    °; where the bag has ground truth), the particle spread (m), the particle count and the
    clusters holding ≥ 5 % of the weight; with ``regressed`` (:func:`regress_recording` of the
    same bag) the network's error on the nearest frame beside it."""
    from geoloss.navigation import bags
    from geoloss.navigation.amcl import AMCL

    if recording.scans is None:
        raise ValueError(f"{recording.path}: the recording has no scan topic for AMCL")
    times = recording.scan_times_s
    odometry = bags.poses_at(recording, times, "odometry")
    truth = bags.poses_at(recording, times, "ground_truth") if recording.ground_truth is not None else None
    amcl = AMCL(floor, seed=seed, **amcl_options)
    if initial == "uniform":
        amcl.initialise_uniform()
    elif truth is not None:
        amcl.initialise_gaussian(truth[0], 0.25, 0.2)
    else:
        raise ValueError("initial='start' needs the recording's ground truth")
    rows = []
    for i, scan in enumerate(recording.scans):
        ranges, angle_min, increment = scan
        angles = angle_min + increment * np.arange(len(ranges))
        amcl.update(odometry[i], np.asarray(ranges, float), angles)
        est = amcl.estimate()
        row = {"t": times[i], "spread_m": amcl.spread(), "particles": amcl.n,
               "clusters": len(amcl.clusters(0.05))}
        if truth is not None:
            row["error_m"] = math.dist(est[:2], truth[i][:2])
            row["yaw_error_deg"] = abs(math.degrees(wrap(est[2] - truth[i][2])))
        if regressed is not None and "position_error_m" in regressed:
            row["network_error_m"] = float(regressed.position_error_m.iloc[
                int(np.argmin(np.abs(regressed.t.to_numpy() - times[i])))])
        rows.append(row)
    return pd.DataFrame(rows)


def camera_trace(localiser: Any, recording) -> pd.DataFrame:
    """A camera localiser (:class:`~geoloss.navigation.fusion.CameraParticleFilter`, or anything
    with ``reset(start)``, ``update(odometry, frame, truth) -> (x, z, h)`` and ``accepted_last``)
    run on a recording's images and ``/odom`` — a simulated bag or a real robot's, open loop, as
    :func:`amcl_trace` runs AMCL on its scans. Per image: ``t``, whether the frame's fix was
    accepted, the spread of the filter's cloud (m, where it has one) and, where the bag has ground
    truth, the pose error (m, °; NaN before the first fix). The start is not given: the
    localiser finds it from the frames."""
    from geoloss.navigation import bags

    if recording.images is None:
        raise ValueError(f"{recording.path}: the recording's images were not decoded")
    times = recording.image_times_s
    odometry = bags.poses_at(recording, times, "odometry")
    truth = bags.poses_at(recording, times, "ground_truth") if recording.ground_truth is not None else None
    localiser.reset(np.full(3, np.nan))
    rows = []
    for i, frame in enumerate(recording.images):
        est = np.asarray(localiser.update(odometry[i], frame, None if truth is None else truth[i]), float)
        spread = getattr(getattr(localiser, "filter", None), "spread", None)
        row = {"t": float(times[i]), "accepted": bool(getattr(localiser, "accepted_last", False)),
               "spread_m": float(spread()) if spread is not None and np.isfinite(est).all() else math.nan}
        if truth is not None:
            row["error_m"] = math.dist(est[:2], truth[i][:2]) if np.isfinite(est).all() else math.nan
            row["yaw_error_deg"] = abs(math.degrees(wrap(est[2] - truth[i][2]))) \
                if np.isfinite(est).all() else math.nan
        rows.append(row)
    return pd.DataFrame(rows)


def kidnapped(first, second, seed: int = 0) -> Drive:
    """A kidnapped-robot drive: trajectory ``first``, then the robot is carried to the start of
    ``second`` and drives it; the wheel odometry never sees the carrying (it continues from
    where ``first`` ended with ``second``'s motion)."""
    from geoloss.navigation.robot import _compose

    a, b = drive_from_trajectory(first, seed=seed), drive_from_trajectory(second, seed=seed + 1)
    odometry = [a.odometry[-1]]
    for p0, p1 in zip(b.odometry[:-1], b.odometry[1:], strict=True):
        odometry.append(_compose(odometry[-1], *relative_motion(p0, p1)))
    dt = float(np.median(np.diff(a.t))) if len(a) > 1 else 1 / 30
    return Drive(np.concatenate([a.t, a.t[-1] + dt + b.t]), np.vstack([a.truth, b.truth]),
                 np.vstack([a.odometry, np.array(odometry)]), "kidnapped")


def amcl_summary(traces: dict[str, pd.DataFrame], settle_s: float = 5.0, converged_m: float = 0.5) -> pd.DataFrame:
    """Per AMCL trace: the final error and spread, the share of the time after ``settle_s`` s
    with the error under ``converged_m`` m, when it first converged, and the clusters at the end."""
    rows = {}
    for name, df in traces.items():
        after = df[df.t >= df.t.iloc[0] + settle_s]
        ok = df.error_m < converged_m if "error_m" in df else pd.Series(False, index=df.index)
        row = {"duration_s": float(df.t.iloc[-1] - df.t.iloc[0]), "final_spread_m": float(df.spread_m.iloc[-1])}
        if "clusters" in df:  # AMCL's; a camera's filter (camera_trace) reports none
            row["final_clusters"] = int(df.clusters.iloc[-1])
        if "error_m" in df:
            row.update(final_error_m=float(df.error_m.iloc[-1]),
                       converged_share=float((after.error_m < converged_m).mean()) if len(after) else float("nan"),
                       first_converged_s=float(df.t[ok].iloc[0] - df.t.iloc[0]) if ok.any() else float("nan"))
        if "network_error_m" in df:
            row["network_median_error_m"] = float(df.network_error_m.median())
        rows[name] = row
    return pd.DataFrame.from_dict(rows, orient="index").rename_axis("drive")


def kidnap_verdict(trace: pd.DataFrame, carried_at_s: float, converged_m: float = 0.5) -> str:
    """Whether AMCL re-localised the kidnapped robot: converged before the carrying, and after
    it back within ``converged_m`` m to stay — from which time on, if at all."""
    before, after = trace[trace.t < carried_at_s], trace[trace.t >= carried_at_s]
    if not len(before) or not len(after):
        return "The kidnapped-robot drive has no frames on one side of the carrying."
    was = bool((before.error_m < converged_m).any())
    bad = np.flatnonzero(after.error_m.to_numpy() >= converged_m)
    text = (f"Kidnapped robot (carried {after.error_m.iloc[0]:.2f} m from its belief): before the carrying AMCL "
            f"{'had' if was else 'had not'} converged (best error {before.error_m.min():.2f} m)")
    if not len(bad):
        return text + "; the carrying did not put the belief more than the threshold off."
    stays = bad[-1] + 1 < len(after)
    if stays:
        text += (f"; after it the injected random particles bring the belief back within {converged_m} m "
                 f"to stay {float(after.t.iloc[bad[-1] + 1] - carried_at_s):.1f} s later "
                 f"(final error {after.error_m.iloc[-1]:.2f} m)")
    else:
        text += (f"; after it AMCL does not re-localise before the drive ends {float(after.t.iloc[-1] - carried_at_s):.0f} s "
                 f"later (final error {after.error_m.iloc[-1]:.2f} m)")
    return text + "."


def hallway_centre(floor: FloorMap, x0: float, x1: float) -> float:
    """The z (m) of a corridor's centre line between x0 and x1: the middle of the free run of
    cells at the corridor's mid-x that is free over the whole stretch."""
    cols = floor.to_cell(np.array([[x0, 0.0], [x1, 0.0]]))[:, 1]
    free = (floor.cells[:, cols.min():cols.max() + 1] == 0).all(axis=1)
    rows = np.flatnonzero(free)
    if not len(rows):
        raise ValueError(f"no free corridor from x = {x0} to {x1} m on the map")
    runs = np.split(rows, np.flatnonzero(np.diff(rows) > 1) + 1)
    best = max(runs, key=len)
    return float(floor.to_world(np.array([(best[0] + best[-1]) / 2, 0]))[1])


def amcl_verdict(summary: pd.DataFrame, hallway: str, lab: str, converged_m: float = 0.5,
                 camera: str | None = None) -> list[Verdict]:
    """The thesis' claims on AMCL (Experiment 0.4) decided on the traces: ``amcl-hallway``
    (**confirmed** when AMCL ends the hallway drive more than ``converged_m`` from the truth while
    it converges in the lab; **refuted** when it ends converged in the hallway) and
    ``depth-odometry-insufficient`` (also that images localise the hallway: the network's median
    error along it, or the final error of the camera localiser whose trace is the row ``camera``
    (:func:`camera_trace`), within ``converged_m``)."""
    h, b = summary.loc[hallway], summary.loc[lab]
    failed_h, ok_lab = h.final_error_m > converged_m, b.final_error_m <= converged_m
    word, why = (("confirmed", "it fails in the hallway and converges in the lab") if failed_h and ok_lab else
                 ("refuted", "it ends converged in the hallway") if not failed_h else
                 ("inconclusive", "AMCL fails in the lab as well"))
    text = (f"From a uniform start AMCL ends the hallway drive {h.final_error_m:.2f} m from the truth with "
            f"{int(h.final_clusters)} cluster(s) of particles, and the lab drive {b.final_error_m:.2f} m from it")
    net = h.get("network_median_error_m", float("nan")) if "network_median_error_m" in summary else float("nan")
    if not math.isnan(net):
        text += f"; the network trained on the building regresses the hallway frames with a median error of {net:.2f} m"
    cam = float("nan")
    if camera is not None and camera in summary.index:
        row = summary.loc[camera]
        # a camera localiser that never accepted a fix has no estimate (NaN): it ran and failed
        cam = float(row.final_error_m) if not math.isnan(row.final_error_m) else math.inf
        first = row.get("first_converged_s", float("nan"))
        text += ("; the camera localiser made from a laser scan of the hallway "
                 + (f"ends the same drive {cam:.2f} m from the truth" if math.isfinite(cam) else "never localises on the drive")
                 + (f", first within {converged_m} m after {first:.1f} s" if not math.isnan(first) else ""))
    text += "."
    amcl = Verdict.of("amcl-hallway", word, text, why=f"{why} (within {converged_m} m)")
    images = {"the network's median error": net, "the camera localiser's final error": cam}
    ran = {k: v for k, v in images.items() if not math.isnan(v)}
    within = [k for k, v in ran.items() if v <= converged_m]
    if not ran:
        visual = Verdict.of("depth-odometry-insufficient", "not tested here", text,
                            why="no localiser of images ran on the hallway")
    elif not failed_h:
        visual = Verdict.of("depth-odometry-insufficient", "refuted", text, why="depth and odometry localise the hallway")
    elif within:
        visual = Verdict.of("depth-odometry-insufficient", "confirmed", text,
                            why=f"AMCL fails in the hallway; {' and '.join(within)} within {converged_m} m there")
    else:
        visual = Verdict.of("depth-odometry-insufficient", "inconclusive", text,
                            why=f"AMCL fails in the hallway, but so do the images' localisers (beyond {converged_m} m)")
    return [amcl, visual]


def drives(paths: dict[str, Any], seed: int = 0) -> dict[str, Drive]:
    """Each trajectory as a :class:`Drive` with its wheel odometry (seeded per path)."""
    return {k: drive_from_trajectory(t, seed=seed + i) for i, (k, t) in enumerate(paths.items())}
