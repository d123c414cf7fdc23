"""Chapter 3.3's chain on YOUR room and robot (no simulator): your videos' SfM and labels
(:func:`user_capture`), your mesh moved into their frame (:func:`read_room_mesh`), the floor map
without a mesh (:func:`sfm_points_map`), and every localiser of a :class:`~geoloss.experiments.chain.Fleet`
run open loop on your robot's bags (:func:`bag_files`, :func:`recorded_traces`, :func:`recordings_table`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from geoloss.experiments.chain import Fleet
from geoloss.navigation.floormap import FloorMap

__all__ = ["RobotCamera", "UserCapture", "bag_files", "read_room_mesh", "recorded_traces", "recording_camera",
           "recordings_table", "sfm_camera", "sfm_points_map", "user_capture", "with_robot_views"]


#: the localisers that need the simulator's true scene (ground truth) or its laser model
_REFERENCES = ("ground truth", "AMCL (reconstructed map)")


@dataclass(frozen=True)
class UserCapture:
    """Your capture reconstructed: the training set (7Scenes layout, floor y = 0, y up, metres
    when the camera height was given), the SfM run's folder and the Sim(3) that moved its model
    into the training set's frame (``export.json``), the SfM statistics, and whether the labels
    are in metres (a camera height was given, or the walks are rendered ones with their own)."""

    dataset: Path
    sfm_dir: Path
    sim: Any
    stats: pd.DataFrame
    metres: bool = False


def user_capture(videos: list[str], camera_height: float | None = None, every: int = 1,
                 matcher: str = "sequential", mapper: str = "global") -> UserCapture:
    """Your hand-held videos of the room (one walk each, the last the test split) → frames → SfM
    → a gravity-aligned training set (:mod:`geoloss.experiments.myroom`, the "Your own room"
    chapter's steps, cached), with what the localisers need of the SfM model."""
    import json

    from geoloss.experiments import myroom
    from geoloss.geometry import Sim3

    run = myroom.reconstruct(myroom.input_videos(videos), every=every, matcher=matcher, mapper=mapper)
    dataset = myroom.training_set(run, camera_height=camera_height)
    sim = json.loads((dataset / "export.json").read_text()).get("sim3")
    sim = None if sim is None else Sim3(float(sim["s"]), np.asarray(sim["R"], float), np.asarray(sim["t"], float))
    metres = camera_height is not None or myroom._capture_of(run.walks) is not None
    return UserCapture(dataset, run.sfm_dir, sim, run.stats_table(), metres)


def read_room_mesh(path: str | Path, sim: Any = None) -> Any:
    """A mesh of your room (any file open3d reads: PLY, OBJ, STL, OFF, glTF) as the refiner and
    the floor map read it (:class:`geoloss.scenes.lidar.Mesh`), its vertices moved by ``sim`` —
    the export's Sim(3) from the SfM model's frame into the training set's (floor y = 0, y up,
    metres), so make the mesh in the model's frame (e.g. RGB-D fused at the SfM poses,
    :func:`geoloss.photogrammetry.tsdf.fuse_rgbd`). Vertex colours are kept (mid-grey without);
    a file that is not a mesh with triangles is a one-line error naming it."""
    from geoloss.errors import DataError
    from geoloss.scenes.lidar import Mesh
    from geoloss.scenes.render import import_open3d

    path = Path(path).expanduser()
    if not path.is_file():
        raise DataError("no such mesh file", path=path)
    o3d = import_open3d()
    mesh = o3d.io.read_triangle_mesh(str(path))
    vertices = np.asarray(mesh.vertices, np.float64)
    triangles = np.asarray(mesh.triangles, np.int32)
    if len(triangles) == 0 or len(vertices) == 0:
        raise DataError("not a triangle mesh open3d can read (no triangles): PLY, OBJ, STL, OFF or glTF", path=path)
    if not np.isfinite(vertices).all() or triangles.min() < 0 or triangles.max() >= len(vertices):
        raise DataError("the mesh has non-finite vertices or triangles that index no vertex", path=path)
    colours = (np.asarray(mesh.vertex_colors, float) * 255).clip(0, 255).astype(np.uint8) if mesh.has_vertex_colors() \
        else np.full((len(vertices), 3), 128, np.uint8)
    if sim is not None:
        vertices = sim.apply_points(vertices)
    return Mesh(vertices.astype(np.float32), triangles, colours)


def sfm_points_map(capture: UserCapture, resolution: float = 0.05) -> FloorMap:
    """The floor map of your capture without a mesh: the SfM model's points moved into the
    training set's frame occupy the cells where a robot would hit them (5 cm – 1 m above the
    floor), the camera positions of the walks (someone walked there) free theirs."""
    from geoloss.datasets import read_dataset
    from geoloss.photogrammetry.align import model_points
    from geoloss.photogrammetry.sfm import load_model

    xyz, _ = model_points(load_model(capture.sfm_dir))
    if capture.sim is not None and len(xyz):
        xyz = capture.sim.apply_points(xyz)
    walked = read_dataset(capture.dataset)[["px", "pz"]].to_numpy(float)
    return FloorMap.from_points(xyz, free=walked, resolution=resolution, band=(0.05, 1.0), free_radius=0.3)


def sfm_camera(sfm_dir: str | Path) -> Any:
    """Your frames' camera as COLMAP estimated it (the largest model's camera: one a capture,
    :func:`~geoloss.photogrammetry.sfm.run_sfm` shares it across the frames) as a pinhole
    :class:`~geoloss.scenes.cameras.Camera` (OpenCV pixel centres: COLMAP's principal point
    − 0.5 px). Its lens distortion is dropped: views rendered through it are undistorted, a
    phone's frames barely distorted — a pixel or two at the edges."""
    from geoloss.errors import SfmError
    from geoloss.photogrammetry.sfm import load_model
    from geoloss.scenes.cameras import Camera

    cameras = list(load_model(sfm_dir).cameras.values())
    if not cameras:
        raise SfmError("the model has no camera", path=Path(sfm_dir), stage="model")
    c = cameras[0]
    return Camera("your camera (COLMAP)", int(c.width), int(c.height), float(c.focal_length_x),
                  float(c.focal_length_y), float(c.principal_point_x) - 0.5, float(c.principal_point_y) - 0.5)


def with_robot_views(capture: UserCapture, mesh_file: str | Path | None, mesh: Any, mapped: FloorMap, n: int,
                     robot_camera_height: float | None = None, seed: int = 0) -> Path:
    """Your training set plus ``n`` views rendered from your mesh at the robot camera's height
    (``robot_camera_height`` m, default the TurtleBot's) through your frames' camera
    (:func:`sfm_camera`), as chapter 3.3 adds them to the lab's
    (:func:`~geoloss.experiments.chain.with_robot_views`, cached by the mesh file's bytes).
    Without a mesh, or with labels in model units (no camera height given: a height in metres
    means nothing there), your training set as it is, and the reason printed."""
    from geoloss.cache import file_fingerprint
    from geoloss.experiments.chain import with_robot_views as add_views

    if n <= 0:
        return capture.dataset
    missing = [what for what, gone in (("a mesh (-p mesh_file)", mesh is None or mesh_file is None),
                                       ("labels in metres (-p camera_height)", not capture.metres)) if gone]
    if missing:
        print(f"no robot-height views: they need {' and '.join(missing)}")
        return capture.dataset
    return add_views(capture.dataset, mesh, mapped, sfm_camera(capture.sfm_dir), n,
                     scan_key={"mesh_file": file_fingerprint(mesh_file)}, height=robot_camera_height, seed=seed)


@dataclass(frozen=True)
class RobotCamera:
    """The robot's camera where there is no simulator: what :func:`localisers` reads of a
    :class:`~geoloss.navigation.simulate.Kinect` — ``camera`` (a
    :class:`~geoloss.scenes.cameras.Camera`) and its ``height`` (m) above the floor."""

    camera: Any
    height: float


def recording_camera(recording: Any, intrinsics: list[float] | None = None,
                     height: float | None = None) -> RobotCamera:
    """The camera of a recording's images: ``intrinsics`` ``[fx, fy, cx, cy]`` (pixels, yours),
    or the TurtleBot's Kinect scaled to the images' width (the simulated bags' camera);
    ``height``: its height above the floor (m; default the TurtleBot's)."""
    from dataclasses import replace

    from geoloss.errors import DataError
    from geoloss.navigation.simulate import CAMERA_HEIGHT
    from geoloss.scenes.cameras import get_camera

    if not recording.images:
        raise DataError("the recording has no decoded images", path=recording.path)
    h, w = recording.images[0].shape[:2]
    kinect = get_camera("kinect_turtlebot")
    if intrinsics is None:
        camera = kinect.scaled(w / kinect.width)
        if (camera.width, camera.height) != (w, h):
            raise DataError(f"its {w}×{h} images are not the TurtleBot Kinect's 4:3: give your camera's "
                            "recording_intrinsics [fx, fy, cx, cy]", path=recording.path)
    else:
        values = [float(v) for v in intrinsics]
        if len(values) != 4 or not all(np.isfinite(values)) or min(values[:2]) <= 0:
            raise ValueError(f"recording_intrinsics must be [fx, fy, cx, cy] in pixels, fx and fy > 0; got {intrinsics!r}")
        camera = replace(kinect, name="recording", width=w, height=h, fx=values[0], fy=values[1],
                         cx=values[2], cy=values[3])
    return RobotCamera(camera, CAMERA_HEIGHT if height is None else float(height))


def bag_files(folder: str | Path) -> dict[str, Path]:
    """Your robot's recordings in ``folder``: every ROS 1 ``*.bag`` and every rosbag2 folder
    (one holding ``metadata.yaml``), by name, sorted; a one-line error naming the folder when it
    holds none."""
    from geoloss.errors import DataError

    folder = Path(folder).expanduser()
    if not folder.is_dir():
        raise DataError("no such folder of recordings", path=folder)
    found = {p.stem: p for p in sorted(folder.glob("*.bag")) if p.is_file()}
    found.update({p.name: p for p in sorted(folder.iterdir()) if p.is_dir() and (p / "metadata.yaml").is_file()})
    if not found:
        raise DataError("no recording: neither ROS 1 *.bag files nor rosbag2 folders (with metadata.yaml)", path=folder)
    return dict(sorted(found.items()))


def recorded_traces(recordings: Mapping[str, str | Path], fleet: Fleet, intrinsics: list[float] | None = None,
                    height: float | None = None, progress: bool = True) -> dict[str, dict[str, pd.DataFrame]]:
    """Each camera localiser of ``fleet`` run open loop on each recording — its images and
    ``/odom``, the start found from the frames (:func:`~geoloss.experiments.navigation.camera_trace`)
    — through the recording's camera (:func:`recording_camera`), and AMCL on its ``/scan`` from a
    uniform start over the fleet's map where the fleet names it and the bag has scans
    (:func:`~geoloss.experiments.navigation.amcl_trace`): a real robot's drives, where the
    closed loop needs the simulator. Ground truth is the bag's own, where it has one. Returns
    ``{recording: {localiser: trace}}``."""
    from tqdm.auto import tqdm

    from geoloss.experiments.navigation import amcl_trace, camera_trace
    from geoloss.navigation.bags import read_drive_bag

    cameras = tuple(n for n in fleet.names if n not in _REFERENCES)
    out: dict[str, dict[str, pd.DataFrame]] = {}
    for name, path in tqdm(recordings.items(), desc="recordings", unit="bag", disable=not progress):
        recording = read_drive_bag(path)
        traces = {}
        if "AMCL (reconstructed map)" in fleet.names and recording.scans is not None:
            traces["AMCL (reconstructed map)"] = amcl_trace(fleet.maps["map"], recording, seed=fleet.seed)
        robot = recording_camera(recording, intrinsics, height)
        for localiser_name, localiser in fleet.build(robot, names=cameras).items():
            traces[localiser_name] = camera_trace(localiser, recording)
        out[name] = traces
    return out


def recordings_table(traces: Mapping[str, Mapping[str, pd.DataFrame]]) -> pd.DataFrame:
    """Per recording and localiser: its frames (scans for AMCL), the share of accepted fixes,
    when the estimate first existed (s), and — where the bag has ground truth — the median
    position and heading error from then on and the final position error."""
    rows = []
    for recording, by_localiser in traces.items():
        for localiser, df in by_localiser.items():
            row: dict[str, Any] = {"recording": recording, "localiser": localiser, "frames": len(df),
                                   "accepted fixes": float(df["accepted"].mean()) if "accepted" in df else np.nan}
            if "error_m" in df:
                found = df[np.isfinite(df["error_m"])]
                row["first estimate s"] = float(found["t"].iloc[0]) if len(found) else np.nan
                row["median error m"] = float(found["error_m"].median()) if len(found) else np.nan
                row["median yaw error °"] = float(found["yaw_error_deg"].median()) if len(found) else np.nan
                row["final error m"] = float(df["error_m"].iloc[-1]) if len(df) else np.nan
            rows.append(row)
    return pd.DataFrame(rows).set_index(["recording", "localiser"])
