"""Every configuration field is checked when built, with a message naming it."""

import dataclasses
import math
import re

import numpy as np
import pytest
import reference
from hypothesis import given
from hypothesis import strategies as st

import wfjax

BAD_FIELDS = [
    (
        wfjax.RobotConfig,
        "wheel_base",
        0.0,
        r"robot.wheel_base=0.0 is invalid: must be a finite number in \(0.0",
    ),
    (wfjax.RobotConfig, "wheel_radius", -1.0, "robot.wheel_radius=-1.0"),
    (wfjax.RobotConfig, "body_radius", float("nan"), "robot.body_radius=nan"),
    (wfjax.RobotConfig, "speed", float("inf"), "robot.speed=inf"),
    (wfjax.RobotConfig, "speed", "fast", "robot.speed='fast'"),
    (
        wfjax.RobotConfig,
        "max_wheel_speed",
        1.0,
        r"robot.max_wheel_speed=1.0 is invalid: must be >= robot.speed",
    ),
    (wfjax.SensorConfig, "angles", (), "sensor.angles=()"),
    (wfjax.SensorConfig, "angles", (0.0, float("nan")), "sensor.angles"),
    (wfjax.SensorConfig, "angles", (10.0,), r"sensor.angles=\(10.0,\) is invalid: must be a non-empty list"),
    (wfjax.SensorConfig, "max_range", 0, "sensor.max_range=0"),
    (wfjax.SensorConfig, "noise_std", -0.1, "sensor.noise_std=-0.1"),
    (wfjax.ControllerConfig, "setpoint", 0.0, "controller.setpoint=0.0"),
    (wfjax.ControllerConfig, "output_limit", -2.0, "controller.output_limit=-2.0"),
    (wfjax.ControllerConfig, "integral_limit", -1.0, "controller.integral_limit=-1.0"),
    (wfjax.ControllerConfig, "derivative_filter", -1.0, "controller.derivative_filter=-1.0"),
    (wfjax.SimulationConfig, "dt", 0.0, "simulation.dt=0.0"),
    (wfjax.SimulationConfig, "steps", 0, "simulation.steps=0 is invalid: must be an integer >= 1"),
    (wfjax.SimulationConfig, "steps", 10.5, "simulation.steps=10.5"),
    (
        wfjax.SimulationConfig,
        "objective",
        "rms",
        r"simulation.objective='rms' is invalid: must be one of \('mse'",
    ),
    (wfjax.SimulationConfig, "crash_weight", 1.0, "simulation.crash_weight=1.0"),
    (wfjax.SimulationConfig, "stall_weight", -1.0, "simulation.stall_weight=-1.0"),
    (wfjax.SimulationConfig, "min_progress", 1.5, "simulation.min_progress=1.5"),
    (wfjax.SimulationConfig, "precision", "float16", "simulation.precision='float16'"),
    (
        wfjax.SimulationConfig,
        "integrator",
        "rk4",
        r"simulation.integrator='rk4' is invalid: must be one of \('exact', 'euler'\)",
    ),
    (wfjax.SimulationConfig, "substeps", 0, "simulation.substeps=0 is invalid: must be an integer >= 1"),
    (wfjax.SimulationConfig, "effort_weight", -1.0, "simulation.effort_weight=-1.0 is invalid"),
    (
        wfjax.RobotConfig,
        "motor_tau",
        -0.01,
        r"robot.motor_tau=-0.01 is invalid: must be a finite number in \[0.0",
    ),
    (wfjax.EncodingConfig, "preset", "paper", "encoding.preset='paper'"),
    (wfjax.EncodingConfig, "digits", 0, "encoding.digits=0"),
    (
        wfjax.EncodingConfig,
        "leading_exponent",
        (0, 0, 0),
        r"encoding.leading_exponent=\(0, 0, 0\) is invalid: must be \(-1",
    ),
    (wfjax.ACAConfig, "alpha", -1.0, "aca.alpha=-1.0"),
    (wfjax.ACAConfig, "beta", 1000.0, "aca.beta=1000.0"),
    (
        wfjax.ACAConfig,
        "evaporation",
        1.0,
        r"aca.evaporation=1.0 is invalid: must be a finite number in \[0.0, 1.0\)",
    ),
    (wfjax.ACAConfig, "q", 0.0, "aca.q=0.0"),
    (wfjax.ACAConfig, "tau0", 0.0, "aca.tau0=0.0"),
    (wfjax.ACAConfig, "eta0", -1.0, "aca.eta0=-1.0"),
    (wfjax.GAConfig, "tournament_size", 0, "ga.tournament_size=0"),
    (wfjax.GAConfig, "crossover_rate", 1.5, "ga.crossover_rate=1.5"),
    (wfjax.GAConfig, "mutation_rate", -0.1, "ga.mutation_rate=-0.1"),
    (wfjax.GAConfig, "elitism", -1, "ga.elitism=-1"),
    (wfjax.GAConfig, "encoding", "binary", "ga.encoding='binary'"),
    (wfjax.GAConfig, "mutation_scale", 0.0, "ga.mutation_scale=0.0"),
    (wfjax.ACORConfig, "archive_size", 1, "acor.archive_size=1"),
    (wfjax.ACORConfig, "q", 0.0, "acor.q=0.0"),
    (wfjax.ACORConfig, "xi", -1.0, "acor.xi=-1.0"),
    (
        wfjax.ACORConfig,
        "guide",
        "layer",
        r"acor.guide='layer' is invalid: must be one of \('ant', 'dimension'\)",
    ),
    (wfjax.CourseConfig, "preset", "maze", r"course.preset='maze' is invalid: must be one of \('straight'"),
    (wfjax.TuneConfig, "optimizer", "pso", "optimizer='pso'"),
    (wfjax.TuneConfig, "seed", -1, "seed=-1"),
    (wfjax.TuneConfig, "population", 1, "population=1"),
    (wfjax.TuneConfig, "generations", 0, "generations=0"),
    (wfjax.TuneConfig, "chunk", 0, "chunk=0"),
    (wfjax.TuneConfig, "robot", {"speed": 1}, "robot="),
]


@pytest.mark.parametrize(
    "cls,name,value,message", BAD_FIELDS, ids=[f"{c.__name__}.{n}={v!r}" for c, n, v, _ in BAD_FIELDS]
)
def test_each_bad_field_raises_value_error_naming_it(cls, name, value, message):
    with pytest.raises(ValueError, match=message):
        cls(**{name: value})
    # dataclasses.replace re-runs the checks
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(cls(), **{name: value})


def test_defaults_and_public_fields():
    cfg = wfjax.TuneConfig()
    assert (cfg.optimizer, cfg.seed, cfg.population, cfg.generations) == ("aca", 0, 50, 300)
    assert cfg.course.walls.shape == (6, 2, 2)
    assert len(cfg.sensor.angles) == 7 and isinstance(cfg.sensor.angles, tuple)
    assert cfg.sensor.max_range == 100.0
    assert cfg.encoding.digits == 5
    assert cfg.encoding.leading_exponent == (-1, -1, -1)
    np.testing.assert_allclose(cfg.encoding.upper, 0.99999)
    eq11 = wfjax.EncodingConfig(preset="eq11")
    assert eq11.leading_exponent == (0, 0, 0)
    np.testing.assert_allclose(eq11.upper, 9.9999)
    custom = wfjax.EncodingConfig(preset="custom", leading_exponent=(1, 0, -1))
    np.testing.assert_allclose(custom.upper, [99.999, 9.9999, 0.99999])
    assert (cfg.robot.wheel_base, cfg.robot.wheel_radius) == (10.0, 3.5)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.seed = 3  # type: ignore[misc]


def test_custom_encoding_needs_three_integer_exponents():
    with pytest.raises(ValueError, match="encoding.leading_exponent=None is invalid: must be three integers"):
        wfjax.EncodingConfig(preset="custom")
    with pytest.raises(ValueError, match="encoding.leading_exponent"):
        wfjax.EncodingConfig(preset="custom", leading_exponent=(0.5, 0, 0))


def test_course_validation():
    with pytest.raises(ValueError, match="exactly one of them given"):
        wfjax.CourseConfig(preset="custom")
    with pytest.raises(ValueError, match="course.preset='l_room' is invalid: must be 'custom'"):
        wfjax.CourseConfig(polygon=((0, 0), (1, 0), (0, 1)))
    with pytest.raises(ValueError, match="course.polygon"):
        wfjax.CourseConfig(preset="custom", polygon=((0, 0), (1, 0)))
    with pytest.raises(ValueError, match="finite coordinates"):
        wfjax.CourseConfig(preset="custom", polyline=((0, 0), (float("nan"), 0)))
    with pytest.raises(ValueError, match="non-zero area"):
        wfjax.CourseConfig(preset="custom", polygon=((0, 0), (1, 0), (2, 0)))
    with pytest.raises(
        ValueError,
        match=r"course.polyline=.* is invalid: must be distinct vertices \(vertex 2 repeats vertex 1",
    ):
        wfjax.CourseConfig(preset="custom", polyline=((0, 0), (100, 0), (100, 0), (100, 50)))
    with pytest.raises(ValueError, match="course.extra_walls\\[0\\]"):
        wfjax.CourseConfig(extra_walls=(((0, 0), (1, 1), (2, 2)),))
    with pytest.raises(ValueError, match="course.start"):
        wfjax.CourseConfig(start=(1.0, 2.0))


def test_start_pose_is_checked_against_the_walls():
    inside_but_close = wfjax.CourseConfig(start=(50.0, 3.0, 0.0))
    with pytest.raises(
        ValueError, match=r"farther than robot.body_radius = 6.5 cm from every wall \(it is 3 cm"
    ):
        wfjax.TuneConfig(course=inside_but_close)
    outside = wfjax.CourseConfig(start=(150.0, 150.0, 0.0))  # in the L's missing quarter
    with pytest.raises(ValueError, match="a pose inside the room"):
        wfjax.TuneConfig(course=outside)
    # a start pose that is fine for the default robot fails for a fat one
    with pytest.raises(ValueError, match="robot.body_radius = 25.0"):
        wfjax.TuneConfig(robot=wfjax.RobotConfig(body_radius=25.0))


def test_custom_polygon_is_oriented_for_right_wall_following():
    square = ((0, 0), (0, 100), (100, 100), (100, 0))  # clockwise
    cfg = wfjax.TuneConfig(course=wfjax.CourseConfig(preset="custom", polygon=square))
    geo = cfg.geometry
    # stored counter-clockwise; start 20 cm left of the first wall, heading along it
    assert geo.closed
    x, y, theta = geo.start
    a, b = geo.walls[0]
    assert math.atan2(*(b - a)[::-1]) == pytest.approx(theta)
    tr = wfjax.simulate((0.3, 0.0, 0.3), cfg)
    assert not tr.summary["crashed"] and tr.summary["progress"] > 400


def test_cross_field_checks():
    with pytest.raises(ValueError, match="ga.elitism=50 is invalid: must be < population = 50"):
        wfjax.TuneConfig(optimizer="ga", ga=wfjax.GAConfig(elitism=50))
    with pytest.raises(ValueError, match="ga.tournament_size=9 is invalid"):
        wfjax.TuneConfig(optimizer="ga", population=8, ga=wfjax.GAConfig(tournament_size=9, elitism=1))
    # an optimiser's section is checked against the run only when that optimiser runs
    small = wfjax.TuneConfig(optimizer="mmas", population=2)
    with pytest.raises(ValueError, match="ga.elitism=2 is invalid: must be < population = 2"):
        dataclasses.replace(small, optimizer="ga")


def _star(points=5, radius=100.0):
    return [
        [
            radius * math.cos(math.pi / 2 + k * 4 * math.pi / points),
            radius * math.sin(math.pi / 2 + k * 4 * math.pi / points),
        ]
        for k in range(points)
    ]


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (
            lambda: wfjax.CourseConfig(preset="custom", polygon=_star()),
            r"course.polygon=.* must be a simple polygon \(edges 0 and 2 cross\)",
        ),
        (
            lambda: wfjax.CourseConfig(preset="custom", polyline=[[0, 0], [100, 0], [50, 50], [50, -50]]),
            r"course.polyline=.* must be a simple polyline \(edges 0 and 2 cross\)",
        ),
        (
            lambda: wfjax.CourseConfig(preset="custom", polygon=[[0, 0], [100, 0], [100, 0], [0, 100]]),
            r"must be distinct vertices \(vertex 2 repeats vertex 1: \[100.0, 0.0\]\)",
        ),
        (
            lambda: wfjax.TuneConfig(controller=wfjax.ControllerConfig(setpoint=120.0)),
            r"controller.setpoint=120.0 is invalid: must be below sensor.max_range = 100.0 cm",
        ),
        (
            lambda: wfjax.TuneConfig(sensor=wfjax.SensorConfig(max_range=1e25)),
            r"sensor.max_range=1e\+25 is invalid: must be small enough for float32",
        ),
        (
            lambda: wfjax.TuneConfig(simulation=wfjax.SimulationConfig(crash_weight=1e308)),
            r"simulation.crash_weight=1e\+308 is invalid: must be a finite number .* that float32 holds",
        ),
        (
            lambda: wfjax.TuneConfig(
                course=wfjax.CourseConfig(preset="custom", polygon=[[0, 0], [1e30, 0], [0, 1e30]])
            ),
            r"course.walls='coordinates up to 1e\+30 cm' is invalid: must be small enough for float32",
        ),
        (
            lambda: wfjax.TuneConfig(optimizer="adam", adam=wfjax.AdamConfig(start=(2.0, 0.0, 0.0))),
            r"adam.start=\(2.0, 0.0, 0.0\) is invalid: must be gains inside the search box",
        ),
    ],
)
def test_nonsense_geometry_and_numbers_are_refused(build, message, recwarn):
    with pytest.raises(ValueError, match=message):
        build()
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]  # no NumPy noise first


def test_what_float64_can_hold_is_accepted():
    big = wfjax.CourseConfig(preset="custom", polygon=[[0, 0], [1e30, 0], [0, 1e30]])
    wfjax.TuneConfig(course=big, simulation=wfjax.SimulationConfig(precision="float64"))
    # a simple concave room and a touching-free polyline pass
    wfjax.CourseConfig(preset="custom", polygon=[[0, 0], [300, 0], [300, 300], [150, 100], [0, 300]])
    wfjax.CourseConfig(preset="custom", polyline=[[0, 0], [100, 0], [100, 100]])


@pytest.mark.parametrize(
    ("section", "field"),
    [
        ("aca", "q"),
        ("aca", "eta0"),
        ("aca", "tau0"),
        ("acor", "xi"),
        ("acor", "q"),
        ("adam", "learning_rate"),
        ("ga", "mutation_scale"),
        ("evosax", "std_init"),
    ],
)
@pytest.mark.parametrize("value", [1e308, 1e-320])
def test_numbers_a_double_holds_but_float32_does_not_are_refused(section, field, value, recwarn):
    # 1e308 would be inf and 1e-320 a denormal XLA flushes to 0 once in float32: refused when
    # the section is built, with the field, the value and the range, before any NumPy warning.
    cls = type(getattr(wfjax.TuneConfig(), section))
    with pytest.raises(
        ValueError, match=re.escape(f"{section}.{field}={value!r} is invalid: ") + ".*float32 holds"
    ):
        cls(**{field: value})
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


WRONG_TYPES = [3, 2.5, "x", [1, 2], [[1, 2]], {"a": 1}, True, [], [1, 2, 3], ["a", "b", "c"]]


def _fields():
    base = wfjax.TuneConfig()
    for f in dataclasses.fields(base):
        section = getattr(base, f.name)
        if dataclasses.is_dataclass(section):
            yield from ((f.name, g.name) for g in dataclasses.fields(section))
        else:
            yield (f.name, None)


def test_a_value_of_the_wrong_type_in_any_field_is_a_value_error():
    # Every field of every section, given an integer where a list is expected, a list where a
    # number is, a string, a table, a bool: accepted or refused with a ValueError naming the
    # field, never a TypeError traceback (the CLI's one-line contract rests on it).
    for section, field in _fields():
        for value in WRONG_TYPES:
            data = {section: value} if field is None else {section: {field: value}}
            name = section if field is None else f"{section}.{field}"
            try:
                wfjax.TuneConfig.from_dict(data)
            except ValueError as err:  # this field, or another that a cross-field check names
                assert re.match(r"[a-z_0-9.\[\]]+=.* is invalid: ", str(err)), (name, value, err)


@given(st.lists(st.integers(-3, 3), min_size=8, max_size=8))
def test_the_vectorised_crossing_test_is_the_scalar_one(coords):
    # Small integer coordinates: many collinear, touching and shared-end cases.
    from wfjax.sim.config import _crossing_pairs

    a, b, c, d = (np.array([coords[k : k + 2]], float) for k in range(0, 8, 2))
    assert bool(_crossing_pairs(a, b, c, d)[0]) == reference.segments_cross(a[0], b[0], c[0], d[0])


def test_a_ten_thousand_vertex_room_is_checked_and_a_crossing_in_it_found():
    t = np.linspace(0, 2 * np.pi, 10_000, endpoint=False)
    r = 300 + 20 * np.sin(37 * t)
    room = np.stack([400 + r * np.cos(t), 400 + r * np.sin(t)], 1)
    wfjax.CourseConfig(preset="custom", polygon=room.tolist())
    crossed = room.copy()
    crossed[[4000, 4001]] = crossed[[4001, 4000]]  # a bow tie: edges 3999 and 4001 cross
    with pytest.raises(ValueError, match=r"a simple polygon \(edges 3999 and 4001 cross\)"):
        wfjax.CourseConfig(preset="custom", polygon=crossed.tolist())
