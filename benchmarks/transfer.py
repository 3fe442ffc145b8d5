"""Do tuned gains transfer to robots they were not tuned on? Held-out robots and latency.

    python benchmarks/transfer.py [--seeds N] [--robots N] [--mujoco] [--json PATH]

Tunes the default ACA four ways: ``nominal`` (the default config), ``margins``
(``[requirements]`` phase margin 30 deg, delay margin 100 ms), ``robust`` (``robust.preset =
"robot"``: 16 scenarios, wheel lag +-30%, wheel base +-5%, speed +-10%, sensor mount +-1 cm,
wheel radii apart by up to 1%, latency 0-1 period, start jitter) and ``robust + margins``.
Then scores each result on ``--robots`` robots drawn from the same distribution as the robot
preset with a seed none of them saw (held out), and on the nominal robot with 1 and 2
control periods of latency. Ratios are against the result's own
nominal fitness (the default robot, no latency); the absolute held-out fitness compares the
variants on the same robots. ``phase median`` is the nominal robot's fitness as a median over
``PHASES`` starts moved along the start heading by fractions of one control period of travel:
the configured start alone can sit in a dip of the tick phase. With ``--mujoco``, seed 0's
result of each variant is also driven in MuJoCo (``wfjax.validate``; MuJoCo's median over
the same starts / wfjax's). Prints a Markdown table (medians over seeds).

Part of any held-out ratio belongs to the robots, not the gains: a faster robot or one with
more lag cannot be held as close to the wall by any gains. ``best_known`` measures that part:
per held-out robot (and for the nominal robot), the lowest fitness among ``ORACLE_SAMPLES``
gain sets drawn uniformly in the search box, ``REFINE`` more drawn around each robot's best,
and every variant's tuned gains. It is an upper bound of that robot's optimum, so the
``regret`` columns (a result's held-out fitness over the best known for the same robot) are
lower bounds: how far the result is from gains tuned for the robot it drives.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import wfjax

wfjax.use_cpu_cores()

import jax  # noqa: E402
import numpy as np  # noqa: E402

from wfjax import objective, sim  # noqa: E402

MARGINS = wfjax.RequirementsConfig(min_phase_margin=30.0, min_delay_margin=0.1)  # the defaults
NONE = wfjax.RequirementsConfig.none()
VARIANTS = {
    "nominal": {"requirements": NONE},
    "margins": {"requirements": MARGINS},
    "robust": {"robust": wfjax.RobustConfig(preset="robot"), "requirements": NONE},
    "robust + margins": {"robust": wfjax.RobustConfig(preset="robot"), "requirements": MARGINS},
}
HELD_OUT_SEED = 20261217


def per_robot(gains: np.ndarray, robots: int) -> np.ndarray:
    """(R, N) nominal-objective fitness of (N, 3) gains on ``robots`` held-out robots."""
    held = wfjax.TuneConfig(
        robust=wfjax.RobustConfig(preset="robot", samples=robots, seed=HELD_OUT_SEED), requirements=NONE
    )
    with objective.precision_scope(held):
        obj, (stacked, keys) = objective.from_config(held, batch=len(gains))
        run = jax.jit(
            lambda g: jax.lax.map(
                lambda pk: sim.rollouts(g, pk[0], obj.static, pk[1], obj.layout).fitness, (stacked, keys)
            )
        )
        return np.asarray(run(np.asarray(gains, np.float32)))


ORACLE_SAMPLES = 20000
REFINE = 50  # gain sets per robot around its best sample, N(best, REFINE_STD^2) per gain
REFINE_STD = 0.01


def best_known(robots: int, tuned: np.ndarray) -> tuple[np.ndarray, float]:
    """(R,) the lowest fitness found per held-out robot, and the nominal robot's (see the
    module's doc): random gains in the box, a refinement around each robot's best, ``tuned``."""
    rng = np.random.default_rng(HELD_OUT_SEED)
    low, high = wfjax.TuneConfig().gain_bounds
    pool = np.concatenate([rng.uniform(low, high, (ORACLE_SAMPLES, 3)), tuned])
    held = per_robot(pool, robots)  # (R, pool)
    nominal = wfjax.evaluate(pool, wfjax.TuneConfig(requirements=NONE))
    best = np.concatenate([pool[held.argmin(axis=1)], pool[[nominal.argmin()]]])  # (R + 1, 3)
    near = np.clip(best[:, None, :] + rng.normal(0.0, REFINE_STD, (len(best), REFINE, 3)), low, high)
    near = near.reshape(-1, 3)
    held = np.minimum(held.min(axis=1), per_robot(near, robots).min(axis=1))
    nominal = min(nominal.min(), wfjax.evaluate(near, wfjax.TuneConfig(requirements=NONE)).min())
    return held, float(nominal)


def with_latency(gains: np.ndarray, periods: int) -> np.ndarray:
    cfg = wfjax.TuneConfig(controller=wfjax.ControllerConfig(latency=periods * 0.05), requirements=NONE)
    return wfjax.evaluate(gains, cfg)


PHASES = 8


def phase_median(gains: np.ndarray) -> np.ndarray:
    """(N,) median over ``PHASES`` shifted starts of the nominal robot's fitness."""
    from wfjax.validate import shifted_config

    cfg = wfjax.TuneConfig(requirements=NONE)
    tick = cfg.robot.speed * cfg.simulation.dt  # cm travelled per control period
    shifted = [wfjax.evaluate(gains, shifted_config(cfg, k / PHASES * tick)) for k in range(PHASES)]
    return np.median(np.array(shifted), axis=0)


def run(seeds: int, robots: int, mujoco: bool = False) -> tuple[list[dict], dict]:
    rows, absolutes = [], []
    for name, fields in VARIANTS.items():
        cfg = dataclasses.replace(wfjax.TuneConfig(), **fields)
        start = time.perf_counter()
        results = wfjax.tune_seeds(cfg, list(range(seeds)))
        seconds = time.perf_counter() - start
        gains = np.array([r.gains for r in results])
        nominal = wfjax.evaluate(gains, wfjax.TuneConfig(requirements=NONE))  # the robot's, unpenalised
        absolute = per_robot(gains, robots)
        held = absolute / nominal
        absolutes.append(absolute)
        latency = [with_latency(gains, k) / nominal for k in (1, 2)]
        if mujoco:
            from wfjax import validate

            checked = validate.validate(results[0], phases=PHASES).report
        rows.append(
            {
                "variant": name,
                "nominal_fitness": float(np.median(nominal)),
                "phase_median": float(np.median(phase_median(gains))),
                "mujoco_over_wfjax": (1.0 + checked["relative_difference"]) if mujoco else None,
                "held_out_median": float(np.median(np.median(held, axis=0))),
                "held_out_p90": float(np.median(np.quantile(held, 0.9, axis=0))),
                "held_out_worst": float(np.median(held.max(axis=0))),
                "held_out_fitness_median": float(np.median(np.median(absolute, axis=0))),
                "held_out_fitness_worst": float(np.median(absolute.max(axis=0))),
                "latency_1": float(np.median(latency[0])),
                "latency_2": float(np.median(latency[1])),
                "phase_margin": float(np.median([r.diagnostics["phase_margin"] for r in results])),
                "delay_margin_ms": float(np.median([r.diagnostics["delay_margin"] for r in results])),
                "gains": gains.tolist(),
                "tune_seconds": seconds,
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    tuned = np.concatenate([np.asarray(r["gains"]) for r in rows])
    best, best_nominal = best_known(robots, tuned)
    for row, absolute in zip(rows, absolutes, strict=True):
        regret = absolute / best[:, None]  # (R, seeds)
        row["regret_median"] = float(np.median(np.median(regret, axis=0)))
        row["regret_p90"] = float(np.median(np.quantile(regret, 0.9, axis=0)))
        row["regret_worst"] = float(np.median(regret.max(axis=0)))
    robots_alone = best / best_nominal
    oracle = {
        "samples": ORACLE_SAMPLES + (robots + 1) * REFINE + len(tuned),
        "best_nominal": best_nominal,
        "best_over_nominal_median": float(np.median(robots_alone)),
        "best_over_nominal_p90": float(np.quantile(robots_alone, 0.9)),
        "best_over_nominal_worst": float(robots_alone.max()),
    }
    print(json.dumps(oracle), flush=True)
    return rows, oracle


def table(rows) -> str:
    lines = [
        "| tuned | nominal fitness (phase median) | held-out fitness: median / worst | held-out / "
        "nominal: median / p90 / worst | latency 1 / 2 periods (x nominal) | PM deg | DM ms "
        "| MuJoCo / wfjax | held-out / best known for that robot: median / p90 / worst |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        mujoco = "" if r.get("mujoco_over_wfjax") is None else f"{r['mujoco_over_wfjax']:.3f}"
        lines.append(
            f"| {r['variant']} | {r['nominal_fitness']:.3f} ({r['phase_median']:.3f}) | "
            f"{r['held_out_fitness_median']:.2f} / "
            f"{r['held_out_fitness_worst']:.1f} | {r['held_out_median']:.3f} / "
            f"{r['held_out_p90']:.3f} / {r['held_out_worst']:.3f} | {r['latency_1']:.2f} / "
            f"{r['latency_2']:.2f} | {r['phase_margin']:.1f} | {r['delay_margin_ms']:.0f} | {mujoco} | "
            f"{r['regret_median']:.3f} / {r['regret_p90']:.3f} / {r['regret_worst']:.3f} |"
        )
    return "\n".join(lines)


def oracle_line(oracle: dict) -> str:
    return (
        f"Best known per robot ({oracle['samples']} gain sets) over the nominal robot's best "
        f"({oracle['best_nominal']:.3f}): median {oracle['best_over_nominal_median']:.3f}, "
        f"p90 {oracle['best_over_nominal_p90']:.3f}, worst {oracle['best_over_nominal_worst']:.3f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--robots", type=int, default=200)
    parser.add_argument("--mujoco", action="store_true", help="also drive seed 0's results in MuJoCo")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    rows, oracle = run(args.seeds, args.robots, args.mujoco)
    print(table(rows))
    print(oracle_line(oracle))
    if args.json:
        from machine import write_rows

        write_rows(args.json, rows, seeds=args.seeds, best_known=oracle)


if __name__ == "__main__":
    main()
