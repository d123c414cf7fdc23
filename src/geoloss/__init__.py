"""geoloss: camera pose regression, geometric losses, photogrammetry and visual navigation.

The library under the geoloss book. Pose convention: :mod:`geoloss.geometry`.
"""

__version__ = "0.1.0"
