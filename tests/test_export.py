"""A map made here, tuned end to end by the command line, exported for ROS 2, C and JSON."""

import json
import shutil
import subprocess

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wfjax
from wfjax import cli, export
from wfjax.sim import controller as _controller

yaml = pytest.importorskip("yaml", reason="the export tests read the ROS 2 file with PyYAML (test extra)")
pytest.importorskip("skimage", reason="course.map needs the maps extra (scikit-image)")

from test_maps import L_ROOM, draw, write_map  # noqa: E402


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


def test_a_map_tunes_end_to_end_to_a_lap_without_collision(tuned):
    _, result = tuned
    assert result.config.course.preset == "map"
    lap = wfjax.lap_length(result.config)
    assert not result.summary["crashed"]
    assert result.summary["progress"] >= lap  # at least one lap of the drawn room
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
    assert code == 0 and data["format"] == "wfjax.Controller/1"
    assert data["controller"] == export.controller(result, "m")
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
