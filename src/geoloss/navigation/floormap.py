"""The floor map: an occupancy grid of the floor plane, from a reconstruction or a robot's map.

The world is y-up (:mod:`geoloss.geometry`); the map covers the floor's x-z plane, cell
``(row, col)`` at ``x = x0 + (col + ½)·resolution``, ``z = z0 + (row + ½)·resolution``. Cells are
:data:`FREE`, :data:`OCCUPIED` or :data:`UNKNOWN`. The default resolution is the thesis'
``fig:floormap``, 62.197 px/m.

A map is written and read in ROS ``map_server``'s format (a PGM image and a YAML file), so a map
made by a real robot loads too. ROS maps are right-handed with z up: their frame is
``(x_ros, y_ros) = (x, −z)``, the image's first row is the largest ``y_ros`` — our smallest z — so
the grid is stored as it is drawn.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from geoloss.errors import DataError

__all__ = ["FREE", "OCCUPIED", "UNKNOWN", "THESIS_PX_PER_M", "FloorMap", "read_map_server"]

FREE, OCCUPIED, UNKNOWN = 0, 1, 2
#: ``fig:floormap``'s scale (thesis line 606)
THESIS_PX_PER_M = 62.197
_PGM = {FREE: 254, OCCUPIED: 0, UNKNOWN: 205}  # map_server's trinary values (negate: 0)


@dataclass(frozen=True)
class FloorMap:
    """An occupancy grid of the floor: ``cells`` (H×W uint8 of FREE / OCCUPIED / UNKNOWN),
    ``resolution`` (m per cell), ``origin`` (x0, z0: the world corner of cell (0, 0), m)."""

    cells: np.ndarray
    resolution: float = 1.0 / THESIS_PX_PER_M
    origin: tuple[float, float] = (0.0, 0.0)
    meta: dict = field(default_factory=dict, compare=False)

    @property
    def shape(self) -> tuple[int, int]:
        return self.cells.shape  # type: ignore[return-value]

    def to_cell(self, xz: np.ndarray) -> np.ndarray:
        """Floor points (…×2: x, z in m) → integer ``(row, col)`` (may lie outside the map)."""
        xz = np.asarray(xz, dtype=float)
        col = np.floor((xz[..., 0] - self.origin[0]) / self.resolution)
        row = np.floor((xz[..., 1] - self.origin[1]) / self.resolution)
        return np.stack([row, col], axis=-1).astype(int)

    def to_world(self, rc: np.ndarray) -> np.ndarray:
        """``(row, col)`` (…×2) → the cells' centres (x, z) in m."""
        rc = np.asarray(rc, dtype=float)
        return np.stack([self.origin[0] + (rc[..., 1] + 0.5) * self.resolution,
                         self.origin[1] + (rc[..., 0] + 0.5) * self.resolution], axis=-1)

    def inside(self, rc: np.ndarray) -> np.ndarray:
        rc = np.asarray(rc)
        return (rc[..., 0] >= 0) & (rc[..., 0] < self.shape[0]) & (rc[..., 1] >= 0) & (rc[..., 1] < self.shape[1])

    def is_free(self, xz: np.ndarray) -> np.ndarray:
        """Whether floor points lie in free cells (outside the map: not free)."""
        rc = self.to_cell(xz)
        ok = self.inside(rc)
        out = np.zeros(ok.shape, dtype=bool)
        out[ok] = self.cells[rc[ok][:, 0], rc[ok][:, 1]] == FREE
        return out

    def clearance(self) -> np.ndarray:
        """Distance (m) from each cell's centre to the nearest occupied or unknown cell."""
        from scipy import ndimage

        return ndimage.distance_transform_edt(self.cells == FREE) * self.resolution

    def inflate(self, radius: float) -> FloorMap:
        """The map with every free cell closer than ``radius`` (m, e.g. the robot's) to an
        obstacle or unknown cell marked occupied: a point robot on it is the real one on this."""
        cells = self.cells.copy()
        cells[(self.cells == FREE) & (self.clearance() < radius)] = OCCUPIED
        return replace(self, cells=cells)

    @classmethod
    def from_points(cls, points: np.ndarray, free: np.ndarray | None = None, floor_y: float = 0.0,
                    band: tuple[float, float] = (0.05, 1.5), resolution: float = 1.0 / THESIS_PX_PER_M,
                    margin: float = 0.25, free_radius: float = 0.0) -> FloorMap:
        """A map from a point cloud (N×3, world, y up): points at a height in ``band`` above
        ``floor_y`` (m) mark their cells occupied (what a robot of that height would hit);
        ``free`` (M×3 or M×2 floor points: e.g. the floor's own points, or the cameras' positions
        of the capture) marks cells free, grown by ``free_radius`` (m), where nothing is
        occupied; the rest is unknown. The map spans the points with ``margin`` (m)."""
        from scipy import ndimage

        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        height = pts[:, 1] - floor_y
        walls = pts[(height >= band[0]) & (height <= band[1])][:, [0, 2]]
        floor = np.zeros((0, 2)) if free is None else np.asarray(free, dtype=float)
        floor = floor[:, [0, 2]] if floor.ndim == 2 and floor.shape[1] == 3 else floor.reshape(-1, 2)
        every = np.concatenate([walls, floor]) if len(floor) else walls
        if not len(every):
            raise DataError("no point in the height band and no free point: nothing to map")
        lo, hi = every.min(0) - margin, every.max(0) + margin
        shape = (int(math.ceil((hi[1] - lo[1]) / resolution)), int(math.ceil((hi[0] - lo[0]) / resolution)))
        grid = cls(np.full(shape, UNKNOWN, np.uint8), resolution, (float(lo[0]), float(lo[1])))
        seen = np.zeros(shape, bool)
        if len(floor):
            rc = grid.to_cell(floor)
            seen[rc[:, 0], rc[:, 1]] = True
            if free_radius > 0:
                seen = ndimage.distance_transform_edt(~seen) * resolution <= free_radius
        occupied = np.zeros(shape, bool)
        if len(walls):
            rc = grid.to_cell(walls)
            occupied[rc[:, 0], rc[:, 1]] = True
        cells = np.where(occupied, OCCUPIED, np.where(seen, FREE, UNKNOWN)).astype(np.uint8)
        return replace(grid, cells=cells)

    def free_iou(self, other: FloorMap) -> float:
        """Intersection over union of the two maps' free space (area free in both / area free
        in either), on a grid at the finer of their resolutions spanning both; 0 when neither
        has free space."""
        res = min(self.resolution, other.resolution)
        corners = np.array([[*m.origin] for m in (self, other)])
        far = np.array([[m.origin[0] + m.shape[1] * m.resolution, m.origin[1] + m.shape[0] * m.resolution]
                        for m in (self, other)])
        lo, hi = corners.min(0), far.max(0)
        x = np.arange(lo[0] + res / 2, hi[0], res)
        z = np.arange(lo[1] + res / 2, hi[1], res)
        xz = np.stack(np.meshgrid(x, z), -1)
        a, b = self.is_free(xz), other.is_free(xz)
        union = int((a | b).sum())
        return float((a & b).sum() / union) if union else 0.0

    def write_map_server(self, yaml_path: str | Path) -> Path:
        """Write ``<name>.yaml`` and ``<name>.pgm`` (ROS ``map_server``: trinary, negate 0,
        occupied_thresh 0.65, free_thresh 0.196), atomically; returns the YAML's path."""
        import yaml
        from PIL import Image

        from geoloss.cache import atomic_write_bytes

        yaml_path = Path(yaml_path)
        pgm = yaml_path.with_suffix(".pgm")
        image = np.vectorize(_PGM.get, otypes=[np.uint8])(self.cells)
        buffer = io.BytesIO()
        Image.fromarray(image, mode="L").save(buffer, format="PPM")  # a greyscale PPM is a PGM
        atomic_write_bytes(pgm, buffer.getvalue())
        height = self.shape[0] * self.resolution
        info = {"image": pgm.name, "mode": "trinary", "resolution": float(self.resolution),
                "origin": [float(self.origin[0]), float(-(self.origin[1] + height)), 0.0],
                "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196}
        atomic_write_bytes(yaml_path, yaml.safe_dump(info, sort_keys=False).encode())
        return yaml_path


def read_map_server(yaml_path: str | Path) -> FloorMap:
    """A ROS ``map_server`` map (YAML + its image: PGM, PNG) as a :class:`FloorMap`; a
    one-line :class:`~geoloss.errors.DataError` naming the file (and the field's line) for a bad
    one: a YAML that is not UTF-8 or not a mapping, a tag that would construct a Python object,
    a ``resolution`` that is not a positive finite number, an ``origin`` that is not three finite
    numbers (or has a yaw), a ``negate`` other than 0 / 1, an ``image`` that is not a path to an
    existing file (relative to the YAML's folder), thresholds outside [0, 1]."""
    import yaml
    from PIL import Image, UnidentifiedImageError

    yaml_path = Path(yaml_path)
    try:
        raw = yaml_path.read_bytes()
    except OSError as err:
        raise DataError(f"not a readable map YAML ({err.strerror or err})", path=yaml_path) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise DataError(f"not UTF-8 text (byte 0x{raw[err.start]:02x} at offset {err.start})", path=yaml_path,
                        line=raw[:err.start].count(b"\n") + 1) from None
    try:
        info = yaml.safe_load(text)  # safe: a tag such as !!python/object is refused, never run
        root = yaml.compose(text) if isinstance(info, dict) else None
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise DataError(f"not a readable map YAML ({problem})", path=yaml_path,
                        line=mark.line + 1 if mark is not None else None) from None
    if not isinstance(info, dict):
        raise DataError(f"a map YAML must be a mapping (image, resolution, origin, …), not "
                        f"{type(info).__name__}", path=yaml_path)
    # each field's line, for the message
    lines = {k.value: k.start_mark.line + 1 for k, _ in getattr(root, "value", ())
             if isinstance(k, yaml.ScalarNode)}
    missing = [k for k in ("image", "resolution", "origin") if k not in info]
    if missing:
        raise DataError(f"the map YAML lacks {', '.join(missing)}", path=yaml_path)

    def bad(key: str, why: str) -> DataError:
        return DataError(f"{key} {info[key]!r}: {why}", path=yaml_path, line=lines.get(key))

    resolution = _number(info["resolution"])
    if resolution is None or not resolution > 0:
        raise bad("resolution", "must be a positive finite number (m per cell)")
    origin = info["origin"]
    origin = [_number(v) for v in origin] if isinstance(origin, list) else []
    if len(origin) != 3 or None in origin:
        raise bad("origin", "must be three finite numbers [x, y, yaw] (m, m, rad)")
    if abs(origin[2]) > 1e-9:
        raise bad("origin", "a rotated map (yaw ≠ 0) is not supported")
    negate = info.get("negate", 0)
    if negate not in (0, 1) or isinstance(negate, float):
        raise bad("negate", "must be 0 or 1")
    thresholds = {"occupied_thresh": 0.65, "free_thresh": 0.196}
    for key, default in thresholds.items():
        value = _number(info.get(key, default))
        if value is None or not 0 <= value <= 1:
            raise bad(key, "must be a number in [0, 1]")
        thresholds[key] = value
    image = info["image"]
    if not isinstance(image, str) or not image.strip():
        raise bad("image", "must be the path of the map's image (PGM, PNG), relative to the YAML's folder")
    image_path = yaml_path.parent / image
    if not image_path.is_file():
        raise bad("image", f"no such file {image_path}")
    try:
        with Image.open(image_path) as im:
            value = np.asarray(im.convert("L"), dtype=float)
    except (OSError, UnidentifiedImageError, Image.DecompressionBombError) as err:
        raise DataError(f"not a readable map image ({str(err).splitlines()[0]})", path=image_path) from None
    p = value / 255.0 if negate else (255.0 - value) / 255.0
    occupied, free = p > thresholds["occupied_thresh"], p < thresholds["free_thresh"]
    cells = np.where(occupied, OCCUPIED, np.where(free, FREE, UNKNOWN)).astype(np.uint8)
    height = cells.shape[0] * resolution
    return FloorMap(cells, resolution, (origin[0], -(origin[1] + height)), meta={"source": str(yaml_path)})


def _number(value: object) -> float | None:
    """``value`` as a finite float, or ``None`` when it is not a finite number (a string, a list,
    a bool, NaN, inf)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        number = float(value)
    except OverflowError:  # an integer beyond a float's range
        return None
    return number if math.isfinite(number) else None
