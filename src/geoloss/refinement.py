"""Render-and-compare refinement of a pose estimate (the thesis' "Future work"; chapter 4.1).

The thesis proposes to render "a population of images around the network's estimate" from a
dense model of the scene and to return the most similar. Two refiners do that here, from any
renderable :class:`~geoloss.scenes.mesh.Scene` (the suite's textured meshes):

* ``sample`` — the proposal as written: K candidate poses around the current one (position
  ``p + N(0, σ_p² I)``, rotation ``q ⊗ exp(N(0, σ_θ² I))`` in the camera frame), each rendered
  at ``score_width`` and scored against the query (NCC or SSIM of the grey images); the best
  becomes the current pose and σ shrinks by ``shrink``: coarse to fine over ``iterations``.
* ``match`` — render-and-match (MeshLoc, Panek et al. ECCV 2022; PixLoc and NeFeS refine a
  regressor's estimate by rendering too): the view at the current pose is rendered with its depth,
  SIFT is matched between query and render (mutual nearest neighbours, Lowe's ratio), the render's
  keypoints are lifted to 3D by the depth (``X = p + R · z K⁻¹ (u, v, 1)``) and PnP + LO-RANSAC
  (pycolmap) gives the new pose; repeated ``iterations`` times.

Either way the result replaces the estimate only if its render is more similar to the query
(``score``, the same NCC for both): a refinement that fails or wanders returns the estimate as
it was. Times are wall-clock seconds per query on one core, the query's image read included.
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter
from scipy.spatial.transform import Rotation

from geoloss import geometry
from geoloss.errors import DataError
from geoloss.scenes.cameras import Camera
from geoloss.scenes.mesh import Scene

__all__ = ["MeshRenderer", "METHODS", "RefineOptions", "Refiner", "ncc", "perturb", "ssim"]

METHODS = ("sample", "match")
_GREY = np.array([0.299, 0.587, 0.114], np.float32)


@dataclass(frozen=True)
class RefineOptions:
    """``method``: ``"sample"`` or ``"match"`` (see the module). ``iterations``: rounds of either.
    ``score``: the similarity that picks candidates and decides acceptance (``"ncc"``, ``"ssim"``),
    on grey images ``score_width`` pixels wide. Sampling: ``candidates`` K a round (the current
    pose among them), initial spread ``sigma_m`` (m) / ``sigma_deg`` (°), times ``shrink`` a round.
    Matching: ``width`` (px) of the render and of the query's SIFT, ``ratio`` (Lowe),
    ``min_inliers`` of PnP, ``max_error_px`` (RANSAC), ``max_features`` (SIFT). ``min_score``: a
    pose scoring below it never replaces the estimate (two poses that both barely resemble the
    query, NCC 0.04 against 0.07, say nothing about which is nearer)."""

    method: str = "match"
    iterations: int = 2
    score: str = "ncc"
    score_width: int = 80
    candidates: int = 32
    sigma_m: float = 0.25
    sigma_deg: float = 12.0
    shrink: float = 0.6
    width: int = 320
    ratio: float = 0.8
    min_inliers: int = 12
    max_error_px: float = 4.0
    max_features: int = 2048
    min_score: float = 0.5
    seed: int = 0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method {self.method!r}: one of {', '.join(METHODS)}")
        if self.score not in ("ncc", "ssim"):
            raise ValueError(f"score {self.score!r}: 'ncc' or 'ssim'")
        if self.iterations < 0 or self.candidates < 1:
            raise ValueError("iterations must be ≥ 0 and candidates ≥ 1")


def _grey(rgb: np.ndarray) -> np.ndarray:
    return rgb.astype(np.float32) @ _GREY if rgb.ndim == 3 else rgb.astype(np.float32)


def ncc(a: np.ndarray, b: np.ndarray) -> np.ndarray | float:
    """Zero-mean normalised cross-correlation of image ``a`` with each of ``b`` (one image, or a
    stack along the first axis): ``⟨a − ā, b − b̄⟩ / (‖a − ā‖ ‖b − b̄‖)`` in [−1, 1]."""
    b = np.asarray(b)
    single = b.ndim == np.ndim(a)
    a = np.asarray(a, np.float64).reshape(-1)
    b2 = b.astype(np.float64).reshape(-1, a.size)
    a = (a - a.mean()) / (a.std() + 1e-9)
    b2 = b2 - b2.mean(1, keepdims=True)
    b2 /= b2.std(1, keepdims=True) + 1e-9
    out = b2 @ a / a.size
    return float(out[0]) if single else out


def ssim(a: np.ndarray, b: np.ndarray, sigma: float = 1.5) -> float:
    """Mean structural similarity (Wang et al. 2004, Gaussian window σ = ``sigma`` px) of two grey
    images on a 0–255 scale."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    mu_a, mu_b = gaussian_filter(a, sigma), gaussian_filter(b, sigma)
    va = gaussian_filter(a * a, sigma) - mu_a ** 2
    vb = gaussian_filter(b * b, sigma) - mu_b ** 2
    cov = gaussian_filter(a * b, sigma) - mu_a * mu_b
    m = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a ** 2 + mu_b ** 2 + c1) * (va + vb + c2))
    return float(m.mean())


def perturb(p: np.ndarray, q: np.ndarray, dp: np.ndarray, rotvec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(p + dp, q ⊗ exp(rotvec))``: a position step in the world, a rotation in the camera frame
    (axis-angle, radians)."""
    r = Rotation.from_quat(np.r_[q[1:], q[0]]) * Rotation.from_rotvec(rotvec)
    x = r.as_quat()
    return np.asarray(p, float) + dp, geometry.canonical_quat(np.r_[x[3], x[:3]])


class MeshRenderer:
    """A coloured triangle mesh — a reconstruction such as 0.1's Poisson mesh of a laser scan
    (:class:`geoloss.scenes.lidar.Mesh`) — rendered through ``camera`` the way the refiner uses
    the scene renderer: ``render(p, q)`` → a view with ``rgb`` (H×W×3 uint8, unlit vertex colours,
    black where no triangle is hit) and ``depth`` (z-depth, m, 0 on a miss)."""

    def __init__(self, mesh: Any, camera: Camera):
        from geoloss.scenes.lidar import SurfaceRenderer

        self.camera = camera
        self._surface = SurfaceRenderer(mesh.vertices, mesh.triangles, camera, colours=mesh.colours)

    def render(self, p: np.ndarray, q: np.ndarray, *_: Any) -> Any:
        from types import SimpleNamespace

        rgb, depth = self._surface.render(np.asarray(p, float), np.asarray(q, float))
        return SimpleNamespace(rgb=rgb, depth=depth)


class Refiner:
    """Refines pose estimates against one scene model seen through one camera.

    ``scene``: the model to render — a suite :class:`Scene` (its own renderer), or any coloured
    triangle mesh with ``vertices``, ``triangles`` and per-vertex ``colours`` (a reconstruction,
    :class:`geoloss.scenes.lidar.Mesh`; rendered by :class:`MeshRenderer`). ``camera``: the queries' camera (any
    resolution; renders are made at ``options.width`` / ``options.score_width`` with the same field
    of view, without the sensor's noise or motion blur). Picklable (the renderers and SIFT are
    built on first use, so a worker process builds its own).
    """

    def __init__(self, scene: Any, camera: Camera, options: RefineOptions | None = None):
        self.scene, self.camera = scene, camera
        self.options = options or RefineOptions()
        self._renderers: dict[int, Any] = {}
        self._sift = None

    @classmethod
    def from_dataset(cls, folder: str | Path, options: RefineOptions | None = None) -> Refiner:
        """The refiner of a suite dataset folder (its ``scene.json`` names the scene, seed and
        camera). A dataset without one (a real capture) has no renderable model: a one-line error."""
        from geoloss.scenes import suite

        meta_path = Path(folder) / "scene.json"
        if not meta_path.is_file():
            raise DataError("no scene.json: refinement renders a scene model, and only the suite's "
                            "datasets come with one", path=folder)
        try:
            meta = json.loads(meta_path.read_text())
            camera = Camera(**meta["camera"])
            scene = suite.build_scene(meta["scene"], seed=int(meta.get("seed", 0)))
        except (KeyError, TypeError, json.JSONDecodeError) as err:
            raise DataError(f"not a suite scene description ({err})", path=meta_path) from err
        return cls(scene, camera, options)

    def __getstate__(self) -> dict:
        return {"scene": self.scene, "camera": self.camera, "options": self.options}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["scene"], state["camera"], state["options"])

    def prepare(self) -> Refiner:
        """Build the renderers (and SIFT) this refiner's method uses, so that the first query's
        time is a query's, not the set-up's. Returns the refiner."""
        o = self.options
        v = self.scene.vertices
        centre = (v.min(axis=0) + v.max(axis=0)) / 2  # a view from inside the scene
        for width in {o.score_width, *([o.width] if o.method == "match" else [])}:
            self._renderer(width).render(centre, np.array([1.0, 0.0, 0.0, 0.0]))
        if o.method == "match":
            self._sift_extract(np.zeros((64, 64), np.uint8))
        return self

    # --- rendering and scoring ------------------------------------------------------------------

    def render(self, p: np.ndarray, q: np.ndarray, width: int | None = None) -> np.ndarray:
        """The model's view from pose ``(p, q)`` (camera-to-world, the project's convention) as an
        RGB image ``width`` px wide (default: the matching width), H×W×3 uint8."""
        renderer = self._renderer(int(width or self.options.width))
        return renderer.render(np.asarray(p, float), np.asarray(q, float)).rgb

    def _renderer(self, width: int):
        if width not in self._renderers:
            from geoloss.scenes.render import Renderer, RenderOptions

            cam = self.camera.scaled(width / self.camera.width)
            if isinstance(self.scene, Scene):
                self._renderers[width] = Renderer(self.scene, cam, RenderOptions(sensor=False, motion_blur_samples=0),
                                                  threads=1)
            else:  # a reconstruction's mesh
                self._renderers[width] = MeshRenderer(self.scene, cam)
        return self._renderers[width]

    def _query(self, image: str | Path | np.ndarray, width: int) -> np.ndarray:
        """The query as a grey float image at ``width`` (area-averaged)."""
        from PIL import Image

        cam = self._renderer(width).camera
        if isinstance(image, (str, Path)):
            with Image.open(image) as im:
                pil = im.convert("L")
        else:
            arr = np.asarray(image)
            pil = Image.fromarray(arr if arr.dtype == np.uint8 else np.clip(arr, 0, 255).astype(np.uint8))
            pil = pil.convert("L")
        if pil.size != (cam.width, cam.height):
            pil = pil.resize((cam.width, cam.height), Image.BOX)
        return np.asarray(pil, np.float32)

    def _score(self, query_small: np.ndarray, p: np.ndarray, q: np.ndarray) -> float:
        view = _grey(self._renderer(self.options.score_width).render(p, q).rgb)
        if self.options.score == "ssim":
            return ssim(query_small, view)
        return float(ncc(query_small, view))

    def similarity(self, image: str | Path | np.ndarray, p: np.ndarray, q: np.ndarray) -> float:
        """The score of pose ``(p, q)`` for a query image (NCC or SSIM at ``score_width``)."""
        return self._score(self._query(image, self.options.score_width), np.asarray(p, float), np.asarray(q, float))

    # --- the two refiners -----------------------------------------------------------------------

    def _sample_rounds(self, query_small: np.ndarray, p, q, score: float,
                       rng: np.random.Generator) -> Iterator[tuple[np.ndarray, np.ndarray, float, int]]:
        o = self.options
        renderer = self._renderer(o.score_width)
        sigma_p, sigma_r = o.sigma_m, np.deg2rad(o.sigma_deg)
        for _ in range(o.iterations):
            cands = [perturb(p, q, rng.normal(0, sigma_p, 3), rng.normal(0, sigma_r, 3))
                     for _ in range(o.candidates - 1)]
            views = [_grey(renderer.render(cp, cq).rgb) for cp, cq in cands]
            if o.score == "ssim":
                scores = np.array([ssim(query_small, v) for v in views])
            else:
                scores = np.atleast_1d(ncc(query_small, np.stack(views)))
            j = int(np.argmax(scores))
            if scores[j] > score:  # the current pose is the K-th candidate
                (p, q), score = cands[j], float(scores[j])
            sigma_p, sigma_r = sigma_p * o.shrink, sigma_r * o.shrink
            yield p, q, score, len(cands)

    def _sift_extract(self, grey: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._sift is None:
            import pycolmap

            ex = pycolmap.FeatureExtractionOptions()
            ex.sift.max_num_features = self.options.max_features
            ex.num_threads = 1
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                self._sift = pycolmap.Sift(ex, device=pycolmap.Device.cpu)
        kp, desc = self._sift.extract(np.ascontiguousarray(grey, dtype=np.uint8))
        return np.asarray(kp, float), np.asarray(desc, np.float32)

    def _mutual_matches(self, da: np.ndarray, db: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        da = da / np.maximum(np.linalg.norm(da, axis=1, keepdims=True), 1e-12)
        db = db / np.maximum(np.linalg.norm(db, axis=1, keepdims=True), 1e-12)
        sim = da @ db.T
        if sim.shape[1] < 2:
            return np.zeros(0, int), np.zeros(0, int)
        top2 = np.argpartition(-sim, 1, axis=1)[:, :2]
        s = np.take_along_axis(sim, top2, 1)
        order = np.argsort(-s, axis=1)
        top2, s = np.take_along_axis(top2, order, 1), np.take_along_axis(s, order, 1)
        dist = np.sqrt(np.maximum(2 - 2 * s, 0))
        ok = dist[:, 0] < self.options.ratio * dist[:, 1]
        ok &= np.argmax(sim, axis=0)[top2[:, 0]] == np.arange(len(da))  # mutual
        return np.nonzero(ok)[0], top2[ok, 0]

    def _match_rounds(self, query_full: np.ndarray, query_small: np.ndarray, p, q,
                      score: float) -> Iterator[tuple[np.ndarray, np.ndarray, float, int]]:
        import pycolmap

        o = self.options
        renderer = self._renderer(o.width)
        cam = renderer.camera
        colmap_camera = pycolmap.Camera(model="PINHOLE", width=cam.width, height=cam.height,
                                        params=[cam.fx, cam.fy, cam.cx, cam.cy])
        kq, dq = self._sift_extract(query_full)
        for _ in range(o.iterations):
            frame = renderer.render(p, q)
            kr, dr = self._sift_extract(_grey(frame.rgb))
            p_new = None
            if len(kq) >= o.min_inliers and len(kr) >= o.min_inliers:
                qi, ri = self._mutual_matches(dq, dr)
                # COLMAP's keypoints have pixel centres at +0.5; the renderer's at integers
                u, v = kr[ri, 0] - 0.5, kr[ri, 1] - 0.5
                col = np.clip(np.rint(u).astype(int), 0, cam.width - 1)
                row = np.clip(np.rint(v).astype(int), 0, cam.height - 1)
                z = frame.depth[row, col]
                ok = z > 0
                if ok.sum() >= o.min_inliers:
                    x_cam = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], axis=1)
                    X = x_cam[ok] @ geometry.quat_to_matrix(q).T + p
                    est = pycolmap.AbsolutePoseEstimationOptions()
                    est.ransac.max_error = o.max_error_px
                    est.ransac.random_seed = o.seed
                    ans = pycolmap.estimate_and_refine_absolute_pose(kq[qi[ok], :2], X, colmap_camera, est)
                    if ans is not None and int(ans["num_inliers"]) >= o.min_inliers:
                        p_new, q_new = geometry.from_rigid3d(ans["cam_from_world"])
            if p_new is None:  # no pose from this round: stop where we are
                yield p, q, score, 1
                return
            p, q = p_new, q_new
            yield p, q, self._score(query_small, p, q), 2

    def rounds(self, image: str | Path | np.ndarray, p_hat: np.ndarray, q_hat: np.ndarray,
               index: int = 0) -> Iterator[dict[str, Any]]:
        """The refinement of one query round by round: the start, then after each round a dict
        ``p``, ``q`` (the pose kept so far: never one scoring below the estimate), ``score``,
        ``score_initial``, ``accepted`` (the pose differs from the estimate), ``renders`` and
        ``seconds`` so far. ``index`` seeds the sampling (with ``options.seed``)."""
        o = self.options
        start = time.perf_counter()
        p_hat = np.asarray(p_hat, float)
        q_hat = geometry.normalize_quat(np.asarray(q_hat, float))
        small = self._query(image, o.score_width)
        score0 = self._score(small, p_hat, q_hat)
        best = (p_hat, q_hat, score0)
        renders = 1

        def state() -> dict[str, Any]:
            return {"p": best[0], "q": best[1], "score": best[2], "score_initial": score0,
                    "accepted": best[0] is not p_hat, "renders": renders,
                    "seconds": time.perf_counter() - start}

        yield state()
        if o.method == "sample":
            steps = self._sample_rounds(small, p_hat, q_hat, score0, np.random.default_rng([o.seed, index]))
        else:
            steps = self._match_rounds(self._query(image, o.width), small, p_hat, q_hat, score0)
        for p, q, score, n in steps:
            renders += n
            if score > best[2] and score >= o.min_score:  # keep the better score
                best = (p, q, score)
            yield state()

    def refine(self, image: str | Path | np.ndarray, p_hat: np.ndarray, q_hat: np.ndarray,
               index: int = 0) -> dict[str, Any]:
        """Refine one estimate ``(p̂, q̂)`` of the query ``image``; the last of :meth:`rounds`."""
        *_, last = self.rounds(image, p_hat, q_hat, index)
        return last

    def describe(self) -> dict[str, Any]:
        """The options as a dict (for cache keys and tables)."""
        return asdict(self.options)
