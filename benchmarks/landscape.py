"""Is the tuned result a property of the robot? Four measures of the default `tune`, per model.

    python benchmarks/landscape.py [--quick] [--seeds N] [--config F] [--json PATH]

For each model (``exact``: the default sampled-data loop, exact arcs and motor lag; ``euler``:
forward Euler with ideal wheels, the paper's eq. 2) the default ``tune`` runs over seeds
0..N-1 (one program) and its tuned gains are checked:

- step convergence: |fitness with the plant integrated on a 4x finer grid (control period kept)
  / reported fitness - 1|; for ``exact`` with ideal wheels it is rounding only, with the lag
  it measures the lag's integration (target < 2%);
- precision: |float64 fitness / float32 fitness - 1| (target < 2%);
- perturbation: |median fitness of 32 draws of the gains moved by up to 1e-3 (relative,
  uniform) / fitness - 1| (target < 10%);
- behaviour on the straights (more than 40 cm from every wall end): fraction of steps with the
  turn command on its clamp (target < 1%) and heading RMS against the wall (target < 5 deg).

Prints the medians over seeds side by side and, with ``--json``, writes them per model as
``step_convergence``, ``precision``, ``perturbation``, ``clamp_fraction`` and
``heading_rms_deg`` (with the per-seed values). Not a timed test: it measures results.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import wfjax

wfjax.use_cpu_cores()  # before JAX starts

import numpy as np  # noqa: E402

TARGETS = {
    "step_convergence": 0.02,
    "precision": 0.02,
    "perturbation": 0.10,
    "clamp_fraction": 0.01,
    "heading_rms_deg": 5.0,
}


def models(base: wfjax.TuneConfig) -> dict:
    """{name: TuneConfig}: the default model and the Euler model."""
    euler = dataclasses.replace(
        base,
        robot=dataclasses.replace(base.robot, motor_tau=0.0),
        simulation=dataclasses.replace(base.simulation, integrator="euler"),
    )
    return {"exact": base, "euler": euler}


def measure(cfg: wfjax.TuneConfig, seeds: list[int]) -> dict:
    start = time.perf_counter()
    results = wfjax.tune_seeds(cfg, seeds)
    wall = time.perf_counter() - start
    gains = np.array([r.gains for r in results], np.float32)
    fitness = np.array([r.fitness for r in results])
    substeps = wfjax.sim.sim_params(cfg)[1].substeps
    finer = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, substeps=4 * substeps))
    wide = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, precision="float64"))
    per_seed = {
        "fitness": fitness.tolist(),
        "gains": gains.tolist(),
        "step_convergence": np.abs(wfjax.evaluate(gains, finer) / fitness - 1).tolist(),
        "precision": np.abs(wfjax.evaluate(gains, wide) / fitness - 1).tolist(),
        "perturbation": [abs(r.diagnostics["perturbation"]) for r in results],
        "clamp_fraction": [r.diagnostics["clamp_fraction"] for r in results],
        "heading_rms_deg": [r.diagnostics["heading_rms_deg"] for r in results],
    }
    medians = {k: float(np.median(v)) for k, v in per_seed.items() if k in TARGETS or k == "fitness"}
    return {
        **medians,
        "met": {k: medians[k] < t for k, t in TARGETS.items()},
        "tune_seeds_wall_s": wall,
        "per_seed": per_seed,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="3 seeds, 100 generations")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--config", type=Path, help="base configuration (default: the built-in one)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    unconstrained = wfjax.TuneConfig(requirements=wfjax.RequirementsConfig.none())  # the fitness alone
    base = wfjax.load_config(args.config) if args.config else unconstrained
    seeds = list(range(3 if args.quick else args.seeds))
    if args.quick:
        base = dataclasses.replace(base, generations=100)
    out = {
        "devices": wfjax.device_count(),
        "seeds": seeds,
        "generations": base.generations,
        "targets": TARGETS,
        "models": {name: measure(cfg, seeds) for name, cfg in models(base).items()},
    }
    names = list(out["models"])
    print(f"default tune, {base.generations} generations, median over seeds {seeds[0]}..{seeds[-1]}")
    print("| measure | target | " + " | ".join(names) + " |")
    print("|---|---:|" + "---:|" * len(names))
    for key, target in [("fitness", None), *TARGETS.items()]:
        cells = []
        for name in names:
            m = out["models"][name]
            mark = "" if target is None else (" (met)" if m["met"][key] else " (not met)")
            cells.append(f"{m[key]:.4g}{mark}")
        print(f"| {key} | {'' if target is None else f'< {target:g}'} | " + " | ".join(cells) + " |")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
