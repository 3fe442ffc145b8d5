"""A map made here, tuned end to end by the command line, exported for ROS 2, C and JSON."""

import dataclasses
import json
import shutil
import subprocess

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wfjax
from wfjax import cli, export
from wfjax.results import History, Timing
from wfjax.sim import controller as _controller

yaml = pytest.importorskip("yaml", reason="the export tests read the ROS 2 file with PyYAML (test extra)")
pytest.importorskip("skimage", reason="course.map needs the maps extra (scikit-image)")

import robot_from_export  # noqa: E402
from conftest import GOOD_GAINS  # noqa: E402
from test_maps import L_ROOM, draw, write_map  # noqa: E402

# the robot alone, without the default [requirements]' penalty (tests/test_requirements.py tests it)
UNCONSTRAINED = wfjax.RequirementsConfig.none()


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    """``wfjax tune --config`` on an L room drawn into a map: (result.json path, TuneResult)."""
    folder = tmp_path_factory.mktemp("robot")
    write_map(folder, draw([L_ROOM]))
    (folder / "tune.toml").write_text(
        'generations = 100\n[course]\nmap = "lab.yaml"\nstart = [50.0, 20.0, 0.0]\n'
    )
    code = cli.main(["tune", "--config", str(folder / "tune.toml"), "--out", str(folder / "out")])
    assert code == 0
    path = folder / "out" / "result.json"
    return path, wfjax.TuneResult.from_json(path)


def run(capsys, *argv):
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_a_map_tunes_end_to_end_around_the_room_without_collision(tuned):
    _, result = tuned
    assert result.config.course.preset == "map"
    lap = wfjax.lap_length(result.config)
    assert not result.summary["crashed"]
    # 800 steps drive 800 cm; progress along the followed wall (no more than driven) covers 90%
    # of a lap of the drawn room
    assert result.summary["progress"] >= 0.9 * lap
    assert result.fitness == float(wfjax.evaluate(result.gains, result.config)[0])


def test_ros2_parameters_load_to_the_same_numbers(tuned, capsys, tmp_path):
    path, result = tuned
    code, out, err = run(capsys, "export", path, "--format", "ros2", "--node", "follower")
    assert code == 0, err
    params = yaml.safe_load(out)["follower"]["ros__parameters"]
    # SI by default: a gain per cm is 100 times the gain per m; lengths / 100
    for k, g in zip(("kp", "ki", "kd"), result.gains, strict=True):
        assert params[k] == pytest.approx(g * 100.0, rel=1e-15)
    c = result.config
    assert params["setpoint"] == pytest.approx(c.controller.setpoint / 100)
    assert params["integral_limit"] == pytest.approx(c.controller.integral_limit / 100)
    assert params["control_period"] == c.simulation.dt
    assert params["output_limit"] == c.controller.output_limit
    assert params["derivative_filter"] == c.controller.derivative_filter
    assert params["wheel_base"] == pytest.approx(c.robot.wheel_base / 100)
    assert params["ray_angles"] == list(c.sensor.angles)
    assert params["units"] == "m"
    # --units cm: the numbers wfjax used, exactly
    code, out, _ = run(capsys, "export", path, "--units", "cm", "--out", tmp_path / "p.yaml")
    assert code == 0 and "wrote" in out
    params = yaml.safe_load((tmp_path / "p.yaml").read_text())["wall_follower"]["ros__parameters"]
    assert [params["kp"], params["ki"], params["kd"]] == list(result.gains)
    code, _, err = run(capsys, "export", path, "--out", tmp_path / "p.yaml")
    assert code == 2 and "exists; use --force" in err


def test_si_export_drives_the_same_turn_commands(tuned):
    # The exported law in metres, fed the same errors in metres, gives wfjax's commands (cm).
    _, result = tuned
    p = export.controller(result, "m")
    errors_cm = np.random.default_rng(0).normal(0.0, 8.0, 200)
    integral, derivative, previous = 0.0, 0.0, errors_cm[0] / 100
    c = result.config.controller
    with jax.enable_x64(True):  # wfjax's PID in float64, so that only the units differ
        state = _controller.pid_init(jnp.float64(errors_cm[0]))
        want = []
        for e_cm in errors_cm:
            state, u_want = _controller.pid_step(
                state, e_cm, np.asarray(result.gains), result.config.simulation.dt,
                c.integral_limit, c.output_limit, c.derivative_filter,
            )  # fmt: skip
            want.append(float(u_want))
    for e_cm, u_want in zip(errors_cm, want, strict=True):
        e, t = e_cm / 100, p["control_period"]
        integral = min(max(integral + e * t, -p["integral_limit"]), p["integral_limit"])
        derivative += t / (p["derivative_filter"] + t) * ((e - previous) / t - derivative)
        previous = e
        u = p["kp"] * e + p["ki"] * integral + p["kd"] * derivative
        u = min(max(u, -p["output_limit"]), p["output_limit"])
        assert u == pytest.approx(u_want, rel=1e-9, abs=1e-12)


def result_of(gains, cfg) -> wfjax.TuneResult:
    """A TuneResult of ``gains`` on ``cfg`` as tune would write it (its fitness from evaluate)."""
    gains = tuple(float(g) for g in np.asarray(gains, np.float32))
    fitness = float(wfjax.evaluate(gains, cfg)[0])
    summary = {k: np.asarray(v)[0].item() for k, v in wfjax.summarize(gains, cfg)._asdict().items()}
    one = np.full(cfg.generations, fitness)  # a history as long as the config's run
    history = History(one, one, one, np.tile(gains, (cfg.generations, 1)))
    versions = {"wfjax": "0.1.0", "jax": jax.__version__}
    return wfjax.TuneResult(gains, fitness, history, Timing(0.0, 0.0, 0.0), cfg, summary, versions)


# Latency, an offset sensor and wheels of unequal radii (the export's plant carries them), in
# float64: this course's corners turn float32's rounding into a 0.6-1.4e-3 change of its
# fitness (float64 and the independent robot agree to 1e-4).
NOMINAL = wfjax.TuneConfig(requirements=UNCONSTRAINED)  # GOOD_GAINS' fitness is the robot's, unpenalised
LATE_OFFSET = wfjax.TuneConfig(
    controller=wfjax.ControllerConfig(latency=0.05),
    sensor=wfjax.SensorConfig(origin=(3.0, -4.0)),
    robot=wfjax.RobotConfig(wheel_radius_mismatch=0.01),
    simulation=wfjax.SimulationConfig(precision="float64"),
    requirements=UNCONSTRAINED,
)


@pytest.mark.parametrize("units", ["m", "cm"])
@pytest.mark.parametrize("case", ["default", "latency and sensor origin", "map"])
def test_the_exported_file_alone_drives_the_course_to_wfjax_fitness(tuned, case, units):
    # A robot integrator's NumPy robot (tests/robot_from_export.py, no wfjax inside) reads the
    # JSON and drives the course it describes: wfjax's fitness to 1e-3 (float32 against RK4 in
    # float64), no collision, and the same turn direction (a wrong sign crashes at once).
    if case == "map":
        result = tuned[1]
    else:
        result = result_of(GOOD_GAINS, NOMINAL if case == "default" else LATE_OFFSET)
    assert not result.summary["crashed"]
    exported = json.loads(export.controller_json(result, units))
    scale = 1e4 if units == "m" else 1.0  # the file's error in m: its mse in m^2
    driven = robot_from_export.drive(exported)
    assert not driven["crashed"]
    assert driven["fitness"] * scale == pytest.approx(exported["provenance"]["fitness"], rel=1e-3)
    assert exported["provenance"]["fitness"] == result.fitness


def test_a_wrong_turn_sign_is_caught_by_the_drive():
    # The check above can fail: the law with u's sign flipped turns away and crashes.
    exported = json.loads(export.controller_json(result_of(GOOD_GAINS, wfjax.TuneConfig()), "cm"))
    for key in ("kp", "ki", "kd"):
        exported["controller"][key] *= -1.0
    assert robot_from_export.drive(exported)["crashed"]


def test_latency_and_origin_are_what_the_trajectory_shows():
    # Closed forms on wfjax's own trajectory: the ranges are cast from the rotated origin, and
    # u is the PID of the error sensed one period earlier (the readings before tick 0 = r_0).
    cfg = LATE_OFFSET
    tr = wfjax.simulate(GOOD_GAINS, cfg)
    k = 37
    c, s = np.cos(tr.theta[k]), np.sin(tr.theta[k])
    ox, oy = tr.x[k] + 3.0 * c + 4.0 * s, tr.y[k] + 3.0 * s - 4.0 * c
    walls = tr.walls.reshape(-1, 4).tolist()
    want = robot_from_export.cast(ox, oy, tr.theta[k], cfg.sensor.angles, walls, cfg.sensor.max_range)
    np.testing.assert_allclose(tr.ranges[k], want, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(tr.error, tr.ranges.min(axis=1) - cfg.controller.setpoint, atol=1e-5)
    delayed = np.concatenate([tr.error[:1], tr.error[:-1]])
    undelayed = {**export.controller(result_of(GOOD_GAINS, cfg), "cm"), "latency_periods": 0}
    law = robot_from_export.Controller(undelayed)
    u = [law.step(e + cfg.controller.setpoint)[0] for e in delayed]
    np.testing.assert_allclose(tr.u, u, rtol=1e-4, atol=1e-5)


def test_c_header_runs_the_law_on_wfjax_errors(tmp_path):
    # The header's own pid_step, compiled into a C program fed wfjax's sensed ranges, prints
    # wfjax's wheel commands (float32's precision: wfjax computes them in float32).
    compiler = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if compiler is None:
        pytest.skip("no C compiler (cc, gcc or clang) on this machine")
    result = result_of(GOOD_GAINS, LATE_OFFSET)
    (tmp_path / "gains.h").write_text(export.c_header(result, "cm"))
    tr = wfjax.simulate(result.gains, result.config)
    ranges = tr.ranges.min(axis=1)
    (tmp_path / "main.c").write_text(
        '#include <stdio.h>\n#include "gains.h"\n'
        "int main(void) {\n  wfjax_pid_state s; double r, right, left, u;\n  wfjax_pid_init(&s);\n"
        '  while (scanf("%lf", &r) == 1) {\n    u = wfjax_pid_step(&s, r, &right, &left);\n'
        '    printf("%.17g %.17g %.17g\\n", u, right, left);\n  }\n  return 0;\n}\n'
    )
    binary = tmp_path / "main"
    flags = ["-std=c99", "-Wall", "-Wextra", "-Werror"]
    subprocess.run([compiler, *flags, "-o", str(binary), "main.c"], check=True, cwd=tmp_path)
    text = "\n".join(repr(float(r)) for r in ranges)
    printed = subprocess.run([str(binary)], input=text, check=True, capture_output=True, text=True).stdout
    u, right, left = np.loadtxt(printed.splitlines()).T
    np.testing.assert_allclose(u, tr.u, rtol=1e-5, atol=1e-6)
    r = result.config.robot
    # the body's turn rate from those wheel commands is -u (+ counter-clockwise): u > 0 turns right
    np.testing.assert_allclose(r.wheel_radius * (right - left) / r.wheel_base, -tr.u, rtol=1e-5, atol=1e-6)


def test_ros2_file_through_pyyaml_runs_the_same_law(tmp_path):
    result = result_of(GOOD_GAINS, LATE_OFFSET)
    params = yaml.safe_load(export.ros2_parameters(result, units="m"))["wall_follower"]["ros__parameters"]
    tr = wfjax.simulate(result.gains, result.config)
    law = robot_from_export.Controller(params)
    commands = np.array([law.step(r / 100.0) for r in tr.ranges.min(axis=1)])
    np.testing.assert_allclose(commands[:, 0], tr.u, rtol=1e-4, atol=1e-5)
    assert params["sensor_origin"] == [0.03, -0.04] and params["latency_periods"] == 1


def test_c_header_compiles_and_reproduces_the_gains(tuned, capsys, tmp_path):
    compiler = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if compiler is None:
        pytest.skip("no C compiler (cc, gcc or clang) on this machine")
    path, result = tuned
    header = tmp_path / "gains.h"
    code, _, err = run(capsys, "export", path, "--format", "header", "--units", "cm", "--out", header)
    assert code == 0, err
    subprocess.run([compiler, "-fsyntax-only", "-Wall", "-Werror", "-x", "c", str(header)], check=True)
    program = tmp_path / "main.c"
    program.write_text(
        '#include <stdio.h>\n#include "gains.h"\n'
        "static const double rays[WFJAX_NUM_RAYS] = WFJAX_RAY_ANGLES;\n"
        'int main(void) { printf("%.17g %.17g %.17g %.17g %s\\n", WFJAX_KP, WFJAX_KI, WFJAX_KD, '
        "rays[0], WFJAX_UNITS); return 0; }\n"
    )
    binary = tmp_path / "main"
    subprocess.run([compiler, "-Wall", "-Werror", "-o", str(binary), str(program)], check=True, cwd=tmp_path)
    printed = subprocess.run([str(binary)], check=True, capture_output=True, text=True).stdout.split()
    assert [float(v) for v in printed[:3]] == list(result.gains)  # to the last bit
    assert float(printed[3]) == result.config.sensor.angles[0] and printed[4] == "cm"


def test_json_export_is_the_controller_alone(tuned, capsys):
    path, result = tuned
    code, out, _ = run(capsys, "export", path, "--format", "json")
    data = json.loads(out)
    assert code == 0 and data["format"] == "wfjax.Controller/2"
    assert data["controller"] == export.controller(result, "m")
    # every field has its unit; the course is there to re-check the fitness
    assert set(data["field_units"]) == {f"controller.{k}" for k in data["controller"]} | {
        f"course.{k}" for k in data["course"]
    }
    assert data["course"]["steps"] == result.config.simulation.steps
    assert data["provenance"]["fitness_unit"] == "cm^2" and "angular.z = -u" in data["law"]
    assert data["provenance"]["config_sha256"] == export.config_digest(result.config)
    assert data["units"]["length"] == "m" and "e_prev" in data["law"]


def test_export_errors(tuned, capsys, tmp_path):
    path, result = tuned
    code, _, err = run(capsys, "export", tmp_path / "missing.json")
    assert code == 2 and "not found" in err
    code, _, err = run(capsys, "export", path, "--format", "urdf")
    assert code == 2 and "invalid choice: 'urdf'" in err
    code, _, err = run(capsys, "export", path, "--node", "9lives")
    assert code == 2 and "node='9lives' is invalid" in err
    with pytest.raises(ValueError, match="units='mm' is invalid"):
        export.controller(result, "mm")
    with pytest.raises(ValueError, match="prefix='gains' is invalid: must be an upper-case C identifier"):
        export.c_header(result, prefix="gains")


def test_an_edited_result_does_not_reach_a_robot(tuned, capsys, tmp_path):
    # Gains and history edited together, the fitness kept: the file loads (it is consistent),
    # but export re-scores the gains and refuses; so does validate. A minimize result too.
    path, result = tuned
    data = json.loads(path.read_text())
    data["gains"] = [g * 1.2 for g in data["gains"]]
    data["history"]["best_gains"][-1] = data["gains"]
    edited = tmp_path / "edited.json"
    edited.write_text(json.dumps(data))
    wfjax.TuneResult.from_json(edited)
    for command in (["export", edited], ["validate", edited, "--out", tmp_path / "v"]):
        code, out, err = run(capsys, *command)
        assert code == 2 and out == "", err
        assert "result.fitness=" in err and "its gains score" in err and "nothing exported" in err
    mine = wfjax.minimize(lambda g: jnp.sum(g**2, axis=1), wfjax.TuneConfig(generations=3))
    with pytest.raises(ValueError, match="a minimize result"):
        export.verify(mine)
    export.verify(result)  # the file as tune wrote it passes


def test_strings_from_a_result_file_cannot_inject_code(tmp_path):
    # A crafted version string (a comment's end, a newline, a directive) reaches every format
    # reduced to a safe alphabet: the header still compiles to nothing but its own defines.
    result = result_of(GOOD_GAINS, wfjax.TuneConfig())
    evil = '1.0" */\n#define WFJAX_KP 99\n/* "'
    result = dataclasses.replace(result, versions={"wfjax": evil})
    header = export.c_header(result)
    assert header.count("#define WFJAX_KP ") == 1 and "\n#define WFJAX_KP 99" not in header
    assert "*/\n#define" not in header.split("#ifndef")[0]
    for fmt in export.FORMATS:
        text = export.export(result, fmt)
        assert "\n#define WFJAX_KP 99" not in text and "WFJAX_KP 99\n" not in text
    params = yaml.safe_load(export.ros2_parameters(result))
    assert list(params) == ["wall_follower"]
    assert export.safe_text(evil) == "1.0? ?/??define WFJAX_KP 99?/? ?"  # quote, *, newline, # -> ?


def test_provenance_fitness_is_the_course_s_when_the_tune_scored_another_objective():
    # A result that misses its requirements carries the penalty in result.fitness; the file's
    # course cannot reproduce that, so provenance.fitness is the nominal robot's, and the tuned
    # objective comes beside it, named.
    strict = wfjax.TuneConfig(requirements=wfjax.RequirementsConfig(min_phase_margin=80.0))
    result = result_of(GOOD_GAINS, strict)
    result = dataclasses.replace(
        result, summary={**result.summary, "nominal_fitness": float(wfjax.evaluate(GOOD_GAINS, NOMINAL)[0])}
    )
    assert result.fitness > result.summary["nominal_fitness"]  # penalised
    exported = json.loads(export.controller_json(result))
    provenance = exported["provenance"]
    assert provenance["fitness"] == float(wfjax.evaluate(GOOD_GAINS, NOMINAL)[0])
    assert provenance["tuned_fitness"] == result.fitness
    assert "miss the [requirements]" in provenance["tuned_objective"]
    assert robot_from_export.drive(exported)["fitness"] * 1e4 == pytest.approx(
        provenance["fitness"], rel=1e-3
    )
    assert f"tuned objective {result.fitness!r}" in export.export(result, "header")
    # a result that meets them, or an unconstrained one, has one fitness and no tuned_* fields
    plain = json.loads(export.controller_json(result_of(GOOD_GAINS, NOMINAL)))["provenance"]
    assert "tuned_fitness" not in plain
