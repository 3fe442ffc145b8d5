"""Ray casting and wall distance against the slow NumPy reference in tests/reference.py."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from reference import point_wall_distance, ray_range  # noqa: I001  (tests/reference.py)

from wfjax.sim import sensor as _sensor
from wfjax.sim.course import point_segment_distance, preset_geometry

L_ROOM = preset_geometry("l_room", 20.0).walls
CORRIDOR = preset_geometry("corridor", 20.0).walls
MAX_RANGE = 150.0


def cast(x, y, heading, angles, walls, max_range=MAX_RANGE):
    walls = np.asarray(walls, dtype=np.float64)
    with jax.enable_x64(True):
        return np.asarray(
            _sensor.cast_rays(
                jnp.float64(x),
                jnp.float64(y),
                jnp.float64(heading),
                jnp.asarray(angles, jnp.float64),
                jnp.asarray(walls[:, 0]),
                jnp.asarray(walls[:, 1] - walls[:, 0]),
                jnp.float64(max_range),
            )
        )


@given(
    x=st.floats(-20, 220),
    y=st.floats(-20, 220),
    heading=st.floats(-math.pi, math.pi),
    angles=st.lists(st.floats(-2 * math.pi, 2 * math.pi), min_size=1, max_size=5),
    course=st.sampled_from(["l_room", "corridor"]),
)
def test_cast_rays_matches_numpy_reference(x, y, heading, angles, course):
    walls = L_ROOM if course == "l_room" else CORRIDOR
    # Standing exactly on a wall is a measure-zero boundary case (tested on its own below).
    assume(point_segment_distance(np.array([[x, y]]), walls).min() > 1e-6)
    # So is a ray through a wall's end point: wfjax counts it a hit by design (watertight, tested
    # by the vertex sweep below), the reference's exact 0 <= u <= 1 misses it when u rounds a
    # hair below 0 (hypothesis found x=1, y=100, heading -1.8e-64 in the L room).
    ends = walls.reshape(-1, 2) - np.array([x, y])
    for a in angles:
        d = np.array([math.cos(heading + a), math.sin(heading + a)])
        assume(np.all(np.abs(ends[:, 0] * d[1] - ends[:, 1] * d[0]) > 1e-6))
    got = cast(x, y, heading, angles, walls)
    want = [ray_range(x, y, heading + a, walls, MAX_RANGE) for a in angles]
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-7)


def test_miss_returns_max_range_and_hit_is_exact():
    wall = np.array([[[0.0, 10.0], [100.0, 10.0]]])
    # Pointing up at the wall from (50, 0): range 10. Pointing down: miss.
    got = cast(50.0, 0.0, math.pi / 2, [0.0, math.pi], wall)
    np.testing.assert_allclose(got, [10.0, MAX_RANGE])
    # A hit farther than max_range reads max_range.
    assert cast(50.0, 0.0, math.pi / 2, [0.0], wall, max_range=5.0)[0] == 5.0
    # Past the wall's end: a miss.
    assert cast(150.0, 0.0, math.pi / 2, [0.0], wall)[0] == MAX_RANGE


def test_parallel_and_collinear_rays_are_misses_without_nan():
    wall = np.array([[[0.0, 10.0], [100.0, 10.0]]])
    parallel = cast(0.0, 0.0, 0.0, [0.0], wall)  # parallel, 10 cm below
    collinear = cast(-10.0, 10.0, 0.0, [0.0], wall)  # along the wall's own line
    assert parallel[0] == MAX_RANGE and collinear[0] == MAX_RANGE
    # A degenerate (zero-length) wall gives no NaN either.
    dot = np.array([[[5.0, 5.0], [5.0, 5.0]]])
    assert np.all(np.isfinite(cast(0.0, 0.0, 0.0, [0.0, 0.7], dot)))


def test_ray_from_a_corner_and_into_a_corner():
    # Standing in the room's corner (0, 0) the sensor touches both walls: every ray reads 0.
    angles = [0.0, math.pi / 2, math.pi / 4, -math.pi / 4]
    got = cast(0.0, 0.0, 0.0, angles, L_ROOM)
    want = [ray_range(0.0, 0.0, a, L_ROOM, MAX_RANGE) for a in angles]
    np.testing.assert_allclose(got, want, atol=1e-9)
    np.testing.assert_allclose(got, 0.0, atol=1e-9)
    # A ray aimed exactly at the reflex corner (100, 100), where two walls meet, hits it:
    # no leak through the shared vertex, in float64 and in float32.
    assert cast(1.0, 1.0, math.pi / 4, [0.0], L_ROOM)[0] == pytest.approx(99 * math.sqrt(2))
    walls = L_ROOM.astype(np.float32)
    r32 = _sensor.cast_rays(
        jnp.float32(1.0),
        jnp.float32(1.0),
        jnp.float32(math.pi / 4),
        jnp.zeros(1, jnp.float32),
        jnp.asarray(walls[:, 0]),
        jnp.asarray(walls[:, 1] - walls[:, 0]),
        jnp.float32(MAX_RANGE),
    )
    assert float(r32[0]) == pytest.approx(99 * math.sqrt(2), rel=1e-5)


@given(x=st.floats(-50, 250), y=st.floats(-50, 250))
def test_wall_distances_match_numpy(x, y):
    walls = L_ROOM
    vec = walls[:, 1] - walls[:, 0]
    with jax.enable_x64(True):
        dist, along = _sensor.wall_distances(
            jnp.float64(x),
            jnp.float64(y),
            jnp.asarray(walls[:, 0]),
            jnp.asarray(vec),
            jnp.asarray(1.0 / np.sum(vec**2, -1)),
        )
    want = [point_wall_distance(x, y, a, b) for a, b in walls]
    np.testing.assert_allclose(np.asarray(dist), [w[0] for w in want], atol=1e-9)
    np.testing.assert_allclose(np.asarray(along), [w[1] for w in want], atol=1e-9)
    np.testing.assert_allclose(
        np.asarray(dist), point_segment_distance(np.array([[x, y]]), walls)[0], atol=1e-9
    )


def _cast_in(dtype, x, y, phi, walls, max_range):
    walls = np.asarray(walls, dtype=np.float64)
    with jax.enable_x64(dtype == np.float64):
        return np.asarray(
            jax.jit(_sensor.cast_ray_directions)(
                jnp.asarray(x, dtype),
                jnp.asarray(y, dtype),
                jnp.cos(jnp.asarray(phi, dtype)),
                jnp.sin(jnp.asarray(phi, dtype)),
                jnp.asarray(walls[:, 0], dtype),
                jnp.asarray(walls[:, 1] - walls[:, 0], dtype),
                jnp.asarray(max_range, dtype),
            )
        )


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("preset", ["straight", "rectangle", "l_room", "corridor"])
def test_rays_through_every_vertex_are_never_misses(preset, dtype):
    # Sweep rays across each vertex of the preset in steps of 1e-7 rad, from the start pose and
    # from a point inside: where the two walls that share a vertex lie on both sides of the ray,
    # every ray of the sweep hits, at the vertex's distance; at a free end point or a silhouette
    # corner (both walls on one side) the ray aimed at the vertex hits.
    geo = preset_geometry(preset, 20.0)
    walls = geo.walls
    vertices, degree = np.unique(walls.reshape(-1, 2), axis=0, return_counts=True)
    sweep = np.arange(-20, 21) * 1e-7
    for origin in (geo.start[:2], geo.start[:2] + np.array([15.0, 7.0])):
        for vertex, shared in zip(vertices, degree >= 2, strict=True):
            offset = vertex - origin
            ends = [
                w[1] if np.array_equal(w[0], vertex) else w[0] for w in walls if (w == vertex).all(1).any()
            ]
            sides = {np.sign(offset[0] * (end - vertex)[1] - offset[1] * (end - vertex)[0]) for end in ends}
            steps = sweep if shared and sides == {-1.0, 1.0} else np.zeros(1)
            distance = float(np.hypot(*offset))
            if distance < 1.0 or distance > 500.0:
                continue
            # Visible: nothing else stands between the origin and the vertex.
            seen = ray_range(*origin, math.atan2(offset[1], offset[0]), walls, 1e9)
            if seen < distance - 1e-6:
                continue
            phi = math.atan2(offset[1], offset[0]) + steps
            got = _cast_in(dtype, origin[0], origin[1], phi, walls, 1e9)
            assert np.all(got < 1e9), f"{preset} vertex {vertex} from {origin}: a ray missed"
            np.testing.assert_allclose(got, distance, rtol=1e-4)


def poses(walls, rng, n):
    """n random origins around the walls (W, 2, 2) and headings, the first 200 turned so that
    one of the 7 mount angles aims exactly at a vertex (the watertight tolerance's cases)."""
    lo, hi = walls.reshape(-1, 2).min(0) - 10.0, walls.reshape(-1, 2).max(0) + 10.0
    origins = rng.uniform(lo, hi, (n, 2))
    headings = rng.uniform(-math.pi, math.pi, n)
    angles = np.linspace(-3 * math.pi / 4, 0.0, 7)
    vertices = np.unique(walls.reshape(-1, 2), axis=0)
    aimed = vertices[rng.integers(0, len(vertices), 200)] - origins[:200]
    headings[:200] = np.arctan2(aimed[:, 1], aimed[:, 0]) - angles[rng.integers(0, 7, 200)]
    return origins, headings, angles


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("preset", ["rectangle", "l_room", "corridor"])
def test_unrolled_nearest_hit_equals_the_minimum_of_the_cast_bit_for_bit(preset, dtype):
    # The rollout's blocks take the shortest range pair by pair (elementwise over a batch),
    # everything else takes the minimum of cast_ray_directions: a result must not depend on
    # which. Random poses, plus rays aimed exactly at every vertex (the watertight tolerance's
    # cases), vmapped as in the rollout.
    walls = np.asarray(preset_geometry(preset, 20.0).walls, np.float64)
    origins, headings, angles = poses(walls, np.random.default_rng(7), 600)
    with jax.enable_x64(dtype == np.float64):
        phi = jnp.asarray(headings[:, None] + angles[None, :], dtype)
        args = (jnp.asarray(walls[:, 0], dtype), jnp.asarray(walls[:, 1] - walls[:, 0], dtype), dtype(80.0))

        def reduced(x, y, dx, dy):
            return jnp.min(_sensor.cast_ray_directions(x, y, dx, dy, *args))

        def unrolled(x, y, dx, dy):
            return _sensor.nearest_hit_unrolled(x, y, dx, dy, *args)

        inputs = (*jnp.asarray(origins, dtype).T, jnp.cos(phi), jnp.sin(phi))
        want = np.asarray(jax.jit(jax.vmap(reduced))(*inputs))
        got = np.asarray(jax.jit(jax.vmap(unrolled))(*inputs))
    np.testing.assert_array_equal(got, want)
    assert np.sum(want[:200] < 80.0) > 50 and np.sum(want[200:] < 80.0) > 200  # hits, not only misses


def _polygon_walls(points):
    points = np.asarray(points, np.float64)
    return np.stack([points, np.roll(points, -1, axis=0)], axis=1)  # (W, 2, 2): start, end


PENTAGON = _polygon_walls([(0.0, 0.0), (230.0, 10.0), (260.0, 140.0), (120.0, 210.0), (-20.0, 120.0)])
NOTCHED = _polygon_walls(
    [(0.0, 0.0), (150.0, 0.0), (150.0, 60.0), (100.0, 60.0), (100.0, 100.0), (0.0, 100.0)]
)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("course", ["l_room", "corridor", "pentagon", "notched"])
def test_the_cast_with_constant_walls_gives_the_bits_of_the_cast_with_runtime_walls(course, dtype):
    # sensor.nearest_hit_constant_walls drops the products with a wall's zero component and
    # shares a division between walls whose directions are powers of two of each other (the
    # L room: 2 directions, 6 walls); the pentagon has no zero component; of the notched
    # room's parallel walls only two (-50 and -100 cm) are a power of two apart (150 / 50 is
    # 3, the vertical 60 / 40 / 100 cm are not either): 5 classes. Random poses, rays aimed at
    # the vertices, and rays exactly parallel to the axes (heading 0 with the 0 mount angle).
    walls = {"pentagon": PENTAGON, "notched": NOTCHED}.get(course)
    walls = np.asarray(preset_geometry(course, 20.0).walls if walls is None else walls, np.float64)
    origins, headings, angles = poses(walls, np.random.default_rng(11), 800)
    headings[200:260] = 0.0
    headings[260:300] = math.pi / 2
    with jax.enable_x64(dtype == np.float64):
        start, vec = jnp.asarray(walls[:, 0], dtype), jnp.asarray(walls[:, 1] - walls[:, 0], dtype)
        constants = _sensor.constant_walls(start, vec)
        phi = jnp.asarray(headings[:, None] + angles[None, :], dtype)
        x, y = jnp.asarray(origins, dtype).T
        dir_x, dir_y = list(jnp.cos(phi).T), list(jnp.sin(phi).T)
        runtime = jax.jit(lambda *a: _sensor.nearest_hit_unrolled(*a, start, vec, dtype(80.0)))
        constant = jax.jit(lambda *a: _sensor.nearest_hit_constant_walls(*a, constants, dtype(80.0)))
        want = np.asarray(runtime(x, y, dir_x, dir_y))
        got = np.asarray(constant(x, y, dir_x, dir_y))
        divisions = constant.lower(x, y, dir_x, dir_y).as_text().count(" stablehlo.divide ")
    np.testing.assert_array_equal(got, want)
    assert np.sum(want < 80.0) > 300  # hits, not only misses
    classes = len(_sensor.wall_classes(constants))
    assert classes == {"l_room": 2, "pentagon": 5, "notched": 5}.get(course, classes)
    assert divisions == 7 * classes  # one per ray and class


def test_a_unit_step_beside_another_component_keeps_the_walls_arguments():
    # XLA turns x * 1 into x, and LLVM then fuses the other product: not the same bits
    start = np.zeros((2, 2))
    assert _sensor.constant_walls(start, np.array([[199.0, -1.0], [0.0, 100.0]])) is None
    assert _sensor.constant_walls(start, np.array([[1.0, 0.0], [0.0, -1.0]])) is not None  # alone: dropped


def test_walls_share_a_division_only_where_it_is_exact():
    ratio = _sensor._power_of_two_ratio
    assert ratio((-100.0, 0.0), (200.0, 0.0)) == -0.5
    assert ratio((25.0, 50.0), (100.0, 200.0)) == 0.25
    assert ratio((200.0, 0.0), (100.0, 0.0)) is None  # the representative is the longer
    assert ratio((100.0, 0.0), (150.0, 0.0)) is None  # 2/3: not a power of two
    assert ratio((50.0, 50.0), (100.0, 50.0)) is None  # not parallel
    assert ratio((0.0, 50.0), (50.0, 0.0)) is None
    l_room = _sensor.constant_walls(
        np.asarray(L_ROOM)[:, 0], np.asarray(L_ROOM)[:, 1] - np.asarray(L_ROOM)[:, 0]
    )
    classes = _sensor.wall_classes(l_room)
    assert sorted(len(m) for m in classes.values()) == [3, 3]
    for rep, members in classes.items():  # the longest of each direction represents it
        length = math.hypot(*l_room[rep][2:])
        assert all(math.hypot(*l_room[w][2:]) <= length for w, _ in members)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_constant_cast_minimum_on_bits_skips_walls_behind_and_reads_a_sensor_on_a_wall(dtype):
    # nearest_hit_constant_walls takes the minimum on the ranges' bits as unsigned integers,
    # with no t >= 0 test: a wall behind the ray (t = -40) sorts above inf and never wins,
    # the wall ahead reads its exact distance, and a ray that hits nothing reads max_range
    # (worked by hand: walls x = 10 and x = 90, the sensor at (50, 50), max_range 150).
    walls = np.array([[[10.0, 0.0], [10.0, 100.0]], [[90.0, 0.0], [90.0, 100.0]]])

    def shortest(x, y, dx, dy):
        with jax.enable_x64(dtype == np.float64):
            start, vec = jnp.asarray(walls[:, 0], dtype), jnp.asarray(walls[:, 1] - walls[:, 0], dtype)
            args = [jnp.asarray([v], dtype) for v in (x, y)]
            rays = [[jnp.asarray([d], dtype)] for d in (dx, dy)]
            constant = _sensor.nearest_hit_constant_walls(
                *args, *rays, _sensor.constant_walls(start, vec), dtype(150.0)
            )
            runtime = _sensor.nearest_hit_unrolled(*args, *rays, start, vec, dtype(150.0))
            return float(constant[0]), float(runtime[0])

    assert shortest(50.0, 50.0, 1.0, 0.0) == (40.0, 40.0)  # ahead at 40; behind at -40
    assert shortest(50.0, 50.0, -1.0, 0.0) == (40.0, 40.0)
    assert shortest(50.0, 50.0, 0.0, 1.0) == (150.0, 150.0)  # parallel to both: max_range
    assert shortest(95.0, 50.0, 1.0, 0.0) == (150.0, 150.0)  # both behind
    # The one difference from the runtime cast: a hit at exactly -0 cm (the sensor on the wall
    # x = 90, a robot that has crashed there: t = +0 * (1 / -100)) is a miss on the bits, and
    # the next wall is read.
    constant, runtime = shortest(90.0, 50.0, -1.0, 0.0)
    assert (constant, runtime) == (80.0, 0.0) and math.copysign(1.0, runtime) < 0
