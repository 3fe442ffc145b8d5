"""wfjax.margins against python-control (its own ZOH discretisation and margins) and closed forms."""

import dataclasses
import math
import warnings

import chex
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import wfjax
from wfjax import diagnostics, margins

control = pytest.importorskip("control", reason="the margin tests compare with python-control (test extra)")

MODEL = margins.loop_model(wfjax.TuneConfig())
TUNED = (0.37109, 0.09646, 0.28046)  # the default tune's result: 21 deg
GAIN_SETS = np.array([TUNED, (0.3, 0.0, 0.3), (0.92, 0.086, 0.676), (0.15, 0.03, 0.25), (2.0, 0.5, 1.5)])


def reference_loop(gains, model):
    """L(z) built by python-control: c2d of the plant (v + x_s s) / (s^2 (tau s + 1)) by ZOH,
    times the exported discrete PID law and z^-latency."""
    t = model.dt
    s = control.tf("s")
    plant = control.c2d((model.speed + model.sensor_x * s) / (s**2 * (model.motor_tau * s + 1)), t, "zoh")
    z = control.tf([1, 0], [1], t)
    kp, ki, kd = gains
    b = t / (model.derivative_filter + t)
    law = kp + ki * t * z / (z - 1) + kd * b * (z - 1) / (t * (z - (1 - b)))
    loop = law * plant
    for _ in range(model.latency):
        loop = loop / z
    return loop


def reference_margins(gains, model):
    """(phase margin deg, its crossover, upper gain margin dB, lower gain margin dB) from
    python-control's stability_margins (all crossings)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, _, wpc, wgc, _ = control.stability_margins(reference_loop(gains, model), returnall=True)
    keep = np.asarray(wpc) > margins.LOW_FREQUENCY  # wfjax's grid starts there
    levels = 20 * np.log10(np.asarray(gm)[keep])
    worst = int(np.argmin(pm))
    upper = levels[levels > 0].min() if np.any(levels > 0) else math.inf
    lower = levels[levels <= 0].max() if np.any(levels <= 0) else -math.inf
    return pm[worst], wgc[worst], upper, lower


@pytest.mark.parametrize("latency", [0, 1, 2])
@pytest.mark.parametrize("sensor_x", [0.0, 4.0])
def test_margins_match_python_control(latency, sensor_x):
    model = MODEL._replace(latency=latency, sensor_x=sensor_x)
    got = margins.margins(GAIN_SETS.astype(np.float32), model)
    chex.assert_shape(list(got), (len(GAIN_SETS),))
    # the host's NumPy float64 run of the same code (a result's diagnostics) agrees
    chex.assert_trees_all_close(margins.margins_numpy(GAIN_SETS, model), got, rtol=1e-4, atol=1e-3)
    for k, gains in enumerate(GAIN_SETS):
        pm, wgc, upper, lower = reference_margins(gains, model)
        assert float(got.phase_margin[k]) == pytest.approx(pm, abs=0.02), (k, gains)
        assert float(got.crossover[k]) == pytest.approx(wgc, rel=1e-4)
        assert float(got.delay_margin[k]) == pytest.approx(max(math.radians(pm), 0) / wgc, rel=1e-3, abs=1e-5)
        assert float(got.gain_margin[k]) == pytest.approx(upper, abs=0.02)
        assert float(got.lower_gain_margin[k]) == pytest.approx(lower, abs=0.02)


@given(
    kp=st.floats(0.02, 3.0), ki=st.floats(0.0, 1.0), kd=st.floats(0.0, 2.0),
    tau=st.one_of(st.just(0.0), st.floats(1e-3, 0.2)), latency=st.integers(0, 3),
)  # fmt: skip
def test_closed_loop_stability_matches_python_control_poles(kp, ki, kd, tau, latency):
    model = MODEL._replace(motor_tau=tau, latency=latency)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        poles = control.feedback(
            control.minreal(reference_loop((kp, ki, kd), model), verbose=False), 1
        ).poles()
    radius = np.max(np.abs(poles))
    if abs(radius - 1.0) > 1e-6:  # leave the marginal cases
        assert margins.closed_loop_stable((kp, ki, kd), model) == (radius < 1.0)


def test_a_pure_delay_lowers_the_phase_margin_by_crossover_times_delay():
    # Closed form: z^-n keeps |L| (so the crossover) and subtracts n T w_c rad of phase.
    base = margins.margins(np.array([TUNED], np.float32), MODEL)
    for periods in (1, 2):
        late = margins.margins(np.array([TUNED], np.float32), MODEL._replace(latency=periods))
        assert float(late.crossover[0]) == pytest.approx(float(base.crossover[0]), rel=1e-5)
        shift = math.degrees(periods * MODEL.dt * float(base.crossover[0]))
        assert float(late.phase_margin[0]) == pytest.approx(float(base.phase_margin[0]) - shift, abs=1e-3)
        left = max(float(base.delay_margin[0]) - periods * MODEL.dt, 0.0)  # 0 once unstable
        assert float(late.delay_margin[0]) == pytest.approx(left, abs=1e-5)


def test_bad_gains_and_no_crossing_are_defined_values():
    got = margins.margins(np.array([[np.nan, 0.1, 0.1], [1e-9, 0.0, 0.0]], np.float32), MODEL)
    assert float(got.phase_margin[0]) == -math.inf and float(got.delay_margin[0]) == 0.0
    assert not np.any(np.isnan(np.asarray(list(got))))
    # a gain so small that |L| < 1 over the whole grid: no gain crossover
    assert float(got.phase_margin[1]) == math.inf


@pytest.mark.parametrize("latency", [0, 2])
def test_a_loop_gain_above_one_up_to_nyquist_has_no_phase_or_delay_margin(latency):
    # log-uniform gains far past the default box (0-1): many loops never bring |L| down to 1
    model = MODEL._replace(latency=latency)
    gains = np.exp(np.random.default_rng(5).uniform(math.log(1e-3), math.log(1e4), (300, 3)))
    got = margins.margins(gains.astype(np.float32), model)
    unbounded = np.isneginf(np.asarray(got.phase_margin))
    assert unbounded.sum() > 50
    np.testing.assert_array_equal(np.isneginf(margins.margins_numpy(gains, model).phase_margin), unbounded)
    assert np.all(np.asarray(got.delay_margin)[unbounded] == 0.0)
    assert np.all(np.isinf(np.asarray(got.crossover)[unbounded]))
    # python-control's loop: |L| > 1 on a fine grid up to Nyquist, and the closed loop unstable
    w = np.geomspace(margins.LOW_FREQUENCY, math.pi / model.dt, 4000)
    for g in gains[unbounded][:10]:
        loop = reference_loop(g, model)
        assert np.all(np.abs(loop(np.exp(1j * w * model.dt))) > 1.0), g
        assert np.max(np.abs(control.poles(control.feedback(loop, 1)))) > 1.0, g
    # and the loops with a gain crossover keep python-control's phase margin
    for g in gains[~unbounded][:10]:
        k = int(np.flatnonzero((gains == g).all(axis=1))[0])
        assert float(got.phase_margin[k]) == pytest.approx(reference_margins(g, model)[0], abs=0.05), g


def test_every_tune_reports_its_margins_and_warns_below_the_floor():
    cfg = wfjax.TuneConfig()
    d = diagnostics.diagnose(TUNED, 7.27, np.full(8, 7.27), {"straight_steps": 0}, cfg)
    pm, _, upper, lower = reference_margins(np.float32(TUNED), margins.loop_model(cfg))
    assert d["phase_margin"] == pytest.approx(pm, abs=0.02) and d["closed_loop_stable"]
    assert d["gain_margin"] == pytest.approx(upper, abs=0.02) and d["lower_gain_margin"] == pytest.approx(
        lower, abs=0.02
    )
    assert any(w.startswith("phase margin 21.0 deg (< 30)") for w in d["warnings"])
    assert any(w.startswith("delay margin 69 ms (< 2 control periods = 100 ms)") for w in d["warnings"])
    late = dataclasses.replace(cfg, controller=wfjax.ControllerConfig(latency=0.1))
    d = diagnostics.diagnose(TUNED, 7.27, np.full(8, 7.27), {"straight_steps": 0}, late)
    assert not d["closed_loop_stable"] and "unstable" in d["warnings"][0]


def test_a_footprint_inside_the_wheels_is_reported():
    old = dataclasses.replace(wfjax.TuneConfig(), robot=wfjax.RobotConfig(body_radius=6.0))  # older results
    d = diagnostics.diagnose(TUNED, 7.27, np.full(8, 7.27), {"straight_steps": 0}, old)
    assert d["warnings"][0] == (
        "robot.body_radius = 6 cm is inside the wheels' reach (6.10 cm): "
        "collisions are checked for a disc the wheels stick out of"
    )
    d = diagnostics.diagnose(TUNED, 7.27, np.full(8, 7.27), {"straight_steps": 0}, wfjax.TuneConfig())
    assert not any("reach" in w for w in d["warnings"])


@pytest.mark.parametrize("latency", [0, 1])
def test_a_candidates_margins_are_the_same_bits_in_any_batch(latency):
    # Each device computes the margins of its own block of candidates (Objective.fitness): a
    # candidate's margins, and so its penalty, must not depend on the block it lands in
    # (vector lanes, the scalar remainder, the block size): one candidate, one vector of 8,
    # a vector and a remainder, a device's block of 50 on two devices (each size a compile).
    model = MODEL._replace(latency=latency)
    pool = np.random.default_rng(3).uniform(0.0, 2.0, (64, 3)).astype(np.float32)
    whole = margins.margins(pool, model)
    for size in (1, 8, 13, 26):
        for start in range(0, 64 - size + 1, 11):
            part = margins.margins(pool[start : start + size], model)
            for field, a, b in zip(margins.Margins._fields, whole, part, strict=True):
                where = f"{field}, {size} from {start}"
                inside = np.asarray(a)[start : start + size]
                np.testing.assert_array_equal(inside, np.asarray(b), err_msg=where)


@pytest.mark.parametrize("x64", [False, True])
@pytest.mark.parametrize("latency", [0, 2])
def test_the_first_stage_in_a_loop_body_gives_the_margins_bits(x64, latency):
    # evaluate computes the margins' first stage with the rollouts in a loop of one trip
    # (Objective.one_call: xla.one_function, which with wfjax's settings compiles it with
    # XLA's older emitters) and the rest outside: the margins must be the bits of one call.
    # The stage is real arithmetic; the refinement's complex arithmetic would not be (its
    # products round otherwise there), which is why it stays outside.
    import jax

    from wfjax import xla

    model = MODEL._replace(latency=latency)
    dtype = np.float64 if x64 else np.float32
    pool = np.random.default_rng(8).uniform(0.0, 3.0, (96, 3))
    pool[:4] = [TUNED, (0.0, 0.0, 0.0), (np.nan, 1.0, 1.0), (1e30, 0.0, 1.0)]
    with jax.enable_x64(x64):
        gains = jax.numpy.asarray(pool.astype(dtype))
        whole = jax.jit(lambda g: margins.margins(g, model))(gains)
        first_stage = jax.jit(lambda g: xla.one_function(lambda h: margins.crossing_brackets(h, model), g))
        brackets = first_stage(gains)
        split = jax.jit(lambda g, b: margins.margins(g, model, b))(gains, brackets)
    # with wfjax's settings on (the suite) the loop is the hoisted kernel; off (the core run
    # of .ci/run) it is the plain stage: the split must give one call's bits either way
    chex.assert_trees_all_equal(whole, split)


def _basis_as_written(model, omega):
    """The loop's basis in its textbook form (jnp): e^{jw/2} as a complex exponential and the
    latency's factor z^-latency always multiplied in, even when it is 1 - 0j."""
    import jax.numpy as jnp

    w = omega * model.dt
    half = jnp.exp(0.5j * w)
    z = half * half
    z_minus_1 = 2j * jnp.sin(0.5 * w) * half
    z_plus_1 = 2.0 * jnp.cos(0.5 * w) * half
    t, tau = model.dt, model.motor_tau
    p = jnp.where(tau > 0, jnp.exp(-t / jnp.where(tau > 0, tau, 1.0)), 0.0)
    b = t / (model.derivative_filter + t)
    a = 1.0 - b
    g2 = t * t * z_plus_1 / (2.0 * z_minus_1**2) - tau * t / z_minus_1 + tau * tau * (1.0 - p) / (z - p)
    g1 = t / z_minus_1 - tau * (1.0 - p) / (z - p)
    proportional = (model.speed * g2 + model.sensor_x * g1) * jnp.exp(-1j * model.latency * w)
    return proportional, proportional * (t * z / z_minus_1), proportional * (b * z_minus_1 / (t * (z - a)))


@pytest.mark.parametrize("x64", [False, True])
@pytest.mark.parametrize("latency", [0, 2])
def test_the_compiled_basis_has_the_bits_of_its_textbook_form(x64, latency):
    # margins.basis builds e^{jw/2} from the cosine and sine it needs anyway and skips the
    # factor 1 - 0j without latency: the very bits of the textbook form, compiled alike (the
    # model's numbers traced, as margins.margins passes them)
    import jax

    model = MODEL._replace(latency=latency, sensor_x=1.5)
    with jax.enable_x64(x64):
        dtype = np.float64 if x64 else np.float32
        numbers = jax.numpy.asarray(model[:5], dtype)
        omega = np.exp(np.random.default_rng(5).uniform(math.log(1e-2), math.log(math.pi / model.dt), 5000))
        omega = jax.numpy.asarray(omega.astype(dtype))

        def compiled(basis):
            return jax.jit(lambda w, n: basis(margins.LoopModel(*n, latency), w))(omega, numbers)

        got, want = compiled(margins.basis), compiled(_basis_as_written)
        for name, a, b in zip("PID", got, want, strict=True):
            np.testing.assert_array_equal(np.asarray(a).view(dtype), np.asarray(b).view(dtype), err_msg=name)


@pytest.mark.parametrize("latency", [0, 1])
def test_the_margins_gradient_is_the_crossings_own(latency):
    # margins' refinement has the derivative of the crossing it finds (implicit function
    # theorem), not of its steps: every margin's gradient equals central finite differences
    # of the margins in float64; an absent crossing (here no lower gain margin) gives 0, not NaN
    import jax

    model = MODEL._replace(latency=latency)
    with jax.enable_x64(True):
        for gains in ((0.3, 0.01, 0.3), (0.1, 0.0, 0.2), (0.05, 0.001, 0.5)):
            g = jax.numpy.asarray([gains], np.float64)
            for name in margins.Margins._fields:

                def margin(g, name=name):
                    return getattr(margins.margins(g, model), name)[0]

                value, grad = float(margin(g)), np.asarray(jax.grad(margin)(g))[0]
                if not np.isfinite(value):
                    assert np.all(grad == 0.0), (gains, name)
                    continue
                h = 1e-6 * np.eye(3)
                fd = [(float(margin(g + h[i])) - float(margin(g - h[i]))) / 2e-6 for i in range(3)]
                np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-6, err_msg=f"{gains} {name}")


def test_the_margins_gradient_in_the_robots_numbers():
    # the crossing's derivative in the model's numbers too (wfjax passes them as constants,
    # of zero tangent): d phase margin / d speed and d motor_tau against central differences
    # of the margins of the changed robot, in float64
    import jax

    gains = np.array([[0.3, 0.01, 0.3]])
    with jax.enable_x64(True):
        grid, table = (jax.numpy.asarray(a) for a in margins._grid(MODEL))

        def phase(numbers):
            return margins._jitted(jax.numpy.asarray(gains), numbers, 0, grid, table).phase_margin[0]

        grad = np.asarray(jax.grad(phase)(jax.numpy.asarray(MODEL[:5], np.float64)))
        for index, name in ((0, "speed"), (1, "motor_tau")):
            h = 1e-6 * MODEL[index]
            robots = [MODEL._replace(**{name: MODEL[index] + s}) for s in (h, -h)]
            moved = [margins.margins_numpy(gains, robot) for robot in robots]
            fd = (moved[0].phase_margin[0] - moved[1].phase_margin[0]) / (2 * h)
            np.testing.assert_allclose(grad[index], fd, rtol=1e-5, err_msg=name)
