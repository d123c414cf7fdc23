"""Procedural scenes, textures, a CPU renderer, cameras, trajectories and writers.

The scene engine stands in for the thesis' cameras: it renders pose-labelled images with exact
ground truth (RGB, depth, pose in the :mod:`geoloss.geometry` convention) in the 7Scenes layout.

>>> from geoloss.scenes import build_scene, camera_for, Renderer   # doctest: +SKIP
>>> scene = build_scene("uwa_lab_rich"); frame = Renderer(scene, camera_for("uwa_lab_rich", "book")).render(p, q)

Submodules: :mod:`~geoloss.scenes.textures`, :mod:`~geoloss.scenes.mesh`,
:mod:`~geoloss.scenes.builders`, :mod:`~geoloss.scenes.cameras`, :mod:`~geoloss.scenes.render`,
:mod:`~geoloss.scenes.trajectories`, :mod:`~geoloss.scenes.writers`, :mod:`~geoloss.scenes.suite`
(the 21 scenes standing in for the thesis' datasets, rendered in the 7Scenes layout),
:mod:`~geoloss.scenes.capture` (captures for SfM: one writer, one schema).
open3d and PyAV are imported only inside the functions that need them.
"""

from geoloss.scenes.builders import Room, build_building_floor, build_outdoor, build_room
from geoloss.scenes.cameras import (
    CAMERAS,
    DSLR,
    KINECT_7SCENES,
    KINECT_TURTLEBOT,
    Camera,
    get_camera,
)
from geoloss.scenes.capture import capture_camera, merge_captures, read_ground_truth, render_capture
from geoloss.scenes.mesh import Light, Material, MeshBuilder, Scene, floor_plan
from geoloss.scenes.render import Frame, Renderer, RenderOptions, render_frames
from geoloss.scenes.suite import (
    SCENES,
    SceneSpec,
    build_scene,
    camera_for,
    plan_sequences,
    render_scene,
    scene_spec,
    suite_table,
)
from geoloss.scenes.trajectories import (
    Trajectory,
    handheld,
    orbit,
    photos,
    survey,
    turtlebot_compound,
    turtlebot_line,
    turtlebot_spin,
)

__all__ = [
    "CAMERAS", "DSLR", "KINECT_7SCENES", "KINECT_TURTLEBOT", "SCENES", "Camera", "Frame",
    "Light", "Material", "MeshBuilder", "RenderOptions", "Renderer", "Room", "Scene", "SceneSpec",
    "Trajectory", "build_building_floor", "build_outdoor", "build_room", "build_scene", "camera_for",
    "capture_camera", "floor_plan", "get_camera", "handheld", "merge_captures", "orbit", "photos",
    "plan_sequences", "read_ground_truth", "render_capture", "render_frames", "render_scene",
    "scene_spec", "suite_table", "survey", "turtlebot_compound", "turtlebot_line", "turtlebot_spin",
]
