"""Chapter 3.3 on a user's room and robot: a mesh of the room read into the labels' frame, the
robot's bags found and read through their camera, every localiser run open loop on them — and
the chapter executed on your videos, mesh and a folder of bags (``-p videos``, ``-p mesh_file``,
``-p recordings``)."""

from __future__ import annotations

import shutil
from pathlib import Path
from types import SimpleNamespace

import nbformat
import numpy as np
import pytest

from geoloss.errors import DataError
from geoloss.experiments import realrobot
from geoloss.geometry import Sim3

ROOT = Path(__file__).resolve().parents[1]


def _box_ply(path: Path, coloured: bool = True) -> np.ndarray:
    from geoloss.scenes.render import import_open3d

    o3d = import_open3d()
    box = o3d.geometry.TriangleMesh.create_box(2.0, 1.0, 3.0)
    if coloured:
        box.paint_uniform_color([0.2, 0.4, 0.6])
    assert o3d.io.write_triangle_mesh(str(path), box)
    return np.asarray(box.vertices, float)


def test_a_room_mesh_is_moved_into_the_labels_frame_and_a_bad_file_is_one_line(tmp_path):
    """The mesh is made in the SfM model's frame; the export's Sim(3) moves it where the labels
    are (else refinement and the floor map would be off by the alignment)."""
    vertices = _box_ply(tmp_path / "room.ply")
    yaw = np.radians(30.0)
    R = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
    sim = Sim3(2.5, R, np.array([1.0, -0.5, 3.0]))
    mesh = realrobot.read_room_mesh(tmp_path / "room.ply", sim)
    np.testing.assert_allclose(mesh.vertices, sim.apply_points(vertices), atol=1e-5)
    assert mesh.triangles.shape == (12, 3) and mesh.colours.dtype == np.uint8
    np.testing.assert_array_equal(mesh.colours[0], [51, 102, 153])
    _box_ply(tmp_path / "grey.ply", coloured=False)
    assert (realrobot.read_room_mesh(tmp_path / "grey.ply").colours == 128).all()
    (tmp_path / "notamesh.ply").write_text("hello\n")
    for bad, says in ((tmp_path / "notamesh.ply", "no triangles"), (tmp_path / "missing.ply", "no such mesh")):
        with pytest.raises(DataError) as err:
            realrobot.read_room_mesh(bad)
        assert str(bad) in str(err.value) and says in str(err.value) and "\n" not in str(err.value)


def test_bag_files_takes_ros1_bags_and_rosbag2_folders_and_names_a_folder_without_any(tmp_path):
    (tmp_path / "b.bag").write_bytes(b"")
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (tmp_path / "notes").mkdir()  # a folder without metadata.yaml is no bag
    assert realrobot.bag_files(tmp_path) == {"a": tmp_path / "a", "b": tmp_path / "b.bag"}
    (tmp_path / "empty").mkdir()
    for folder, says in ((tmp_path / "empty", "no recording"), (tmp_path / "nowhere", "no such folder")):
        with pytest.raises(DataError) as err:
            realrobot.bag_files(folder)
        assert str(folder) in str(err.value) and says in str(err.value)


def test_a_recordings_camera_is_the_kinect_at_its_image_size_or_the_users_intrinsics():
    from geoloss.navigation.simulate import CAMERA_HEIGHT
    from geoloss.scenes.cameras import get_camera

    kinect = get_camera("kinect_turtlebot")
    four_three = SimpleNamespace(images=[np.zeros((120, 160, 3), np.uint8)], path=Path("drive.bag"))
    robot = realrobot.recording_camera(four_three)
    assert (robot.camera.width, robot.camera.height) == (160, 120) and robot.height == CAMERA_HEIGHT
    assert robot.camera.fx == pytest.approx(kinect.fx / 4)
    wide = SimpleNamespace(images=[np.zeros((90, 160, 3), np.uint8)], path=Path("drive.bag"))
    with pytest.raises(DataError, match="recording_intrinsics"):
        realrobot.recording_camera(wide)
    mine = realrobot.recording_camera(wide, [100.0, 101.0, 79.5, 44.5], height=0.3)
    assert (mine.camera.fx, mine.camera.cy, mine.camera.height, mine.height) == (100.0, 44.5, 90, 0.3)
    with pytest.raises(ValueError, match=r"\[fx, fy, cx, cy\]"):
        realrobot.recording_camera(wide, [100.0, 0.0, 79.5])


def test_the_recordings_table_reads_each_trace_from_its_first_estimate():
    import pandas as pd

    t = np.arange(5.0)
    camera = pd.DataFrame({"t": t, "accepted": [False, False, True, False, True], "spread_m": np.nan,
                           "error_m": [np.nan, np.nan, 0.2, 0.3, 0.1], "yaw_error_deg": [np.nan, np.nan, 4, 2, 3]})
    table = realrobot.recordings_table({"drive": {"camera": camera, "no truth": camera.drop(columns=["error_m",
                                                                                              "yaw_error_deg"])}})
    row = table.loc[("drive", "camera")]
    assert (row["frames"], row["accepted fixes"], row["first estimate s"]) == (5, 0.4, 2.0)
    assert (row["median error m"], row["median yaw error °"], row["final error m"]) == (0.2, 3.0, 0.1)
    assert np.isnan(table.loc[("drive", "no truth"), "median error m"])


def _book_copy(tmp_path: Path):
    from geoloss import book

    root = tmp_path / "bookcopy"
    root.mkdir()
    (root / "notebooks").symlink_to(ROOT / "notebooks")
    (root / "src").symlink_to(ROOT / "src")
    shutil.copytree(ROOT / "book", root / "book", ignore=shutil.ignore_patterns("_build", "chapters", "_vendor"))
    return book.BookLayout(root)


@pytest.mark.notebooks
def test_chapter_3_3_runs_the_chain_on_a_users_videos_mesh_and_bags(tmp_path):
    """``-p videos … -p mesh_file … -p recordings …``: the capture is yours (here three rendered
    walks as MP4s), the mesh is given in the SfM model's frame (here the lab's scanned mesh moved
    there by the inverse of the model → truth alignment) and the chapter moves it into the
    labels' frame — where the floor is y = 0, which the mesh's floor must then be (it is not in
    the model's frame) — and runs every localiser it can build on the bags."""
    from geoloss import book
    from geoloss.experiments import lidar as lidar_sets
    from geoloss.experiments import myroom
    from geoloss.experiments import navigation as nav
    from geoloss.experiments import refinement as rf
    from geoloss.photogrammetry.align import align_to_ground_truth
    from geoloss.photogrammetry.sfm import load_model
    from geoloss.scenes.render import import_open3d

    walks = myroom.input_videos(None, "uwa_lab_rich", 3, 15, 1 / 6, 15)  # the smoke "your own room" walks
    videos = [str(w) for w in walks]
    yours = realrobot.user_capture(videos, matcher="exhaustive", mapper="global")  # the chapter's smoke options
    run = myroom.reconstruct(walks, matcher="exhaustive", mapper="global")
    model_to_true = align_to_ground_truth(load_model(run.sfm_dir), myroom._truth_by_frame(run))
    scanned = rf.scanned_model(2, 64, 160, 7)
    true_mesh = lidar_sets.reconstruction_mesh("uwa_lab_rich", scanned.scan, scanned.depth)
    o3d = import_open3d()
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(
        model_to_true.inverse().apply_points(np.asarray(true_mesh.vertices, float))),
        o3d.utility.Vector3iVector(np.asarray(true_mesh.triangles)))
    mesh.vertex_colors = o3d.utility.Vector3dVector(np.asarray(true_mesh.colours, float) / 255)
    assert o3d.io.write_triangle_mesh(str(tmp_path / "room.ply"), mesh)
    # the floor of the mesh read into the labels' frame is the labels' floor, y = 0 (5 cm: the
    # Poisson surface and the export's RANSAC floor fit each carry a few centimetres)
    read = realrobot.read_room_mesh(tmp_path / "room.ply", yours.sim)
    assert abs(np.percentile(read.vertices[:, 1], 2)) < 0.05
    unmoved = realrobot.read_room_mesh(tmp_path / "room.ply")
    assert abs(np.percentile(unmoved.vertices[:, 1], 2)) > 0.05  # the model's frame is not the labels'
    maps = nav.floor_maps("uwa_lab_rich", seed=0)
    bags = nav.record_drives("uwa_lab_rich", nav.drives({"e": nav.simple_paths(maps["robot"], fps=3.0)["e"]}),
                             camera_scale=0.25)
    (tmp_path / "bags").mkdir()
    shutil.copy2(bags["e"], tmp_path / "bags" / "line.bag")
    layout = _book_copy(tmp_path)
    rows = book.execute_notebooks("smoke", ["3.3-video-to-robot"], layout=layout, progress=False,
                                  overrides={"videos": videos, "mesh_file": str(tmp_path / "room.ply"),
                                             "recordings": str(tmp_path / "bags")})
    assert rows[0]["status"] == "executed", rows[0].get("error")
    executed = nbformat.read(layout.chapters / "3.3-video-to-robot.ipynb", as_version=4)
    text = "".join(o.get("text", "") + o.get("data", {}).get("text/html", "") + o.get("data", {}).get("text/plain", "")
                   for c in executed.cells if c.cell_type == "code" for o in c.outputs)
    assert "no closed-loop drives" in text and "the floor map from your mesh" in text
    # the rendered walks carry their camera height: the labels are metric, and the robot's
    # views were rendered from the mesh through the camera COLMAP estimated
    assert yours.metres and "no robot-height views" not in text
    from geoloss.scenes.capture import capture_camera

    estimated, true = realrobot.sfm_camera(run.sfm_dir), capture_camera(myroom._capture_of(run.walks))
    assert (estimated.width, estimated.height) == (true.width, true.height)
    # bundle adjustment refines the focal length from COLMAP's prior (1.2 × the larger side);
    # 10 %: the fit of a 45-frame capture (a few percent here) with room to spare
    assert estimated.fx == pytest.approx(true.fx, rel=0.1)
    # every localiser and AMCL on the bag, a table per bag and localiser with the error columns
    # of a bag with ground truth (one chapter run for the recordings of the lab's localisers
    # too: the cell is the same, and the lab's fleet drives in the smoke chapter)
    cell = next(c for c in executed.cells if c.cell_type == "code" and "realrobot.recorded_traces" in c.source)
    html = "".join(o.get("data", {}).get("text/html", "") for o in cell.outputs)
    for name in ("line", "AMCL (reconstructed map)", "network + odometry (particle filter)",
                 "retrieval + refinement + odometry (particle filter)", "SIFT + PnP + odometry (particle filter)",
                 "median error m"):
        assert name in html, name
