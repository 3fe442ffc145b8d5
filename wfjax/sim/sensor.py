"""Ray-cast range sensor and true wall distance, vectorised over walls.

Masked like MuJoCo MJX's ray code: divisions are made safe, misses become
``inf`` before the ``min``, and no NaN can leave. Lengths in cm, angles in rad.
"""

from __future__ import annotations

import jax.numpy as jnp

_PARALLEL_EPS = 1e-9


def cross2(ax, ay, bx, by):
    """z-component of the 2-D cross product a x b."""
    return ax * by - ay * bx


def cast_rays(x, y, theta, ray_angles, wall_start, wall_vec, max_range):
    """Ranges along rays from a pose to the first wall hit.

    Args:
        x, y: () robot position, cm.
        theta: () heading, rad.
        ray_angles: (num_rays,) mount angles relative to the heading, rad.
        wall_start: (num_walls, 2) first end point of each wall, cm.
        wall_vec: (num_walls, 2) second end point minus first, cm.
        max_range: () range returned when nothing is hit within it, cm.

    Returns:
        (num_rays,) ranges in [0, max_range], cm. A ray parallel to a wall
        (including one lying along it) does not hit that wall; a ray through a wall's end
        point (or the vertex between two walls) always hits.
    """
    phi = theta + ray_angles
    return cast_ray_directions(x, y, jnp.cos(phi), jnp.sin(phi), wall_start, wall_vec, max_range)


def cast_ray_directions(x, y, dir_x, dir_y, wall_start, wall_vec, max_range):
    """``cast_rays`` for rays given by unit direction vectors (num_rays,) in world axes."""
    hits = _hit_distance(
        wall_start[None, :, 0] - x,
        wall_start[None, :, 1] - y,
        dir_x[:, None],
        dir_y[:, None],
        wall_vec[None, :, 0],
        wall_vec[None, :, 1],
    )
    return jnp.minimum(jnp.min(hits, axis=-1), max_range)


def _hit_distance(wx, wy, dx, dy, sx, sy, along_ray=None):
    """Distance along rays (dx, dy) to walls (s, from w = wall start minus ray origin), inf
    where a ray misses a wall; arrays broadcast together. ``along_ray``: ``cross2(wx, wy, sx,
    sy)`` when the caller has it (it depends on the wall only)."""
    denom = cross2(dx, dy, sx, sy)
    parallel = jnp.abs(denom) < _PARALLEL_EPS
    inverse = 1.0 / jnp.where(parallel, 1.0, denom)
    along_ray = cross2(wx, wy, sx, sy) if along_ray is None else along_ray
    t = along_ray * inverse  # distance along the ray
    u = cross2(wx, wy, dx, dy) * inverse  # position along the wall, 0..1
    # Watertight: u is rounded, so a ray through the vertex two walls share could land a hair
    # outside both; a tolerance of 64 ulp extends each wall by 64 ulp of its length (7.6e-4 cm
    # per metre of wall in float32, 1.4e-12 cm in float64).
    tolerance = 64 * jnp.finfo(u.dtype).eps
    hit = (~parallel) & (t >= 0.0) & (u >= -tolerance) & (u <= 1.0 + tolerance)
    return jnp.where(hit, t, jnp.inf)


def nearest_hit_unrolled(x, y, dir_x, dir_y, wall_start, wall_vec, max_range):
    """``min(cast_ray_directions(...))``, the shortest range over all rays, written one ray-wall
    pair at a time (Python loops over the static numbers of rays and walls).

    The same operations on the same numbers, so the same result bit for bit; under ``vmap``
    every operation is elementwise over the batch, which XLA's CPU backend vectorises over
    candidates (it vectorises the reduction of ``cast_ray_directions`` over rays). Its size
    grows with rays x walls: meant for small courses.

    It also takes a batch directly, without ``vmap`` (what the rollout does: its tracing is then
    not batched again): ``x``, ``y`` of any shape and the rays as sequences of arrays of that
    shape.

    Args:
        x, y: () position, cm (or any shape, with the rays as sequences).
        dir_x, dir_y: (num_rays,) unit ray directions, or sequences of num_rays arrays shaped
            like ``x``.
        wall_start, wall_vec: (num_walls, 2) segments, cm. max_range: () cm.

    Returns:
        () range in [0, max_range], cm (shaped like ``x``).
    """
    walls = []
    for w in range(wall_start.shape[0]):
        wx, wy, sx, sy = wall_start[w, 0] - x, wall_start[w, 1] - y, wall_vec[w, 0], wall_vec[w, 1]
        walls.append((wx, wy, sx, sy, cross2(wx, wy, sx, sy)))
    best = max_range
    for r in range(len(dir_x)):
        dx, dy = dir_x[r], dir_y[r]
        for wx, wy, sx, sy, along_ray in walls:
            best = jnp.minimum(best, _hit_distance(wx, wy, dx, dy, sx, sy, along_ray))
    return best


def wall_distances_squared(x, y, wall_start, wall_vec, wall_inv_len2):
    """Squared distance from a point to every wall segment.

    Args:
        x, y: () point, cm.
        wall_start, wall_vec: (num_walls, 2) segments, cm.
        wall_inv_len2: (num_walls,) 1 / |wall_vec|^2, 1/cm^2.

    Returns:
        distance_sq: (num_walls,) cm^2; along: (num_walls,) clamped position of the
        closest point along each wall, 0..1.
    """
    rx = x - wall_start[:, 0]
    ry = y - wall_start[:, 1]
    along = jnp.clip((rx * wall_vec[:, 0] + ry * wall_vec[:, 1]) * wall_inv_len2, 0.0, 1.0)
    ex = rx - along * wall_vec[:, 0]
    ey = ry - along * wall_vec[:, 1]
    return ex * ex + ey * ey, along


def wall_distances(x, y, wall_start, wall_vec, wall_inv_len2):
    """Like ``wall_distances_squared`` but the (num_walls,) distances in cm."""
    distance_sq, along = wall_distances_squared(x, y, wall_start, wall_vec, wall_inv_len2)
    return jnp.sqrt(distance_sq), along
