"""The rollout and evaluate against the NumPy reference, closed forms and orderings."""

import dataclasses
import importlib
import math

import chex
import jax
import numpy as np
import pytest
import reference  # tests/reference.py
from conftest import GOOD_GAINS

import wfjax
from wfjax import objective, xla
from wfjax.sim.layout import LANES, SEQUENTIAL_BYTES, block_size

# the robot alone, without the default [requirements]' penalty (tests/test_requirements.py tests it)
UNCONSTRAINED = wfjax.RequirementsConfig.none()

DEFAULT = wfjax.TuneConfig(requirements=UNCONSTRAINED)
# In the middle of the 200 x 150 cm room with a 50 cm sensor: every ray misses.
LOST = dataclasses.replace(
    DEFAULT,
    course=wfjax.CourseConfig(preset="rectangle", start=(100.0, 75.0, 0.0)),
    sensor=wfjax.SensorConfig(max_range=50.0),
)


def with_sim(cfg=DEFAULT, **kwargs):
    return dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, **kwargs))


def test_good_gains_follow_a_full_lap_without_collision():
    tr = wfjax.simulate(GOOD_GAINS, with_sim(steps=1000))  # 1000 cm driven, an 800 cm loop
    s = tr.summary
    loop = float(np.linalg.norm(tr.walls[:, 1] - tr.walls[:, 0], axis=1).sum())
    assert not s["crashed"] and s["lost_steps"] == 0
    assert s["progress"] >= loop  # more than one lap: all five inner corners and the outer one
    # progress never exceeds the distance driven (the closest wall point jumps at inner corners)
    assert s["progress"] <= np.hypot(np.diff(tr.x), np.diff(tr.y)).sum() + 1.0
    assert not tr.crashed.any()
    assert tr.wall_distance.min() > DEFAULT.robot.body_radius
    # No failure: the fitness is exactly the objective, the paper's eq. (18), plus the effort.
    w = DEFAULT.simulation.effort_weight
    assert s["fitness"] == pytest.approx(s["objective"] + w * s["effort"], rel=1e-6)
    assert s["objective"] == pytest.approx(np.mean(tr.error**2), rel=1e-5)
    assert s["effort"] == pytest.approx(np.mean(tr.u**2), rel=1e-5)


@pytest.mark.parametrize("preset", ["straight", "rectangle", "l_room", "corridor"])
def test_good_gains_follow_every_preset(preset):
    cfg = dataclasses.replace(DEFAULT, course=wfjax.CourseConfig(preset=preset))
    s = wfjax.simulate(GOOD_GAINS, cfg).summary
    assert not s["crashed"] and s["lost_steps"] == 0
    assert s["progress"] > 0.9 * cfg.robot.speed * cfg.simulation.duration


@pytest.mark.parametrize(
    "preset,gains,objective",
    [
        ("l_room", GOOD_GAINS, "mse"),
        ("l_room", (0.05, 0.02, 0.1), "iae"),
        ("rectangle", (0.5, 0.05, 0.4), "itae"),
        ("corridor", (0.2, 0.0, 0.3), "rmse"),
        ("l_room", (0.0, 0.0, 0.0), "mse"),  # drives straight into the first corner: a crash
        ("lost", (0.05, 0.0, 0.0), "mse"),  # sees no wall, circles in the middle of the room
    ],
)
def test_rollout_matches_numpy_reference(preset, gains, objective):
    cfg = LOST if preset == "lost" else dataclasses.replace(DEFAULT, course=wfjax.CourseConfig(preset=preset))
    # Four plant sub-steps shrink the lag's quadrature error (order h^5) 1000-fold, so the
    # comparison checks the code, not the quadrature, even where corners amplify differences.
    cfg = with_sim(cfg, objective=objective, precision="float64", steps=400, substeps=4)
    want = reference.rollout(gains, cfg)
    got = wfjax.simulate(gains, cfg).summary
    for key in ("fitness", "objective", "effort", "true_mse", "progress"):
        assert got[key] == pytest.approx(want[key], rel=1e-6, abs=1e-6), key
    for key in ("crashed", "crash_step", "lost_steps"):
        assert got[key] == want[key], key


@pytest.mark.parametrize(
    "integrator,motor_tau,dt,gains",
    [
        ("euler", 0.0, 0.05, GOOD_GAINS),  # the Euler model (report.reproduce.euler_model)
        ("exact", 0.0, 0.05, (0.5, 0.05, 0.4)),  # ideal wheels, exact arcs
        ("exact", 0.2, 0.1, (0.3, 0.02, 0.5)),  # a slow motor
        ("exact", 0.05, 0.6, (0.3, 0.0, 0.3)),  # 0.6 s period: 4 plant sub-steps, a crash
    ],
)
def test_models_match_numpy_reference(integrator, motor_tau, dt, gains):
    cfg = dataclasses.replace(DEFAULT, robot=wfjax.RobotConfig(motor_tau=motor_tau))
    cfg = with_sim(cfg, integrator=integrator, dt=dt, precision="float64", steps=int(20 / dt), substeps=4)
    want = reference.rollout(gains, cfg)
    got = wfjax.simulate(gains, cfg).summary
    for key in ("fitness", "objective", "true_mse", "progress"):
        assert got[key] == pytest.approx(want[key], rel=1e-6, abs=1e-6), key
    for key in ("crashed", "crash_step", "lost_steps"):
        assert got[key] == want[key], key


def test_reference_cases_exercise_the_penalties():
    cfg = with_sim(precision="float64", steps=400)
    crash = reference.rollout((0.0, 0.0, 0.0), cfg)
    lost = reference.rollout((0.05, 0.0, 0.0), with_sim(LOST, precision="float64", steps=400))
    assert crash["crashed"] and crash["fitness"] > crash["objective"]
    assert lost["lost_steps"] == 400 and not lost["crashed"]
    w = cfg.simulation.effort_weight  # full stall, and the effort of circling
    assert lost["fitness"] == pytest.approx(lost["objective"] + w * lost["effort"] + (50.0 - 20.0) ** 2)


def test_batch_equals_singles_bit_identical_and_no_recompile():
    rng = np.random.default_rng(0)
    gains = rng.uniform(0.0, 1.0, size=(16, 3)).astype(np.float32)
    batch = np.asarray(wfjax.evaluate(gains, DEFAULT))
    singles = np.array([np.asarray(wfjax.evaluate(g, DEFAULT))[0] for g in gains])
    chex.assert_shape(batch, (16,))
    np.testing.assert_array_equal(batch, singles)
    np.testing.assert_array_equal(batch[:3], np.asarray(wfjax.evaluate(gains[:3], DEFAULT)))
    np.testing.assert_array_equal(batch, np.asarray(wfjax.evaluate(gains, DEFAULT)))
    compiled = objective.fitness._cache_size()
    wfjax.evaluate(gains * 0.5, DEFAULT)
    wfjax.evaluate(gains + 0.1, dataclasses.replace(DEFAULT, seed=3))
    assert objective.fitness._cache_size() == compiled


@pytest.mark.parametrize("preset", ["l_room", "corridor"])
def test_the_recorded_path_is_the_scored_path_bit_for_bit(preset):
    # simulate (the trajectory program, one robot) and summarize (the scoring call, a batch)
    # must agree exactly, or the path a user plots is not the one that was scored: random
    # gains, some of which graze corners, where a last-bit difference becomes another path.
    cfg = dataclasses.replace(DEFAULT, course=wfjax.CourseConfig(preset=preset))
    gains = np.random.default_rng(11).uniform(0.0, 1.0, (10, 3))
    scored = wfjax.summarize(gains, cfg)
    for k, g in enumerate(gains):
        recorded = wfjax.simulate(g, cfg).summary
        for field in ("fitness", "progress", "heading_rms", "clamp_fraction"):
            assert np.float32(recorded[field]) == np.asarray(getattr(scored, field))[k], (g, field)


@pytest.mark.parametrize("sim", [{}, {"integrator": "euler", "substeps": 3, "objective": "itae"}])
def test_rollouts_is_vmap_of_rollout_bit_identically(sim):
    # rollouts traces the step once under vmap inside the scan; vmap(rollout) batches a scan.
    cfg = with_sim(**sim)
    params, static = wfjax.sim.sim_params(cfg)
    gains = np.random.default_rng(2).uniform(0.0, 1.0, (12, 3)).astype(np.float32)
    gains[3] = np.nan  # an invalid candidate in the batch
    # The course goes in as an argument, as wfjax passes it: a course compiled in as constants
    # is folded by XLA into each form's arithmetic differently.
    want = jax.jit(jax.vmap(lambda g, p: wfjax.sim.rollout(g, p, static), (0, None)))(gains, params)
    got = jax.jit(lambda g, p: wfjax.sim.rollouts(g, p, static))(gains, params)
    chex.assert_trees_all_equal(got, want)
    chex.assert_shape(got.fitness, (12,))


def test_block_size_keeps_each_carried_value_within_the_sequential_limit():
    assert [block_size(n, np.float32) for n in (1, 25, 128)] == [8, 32, 128]  # one block of whole vectors
    assert [block_size(n, np.float32) for n in (129, 300, 500, 1000)] == [72, 104, 128, 128]
    assert [block_size(n, np.float64) for n in (64, 65, 500)] == [64, 40, 64]
    for n in range(1, 2000, 37):
        b = block_size(n, np.float32)
        assert b % LANES == 0 and b * 4 <= SEQUENTIAL_BYTES
        assert -(-n // b) == -(-n // 128)  # no more blocks than needed


@pytest.mark.parametrize(
    "sim, noise, tau",
    [
        ({}, 0.0, None),
        ({"integrator": "euler", "substeps": 3, "objective": "itae"}, 0.0, 0.0),
        ({}, 1.0, None),
        ({"precision": "float64"}, 0.0, None),
    ],
)
def test_a_batch_in_blocks_gives_the_bits_of_small_batches(sim, noise, tau):
    # Past block_size the candidates run in blocks, with the ray cast unrolled in a conditional
    # (without noise): every Summary field must equal that of batches small enough for one block.
    cfg = dataclasses.replace(with_sim(**sim), sensor=dataclasses.replace(DEFAULT.sensor, noise_std=noise))
    if tau is not None:
        cfg = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot, motor_tau=tau))
    dtype = np.float64 if cfg.simulation.precision == "float64" else np.float32
    n = 200
    with objective.precision_scope(cfg):
        params, static = wfjax.sim.sim_params(cfg, dtype)
        assert block_size(n, dtype) < n
        gains = np.random.default_rng(5).uniform(0.0, 1.2, (n, 3)).astype(dtype)
        gains[7] = np.nan  # an invalid candidate in a block
        key = jax.random.key(4)
        score = jax.jit(lambda g, p: wfjax.sim.rollouts(g, p, static, key))
        whole = score(gains, params)
        parts = [score(gains[i : i + 40], params) for i in range(0, n, 40)]
    chex.assert_trees_all_equal(whole, jax.tree_util.tree_map(lambda *a: np.concatenate(a), *parts))
    chex.assert_shape(whole.fitness, (n,))


@pytest.mark.xla  # the hoisting of each loop is xla.SMALL_LOOP_OPTION's
def test_blocks_keep_the_ray_cast_in_a_conditional_and_each_loop_is_one_function():
    # Blocks unroll the ray cast in a conditional: XLA keeps a conditional's result in memory;
    # were it folded away, the unrolled cast would be recomputed in each of its consumers
    # (measured 3.5x slower). A noisy sensor needs the ranges of every ray, so it keeps the
    # reduction form, as a batch of one block does. Every rollout loop is hoisted
    # into one compiled function (wfjax.xla.SMALL_LOOP_BYTES): were it not, each step
    # would pay some 30 kernel launches.
    params, static = wfjax.sim.sim_params(DEFAULT)
    noisy = wfjax.sim.sim_params(
        dataclasses.replace(DEFAULT, sensor=dataclasses.replace(DEFAULT.sensor, noise_std=1.0))
    )
    gains = np.zeros((300, 3), np.float32)

    def text(g, p, s):
        return (
            jax.jit(lambda g, p: wfjax.sim.rollouts(g, p, s, jax.random.key(0)))
            .lower(g, p)
            .compile()
            .as_text()
        )

    small, blocked, with_noise = (
        text(gains[:25], params, static),
        text(gains, params, static),
        text(gains, *noisy),
    )
    # The plant keeps each small turn's cosine and sine in a conditional too (one per Gauss node
    # and one for the step's turn: Layout.kept); only the blocks add the cast's and the wall
    # terms' (wall_terms: every wall's distance and arc position, read by the step's geometry).
    conditionals = [program.count(" conditional(") for program in (small, blocked, with_noise)]
    assert conditionals == [conditionals[0], conditionals[0] + 2, conditionals[0]] and conditionals[0] >= 4
    for program, loops in ((small, 1), (blocked, 2), (with_noise, 2)):
        assert program.count('xla_cpu_small_call="true"') >= loops  # threefry adds its own


@pytest.mark.parametrize(
    "sim, n",
    [
        ({}, 1),
        ({}, 50),
        ({"precision": "float64"}, 25),
        ({"integrator": "euler", "substeps": 3, "objective": "itae"}, 9),
    ],
)
def test_the_optimisers_unrolled_cast_gives_the_bits_of_the_reduction(sim, n):
    # The optimisers' calls compile the ray cast unrolled in a batch of one block too
    # (Layout.unrolled_cast), evaluate keeps the reduction: every field must agree.
    cfg = with_sim(**sim)
    dtype = np.float64 if cfg.simulation.precision == "float64" else np.float32
    with objective.precision_scope(cfg):
        params, static = wfjax.sim.sim_params(cfg, dtype)
        gains = np.random.default_rng(n).uniform(0.0, 1.2, (n, 3)).astype(dtype)
        if n > 1:
            gains[n // 2] = np.nan
        runs, conditionals = {}, {}
        for unrolled in (False, True):
            layout = wfjax.sim.layout.choose(unrolled_cast=unrolled)
            run = lambda g, p, lay=layout: wfjax.sim.rollouts(g, p, static, None, lay)  # noqa: E731
            compiled = jax.jit(run).lower(gains, params).compile()
            conditionals[unrolled] = compiled.as_text().count(" conditional(")
            runs[unrolled] = compiled(gains, params)
    # the switch takes effect: the cast's conditional and the wall terms', and without small
    # turns (euler) the heading's cosine and sine kept in one too
    assert conditionals[True] == conditionals[False] + (2 if static.small_turns else 3)
    chex.assert_trees_all_equal(runs[True], runs[False])


def test_tune_unrolls_the_cast_unless_its_optimiser_uses_the_gradient():
    obj, _ = objective.from_config(DEFAULT, unrolled_cast=True)
    assert obj.layout.unrolled_cast and not objective.from_config(DEFAULT)[0].layout.unrolled_cast
    robust = dataclasses.replace(DEFAULT, robust=dataclasses.replace(DEFAULT.robust, samples=2))
    assert objective.from_config(robust, unrolled_cast=True)[0].layout.unrolled_cast
    # gradients at an exact tie of two walls differ between the two forms: not for adam
    assert wfjax.plan.plan(DEFAULT).unrolled_cast
    assert not wfjax.plan.plan(dataclasses.replace(DEFAULT, optimizer="aca+adam")).unrolled_cast


def test_the_layout_is_chosen_once_and_the_physics_reads_no_backend(monkeypatch):
    # wfjax.sim.layout.choose reads the backend when an objective is built; tracing the
    # rollouts with a given Layout must not read it again (the model is apart from its layout).
    params, static = wfjax.sim.sim_params(DEFAULT)
    layout = wfjax.sim.layout.choose(unrolled_cast=True)
    assert layout == wfjax.sim.Layout(cpu=True, unrolled_cast=True)  # the suite runs on a CPU
    gains = np.random.default_rng(4).uniform(0.0, 1.0, (20, 3)).astype(np.float32)
    want = jax.jit(lambda g, p: wfjax.sim.rollouts(g, p, static, None, layout))(gains, params)

    def unread():
        raise AssertionError("the backend was read at trace time")

    monkeypatch.setattr(jax, "default_backend", unread)
    got = jax.jit(lambda g, p: wfjax.sim.rollouts(g, p, static, None, layout))(gains, params)
    single = jax.jit(jax.vmap(lambda g, p: wfjax.sim.rollout(g, p, static, layout=layout), (0, None)))
    chex.assert_trees_all_equal(got, want)
    chex.assert_trees_all_equal(single(gains, params), want)  # each robot alone: the same bits
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert wfjax.sim.layout.choose(unrolled_cast=True) == wfjax.sim.Layout()  # plain off the CPU
    assert wfjax.sim.Layout().kept(0, np.cos) is np.cos  # the plain layout leaves fn as it is


def test_blocks_are_for_the_cpu_only(monkeypatch):
    # A GPU runs a batch whole (blocks one after another would serialise it).
    params, static = wfjax.sim.sim_params(DEFAULT)
    gains = np.random.default_rng(3).uniform(0.0, 1.0, (300, 3)).astype(np.float32)
    want = jax.jit(lambda g, p: wfjax.sim.rollouts(g, p, static))(gains, params)
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    whole = jax.jit(lambda g, p: wfjax.sim.rollouts(g, p, static)).lower(gains, params).compile()
    assert " conditional(" not in whole.as_text() and " while(" in whole.as_text()
    chex.assert_trees_all_equal(whole(gains, params), want)


@pytest.mark.parametrize(
    "sim, n",
    [
        ({}, 1),
        ({}, 34),
        ({"precision": "float64"}, 9),
        ({"integrator": "euler", "substeps": 3, "objective": "itae", "noise_std": 1.0}, 9),
    ],
)
@pytest.mark.xla
def test_final_summaries_compile_gives_the_bits_of_the_default_compile(sim, n):
    # A result's final summaries are compiled with XLA's older loop emitters
    # (xla.one_shot_options: half the compile); they must not change a bit.
    assert xla.one_shot_options(), "on CPU the final summaries use other compile options"
    sim = dict(sim)
    noise = sim.pop("noise_std", 0.0)
    cfg = dataclasses.replace(with_sim(**sim), sensor=dataclasses.replace(DEFAULT.sensor, noise_std=noise))
    gains = np.random.default_rng(n).uniform(0.0, 1.0, (n, 3))
    with objective.precision_scope(cfg):
        obj, (params, key) = objective.nominal(cfg, batch=n)
        batch = jax.numpy.asarray(gains, cfg.simulation.precision)
        plain = jax.jit(objective.summaries, static_argnames=("static",))
        chex.assert_trees_all_equal(
            objective.compiled_summaries(batch, params, obj.static, key),
            plain(batch, params, obj.static, key),
        )


def test_no_retrace_for_new_values_of_the_traced_parameters():
    # Speed, setpoint, walls' coordinates ... are traced: changing them does not retrace.
    params, static = wfjax.sim.sim_params(DEFAULT)

    def batch(gains, p):
        return jax.vmap(lambda g: wfjax.sim.rollout(g, p, static).fitness)(gains)

    chex.clear_trace_counter()
    fn = jax.jit(chex.assert_max_traces(batch, n=1))
    fn(np.zeros((4, 3), np.float32), params)
    bigger_l = 1.5 * DEFAULT.course.walls[:, 0, :]  # six walls again, other coordinates
    faster = dataclasses.replace(
        DEFAULT,
        robot=wfjax.RobotConfig(speed=25.0),
        course=wfjax.CourseConfig(preset="custom", polygon=bigger_l),
    )
    fn(np.ones((4, 3), np.float32), wfjax.sim.sim_params(faster)[0])


def straight_at_wall(distance):
    course = wfjax.CourseConfig(preset="straight", start=(0.0, distance, -math.pi / 2))
    return dataclasses.replace(DEFAULT, course=course)


def test_crashing_later_scores_better():
    zero = np.zeros((1, 3), np.float32)
    results = [wfjax.summarize(zero, straight_at_wall(d)) for d in (20.0, 40.0, 80.0)]
    steps = [int(r.crash_step[0]) for r in results]
    fitness = [float(r.fitness[0]) for r in results]
    assert all(bool(r.crashed[0]) for r in results)
    # 20 cm/s towards the wall, stopping at body_radius = 6 cm: (d - 6) / (20 * 0.05) steps.
    assert steps == [14, 34, 74]
    assert fitness[0] > fitness[1] > fitness[2]


def test_invalid_gains_score_the_worst_and_never_nan():
    gains = np.array(
        [
            [np.nan, 0.1, 0.1],
            [0.1, np.inf, 0.1],
            [0.1, 0.1, -np.inf],
            [1e9, 1e9, 1e9],
            [-1e9, 0.0, 1e9],
            [-0.3, -0.1, -0.2],
            list(GOOD_GAINS),
        ],
        dtype=np.float32,
    )
    fitness = np.asarray(wfjax.evaluate(gains, DEFAULT))
    assert np.all(np.isfinite(fitness))
    m, s, c = DEFAULT.simulation, DEFAULT.sensor, DEFAULT.controller
    c_worst = max(s.max_range - c.setpoint, c.setpoint) ** 2
    worst = (m.crash_weight + m.stall_weight) * c_worst
    np.testing.assert_allclose(fitness[:3], worst, rtol=1e-6)
    # Huge gains saturate the output (bang-bang control): finite, whatever their score.
    assert np.all(fitness[3:6] <= worst)
    assert fitness[5] > fitness[6]  # negative gains steer the wrong way


def test_losing_the_wall_and_stalling_score_worse_than_following():
    good = float(wfjax.evaluate(GOOD_GAINS, DEFAULT)[0])
    lost = wfjax.summarize(np.array([[0.05, 0.0, 0.0]], np.float32), LOST)
    assert int(lost.lost_steps[0]) == DEFAULT.simulation.steps and float(lost.fitness[0]) > 100 * good
    # Far from every wall the robot circles on the spot: no progress, full stall penalty.
    far = wfjax.CourseConfig(preset="custom", polyline=((5000.0, 0.0), (5000.0, 10.0)), start=(0.0, 0.0, 0.0))
    cfg = dataclasses.replace(DEFAULT, course=far)
    s = wfjax.summarize(np.array([[0.05, 0.0, 0.0]], np.float32), cfg)
    c_worst = (100.0 - 20.0) ** 2
    assert abs(float(s.progress[0])) < 1.0
    w = cfg.simulation.effort_weight
    assert float(s.fitness[0]) == pytest.approx(float(s.objective[0] + w * s.effort[0]) + c_worst, rel=1e-5)


def test_objectives_relate_as_documented():
    mse = wfjax.simulate(GOOD_GAINS, DEFAULT)
    rmse = wfjax.simulate(GOOD_GAINS, with_sim(objective="rmse"))
    iae = wfjax.simulate(GOOD_GAINS, with_sim(objective="iae"))
    itae = wfjax.simulate(GOOD_GAINS, with_sim(objective="itae"))
    effort = DEFAULT.simulation.effort_weight * np.mean(mse.u**2)  # the same in all four
    assert rmse.summary["fitness"] == pytest.approx(math.sqrt(mse.summary["fitness"]), rel=1e-6)
    assert iae.summary["fitness"] == pytest.approx(np.mean(np.abs(mse.error)) + effort, rel=1e-5)
    assert itae.summary["fitness"] == pytest.approx(np.mean(mse.t * np.abs(mse.error)) + effort, rel=1e-5)
    paper = wfjax.simulate(GOOD_GAINS, with_sim(effort_weight=0.0))  # eq. (18) alone
    assert paper.summary["fitness"] == paper.summary["objective"]
    assert paper.summary["fitness"] == pytest.approx(np.mean(mse.error**2), rel=1e-5)


def test_trajectory_shapes_and_ground_truth():
    tr = wfjax.simulate(GOOD_GAINS, DEFAULT)
    steps, rays = DEFAULT.simulation.steps, len(DEFAULT.sensor.angles)
    chex.assert_shape([tr.t, tr.x, tr.y, tr.theta, tr.error, tr.wall_distance, tr.crashed], (steps,))
    chex.assert_shape(tr.ranges, (steps, rays))
    np.testing.assert_allclose(tr.error, tr.ranges.min(axis=1) - 20.0, atol=1e-4)
    assert tr.summary["true_mse"] == pytest.approx(np.mean((tr.wall_distance - 20.0) ** 2), rel=1e-4)
    assert tr.x[0] == pytest.approx(DEFAULT.geometry.start[0])


def test_sensor_noise_is_keyed_and_common_to_the_batch():
    noisy = dataclasses.replace(DEFAULT, sensor=wfjax.SensorConfig(noise_std=1.0))
    gains = np.tile(np.asarray(GOOD_GAINS, np.float32), (2, 1))
    a = np.asarray(wfjax.evaluate(gains, noisy, key=jax.random.key(1)))
    b = np.asarray(wfjax.evaluate(gains, noisy, key=jax.random.key(1)))
    c = np.asarray(wfjax.evaluate(gains, noisy, key=jax.random.key(2)))
    np.testing.assert_array_equal(a, b)
    assert a[0] == a[1]  # every candidate sees the same noise
    assert a[0] != c[0]
    clean = float(wfjax.evaluate(GOOD_GAINS, DEFAULT)[0])
    assert a[0] > clean
    tr = wfjax.simulate(GOOD_GAINS, noisy, key=jax.random.key(1))
    assert not np.allclose(tr.ranges, wfjax.simulate(GOOD_GAINS, DEFAULT).ranges)


def test_gain_shape_is_checked():
    with pytest.raises(ValueError, match=r"gains has shape \(2, 2\): must be \(N, 3\)"):
        wfjax.evaluate(np.zeros((2, 2)), DEFAULT)
    with pytest.raises(ValueError, match="simulate takes one gain set"):
        wfjax.simulate(np.zeros((2, 3)), DEFAULT)


@pytest.mark.parametrize("integrator", ["exact", "euler"])
@pytest.mark.parametrize("dt,speed", [(2.0, 20.0), (0.5, 52.5), (2.0, 52.5)])
def test_no_tunnelling_through_walls_at_any_step(integrator, dt, speed):
    # Zero gains drive straight at the rectangle's far wall; with 2 s periods a step moves up
    # to 105 cm, far more than the room's 20 cm of clearance: the robot must still stop at the
    # wall and report the collision, never be found outside the room.
    cfg = dataclasses.replace(
        DEFAULT,
        course=wfjax.CourseConfig(preset="rectangle", start=(100.0, 75.0, 0.3)),
        robot=wfjax.RobotConfig(speed=speed),
        simulation=wfjax.SimulationConfig(dt=dt, steps=40, integrator=integrator, precision="float64"),
    )
    assert wfjax.sim.sim_params(cfg)[1].substeps >= math.ceil(speed * dt / (0.5 * cfg.robot.body_radius))
    tr = wfjax.simulate((0.0, 0.0, 0.0), cfg)
    assert tr.summary["crashed"]
    room = cfg.geometry.walls[:, 0, :]
    inside = [
        wfjax.sim.course.point_in_polygon(np.array([x, y]), room) for x, y in zip(tr.x, tr.y, strict=True)
    ]
    assert all(inside)
    # it stopped within one sub-step of touching: at most half a body radius deeper
    assert tr.wall_distance.min() >= cfg.robot.body_radius - 0.5 * cfg.robot.body_radius - 1e-9
    assert tr.wall_distance.min() <= cfg.robot.body_radius


def test_evaluate_scores_with_the_unrolled_cast_and_the_bits_of_the_reduction(monkeypatch):
    # evaluate takes the optimisers' form of the cast (faster per call); tune's final scores,
    # one call, keep the reduction (shorter compile): both must give the same fitness bits.
    robust = dataclasses.replace(DEFAULT, robust=dataclasses.replace(DEFAULT.robust, samples=2))
    gains = np.random.default_rng(7).uniform(0.0, 1.2, (40, 3))
    gains[5] = np.nan
    seen = []
    fitness = objective.fitness
    monkeypatch.setattr(objective, "fitness", lambda o, b, a: seen.append(o.layout) or fitness(o, b, a))
    for cfg in (DEFAULT, robust, dataclasses.replace(DEFAULT, requirements=wfjax.RequirementsConfig.none())):
        public = wfjax.evaluate(gains, cfg)
        reduction = wfjax.api._score(cfg, gains, None, wfjax.api._fitness_call)
        chex.assert_trees_all_equal(public, reduction)
    assert [layout.unrolled_cast for layout in seen] == [True, False] * 3
    assert [layout.walls is not None for layout in seen] == [True, True, False, False, True, True]


COURSES = {
    "l_room": None,  # the default: two directions, divisions shared
    "pentagon": ((0.0, 0.0), (230.0, 10.0), (260.0, 140.0), (120.0, 210.0), (-20.0, 120.0)),
    "notched": ((0.0, 0.0), (150.0, 0.0), (150.0, 60.0), (100.0, 60.0), (100.0, 100.0), (0.0, 100.0)),
}


@pytest.mark.parametrize("course", list(COURSES))
def test_the_walls_as_constants_give_the_bits_of_the_walls_as_arguments(course):
    # objective.nominal compiles its one course's walls into the ray cast (Layout.walls:
    # sensor.nearest_hit_constant_walls, fewer operations); a robust objective's courses
    # differ, so its walls stay arguments. The same fitness bits, inside the rollout's loop
    # (where LLVM fuses products into multiply-adds: a cast alone can agree where this does
    # not), in one block (as the optimisers' calls have it) and, on the L room, in three.
    cfg = dataclasses.replace(DEFAULT, requirements=wfjax.RequirementsConfig.none())
    if COURSES[course]:
        start = (60.0, 30.0, 0.05) if course == "pentagon" else (50.0, 20.0, 0.0)
        geometry = dataclasses.replace(cfg.course, preset="custom", polygon=COURSES[course], start=start)
        cfg = dataclasses.replace(cfg, course=geometry)
    gains = np.random.default_rng(8).uniform(0.0, 1.5, (300, 3)).astype(np.float32)
    for n in (48, 300) if course == "l_room" else (48,):
        obj, args = objective.nominal(cfg, batch=n, unrolled_cast=True)
        assert obj.layout.walls == wfjax.sim.sensor.constant_walls(args[0].wall_start, args[0].wall_vec)
        assert obj.layout.walls is not None
        plain = obj._replace(layout=obj.layout._replace(walls=None))
        got, want = objective.fitness(obj, gains[:n], args), objective.fitness(plain, gains[:n], args)
        chex.assert_trees_all_equal(got, want)
        assert np.sum(np.asarray(want) < 100.0) > n // 4  # runs that follow the wall, not only crashes
    if course == "l_room":
        robust = dataclasses.replace(cfg, robust=dataclasses.replace(cfg.robust, samples=2))
        assert objective.from_config(robust, unrolled_cast=True)[0].layout.walls is None


def test_a_course_with_a_unit_step_keeps_its_walls_arguments():
    # A wall (199, -1): as a constant XLA simplifies its product with -1 and LLVM fuses the
    # other product instead; the bits change (every run here), so the walls stay arguments.
    cfg = dataclasses.replace(DEFAULT, requirements=wfjax.RequirementsConfig.none())
    polygon = ((0.0, 1.0), (199.0, 0.0), (200.0, 99.0), (101.0, 100.0), (99.0, 200.0), (1.0, 200.0))
    cfg = dataclasses.replace(cfg, course=dataclasses.replace(cfg.course, preset="custom", polygon=polygon))
    obj, args = objective.nominal(cfg, batch=48, unrolled_cast=True)
    assert obj.layout.walls is None
    start, vec = np.asarray(args[0].wall_start), np.asarray(args[0].wall_vec)
    forced = obj._replace(
        layout=obj.layout._replace(walls=tuple(map(tuple, np.hstack([start, vec]).tolist())))
    )
    gains = np.random.default_rng(0).uniform(0.0, 1.5, (48, 3)).astype(np.float32)
    assert np.any(
        np.asarray(objective.fitness(forced, gains, args)) != np.asarray(objective.fitness(obj, gains, args))
    )


@pytest.mark.parametrize("course", ["l_room", "notched", "corridor"])
def test_the_wall_geometry_one_wall_at_a_time_gives_the_bits_of_the_reductions(course, monkeypatch):
    # The step's true wall distance, followed wall (its arc position and direction) and nearest
    # wall end are computed one wall at a time on courses of at most UNROLLED_WALLS walls
    # (vectorised over the batch; the reductions are a scalar loop per candidate on a CPU):
    # every field of the Summary the same bits, progress and the straights' measures included,
    # in the programs wfjax.summarize and the optimisers compile. (Not in every program: with
    # the scenario's parameters folded in as constants, which no wfjax call compiles, 20% of
    # the runs' progress differed in the last bit; the reduction's scalar code rounds otherwise.)
    cfg = DEFAULT
    if course == "notched":
        geometry = dataclasses.replace(
            cfg.course, preset="custom", polygon=COURSES[course], start=(50.0, 20.0, 0.0)
        )
        cfg = dataclasses.replace(cfg, course=geometry)
    elif course == "corridor":
        cfg = dataclasses.replace(cfg, course=wfjax.CourseConfig(preset="corridor"))
    gains = np.random.default_rng(9).uniform(0.0, 1.5, (48, 3)).astype(np.float32)
    gains[3] = np.inf
    obj, args = objective.nominal(cfg, batch=48, unrolled_cast=True)
    physics = importlib.import_module("wfjax.sim.rollout")  # wfjax.sim.rollout is the function
    assert args[0].wall_start.shape[0] <= physics.UNROLLED_WALLS
    plain = objective.nominal(cfg, batch=48)[0].layout  # wfjax.summarize's: the cast's reduction

    def programs():  # fresh jits: traced with the module's UNROLLED_WALLS of the moment
        run = lambda g, a: objective.summaries(g, a[0], obj.static, a[1], plain)  # noqa: E731
        summary = jax.jit(run, compiler_options=xla.one_shot_options())(gains, args)
        fitness = jax.jit(obj.fitness)(gains, args)
        return (summary, fitness), str(jax.make_jaxpr(run)(gains, args)).count("argmin")

    unrolled, argmins = programs()  # the start's followed wall is an argmin: outside the loop
    monkeypatch.setattr(physics, "UNROLLED_WALLS", 0)
    reduced, more = programs()
    assert more > argmins
    chex.assert_trees_all_equal(unrolled, reduced)
    progress = np.asarray(reduced[0].progress)
    assert (progress > 100.0).sum() > 10 and np.asarray(reduced[0].straight_steps)[progress > 100.0].min() > 0


def test_a_kept_value_is_traced_once_and_is_its_functions_value():
    # sim.Layout.kept and xla.one_function need their function's shapes before the construct
    # that traces it (a conditional's fallback, a loop's start): traced_once traces it once.
    import jax.numpy as jnp

    from wfjax.sim.params import Layout, traced_once

    calls = []

    def function():  # a new function each time: JAX caches a function's trace
        def fn(x, y):
            calls.append(1)
            return {"wave": jnp.sin(x) * y, "total": jnp.sum(x)}

        return fn

    x, y = jnp.linspace(0.0, 1.0, 5), jnp.float32(2.0)
    expected = function()(x, y)
    calls.clear()
    replay, shapes = traced_once(function(), x, y)
    assert len(calls) == 1
    chex.assert_trees_all_equal_shapes_and_dtypes(shapes, expected)
    chex.assert_trees_all_equal(replay(x, y), expected)
    calls.clear()
    kept = jax.jit(lambda x, y: Layout(cpu=True).kept(jnp.int32(0), function())(x, y))(x, y)
    assert len(calls) == 1  # once for the conditional and its fallback's shapes
    chex.assert_trees_all_equal(kept, expected)
