"""CPU renderer: ``open3d`` ray casting, vectorised texture lookup, simple shading, a sensor model.

For every pixel a ray ``p + t R(q) d_c`` with ``d_c = ((u - cx)/fx, (v - cy)/fy, 1)`` is cast
into an ``open3d.t.geometry.RaycastingScene``; because ``d_c`` has unit z the hit distance ``t``
is the pixel's depth along the optical axis, exactly the depth a pinhole model predicts.

Colour of a hit: ``albedo * tint * (ambient + sum_l I_l max(0, n.l) a_l s_l) * gain`` plus a
Blinn-Phong highlight ``k_s (n.h)^shininess`` on specular materials; ``a_l = 1/(1 + (d/r)^2)``
is a point light's falloff and ``s_l`` its (optional) shadow test. Emissive surfaces (windows)
are drawn unshaded. The albedo is a bilinear lookup in the mip level whose texel matches the
pixel footprint ``distance / (f sqrt|cos|)``, so far textures do not sparkle (SIFT would find
unstable features on aliasing). The sensor then adds motion blur (per-pixel flow from depth
and the pose at shutter open), lens softness, vignetting and noise.

**Block interpolation** (``RenderOptions.interpolate``, on by default): primary rays are cast
on every second row and column only. A pixel between two (or four) of those whose rays hit the
*same triangle* lies on that triangle too (triangles are convex), and on a plane ``1/t`` and
``b/t`` (``b`` a barycentric coordinate) are affine in the pixel coordinates, so its depth and
texture coordinates follow exactly from its neighbours' — up to float rounding (~1e-7 relative).
Every other pixel (triangle edges, misses) gets its own ray. The diffuse and specular lighting,
smooth across a triangle, is likewise computed on the coarse grid and averaged in between. The
texture is looked up at every pixel. What this can miss: a surface narrower than two pixels
lying wholly *between* two coarse rays that hit one triangle behind it (a far chair leg seen
edge-on): over 250 frames of all 21 scenes, 0.001 % of the pixels (the worst frame 0.13 %).
``interpolate=False`` casts and lights every pixel (about 1.5x slower).

Cost of a 640×480 frame on one core (an AMD EPYC VM, ``benchmarks/render.py``'s path): about 45 ms
of CPU — 14 ms ray casting (open3d's ~100 ns per ray sets the floor), 11 ms texture lookup,
6 ms lighting, 5 ms composing and exposure, 7 ms motion blur, 2 ms the sensor; a shadowed
light adds about 10 ms. Shading works on chunks of :data:`CHUNK` rays (the temporaries stay in
the CPU cache), gathers per-triangle attributes as rows, and motion blur gathers uint8 pixels
(at most ``motion_blur_samples`` taps, fewer for short motion).

Everything is deterministic: the ray caster's hits do not depend on its thread count, numpy's
element-wise float32 arithmetic is exact-repeatable, and each frame's noise comes from its own
generator ``default_rng([seed, frame_index])``. :func:`render_frames` spreads frames over a
process pool; a :class:`Renderer` pickles without its ray-casting scene (rebuilt in the worker
on first use) and with its texture packed (a third of the scene's own pickle).
"""

from __future__ import annotations

import copy
import multiprocessing as mp
import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass

import numpy as np

from geoloss.errors import WorkersDied, require_main_guard
from geoloss.geometry import quat_to_matrix
from geoloss.scenes.cameras import Camera
from geoloss.scenes.mesh import Scene
from geoloss.scenes.textures import TILE_SIZE, TextureAtlas

__all__ = ["Frame", "RenderOptions", "Renderer", "render_frames", "render_sequences"]


@dataclass(frozen=True)
class RenderOptions:
    """``supersample``: s×s rays per pixel (anti-aliasing, s² times slower). ``shadows``: cast
    shadow rays to the lights marked ``shadows`` (one more ray cast per light). ``bilinear``:
    bilinear texture filtering (else nearest texel). ``motion_blur_samples``: at most this many
    taps along the per-pixel motion (0 disables blur; fewer when the motion is shorter).
    ``sensor``: apply the camera's noise, softness, gain. ``interpolate``: block interpolation
    of depth and lighting between coarse rays on one triangle (see the module docstring)."""

    supersample: int = 1
    shadows: bool = False
    bilinear: bool = True
    motion_blur_samples: int = 6
    sensor: bool = True
    interpolate: bool = True


@dataclass
class Frame:
    """One rendered frame: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 metres along the
    optical axis (0 where the ray hit nothing), and the exact pose ``p`` (3,), ``q`` (4,)."""

    index: int
    rgb: np.ndarray
    depth: np.ndarray
    p: np.ndarray
    q: np.ndarray


def _pack_rgb(texels: np.ndarray) -> np.ndarray:
    """(M, 3) float texels → (M,) uint32 ``R | G << 8 | B << 16`` for one-gather lookups."""
    t = np.clip(np.rint(texels), 0, 255).astype(np.uint32)
    return t[:, 0] | (t[:, 1] << 8) | (t[:, 2] << 16)


_M_RB, _M_G = np.uint32(0x00FF00FF), np.uint32(0x0000FF00)


def _bilinear_packed(c00, c01, c10, c11, fx, fy) -> np.ndarray:
    """Bilinear blend of packed RGB texels in integer arithmetic (weights in 1/256ths).

    Red and blue share one 32-bit word (bits 0-15 and 16-31 after scaling), green another, so
    four weighted taps need no float conversion: about 6x faster than blending float arrays.
    """
    wx = (fx * 256).astype(np.uint32)
    wy = (fy * 256).astype(np.uint32)
    w11 = wx * wy
    w11 >>= 8
    w01 = wx - w11
    w10 = wy - w11
    w00 = np.uint32(256) - wx
    w00 -= wy
    w00 += w11
    rb = (c00 & _M_RB) * w00
    rb += (c01 & _M_RB) * w01
    rb += (c10 & _M_RB) * w10
    rb += (c11 & _M_RB) * w11
    g = (c00 & _M_G) * w00
    g += (c01 & _M_G) * w01
    g += (c10 & _M_G) * w10
    g += (c11 & _M_G) * w11
    rb >>= 8
    rb &= _M_RB
    g >>= 8
    g &= _M_G
    rb |= g
    return rb


def import_open3d():
    """``open3d``, imported without its Jupyter web visualiser (and the lines it prints)."""
    os.environ.setdefault("OPEN3D_DISABLE_WEB_VISUALIZER", "true")
    import open3d

    return open3d


#: rays shaded at a time (keeps the shading's temporaries in the CPU cache)
CHUNK = 16384

#: ``primitive_ids`` of a ray that hit nothing
_MISS = np.uint32(0xFFFFFFFF)

#: rows of the per-triangle attribute tables (gathered per pixel with one ``np.take``)
_U0, _DU1, _DU2, _V0, _DV1, _DV2, _LOGTEX, _TILEL, _NX, _NY, _NZ = range(11)
_LNX, _LNY, _LNZ, _KS, _SHINE, _EMIS = range(6)


class Renderer:
    """Renders one scene through one camera; build once, call :meth:`render` per pose.

    ``threads``: ray-casting threads (0 = all cores; pool workers use 1 each). The shading works
    on 1-D float32 arrays (one per component), which numpy streams far faster than (N, 3) rows.
    """

    def __init__(self, scene: Scene, camera: Camera, options: RenderOptions | None = None,
                 seed: int = 0, threads: int = 0, *, _texture: tuple | None = None):
        self.scene = scene
        self.camera = camera
        self.options = options or RenderOptions()
        self.seed = int(seed)
        self.threads = int(threads)
        self._rc_scene = None  # the open3d scene, built on first use (see _rc)
        s = self.options.supersample
        self._hr, self._wr = camera.height * s, camera.width * s
        d_cam = camera.ray_directions(s).reshape(-1, 3)
        self._cx, self._cy = np.ascontiguousarray(d_cam[:, 0]), np.ascontiguousarray(d_cam[:, 1])
        inv_d = (1.0 / np.linalg.norm(d_cam, axis=1)).astype(np.float32)
        # pixel footprint in metres is t |d| / (f |d|^2) = t * inv_d / f (z-depth t)
        self._k_pix = inv_d / np.float32(camera.fx * s)
        self._inv_d = inv_d
        self._setup_attributes(scene)
        if _texture is None:
            _texture = (_pack_rgb(scene.atlas.texels), scene.atlas.offset)
        self._tex, self._offset_table = _texture
        self._levels = self._offset_table.shape[1]
        self._offset = self._offset_table.astype(np.int32).reshape(-1)
        self._lights = [self._light_constants(lt) for lt in scene.lights]
        self._setup_blocks()
        h, w = camera.height, camera.width
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - camera.cx) / (w / 2)) ** 2 + ((yy - camera.cy) / (h / 2)) ** 2
        self._vignette = (1.0 - camera.vignetting * 0.5 * r2).astype(np.float32)[..., None]
        self._pix = (xx.reshape(-1), yy.reshape(-1))
        self._pcx = ((xx - camera.cx) / camera.fx).astype(np.float32).reshape(-1)
        self._pcy = ((yy - camera.cy) / camera.fy).astype(np.float32).reshape(-1)
        self._noise_bank = _noise_bank(camera, self.seed)

    def reseeded(self, seed: int) -> Renderer:
        """This renderer with another ``seed`` (the one thing a seed changes: the sensor noise),
        sharing the geometry, the texture and the ray-casting scene: the frames of
        ``Renderer(scene, camera, options, seed=seed)`` without building it again."""
        if int(seed) == self.seed:
            return self
        _ = self._rc  # built once, shared by the copies
        other = copy.copy(self)
        other.seed = int(seed)
        other._noise_bank = _noise_bank(self.camera, other.seed)
        return other

    @property
    def _rc(self):
        """The ``open3d`` ray-casting scene (built on first use: it cannot be pickled)."""
        if self._rc_scene is None:
            o3d = import_open3d()
            rc = o3d.t.geometry.RaycastingScene(nthreads=max(self.threads, 0))
            rc.add_triangles(o3d.core.Tensor(self.scene.vertices.astype(np.float32)),
                             o3d.core.Tensor(self.scene.triangles.astype(np.uint32)))
            self._rc_scene = rc
        return self._rc_scene

    @property
    def _o3d(self):
        return import_open3d()

    def __reduce__(self):
        """Pickle without the ray-casting scene and the texture tiles: the packed texture
        (4 bytes a texel) travels instead of the atlas (12 bytes a texel, plus the tiles)."""
        from dataclasses import replace

        atlas = self.scene.atlas
        light = replace(self.scene, atlas=TextureAtlas(names=list(atlas.names), offset=atlas.offset,
                                                        mean_colour=atlas.mean_colour))
        return (_rebuild_renderer, (light, self.camera, self.options, self.seed, self.threads,
                                    (self._tex, self._offset_table)))

    def _setup_attributes(self, scene: Scene) -> None:
        """Per-triangle tables: texture mapping (one column per triangle, plus a last one for
        misses) and lighting; ``uv`` is affine in the barycentrics ``(w1, w2)``."""
        n = scene.n_triangles
        uv = scene.uv.astype(np.float32)
        levels = scene.atlas.offset.shape[1]
        nrm = scene.normal.astype(np.float64)
        nrm = (nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)).astype(np.float32)
        attrs = np.zeros((11, n + 1), np.float32)
        attrs[_U0, :n], attrs[_V0, :n] = uv[:, 0, 0], uv[:, 0, 1]
        attrs[_DU1, :n], attrs[_DV1, :n] = uv[:, 1, 0] - uv[:, 0, 0], uv[:, 1, 1] - uv[:, 0, 1]
        attrs[_DU2, :n], attrs[_DV2, :n] = uv[:, 2, 0] - uv[:, 0, 0], uv[:, 2, 1] - uv[:, 0, 1]
        attrs[_LOGTEX, :n] = -np.log2(scene.texel_m)
        attrs[_TILEL, :n] = scene.tile * levels
        attrs[_NX:_NZ + 1, :n] = nrm.T
        attrs[_NZ, n] = 1.0
        self._attrs = attrs
        self._attrs_rows = np.ascontiguousarray(attrs.T)  # (F + 1, 11)
        light = np.zeros((6, n + 1), np.float32)
        light[_LNX:_LNZ + 1] = attrs[_NX:_NZ + 1]
        light[_KS, :n], light[_SHINE, :n] = scene.specular, scene.shininess
        light[_EMIS, :n] = scene.emissive
        self._light_attrs = light
        self._light_rows = np.ascontiguousarray(light.T)
        self._n_tri = n
        self._any_spec = bool(np.any(scene.specular > 0))
        self._any_emis = bool(np.any(scene.emissive))
        self._tint = None
        if np.any(scene.tint != 1.0):
            self._tint = np.ones((3, n + 1), np.float32)
            self._tint[:, :n] = scene.tint.T

    @staticmethod
    def _light_constants(light) -> tuple:
        if light.kind == "point":
            pos = tuple(np.float32(c) for c in light.position)
            return ("point", pos, np.float32(light.intensity), np.float32(1.0 / light.radius ** 2), light)
        d = -np.asarray(light.direction, np.float64)
        d /= np.linalg.norm(d)
        return ("directional", tuple(np.float32(c) for c in d), np.float32(light.intensity), None, light)

    def _setup_blocks(self) -> None:
        """Index sets of the coarse grid (even row, even column) and of the pixels between."""
        hr, wr = self._hr, self._wr
        grid = np.arange(hr * wr, dtype=np.int32).reshape(hr, wr)
        self._ho, self._wo = (hr - 1) // 2, (wr - 1) // 2  # odd rows/cols with a neighbour after
        ho, wo = self._ho, self._wo
        self._idx_ee = grid[0::2, 0::2].reshape(-1)
        self._idx_oe = grid[1:2 * ho:2, 0::2].reshape(-1)
        self._idx_eo = grid[0::2, 1:2 * wo:2].reshape(-1)
        self._idx_oo = grid[1:2 * ho:2, 1:2 * wo:2].reshape(-1)
        rest = np.ones((hr, wr), bool)
        rest[0::2, 0::2] = False
        rest[1:2 * ho:2, 0::2] = False
        rest[0::2, 1:2 * wo:2] = False
        rest[1:2 * ho:2, 1:2 * wo:2] = False
        self._idx_rest = grid[rest]  # the last row/column when hr/wr is even: always cast
        self._dcx_ee = np.ascontiguousarray(self._cx[self._idx_ee])
        self._dcy_ee = np.ascontiguousarray(self._cy[self._idx_ee])

    # --- geometry ---------------------------------------------------------------------------

    def _cast(self, origin: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray):
        """Cast rays ``origin + t (dx, dy, dz)``; returns ``t`` (inf on a miss), ``tri``
        (uint32, :data:`_MISS` on a miss) and the barycentrics ``w1, w2``."""
        rays = np.empty((len(dx), 6), np.float32)
        rays[:, :3] = origin
        rays[:, 3], rays[:, 4], rays[:, 5] = dx, dy, dz
        out = self._rc.cast_rays(self._o3d.core.Tensor.from_numpy(rays), nthreads=self.threads)
        bary = out["primitive_uvs"].numpy()
        return (out["t_hit"].numpy(), out["primitive_ids"].numpy(),
                np.ascontiguousarray(bary[:, 0]), np.ascontiguousarray(bary[:, 1]))

    def _directions(self, R: np.ndarray, cx: np.ndarray, cy: np.ndarray) -> tuple:
        """World ray directions ``R (cx, cy, 1)`` as three 1-D float32 arrays."""
        R = R.astype(np.float32)
        out = []
        for k in range(3):
            d = cx * R[k, 0]
            d += cy * R[k, 1]
            d += R[k, 2]
            out.append(d)
        return tuple(out)

    def cast(self, p: np.ndarray, q: np.ndarray) -> dict:
        """Primary visibility from pose ``(p, q)``, one entry per ray (row-major, H·s × W·s):
        ``t`` (z-depth, inf on a miss), ``tri`` (uint32), ``w1, w2`` (barycentrics), the world
        ray directions ``dx, dy, dz``, ``origin``, and ``smooth`` — for block interpolation
        the boolean masks of the in-between pixels whose lighting is interpolated (else None)."""
        R = quat_to_matrix(np.asarray(q, float))
        origin = np.asarray(p, np.float32)
        dx, dy, dz = self._directions(R, self._cx, self._cy)
        geo = {"dx": dx, "dy": dy, "dz": dz, "origin": origin, "smooth": None}
        if not self.options.interpolate:
            geo["t"], geo["tri"], geo["w1"], geo["w2"] = self._cast(origin, dx, dy, dz)
            return geo
        hr, wr, ho, wo = self._hr, self._wr, self._ho, self._wo
        ee = self._idx_ee
        tc, tric, w1c, w2c = self._cast(origin, dx.take(ee, mode="wrap"), dy.take(ee, mode="wrap"),
                                          dz.take(ee, mode="wrap"))
        hc, wc = (hr + 1) // 2, (wr + 1) // 2
        t = np.empty((hr, wr), np.float32)
        tri = np.empty((hr, wr), np.uint32)
        w1 = np.empty((hr, wr), np.float32)
        w2 = np.empty((hr, wr), np.float32)
        tric = tric.reshape(hc, wc)
        t[0::2, 0::2], tri[0::2, 0::2] = tc.reshape(hc, wc), tric
        w1[0::2, 0::2], w2[0::2, 0::2] = w1c.reshape(hc, wc), w2c.reshape(hc, wc)
        with np.errstate(divide="ignore", invalid="ignore"):
            it = (1.0 / tc).reshape(hc, wc)  # 0 on a miss
            b1 = w1c.reshape(hc, wc) * it
            b2 = w2c.reshape(hc, wc) * it
        need = [self._idx_rest]
        smooth = {}
        # (name, index set, target rows/columns, corner slices of the coarse grid)
        r_odd, c_odd, all_ = slice(1, 2 * ho, 2), slice(1, 2 * wo, 2), slice(0, None, 2)
        classes = (
            ("oe", self._idx_oe, (r_odd, all_), [(slice(0, ho), slice(None)), (slice(1, ho + 1), slice(None))]),
            ("eo", self._idx_eo, (all_, c_odd), [(slice(None), slice(0, wo)), (slice(None), slice(1, wo + 1))]),
            ("oo", self._idx_oo, (r_odd, c_odd),
             [(slice(0, ho), slice(0, wo)), (slice(1, ho + 1), slice(0, wo)),
              (slice(0, ho), slice(1, wo + 1)), (slice(1, ho + 1), slice(1, wo + 1))]),
        )
        for name, idx, dst, corners in classes:
            first = tric[corners[0]]
            ok = first != _MISS
            for c in corners[1:]:
                ok &= tric[c] == first
            # written everywhere; the pixels that are not ``ok`` get their own ray below
            inv = np.add.reduce([it[c] for c in corners])
            with np.errstate(divide="ignore", invalid="ignore"):
                tt = np.float32(len(corners)) / inv
                scale = tt * np.float32(1.0 / len(corners))
                t[dst] = tt
                w1[dst] = np.add.reduce([b1[c] for c in corners]) * scale
                w2[dst] = np.add.reduce([b2[c] for c in corners]) * scale
            tri[dst] = first
            ok = ok.reshape(-1)
            need.append(idx[~ok])
            smooth[name] = ok
        t, tri, w1, w2 = t.reshape(-1), tri.reshape(-1), w1.reshape(-1), w2.reshape(-1)
        need_idx = np.concatenate(need)
        if len(need_idx):
            tn, trin, w1n, w2n = self._cast(origin, dx.take(need_idx), dy.take(need_idx), dz.take(need_idx))
            t[need_idx], tri[need_idx], w1[need_idx], w2[need_idx] = tn, trin, w1n, w2n
        geo.update(t=t, tri=tri, w1=w1, w2=w2, smooth=smooth, lit_idx=np.concatenate([ee, need_idx]))
        return geo

    # --- shading ------------------------------------------------------------------------------

    def _albedo(self, A: np.ndarray, w1: np.ndarray, w2: np.ndarray, lod: np.ndarray) -> np.ndarray:
        """Packed RGB (uint32) of a bilinear (or nearest) lookup at mip level ``round(lod)``.

        Texture coordinates repeat: ``& (size - 1)`` on the integer texel index wraps them
        (sizes are powers of two), negative ones included.
        """
        u = w1 * A[_DU1]
        u += A[_U0]
        u += w2 * A[_DU2]
        v = w1 * A[_DV1]
        v += A[_V0]
        v += w2 * A[_DV2]
        lvl = np.rint(lod)
        np.minimum(lvl, np.float32(self._levels - 1), out=lvl)
        np.maximum(lvl, np.float32(0.0), out=lvl)
        level = lvl.astype(np.int32)
        base = self._offset.take(A[_TILEL].astype(np.int32) + level, mode="wrap")
        isize = np.right_shift(np.int32(TILE_SIZE), level)
        mask = isize - 1
        size = np.ldexp(np.float32(TILE_SIZE), -level).astype(np.float32)
        u *= size
        u -= np.float32(0.5)
        v *= size
        v -= np.float32(0.5)
        tex = self._tex
        if not self.options.bilinear:
            xi = np.rint(u).astype(np.int32) & mask
            yi = np.rint(v).astype(np.int32) & mask
            yi *= isize
            yi += base
            yi += xi
            return tex.take(yi, mode="wrap")
        x0f = np.floor(u)
        y0f = np.floor(v)
        u -= x0f  # now the fractions
        v -= y0f
        x0 = x0f.astype(np.int32) & mask
        y0 = y0f.astype(np.int32) & mask
        x1 = x0 + 1
        x1 &= mask
        y1 = y0 + 1
        y1 &= mask
        y0 *= isize
        y0 += base
        y1 *= isize
        y1 += base
        # mode="wrap" (indices are in range): skips take's bounds check
        return _bilinear_packed(tex.take(y0 + x0, mode="wrap"), tex.take(y0 + x1, mode="wrap"),
                                tex.take(y1 + x0, mode="wrap"), tex.take(y1 + x1, mode="wrap"), u, v)

    def _albedo_pass(self, geo: dict) -> tuple[np.ndarray, np.ndarray]:
        """Packed albedo (uint32) of every ray, and the indices of the misses."""
        t_all, tri_all = geo["t"], geo["tri"]
        n = len(t_all)
        out = np.empty(n, np.uint32)
        k_pix, inv_d = self._k_pix, self._inv_d
        for a in range(0, n, CHUNK):
            b = min(a + CHUNK, n)
            tri = np.minimum(tri_all[a:b], np.uint32(self._n_tri))  # misses → the spare column
            A = self._attrs_rows.take(tri, axis=0, mode="wrap").T  # one (n, 11) gather: 4x faster than per row
            dx, dy, dz = geo["dx"][a:b], geo["dy"][a:b], geo["dz"][a:b]
            cos = A[_NX] * dx
            cos += A[_NY] * dy
            cos += A[_NZ] * dz
            np.abs(cos, out=cos)
            cos *= inv_d[a:b]
            np.maximum(cos, np.float32(0.05), out=cos)
            # lod = log2(footprint / texel), footprint = t k_pix / sqrt|cos|
            fp = np.minimum(t_all[a:b], np.float32(1e6))
            fp *= k_pix[a:b]
            fp *= fp
            fp /= cos
            lod = np.log2(fp, out=fp)
            lod *= np.float32(0.5)
            lod += A[_LOGTEX]
            out[a:b] = self._albedo(A, geo["w1"][a:b], geo["w2"][a:b], lod)
        return out, np.flatnonzero(tri_all == _MISS)

    def _light_pass(self, geo: dict, idx: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
        """Irradiance (ambient + diffuse, or the emissive gain) and specular intensity of the
        rays ``idx`` (None: all), misses included (their values are never used)."""
        n = len(geo["t"]) if idx is None else len(idx)
        irr = np.empty(n, np.float32)
        spec = np.zeros(n, np.float32) if self._any_spec else None
        for a in range(0, n, CHUNK):
            b = min(a + CHUNK, n)
            if idx is None:
                def pick(arr, a=a, b=b):
                    return arr[a:b]
            else:
                ix = idx[a:b]

                def pick(arr, ix=ix):
                    return arr.take(ix, mode="wrap")
            tri = np.minimum(pick(geo["tri"]), np.uint32(self._n_tri))
            th = np.minimum(pick(geo["t"]), np.float32(1e6))
            i_s, s_s = self._light_chunk(tri, th, pick(geo["dx"]), pick(geo["dy"]), pick(geo["dz"]),
                                         pick(self._inv_d), geo["origin"])
            irr[a:b] = i_s
            if spec is not None and s_s is not None:
                spec[a:b] = s_s
        return irr, spec

    def _light_chunk(self, tri, th, dx, dy, dz, inv_d, o) -> tuple[np.ndarray, np.ndarray | None]:
        sc = self.scene
        A = self._light_rows.take(tri, axis=0, mode="wrap").T
        nx, ny, nz = A[_LNX], A[_LNY], A[_LNZ]
        cos = nx * dx
        cos += ny * dy
        cos += nz * dz
        # two-sided surfaces: turn the normal towards the viewer
        flip = np.float32(1.0) - np.float32(2.0) * (cos > 0)
        nx *= flip
        ny *= flip
        nz *= flip
        X = dx * th
        X += o[0]
        Y = dy * th
        Y += o[1]
        Z = dz * th
        Z += o[2]
        n = len(th)
        irr = np.full(n, np.float32(sc.ambient), np.float32)
        spec_idx = np.flatnonzero(A[_KS] > 0) if self._any_spec else np.zeros(0, np.intp)
        spec = np.zeros(len(spec_idx), np.float32) if len(spec_idx) else None
        for kind, vec, intensity, inv_r2, light in self._lights:
            if kind == "point":
                lx = vec[0] - X
                ly = vec[1] - Y
                lz = vec[2] - Z
                d2 = lx * lx
                d2 += ly * ly
                d2 += lz * lz
                ndl = nx * lx
                ndl += ny * ly
                ndl += nz * lz
                np.maximum(ndl, np.float32(0.0), out=ndl)
                ld = np.sqrt(d2)
                # I max(0, n.l) / |l| / (1 + d^2 / r^2): l is not normalised above
                den = d2 * inv_r2
                den += np.float32(1.0)
                den *= ld
                np.maximum(den, np.float32(1e-6), out=den)
                atten = intensity / den  # includes the 1/|l| of the normalisation
                contrib = ndl * atten
                if (self.options.shadows and light.shadows) or spec is not None:
                    lx *= (inv := 1.0 / np.maximum(ld, np.float32(1e-6)))
                    ly *= inv
                    lz *= inv
                    atten = atten * ld  # the falloff alone
            else:
                lx, ly, lz = (np.full(n, c, np.float32) for c in vec)
                ld = None
                ndl = nx * lx[0]
                ndl += ny * ly[0]
                ndl += nz * lz[0]
                np.maximum(ndl, np.float32(0.0), out=ndl)
                atten = np.full(n, intensity, np.float32)
                contrib = ndl * intensity
            if self.options.shadows and light.shadows:
                lit = self._lit(X, Y, Z, nx, ny, nz, lx, ly, lz, ld, ndl > 0)
                contrib *= lit
                atten = atten * lit
            irr += contrib
            if spec is not None:
                # Blinn-Phong: h = normalize(l + v), v = -d/|d|
                j = spec_idx
                ivd = inv_d[j]
                hx = lx[j] - dx[j] * ivd
                hy = ly[j] - dy[j] * ivd
                hz = lz[j] - dz[j] * ivd
                hn = 1.0 / np.maximum(np.sqrt(hx * hx + hy * hy + hz * hz), np.float32(1e-6))
                ndh = np.maximum((nx[j] * hx + ny[j] * hy + nz[j] * hz) * hn, np.float32(0.0))
                spec += A[_KS][j] * ndh ** A[_SHINE][j] * atten[j] * (ndl[j] > 0)
        if self._any_emis:
            emis = np.flatnonzero(A[_EMIS] > 0)
            if len(emis):
                irr[emis] = np.float32(sc.emissive_gain)
        if spec is None:
            return irr, None
        full = np.zeros(n, np.float32)
        full[spec_idx] = spec
        if self._any_emis and len(emis):
            full[emis] = 0.0
        return irr, full

    def _lit(self, X, Y, Z, nx, ny, nz, lx, ly, lz, ld, facing) -> np.ndarray:
        """1 where the segment from a hit towards the light is free, else 0; only the hits
        ``facing`` the light are tested (the others get no light from it anyway).

        A point light's ray direction is the full vector to the light, so ``tfar`` just below 1
        stops the test at the light; a directional light's is a unit vector, ``tfar = inf``.
        """
        out = np.zeros(len(X), np.float32)
        j = np.flatnonzero(facing)
        if not len(j):
            return out
        eps = np.float32(2e-3)
        rays = np.empty((len(j), 6), np.float32)
        rays[:, 0], rays[:, 1], rays[:, 2] = X[j] + nx[j] * eps, Y[j] + ny[j] * eps, Z[j] + nz[j] * eps
        if ld is None:
            rays[:, 3], rays[:, 4], rays[:, 5] = lx[j], ly[j], lz[j]
        else:
            s = ld[j]
            rays[:, 3], rays[:, 4], rays[:, 5] = lx[j] * s, ly[j] * s, lz[j] * s
        tfar = 0.999 if ld is not None else float("inf")
        occ = self._rc.test_occlusions(self._o3d.core.Tensor.from_numpy(rays), tnear=0.0,
                                       tfar=tfar, nthreads=self.threads).numpy()
        out[j] = np.float32(1.0) - occ.astype(np.float32)
        return out

    def _interpolate_lighting(self, values: np.ndarray, smooth: dict) -> None:
        """Fill the in-between pixels marked in ``smooth`` with the mean of their corners."""
        hr, wr, ho, wo = self._hr, self._wr, self._ho, self._wo
        img = values.reshape(hr, wr)
        c = img[0::2, 0::2]
        fills = (
            ("oe", img[1:2 * ho:2, 0::2], c[:ho] + c[1:ho + 1], 0.5),
            ("eo", img[0::2, 1:2 * wo:2], c[:, :wo] + c[:, 1:wo + 1], 0.5),
            ("oo", img[1:2 * ho:2, 1:2 * wo:2],
             (c[:ho, :wo] + c[1:ho + 1, :wo]) + (c[:ho, 1:wo + 1] + c[1:ho + 1, 1:wo + 1]), 0.25),
        )
        for name, dst, total, scale in fills:
            total *= np.float32(scale)
            np.copyto(dst, total, where=smooth[name].reshape(dst.shape))

    def _shade_terms(self, geo: dict) -> tuple:
        """Per ray: packed albedo (uint32), irradiance, specular intensity (or None) and the
        indices of the misses; the colour is ``albedo * irr + 255 spec``."""
        albedo, miss = self._albedo_pass(geo)
        smooth = geo["smooth"]
        if smooth is None:
            irr, spec = self._light_pass(geo, None)
        else:
            n = len(geo["t"])
            lit = geo["lit_idx"]
            irr_s, spec_s = self._light_pass(geo, lit)
            irr = np.empty(n, np.float32)
            irr[lit] = irr_s
            self._interpolate_lighting(irr, smooth)
            spec = None
            if spec_s is not None:
                spec = np.empty(n, np.float32)
                spec[lit] = spec_s
                self._interpolate_lighting(spec, smooth)
        return albedo, irr, spec, miss

    def _sky(self, geo: dict, miss: np.ndarray) -> np.ndarray:
        """(M, 3) float32 colour of the missed rays ``miss``: a sky gradient, or black indoors."""
        if not self.scene.sky:
            return np.zeros((len(miss), 3), np.float32)
        dx, dy, dz = geo["dx"][miss], geo["dy"][miss], geo["dz"][miss]
        up = np.clip(dy / np.sqrt(dx * dx + dy * dy + dz * dz), 0, 1)[:, None]
        return (np.array([200, 215, 235], np.float32) * (1 - up)
                + np.array([110, 150, 215], np.float32) * up)

    def _shade(self, geo: dict, gain: np.ndarray | np.float32 | None = None,
               offset: float = 0.0) -> np.ndarray:
        """RGB (N, 3) float32, ``gain * colour + offset`` (misses: the sky or black)."""
        albedo, irr, spec, miss = self._shade_terms(geo)
        if gain is not None:
            irr *= gain
        colour = albedo.view(np.uint8).reshape(-1, 4)[:, :3] * irr[:, None]
        if self._tint is not None:
            tri = np.minimum(geo["tri"], np.uint32(self._n_tri))
            colour *= self._tint.take(tri, axis=1).T
        if spec is not None:
            spec *= np.float32(255.0) if gain is None else np.float32(255.0) * gain
            if offset:
                spec += np.float32(offset)
            colour += spec[:, None]
        elif offset:
            colour += np.float32(offset)
        if len(miss):
            sky = self._sky(geo, miss)
            if gain is not None:
                sky *= gain if np.ndim(gain) == 0 else gain[miss][:, None]
            colour[miss] = sky + np.float32(offset)
        return colour

    # --- the sensor ---------------------------------------------------------------------------

    def _gain(self) -> np.ndarray | np.float32 | None:
        """The sensor's exposure gain times vignetting: per pixel (N,), a scalar, or None."""
        cam = self.camera
        if not self.options.sensor:
            return None
        if cam.vignetting > 0:
            return (self._vignette.reshape(-1) * np.float32(cam.gain)).astype(np.float32)
        return None if cam.gain == 1.0 else np.float32(cam.gain)

    def _to_u8(self, rgb: np.ndarray) -> np.ndarray:
        """Float (H, W, 3) already offset by +0.5 → uint8: clip and truncate (= round)."""
        cam = self.camera
        np.minimum(rgb, np.float32(255.0), out=rgb)
        np.maximum(rgb, np.float32(0.0), out=rgb)
        out = np.empty((cam.height, cam.width, 3), np.uint8)
        np.copyto(out, rgb.reshape(cam.height, cam.width, 3), casting="unsafe")
        return out

    def _motion_blur(self, img: np.ndarray, depth: np.ndarray, p, q, p0, q0) -> np.ndarray:
        """Average of ``img`` ((H, W, 3) uint8) along each pixel's image motion between shutter
        open and close: ``k`` taps (one per pixel of the longest motion, plus one, at most
        ``motion_blur_samples``) at the nearest pixels; returns (H, W, 3) uint16 (or ``img``
        when nothing moves by half a pixel)."""
        cam = self.camera
        h, w = depth.shape
        xx, yy = self._pix
        R, R0 = quat_to_matrix(np.asarray(q, float)), quat_to_matrix(np.asarray(q0, float))
        # a camera-frame point X at close is R0^T (R X + p - p0) at open
        M = (R0.T @ R).astype(np.float32)
        b = (R0.T @ (np.asarray(p, float) - np.asarray(p0, float))).astype(np.float32)
        z = depth.reshape(-1).copy()
        z[z <= 0] = np.float32(1e3)
        X0 = []
        for k in range(3):
            c = self._pcx * M[k, 0]
            c += self._pcy * M[k, 1]
            c += M[k, 2]
            c *= z
            c += b[k]
            X0.append(c)
        iz = np.maximum(X0[2], np.float32(1e-3))
        np.divide(np.float32(1.0), iz, out=iz)
        u0 = X0[0] * iz
        u0 *= np.float32(cam.fx)
        u0 += np.float32(cam.cx)
        v0 = X0[1] * iz
        v0 *= np.float32(cam.fy)
        v0 += np.float32(cam.cy)
        np.minimum(np.maximum(u0, np.float32(0.0), out=u0), np.float32(w - 1), out=u0)
        np.minimum(np.maximum(v0, np.float32(0.0), out=v0), np.float32(h - 1), out=v0)
        u0 -= xx  # now the motion
        v0 -= yy
        reach = max(float(np.max(np.abs(u0))), float(np.max(np.abs(v0))))
        if reach < 0.5:
            return img
        k = int(min(self.options.motion_blur_samples, 256, max(2, np.ceil(reach) + 1)))  # 16 bits
        u0 *= np.float32(1.0 / (k - 1))
        v0 *= np.float32(1.0 / (k - 1))
        px = xx + np.float32(0.5)  # + 0.5: truncation below rounds to the nearest pixel
        py = yy + np.float32(0.5)
        flat3 = img.reshape(-1, 3)
        acc = flat3.astype(np.uint16)
        for _ in range(k - 1):
            px += u0
            py += v0
            flat = py.astype(np.int32)
            flat *= np.int32(w)
            flat += px.astype(np.int32)
            acc += np.take(flat3, flat, axis=0)
        acc += np.uint16(k // 2)
        acc //= np.uint16(k)
        return acc.reshape(h, w, 3)

    def _sensor(self, img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Lens softness and noise; (H, W, 3) uint8 or uint16 (0..255) in, uint8 out.

        Softness is a [1 2 1]/4 binomial kernel (a Gaussian of sigma ~0.7 px) in 16-bit integer
        arithmetic; noise comes from a per-renderer bank of Gaussian samples at a per-frame
        random offset and sign, which costs an addition instead of 900 k fresh samples.
        """
        cam = self.camera
        out = img.astype(np.uint16) if img.dtype != np.uint16 else img
        if cam.blur_sigma > 0:
            h = out.copy()
            h[:, 1:-1] = (out[:, :-2] + 2 * out[:, 1:-1] + out[:, 2:] + 2) >> 2
            out[1:-1] = (h[:-2] + 2 * h[1:-1] + h[2:] + 2) >> 2
            out[0], out[-1] = h[0], h[-1]
        if cam.noise_std > 0:
            hh, ww = out.shape[:2]
            oy, ox = rng.integers(0, 32, 2)
            noise = self._noise_bank[oy:oy + hh, ox:ox + ww]
            if rng.random() < 0.5:
                noise = -noise
            res = out.view(np.int16)
            res += noise
            np.clip(res, 0, 255, out=res)
            return res.astype(np.uint8)
        return out.astype(np.uint8)

    # --- public -------------------------------------------------------------------------------

    def render(self, p: np.ndarray, q: np.ndarray, index: int = 0,
               p_open: np.ndarray | None = None, q_open: np.ndarray | None = None) -> Frame:
        """Render the pose ``(p, q)``; ``(p_open, q_open)`` is the pose at shutter open (motion
        blur). ``index`` seeds this frame's sensor noise together with the renderer's seed."""
        p = np.asarray(p, dtype=float)
        q = np.asarray(q, dtype=float)
        cam, s = self.camera, self.options.supersample
        geo = self.cast(p, q)
        t = geo["t"].reshape(cam.height * s, cam.width * s)
        if s > 1:
            rgb = self._shade(geo).reshape(cam.height, s, cam.width, s, 3).mean((1, 3))
            gain = self._gain()
            if gain is not None:
                rgb *= gain if np.ndim(gain) == 0 else gain.reshape(cam.height, cam.width, 1)
            rgb += np.float32(0.5)
            t = t[s // 2::s, s // 2::s]
        else:
            rgb = self._shade(geo, self._gain(), 0.5)  # exposure folded into the shading
        img = self._to_u8(rgb)
        depth = np.array(t, np.float32)
        depth[depth == np.inf] = 0.0
        if (self.options.motion_blur_samples > 1 and p_open is not None and q_open is not None
                and cam.shutter > 0):
            img = self._motion_blur(img, depth, p, q, p_open, q_open)
        if self.options.sensor:
            out = self._sensor(img, np.random.default_rng([self.seed, int(index)]))
        else:
            out = img.astype(np.uint8) if img.dtype != np.uint8 else img
        return Frame(index=int(index), rgb=out, depth=depth, p=p, q=q)


def _noise_bank(camera: Camera, seed: int) -> np.ndarray:
    """The sensor's noise tiles (int16 grey levels, the frame's size + 32 a side) of a seed."""
    noise_rng = np.random.default_rng([int(seed), 7_919])
    bank = noise_rng.standard_normal((camera.height + 32, camera.width + 32, 3), dtype=np.float32) * camera.noise_std
    return np.rint(bank).astype(np.int16)


def _rebuild_renderer(scene, camera, options, seed, threads, texture) -> Renderer:
    return Renderer(scene, camera, options, seed=seed, threads=threads, _texture=texture)


# --- the process pool -----------------------------------------------------------------------

_WORKER: dict = {}


def _keep_heap() -> None:
    """Serve a frame's temporaries (1-4 MB arrays) from the heap, not from fresh ``mmap`` s.

    glibc starts with a 128 kB mmap threshold and raises it only after freeing a large mmapped
    block; a worker that received its renderer by pickle never does, so every frame page-faulted
    ~5000 times (~10 ms of a ~45 ms frame). Linux/glibc only; elsewhere a no-op.
    """
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        libc.mallopt(m_mmap_threshold, 32 << 20)  # glibc's maximum on 64-bit systems
        libc.mallopt(m_trim_threshold, 256 << 20)
    except (OSError, AttributeError):
        pass


def _init_worker(renderer: Renderer) -> None:
    # one ray-casting thread per process: the pool provides the parallelism
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    _keep_heap()
    _WORKER["renderer"] = renderer


def _work_seeded(job: tuple) -> object:
    """One frame of :func:`render_sequences`: the job names its sequence's seed and sink."""
    seed, sink, index, p, q, p_open, q_open = job
    renderers = _WORKER.setdefault("by_seed", {})
    if seed not in renderers:
        renderers[seed] = _WORKER["renderer"].reseeded(seed)
    frame = renderers[seed].render(p, q, index, p_open, q_open)
    return frame if sink is None else sink(frame)


def render_frames(scene: Scene, camera: Camera, poses: Iterable[tuple], *,
                  options: RenderOptions | None = None, seed: int = 0, workers: int | None = None,
                  sink: Callable[[Frame], object] | None = None, chunksize: int = 4) -> Iterator:
    """Render ``poses`` — tuples ``(index, p, q, p_open, q_open)`` (the last two may be None) —
    in order, on ``workers`` processes (default: the CPU count; 1 renders in this process).

    With ``sink`` (a picklable callable) each worker passes its frame to ``sink`` (e.g. a
    writer, so that PNG encoding runs in parallel too) and the iterator yields what it returns;
    otherwise it yields :class:`Frame` objects. Output does not depend on ``workers``.
    """
    # one sequence of :func:`render_sequences`: one pool path for every render
    yield from render_sequences(scene, camera, [(seed, poses, sink)], options=options, workers=workers,
                                chunksize=chunksize)


def render_sequences(scene: Scene, camera: Camera,
                     sequences: Sequence[tuple[int, Iterable[tuple], Callable[[Frame], object] | None]], *,
                     options: RenderOptions | None = None, workers: int | None = None,
                     chunksize: int = 4) -> Iterator:
    """Render several sequences of one scene through one camera, each ``(seed, poses, sink)`` as
    :func:`render_frames` would render it (its own renderer seed, poses and sink), on ONE pool
    of processes: yields each sequence's results in order, one sequence after the other.

    Why: a pool's start is a fresh interpreter per process that imports numpy and open3d and
    receives the scene (about a second a process on this project's 2-core machine), which is
    longer than rendering a short sequence; a capture of ten sequences started ten pools.
    Output equals one :func:`render_frames` call per sequence, whatever ``workers``.
    """
    options = options or RenderOptions()
    jobs = [(int(seed), sink, *pose) for seed, poses, sink in sequences for pose in poses]
    workers = workers if workers is not None else min(len(jobs), os.cpu_count() or 1)
    if workers <= 1 or len(jobs) <= 1:
        template = Renderer(scene, camera, options, seed=jobs[0][0] if jobs else 0)
        renderers: dict[int, Renderer] = {}
        for seed, sink, index, p, q, p_open, q_open in jobs:
            if seed not in renderers:
                renderers[seed] = template.reseeded(seed)
            frame = renderers[seed].render(p, q, index, p_open, q_open)
            yield frame if sink is None else sink(frame)
        return
    what = f"rendering {scene.name} on {workers} processes"
    require_main_guard(what)
    ctx = mp.get_context("spawn")  # open3d's thread pools do not survive fork
    template = Renderer(scene, camera, options, seed=jobs[0][0], threads=1)  # pickled without open3d
    try:
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                                 initargs=(template,)) as pool:
            yield from pool.map(_work_seeded, jobs, chunksize=chunksize)
    except BrokenProcessPool:
        raise WorkersDied(what) from None
