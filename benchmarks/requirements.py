"""The price of stability requirements: fitness against the unconstrained optimum at the same budget.

    python benchmarks/requirements.py [--optimizers aca,acor,mmas,ga] [--seeds N] [--json PATH]

For each optimiser and requirement level, the default ``tune`` (same population, generations
and seeds) with ``[requirements]`` set; reports the median fitness over seeds, its cost
against the unconstrained median of the same optimiser, the median margins of the results
and how many seeds met the requirements. Fitness is the nominal run's (a result that misses a
requirement scores above the worst run: counted as not met). Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import wfjax

wfjax.use_cpu_cores()

import numpy as np  # noqa: E402

LEVELS = {
    "none": wfjax.RequirementsConfig.none(),
    "PM 30 deg, DM 100 ms": wfjax.RequirementsConfig(min_phase_margin=30.0, min_delay_margin=0.1),
    "PM 45 deg, DM 100 ms": wfjax.RequirementsConfig(min_phase_margin=45.0, min_delay_margin=0.1),
    "PM 45 deg, GM 6 dB, DM 150 ms": wfjax.RequirementsConfig(
        min_phase_margin=45.0, min_gain_margin=6.0, min_delay_margin=0.15
    ),
}


def run(optimizers, seeds) -> list[dict]:
    rows = []
    for optimizer in optimizers:
        base = None
        for name, requirement in LEVELS.items():
            cfg = dataclasses.replace(wfjax.TuneConfig(), optimizer=optimizer, requirements=requirement)
            start = time.perf_counter()
            results = wfjax.tune_seeds(cfg, list(range(seeds)))
            seconds = time.perf_counter() - start
            nominal = [r.summary.get("nominal_fitness", r.fitness) for r in results]
            met = [r.fitness == r.summary.get("nominal_fitness", r.fitness) for r in results]
            median = float(np.median(nominal))
            base = median if name == "none" else base

            def med(key, results=results):
                values = [r.diagnostics[key] for r in results if r.diagnostics[key] is not None]
                return float(np.median(values)) if values else None

            rows.append(
                {
                    "optimizer": optimizer,
                    "requirements": name,
                    "fitness_median": median,
                    "fitness_best": float(min(nominal)),
                    "cost": median / base - 1.0,
                    "met": f"{sum(met)}/{len(met)}",
                    "phase_margin": med("phase_margin"),
                    "delay_margin_ms": med("delay_margin"),
                    "gain_margin": med("gain_margin"),
                    "lower_gain_margin": med("lower_gain_margin"),
                    "seconds": seconds,
                }
            )
            print(json.dumps(rows[-1]), flush=True)
    return rows


def table(rows) -> str:
    lines = [
        "| optimiser | requirements | met | fitness (median) | cost | PM deg | DM ms | GM dB (up / low) "
        "| run s |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]

    def show(value, fmt):
        return "none" if value is None else format(value, fmt)

    for r in rows:
        pm, dm = show(r["phase_margin"], ".1f"), show(r["delay_margin_ms"], ".0f")
        gm = f"{show(r['gain_margin'], '+.1f')} / {show(r['lower_gain_margin'], '+.1f')}"
        lines.append(
            f"| {r['optimizer']} | {r['requirements']} | {r['met']} | {r['fitness_median']:.3f} | "
            f"{100 * r['cost']:+.1f}% | {pm} | {dm} | {gm} | {r['seconds']:.0f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--optimizers", default="aca,acor,mmas,ga")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    rows = run(args.optimizers.split(","), args.seeds)
    print(table(rows))
    if args.json:
        from machine import write_rows

        write_rows(args.json, rows, seeds=args.seeds)


if __name__ == "__main__":
    main()
