"""Procedural scenes, textures, a CPU renderer, cameras, trajectories and writers.

The scene engine stands in for the thesis' cameras: it renders pose-labelled images with exact
ground truth (RGB, depth, pose in the :mod:`geoloss.geometry` convention) in the 7Scenes layout.

>>> from geoloss.scenes import build_scene, camera_for, Renderer   # doctest: +SKIP
>>> scene = build_scene("uwa_lab_rich"); frame = Renderer(scene, camera_for("uwa_lab_rich", "book")).render(p, q)

Submodules: :mod:`~geoloss.scenes.textures`, :mod:`~geoloss.scenes.mesh`,
:mod:`~geoloss.scenes.builders`, :mod:`~geoloss.scenes.cameras`, :mod:`~geoloss.scenes.render`,
:mod:`~geoloss.scenes.trajectories`, :mod:`~geoloss.scenes.writers`, :mod:`~geoloss.scenes.suite`,
:mod:`~geoloss.scenes.showcase` (the scenes notebook's helpers: sample and hard frames, camera
paths, SIFT, the cached rich-vs-plain SfM check).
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
from geoloss.scenes.mesh import Light, Material, MeshBuilder, Scene
from geoloss.scenes.render import Frame, Renderer, RenderOptions, render_frames
from geoloss.scenes.suite import (
    PROFILES,
    SCENES,
    SceneSpec,
    build_scene,
    camera_for,
    plan_sequences,
    render_scene,
    render_sequence,
    suite_table,
)
from geoloss.scenes.trajectories import (
    Trajectory,
    handheld,
    look_at,
    survey,
    turtlebot_compound,
    turtlebot_line,
    turtlebot_spin,
    yaw_pitch_quat,
)

__all__ = [
    "CAMERAS", "DSLR", "KINECT_7SCENES", "KINECT_TURTLEBOT", "PROFILES", "SCENES", "Camera", "Frame",
    "Light", "Material", "MeshBuilder", "RenderOptions", "Renderer", "Room", "Scene", "SceneSpec",
    "Trajectory", "build_building_floor", "build_outdoor", "build_room", "build_scene", "camera_for",
    "get_camera", "handheld", "look_at", "plan_sequences", "render_frames", "render_scene",
    "render_sequence", "suite_table", "survey", "turtlebot_compound", "turtlebot_line",
    "turtlebot_spin", "yaw_pitch_quat",
]
