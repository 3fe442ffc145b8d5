"""Courses from occupancy maps: a ROS ``map_server`` YAML + PGM/PNG turned into wall segments.

The map's cells are classified as ROS does (trinary mode): a pixel value v (0-255, colour
averaged) has occupancy p = (255 - v) / 255, or v / 255 with ``negate: 1``; occupied where
p > ``occupied_thresh``, free where p < ``free_thresh``, unknown in between. The robot's room
is the free space 4-connected to the start cell; its boundary (against occupied *or* unknown
cells: the robot's sensor is assumed to see a wall wherever the map does not know the floor is
free) is traced by marching squares and simplified by Douglas-Peucker with a tolerance
(scikit-image), in the map's metric frame: ``origin`` is the pose of the lower-left corner of
the image, y up, metres in the YAML and cm here. The followed wall is the boundary nearest the
start (the room's outline, or an obstacle's), oriented so that the robot drives with it on
its right; every other boundary is a wall that is seen but not followed.

NumPy and scikit-image (the optional extra ``maps``), run once when a configuration is built.
"""

from __future__ import annotations

import functools
import math
import os
from typing import NamedTuple

import numpy as np

from wfjax.checks import fail
from wfjax.sim import course as _course

_KEYS = ("image", "resolution", "origin", "occupied_thresh", "free_thresh", "negate")


class OccupancyMap(NamedTuple):
    """A map_server map.

    Attributes:
        occupied, free: (H, W) bool cell classes, row 0 the top of the image.
        resolution: cell size, cm.
        origin: (3,) pose of the image's lower-left corner (x cm, y cm, yaw rad).
        path: the YAML file.
    """

    occupied: np.ndarray
    free: np.ndarray
    resolution: float
    origin: np.ndarray
    path: str

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape

    def extent(self) -> tuple[float, float, float, float]:
        """(left, right, bottom, top) of the image in cm (yaw 0), for ``imshow``."""
        h, w = self.shape
        x0, y0 = self.origin[:2]
        return (x0, x0 + w * self.resolution, y0, y0 + h * self.resolution)

    def to_metric(self, rows, cols) -> np.ndarray:
        """Fractional cell indices (row from the top, column; integers at cell centres) ->
        (K, 2) points in cm in the map's frame."""
        h = self.shape[0]
        local = np.stack([(np.asarray(cols) + 0.5), (h - 0.5 - np.asarray(rows))], -1) * self.resolution
        c, s = math.cos(self.origin[2]), math.sin(self.origin[2])
        return self.origin[:2] + local @ np.array([[c, s], [-s, c]])

    def cell_of(self, xy) -> tuple[int, int]:
        """(row, col) of the cell holding point ``xy`` (cm); may lie outside the image."""
        c, s = math.cos(self.origin[2]), math.sin(self.origin[2])
        rel = np.asarray(xy, dtype=np.float64) - self.origin[:2]
        local = np.array([c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1]]) / self.resolution
        return self.shape[0] - 1 - math.floor(local[1]), math.floor(local[0])


def _import_skimage():
    try:
        import skimage.measure
    except ImportError:
        raise ImportError(
            "course.map needs scikit-image (contour extraction): pip install 'wfjax[maps]'"
        ) from None
    return skimage.measure


def _read_yaml(path: str) -> dict:
    try:
        import yaml
    except ImportError:
        raise ImportError(
            "course.map needs PyYAML (the map's YAML file): pip install 'wfjax[maps]'"
        ) from None
    from wfjax import files

    text = files.read_text(path, "map file")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: not valid YAML: {err}".replace("\n", " ")) from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: not a map_server map: a YAML {type(data).__name__}, not a mapping")
    missing = [k for k in _KEYS if k not in data]
    if missing:
        raise ValueError(f"{path}: not a map_server map: no {', '.join(missing)} (needs {', '.join(_KEYS)})")
    return data


def _number(path, data, key, low, high, low_open=False) -> float:
    value = data[key]
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < low or value > high or (low_open and value == low):
        bracket = "(" if low_open else "["
        fail(f"{path}: {key}", value, f"a finite number in {bracket}{low}, {high}]")
    return float(value)


def read_map(path: str) -> OccupancyMap:
    """Read a map_server YAML and its image (PGM, PNG, ...; relative to the YAML file).

    Raises:
        FileNotFoundError: no YAML or no image.
        ValueError: a missing or invalid key, an unreadable image, ``mode: raw``.
    """
    data = _read_yaml(path)
    resolution = _number(path, data, "resolution", 0.0, 1e3, low_open=True) * 100.0  # m -> cm
    occupied_thresh = _number(path, data, "occupied_thresh", 0.0, 1.0)
    free_thresh = _number(path, data, "free_thresh", 0.0, 1.0)
    if free_thresh > occupied_thresh:
        fail(f"{path}: free_thresh", free_thresh, f"<= occupied_thresh = {occupied_thresh}")
    negate = data["negate"]
    if negate not in (0, 1, True, False):
        fail(f"{path}: negate", negate, "0 or 1")
    origin = data["origin"]
    if (
        not isinstance(origin, (list, tuple))
        or len(origin) != 3
        or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in origin)
    ):
        fail(f"{path}: origin", origin, "[x m, y m, yaw rad], three finite numbers")
    mode = data.get("mode", "trinary")
    if mode not in ("trinary", "scale"):
        fail(f"{path}: mode", mode, "'trinary' or 'scale' (the image's grey levels)")
    if not isinstance(data["image"], str):
        fail(f"{path}: image", data["image"], "a file name")
    image_path = os.path.join(os.path.dirname(os.path.abspath(path)), data["image"])
    if not os.path.isfile(image_path):
        raise FileNotFoundError(f"{path}: image file not found: {image_path}")
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(image_path) as img:
            pixels = np.asarray(img.convert("RGBA" if img.mode in ("RGBA", "LA", "P") else "RGB"), float)
    except (UnidentifiedImageError, OSError) as err:
        raise ValueError(f"{path}: image {image_path} cannot be read: {err}") from None
    value = pixels[..., :3].mean(axis=-1)  # map_server averages the colour channels
    if pixels.shape[-1] == 4:
        value = np.where(pixels[..., 3] < 255, 205.0, value)  # transparent: unknown
    occupancy = value / 255.0 if negate else (255.0 - value) / 255.0
    if min(occupancy.shape) < 3:
        fail(f"{path}: image", data["image"], "an image of at least 3 x 3 cells")
    return OccupancyMap(
        occupied=occupancy > occupied_thresh,
        free=occupancy < free_thresh,
        resolution=resolution,
        origin=np.array([origin[0] * 100.0, origin[1] * 100.0, origin[2]], dtype=np.float64),
        path=os.path.abspath(path),
    )


@functools.lru_cache(maxsize=8)
def _cached(path: str, stamp: tuple, start: tuple, tolerance: float | None):
    del stamp  # part of the key: a changed file is read again
    occ = read_map(path)
    return occ, _geometry(occ, np.asarray(start, dtype=np.float64), tolerance)


def map_course(path: str, start, tolerance: float | None = None):
    """(OccupancyMap, CourseGeometry) of a map file and a start pose (x cm, y cm, theta rad);
    ``tolerance`` (cm) of the polygon simplification, default half a cell. Cached on the file's
    modification time and size."""
    st = os.stat(path)
    return _cached(os.path.abspath(path), (st.st_mtime_ns, st.st_size), tuple(start), tolerance)


def room_mask(occ: OccupancyMap, start) -> np.ndarray:
    """(H, W) bool: the free cells 4-connected to the start cell. A one-line ValueError when the
    start is outside the map, in an occupied or unknown cell, or its free space reaches the
    map's edge (not closed)."""
    measure = _import_skimage()
    row, col = occ.cell_of(start[:2])
    h, w = occ.shape
    where = f"course.start={tuple(float(v) for v in start)}"
    if not (0 <= row < h and 0 <= col < w):
        raise ValueError(f"{where} is invalid: must lie inside the map {occ.path} (extent {occ.extent()} cm)")
    if not occ.free[row, col]:
        kind = "occupied" if occ.occupied[row, col] else "unknown"
        raise ValueError(f"{where} is invalid: it is in an {kind} cell of {occ.path}; must be in free space")
    labels = measure.label(occ.free, connectivity=1)
    room = labels == labels[row, col]
    if room[0].any() or room[-1].any() or room[:, 0].any() or room[:, -1].any():
        raise ValueError(
            f"{where} is invalid: the free space around it is not closed (it reaches the edge of "
            f"{occ.path}); close the walls in the map or move the start"
        )
    return room


def _geometry(occ: OccupancyMap, start: np.ndarray, tolerance: float | None) -> _course.CourseGeometry:
    measure = _import_skimage()
    room = room_mask(occ, start)
    tol_cells = 0.5 if tolerance is None else tolerance / occ.resolution
    loops = []
    for contour in measure.find_contours(np.pad(room, 1).astype(np.float64), 0.5):
        simple = measure.approximate_polygon(contour, tol_cells)
        if len(simple) < 4:  # (closed: last repeats first) simplified below a triangle
            simple = contour
        verts = occ.to_metric(simple[:-1, 0] - 1.0, simple[:-1, 1] - 1.0)
        keep = np.any(np.abs(np.diff(verts, axis=0, append=verts[:1])) > 1e-9, axis=1)
        verts = verts[keep]
        if len(verts) < 3:
            continue
        # free space on the left of the driving direction: the outline (which holds the start)
        # counter-clockwise, an obstacle clockwise
        outline = _course.point_in_polygon(start[:2], verts)
        if (_course.signed_area(verts) > 0) != outline:
            verts = verts[::-1].copy()
        loops.append(_course.polygon_walls(verts))
    nearest = int(np.argmin([_course.point_segment_distance(start[None, :2], w).min() for w in loops]))
    followed = loops.pop(nearest)
    first = int(np.argmin(_course.point_segment_distance(start[None, :2], followed)[0]))
    followed = np.roll(followed, -first, axis=0)  # arc length counted from the wall beside the start
    walls = np.concatenate([followed, *loops]) if loops else followed
    return _course.CourseGeometry(walls, np.arange(len(followed)), True, start.copy())
