"""Camera models: pinhole intrinsics plus the sensor's look (exposure, noise, blur).

Pixel convention is OpenCV's: the centre of pixel (row i, column j) is at ``(u, v) = (j, i)``,
and a camera-frame point ``X_c = (x, y, z)`` projects to ``u = fx x / z + cx``,
``v = fy y / z + cy``. COLMAP puts pixel centres at ``+0.5``; :meth:`Camera.colmap_params` adds it.

The presets are the thesis' cameras:

* :data:`DSLR` — FujiFilm X-T20 video, 1920×1080, 23 mm lens on an APS-C sensor (23.5 mm wide):
  ``f = 1920 * 23 / 23.5 ≈ 1879 px`` (54° horizontal field of view), clean and sharp.
* :data:`KINECT_7SCENES` — the 7Scenes Kinect, 640×480, ``f = 525 px``.
* :data:`KINECT_TURTLEBOT` — the TurtleBot's Kinect, 640×480, a wider 67° field of view
  (``f = 480 px``), darker exposure, visible sensor noise, a slightly soft lens and motion blur:
  the thesis uses it to test generalisation from DSLR training images.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = ["CAMERAS", "DSLR", "KINECT_7SCENES", "KINECT_TURTLEBOT", "Camera", "get_camera"]


@dataclass(frozen=True)
class Camera:
    """A pinhole camera and its sensor.

    ``gain``: exposure multiplier on the shaded colour (below 1 is darker). ``noise_std``: std of
    additive Gaussian noise in 0..255 units. ``blur_sigma``: lens softness (Gaussian, pixels).
    ``shutter``: exposure time as a fraction of the frame interval, used for motion blur
    (0 disables it). ``vignetting``: brightness lost in the corners (0..1).
    """

    name: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    gain: float = 1.0
    noise_std: float = 0.0
    blur_sigma: float = 0.0
    shutter: float = 0.0
    vignetting: float = 0.0

    @property
    def K(self) -> np.ndarray:
        """3×3 intrinsic matrix (OpenCV pixel centres)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hfov_deg(self) -> float:
        """Horizontal field of view ``2 atan(W / 2 fx)`` in degrees."""
        return float(np.degrees(2 * np.arctan(self.width / (2 * self.fx))))

    def scaled(self, factor: float) -> Camera:
        """The same camera at ``factor`` times the resolution (same field of view)."""
        w, h = max(1, round(self.width * factor)), max(1, round(self.height * factor))
        sx, sy = w / self.width, h / self.height
        return replace(self, width=w, height=h, fx=self.fx * sx, fy=self.fy * sy,
                       cx=(self.cx + 0.5) * sx - 0.5, cy=(self.cy + 0.5) * sy - 0.5,
                       blur_sigma=self.blur_sigma * sx)

    def project(self, X_c: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N×2) of camera-frame points (N×3, z > 0)."""
        X_c = np.asarray(X_c, dtype=float)
        return np.stack([self.fx * X_c[..., 0] / X_c[..., 2] + self.cx,
                         self.fy * X_c[..., 1] / X_c[..., 2] + self.cy], -1)

    def ray_directions(self, supersample: int = 1) -> np.ndarray:
        """Camera-frame ray directions ``((u - cx)/fx, (v - cy)/fy, 1)``, (H·s, W·s, 3) float32.

        The z component is 1, so a ray's hit distance *is* the pixel's depth along the optical
        axis. With ``supersample = s`` each pixel gets an s×s grid of sub-pixel rays.
        """
        s = int(supersample)
        off = (np.arange(s) + 0.5) / s - 0.5
        u = (np.arange(self.width)[:, None] + off[None, :]).reshape(-1)
        v = (np.arange(self.height)[:, None] + off[None, :]).reshape(-1)
        uu, vv = np.meshgrid(u, v)
        d = np.stack([(uu - self.cx) / self.fx, (vv - self.cy) / self.fy, np.ones_like(uu)], -1)
        return d.astype(np.float32)

    def colmap_params(self) -> tuple[str, list[float]]:
        """COLMAP ``PINHOLE`` model and ``fx, fy, cx, cy`` (COLMAP pixel centres at +0.5)."""
        return "PINHOLE", [self.fx, self.fy, self.cx + 0.5, self.cy + 0.5]


DSLR = Camera("dslr", 1920, 1080, fx=1920 * 23 / 23.5, fy=1920 * 23 / 23.5, cx=959.5, cy=539.5,
              gain=1.0, noise_std=1.0, blur_sigma=0.0, shutter=0.2)
KINECT_7SCENES = Camera("kinect7scenes", 640, 480, fx=525.0, fy=525.0, cx=319.5, cy=239.5,
                        gain=0.95, noise_std=2.0, blur_sigma=0.5, shutter=0.5)
KINECT_TURTLEBOT = Camera("kinect_turtlebot", 640, 480, fx=480.0, fy=480.0, cx=319.5, cy=239.5,
                          gain=0.7, noise_std=5.0, blur_sigma=0.8, shutter=0.6, vignetting=0.3)

CAMERAS: dict[str, Camera] = {c.name: c for c in (DSLR, KINECT_7SCENES, KINECT_TURTLEBOT)}


def get_camera(name: str) -> Camera:
    """A preset by name (``dslr``, ``kinect7scenes``, ``kinect_turtlebot``)."""
    try:
        return CAMERAS[name]
    except KeyError:
        raise KeyError(f"unknown camera {name!r}; known: {', '.join(CAMERAS)}") from None
