"""Navigation: a TurtleBot-like robot on a floor map made from the reconstruction (Experiments
3.1, 3.2 and 0.4).

* :mod:`~geoloss.navigation.floormap` — :class:`FloorMap`: an occupancy grid of the floor from
  a point cloud (or a ROS ``map_server`` map), inflation by the robot's radius, PGM + YAML;
* :mod:`~geoloss.navigation.planning` — :func:`plan` (Dijkstra, A*), :func:`smooth`;
* :mod:`~geoloss.navigation.robot` — :class:`Robot` (unicycle with Kobuki's limits, noisy wheel
  odometry, collisions), :class:`PathFollower` (pure pursuit).
"""

from geoloss.navigation.floormap import (
    FREE,
    OCCUPIED,
    THESIS_PX_PER_M,
    UNKNOWN,
    FloorMap,
    read_map_server,
)
from geoloss.navigation.planning import METHODS, NoPath, path_length, plan, smooth
from geoloss.navigation.robot import KOBUKI, Limits, OdometryNoise, PathFollower, Robot, wrap

__all__ = ["FREE", "KOBUKI", "METHODS", "OCCUPIED", "THESIS_PX_PER_M", "UNKNOWN", "FloorMap",
           "Limits", "NoPath", "OdometryNoise", "PathFollower", "Robot", "path_length", "plan",
           "read_map_server", "smooth", "wrap"]
