"""Course geometry: walls as line segments, the followed wall, and the start pose.

Everything here is NumPy and runs once, when a configuration is built. The
simulator only ever sees the arrays produced here.

Conventions: lengths in cm, angles in rad, headings measured from the +x axis.
A closed course (a room) is stored counter-clockwise, so that a robot driving
along it with the wall on its right makes positive progress.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

PRESETS = ("straight", "rectangle", "l_room", "corridor")


class CourseGeometry(NamedTuple):
    """Walls and the wall whose length measures progress.

    Attributes:
        walls: (num_walls, 2, 2) segment end points, cm.
        followed: (num_followed,) indices into ``walls`` of the followed wall, in
            driving order; their arc length measures progress.
        closed: whether the followed wall is a closed loop (a room).
        start: (3,) default start pose ``(x cm, y cm, theta rad)``.
    """

    walls: np.ndarray
    followed: np.ndarray
    closed: bool
    start: np.ndarray


def polygon_walls(vertices: np.ndarray) -> np.ndarray:
    """(V, 2) vertices of a closed polygon -> (V, 2, 2) segments, last joins first."""
    return np.stack([vertices, np.roll(vertices, -1, axis=0)], axis=1)


def polyline_walls(vertices: np.ndarray) -> np.ndarray:
    """(V, 2) vertices of an open polyline -> (V - 1, 2, 2) segments."""
    return np.stack([vertices[:-1], vertices[1:]], axis=1)


def signed_area(vertices: np.ndarray) -> float:
    """Shoelace area of a polygon, cm^2; positive when counter-clockwise."""
    x, y = vertices[:, 0], vertices[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def offset_polyline(vertices: np.ndarray, distance: float) -> np.ndarray:
    """Offset an open polyline to its left by ``distance`` cm with mitred joins."""
    direction = np.diff(vertices, axis=0)
    direction = direction / np.linalg.norm(direction, axis=1, keepdims=True)
    normal = np.stack([-direction[:, 1], direction[:, 0]], axis=1)  # left normals
    out = np.empty_like(vertices)
    out[0] = vertices[0] + distance * normal[0]
    out[-1] = vertices[-1] + distance * normal[-1]
    for k in range(1, len(vertices) - 1):
        bisector = normal[k - 1] + normal[k]
        bisector = bisector / np.linalg.norm(bisector)
        out[k] = vertices[k] + bisector * distance / float(np.dot(bisector, normal[k]))
    return out


def point_segment_distance(points: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """(P, 2) points, (W, 2, 2) walls -> (P, W) Euclidean distances, cm."""
    a = walls[None, :, 0, :]
    s = walls[None, :, 1, :] - a
    rel = points[:, None, :] - a
    u = np.clip(np.sum(rel * s, -1) / np.sum(s * s, -1), 0.0, 1.0)
    return np.linalg.norm(rel - u[..., None] * s, axis=-1)


def point_in_polygon(point: np.ndarray, vertices: np.ndarray) -> bool:
    """Even-odd rule ray crossing test."""
    x, y = float(point[0]), float(point[1])
    inside = False
    n = len(vertices)
    for k in range(n):
        x1, y1 = vertices[k]
        x2, y2 = vertices[(k + 1) % n]
        if (y1 > y) != (y2 > y):
            x_cross = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
            if x < x_cross:
                inside = not inside
    return inside


def start_on_first_segment(vertices: np.ndarray, distance: float, fraction: float = 0.25) -> np.ndarray:
    """A pose ``distance`` cm beside the first segment, driving from vertex 0 towards
    vertex 1 with the wall on its right (it stands to the left of the segment)."""
    a, b = vertices[0], vertices[1]
    along = (b - a) / np.linalg.norm(b - a)
    left = np.array([-along[1], along[0]])
    position = a + fraction * (b - a) + distance * left
    return np.array([position[0], position[1], math.atan2(along[1], along[0])])


def room_geometry(vertices, distance: float) -> CourseGeometry:
    """A closed room from its (V, 2) vertices (either orientation; stored counter-clockwise)."""
    verts = np.asarray(vertices, dtype=np.float64)
    if signed_area(verts) < 0:
        verts = verts[::-1].copy()
    walls = polygon_walls(verts)
    return CourseGeometry(walls, np.arange(len(walls)), True, start_on_first_segment(verts, distance))


def wall_geometry(vertices, distance: float) -> CourseGeometry:
    """An open followed wall from its (V, 2) polyline vertices, driven from the first one."""
    verts = np.asarray(vertices, dtype=np.float64)
    walls = polyline_walls(verts)
    return CourseGeometry(walls, np.arange(len(walls)), False, start_on_first_segment(verts, distance))


def preset_geometry(name: str, distance: float) -> CourseGeometry:
    """Geometry of a named preset course, the start pose ``distance`` cm off the followed wall.

    The robot follows the wall on its right (left-wall following: mirror the course).
    """
    if name == "straight":
        wall = np.array([[[-100.0, 0.0], [1500.0, 0.0]]])
        return CourseGeometry(wall, np.array([0]), False, np.array([0.0, distance, 0.0]))
    if name == "rectangle":
        return room_geometry([(0, 0), (200, 0), (200, 150), (0, 150)], distance)
    if name == "l_room":
        return room_geometry([(0, 0), (200, 0), (200, 100), (100, 100), (100, 200), (0, 200)], distance)
    if name == "corridor":
        centre = np.array([(-60, 0), (250, 0), (250, 200), (550, 200), (550, 0), (1000, 0)], dtype=np.float64)
        width = 80.0
        followed = offset_polyline(centre, -width / 2)  # on the right of the driving direction
        opposite = offset_polyline(centre, width / 2)
        walls = np.concatenate([polyline_walls(followed), polyline_walls(opposite)])
        start = np.array([0.0, -(width / 2 - distance), 0.0])
        return CourseGeometry(walls, np.arange(len(centre) - 1), False, start)
    raise ValueError(f"course.preset={name!r} is not a preset; choose one of {PRESETS}")
