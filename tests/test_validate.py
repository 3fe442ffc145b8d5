"""wfjax validate: the exported controller in MuJoCo (extra mujoco, in the test extra)."""

import json
import math

import numpy as np
import pytest

import wfjax
from wfjax import cli, export

mujoco = pytest.importorskip("mujoco", reason="wfjax validate needs MuJoCo (test extra)")

from test_export import LATE_OFFSET, result_of  # noqa: E402

from wfjax import validate  # noqa: E402

TUNED = (0.37109, 0.09646, 0.28046)  # the default tune's result


def _exported(result):
    return json.loads(export.controller_json(result, "m"))


def test_rangefinders_read_what_wfjax_casts_from_the_mount():
    # The MJCF's sensor sites (an offset origin) against wfjax's ray cast at the start pose:
    # equal but for the box walls' half thickness, met (t / 2) / cos(incidence) early by an
    # oblique ray (a wrong mount or angle would be off by centimetres); a miss reads max_range.
    result = result_of(TUNED, LATE_OFFSET)
    exported = _exported(result)
    _, model, data = validate._build(exported, 0.05, 0.0005)
    cruise = exported["controller"]["speed"] / exported["controller"]["wheel_radius"]
    validate._place(mujoco, model, data, *exported["course"]["start"], cruise, cruise)
    want = np.asarray(wfjax.simulate(result.gains, result.config).ranges[0]) / 100.0
    got = np.where(data.sensordata < 0, 1.0, data.sensordata)
    hit = want < 0.999
    assert hit.sum() >= 3
    early = want[hit] - got[hit]
    assert np.all(early >= validate.WALL_THICKNESS / 2 - 1e-4), early
    assert np.all(early <= 3 * validate.WALL_THICKNESS), early
    assert np.all(got[~hit] == 1.0)


def test_the_law_reproduces_wfjax_u_on_wfjax_readings():
    # validate.Law is written from the export's text: fed wfjax's shortest ranges (with one
    # period of latency), it gives wfjax's u tick by tick.
    result = result_of(TUNED, LATE_OFFSET)
    law = validate.Law(_exported(result)["controller"])
    tr = wfjax.simulate(result.gains, result.config)
    readings = np.asarray(tr.ranges).min(axis=1) / 100.0
    u = [law.step(float(r))[0] for r in readings[:300]]
    np.testing.assert_allclose(u, np.asarray(tr.u[:300]), rtol=2e-4, atol=2e-4)


def test_the_wheel_servo_is_calibrated_to_motor_tau_straight_and_turning():
    exported = _exported(result_of(TUNED, wfjax.TuneConfig()))
    filter_tau, measured = validate.calibrate(exported, 0.0005)
    tau = exported["controller"]["motor_tau"]
    assert abs(measured / tau - 1) <= validate.SERVO_TOLERANCE
    assert 0.9 * tau < filter_tau < tau  # the stiff servo adds a little lag of its own
    turning = validate.step_time_constant(exported, filter_tau, 0.0005, turning=True)
    assert abs(turning / tau - 1) < 0.01
    # no filter: the servo alone is fast (its mechanical lag, under two milliseconds)
    assert validate.step_time_constant(exported, 0.0, 0.0005) < 0.002


def test_the_unicycle_reference_of_the_sanity_runs_against_closed_forms():
    # Without lag, fixed wheel speeds drive a circle of radius b (wr + wl) / (2 (wr - wl)).
    r, base, cruise = 0.035, 0.1, 5.0
    x, y = validate._unicycle(6.0, 4.0, cruise, r, base, 0.0, seconds=1.0)
    w, radius = r * 2.0 / base, base * 10.0 / 4.0
    assert math.hypot(x - radius * math.sin(w), y - radius * (1 - math.cos(w))) < 1e-7
    # With lag, a straight run falls behind the unlagged one by (cruise - command) r tau (1 - e^-t/tau).
    x, _ = validate._unicycle(6.0, 6.0, cruise, r, base, 0.05, seconds=1.0)
    assert x == pytest.approx(6.0 * r - (6.0 - cruise) * r * 0.05 * (1 - math.exp(-20)), rel=1e-7)


def test_validate_the_default_result_in_mujoco(tmp_path, capsys):
    # End to end on the default tune's result: the command reads only the result file. The
    # measured numbers (2-core box, MuJoCo 3.x/4.x): the physics step settles at 0.25 ms, the
    # medians over 8 starts agree within 0.4%, the path within 1.1 cm, the sanity runs within 1 mm.
    path = tmp_path / "result.json"
    result_of(TUNED, wfjax.TuneConfig()).to_json(path)
    code = cli.main(["validate", str(path), "--phases", "2"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "MuJoCo fitness" in out and "NOT converged" not in out
    report = json.loads((tmp_path / "validation.json").read_text())
    assert report["converged"] and report["timestep_s"] <= 0.0005
    assert not any(report["mujoco_crashed"]) and not any(report["wfjax_crashed"])
    assert abs(report["wheel_tau_s"] / 0.05 - 1) <= validate.SERVO_TOLERANCE
    assert abs(report["relative_difference"]) < 0.05
    assert report["path_difference_max_cm"] < 3.0
    assert all(run["gap_cm"] < 0.5 for run in report["sanity"].values())
    assert (tmp_path / "validation.png").stat().st_size > 10_000
    # a second run needs --force: the validation is a result, not overwritten silently
    assert cli.main(["validate", str(path), "--phases", "1"]) != 0
    assert "--force" in capsys.readouterr().err


def test_validate_refuses_a_centimetre_export_and_bad_phases():
    result = result_of(TUNED, wfjax.TuneConfig())
    with pytest.raises(ValueError, match="units.length"):
        validate.mjcf(json.loads(export.controller_json(result, "cm")), 0.05, 0.0005)
    with pytest.raises(ValueError, match="phases"):
        validate.validate(result, phases=0)
