"""Ray-cast range sensor and true wall distance, vectorised over walls.

Masked like MuJoCo MJX's ray code: divisions are made safe, misses become
``inf`` before the ``min``, and no NaN can leave. Lengths in cm, angles in rad.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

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


def constant_walls(wall_start, wall_vec) -> tuple | None:
    """A course's walls as compile-time constants for ``nearest_hit_constant_walls``: per
    wall ``(ax, ay, sx, sy)`` (start and direction, cm) as Python floats, exactly the numbers
    of the (num_walls, 2) arrays (host arrays, or concrete device arrays).

    None for a course with a direction component of +-1 beside a nonzero one (a map's
    one-cell steps): XLA's simplifier turns ``x * 1`` into ``x``, and the product that LLVM
    then fuses into a multiply-add is another one, so the cast would round differently from
    the cast with the walls as arguments."""
    start, vec = np.asarray(wall_start), np.asarray(wall_vec)
    if np.any((np.abs(vec) == 1) & (vec[:, ::-1] != 0)):
        return None
    return tuple(tuple(float(v) for v in (*start[w], *vec[w])) for w in range(start.shape[0]))


def _power_of_two_ratio(vec, rep) -> float | None:
    """k with ``vec == k * rep`` exactly, k a signed power of two with |k| <= 1; else None."""
    if any((a == 0) != (b == 0) for a, b in zip(vec, rep, strict=True)):
        return None
    ratios = {a / b for a, b in zip(vec, rep, strict=True) if b != 0}
    if len(ratios) != 1:
        return None
    k = ratios.pop()
    exact = all(a == k * b for a, b in zip(vec, rep, strict=True))
    return k if exact and 0 < abs(k) <= 1 and np.frexp(abs(k))[0] == 0.5 else None


def wall_classes(walls: tuple) -> dict:
    """The walls grouped by direction: ``{representative: [(wall, k), ...]}`` with each wall's
    direction exactly ``k`` times its representative's, k a signed power of two, |k| <= 1
    (the representative is the longest of its class; it is its own member with k = 1)."""
    longest_first = sorted(range(len(walls)), key=lambda w: -(walls[w][2] ** 2 + walls[w][3] ** 2))
    classes: dict[int, list] = {}
    for w in longest_first:
        rep = next((r for r in classes if _power_of_two_ratio(walls[w][2:], walls[r][2:]) is not None), None)
        if rep is None:
            classes[w] = [(w, 1.0)]
        else:
            classes[rep].append((w, _power_of_two_ratio(walls[w][2:], walls[rep][2:])))
    return classes


def _times(a, c: float):
    """``a * c`` for a constant ``c``; None for 0 (the product dropped)."""
    return None if c == 0 else a * c


def _cross_constant(ax, ay, bx: float, by: float):
    """``cross2(ax, ay, bx, by)`` for a constant b: the products with a zero component of b
    dropped (the same number, but for the sign of a zero, which no result depends on)."""
    left, right = _times(ax, by), _times(ay, bx)
    if right is None:
        return left if left is not None else jnp.zeros_like(ax)
    return -right if left is None else left - right


def nearest_hit_constant_walls(x, y, dir_x, dir_y, walls: tuple, max_range):
    """``nearest_hit_unrolled`` with the walls as compile-time constants (``constant_walls``):
    the same result bit for bit, with fewer operations. The products with a wall's zero
    component are dropped, and the walls of a direction class (``wall_classes``) share one
    division per ray: for a wall whose direction is ``k`` times its class's, ``k`` a power of
    two, the cross product of ray and wall is exactly ``k`` times the class's (``k d``), its
    inverse exactly ``(1 / k) (1 / d)``, and "parallel" ``|d| < eps / |k|``. With |k| <= 1 a
    wall that is not parallel has a representative that is not parallel either, so the
    representative's division serves it. On the L room: 14 divisions per step for its 42
    ray-wall pairs. Never differentiated (gradients take the walls as arguments), so the
    division is not guarded: where a ray is parallel it gives inf or NaN, which the hit test
    masks. The minimum is taken on the ranges' bits as unsigned integers (one ``select`` of
    the hit's bits or inf's and one integer minimum per pair: for numbers >= 0 the integers
    order as the numbers, and a negative ``t`` or a NaN, sign or exponent bits set, sorts
    above inf), so the hit test has no ``t >= 0`` of its own: three operations fewer per pair
    than a test and a compare-and-select chain, with the same result but for a hit at exactly
    -0 cm (the sensor on a wall, where the robot has crashed), which this form reads as a
    miss; the minimum of numbers is one of them, whatever the order of the pairs.

    Args:
        x, y: robot positions (any shape), cm. dir_x, dir_y: sequences of num_rays arrays
            shaped like ``x``: unit ray directions. walls: ``constant_walls`` of the course.
        max_range: () cm.

    Returns:
        The shortest range (shaped like ``x``), cm.
    """
    dtype = jnp.result_type(x)
    eps = np.asarray(_PARALLEL_EPS, dtype)  # eps / |k| below: exact, on the host
    tolerance = 64 * jnp.finfo(dtype).eps
    relative = []
    for ax, ay, sx, sy in walls:
        wx, wy = ax - x, ay - y
        relative.append((wx, wy, _cross_constant(wx, wy, sx, sy)))
    classes = wall_classes(walls)
    member = {w: (rep, k) for rep, members in classes.items() for w, k in members}
    # The minimum over the hits on the ranges' bits as unsigned integers: for numbers >= 0 their
    # order, and a negative t (sign bit set) or a NaN sorts above inf, so the hit test needs no
    # t >= 0 of its own.
    bits = jnp.uint32 if jnp.dtype(dtype).itemsize == 4 else jnp.uint64
    as_bits = lambda v: jax.lax.bitcast_convert_type(v, bits)  # noqa: E731
    miss = as_bits(jnp.asarray(jnp.inf, dtype))
    best = as_bits(jnp.broadcast_to(jnp.asarray(max_range, dtype), jnp.shape(x)))
    for dx, dy in zip(dir_x, dir_y, strict=True):
        shared = {}
        for rep in classes:
            denom = _cross_constant(dx, dy, walls[rep][2], walls[rep][3])
            size = jnp.abs(denom)
            shared[rep] = size, 1.0 / denom  # inf or huge where parallel: masked by the hit test
        for w, (wx, wy, along_ray) in enumerate(relative):  # the order of nearest_hit_unrolled
            rep, k = member[w]
            size, inverse = shared[rep]
            if k != 1:
                inverse = inverse * (1.0 / k)
            parallel = size < (eps if k == 1 else eps / abs(k))
            t = along_ray * inverse
            u = cross2(wx, wy, dx, dy) * inverse
            hit = (~parallel) & (u >= -tolerance) & (u <= 1.0 + tolerance)  # and t >= 0: below
            best = jnp.minimum(best, jnp.where(hit, as_bits(t), miss))
    return jax.lax.bitcast_convert_type(best, dtype)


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
