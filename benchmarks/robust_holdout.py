"""Nominal against robust tuning, scored on held-out scenarios that neither saw.

    python benchmarks/robust_holdout.py [--seeds N] [--generations N] [--json PATH]

- nominal: the ACA tuned on the default course only;
- robust: the ACA tuned on 12 scenarios (L-shaped room, rectangle and corridor, start moved by
  up to 5 cm / 5 cm / 0.2 rad, speed +-20%), aggregated by mean;
- held out: 24 scenarios that neither saw: two rooms that are not presets, and the presets with
  other start jitter, speed +-25% and 1 cm of sensor noise.
Prints a Markdown table (median over optimiser seeds) and optionally writes JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import wfjax

wfjax.use_cpu_cores()

import numpy as np  # noqa: E402

from wfjax import robust as _robust  # noqa: E402

HELD_OUT_ROOMS = {
    "notched room": ((0, 0), (260, 0), (260, 160), (160, 160), (160, 110), (100, 110), (100, 160), (0, 160)),
    "hexagon": tuple(
        (150 + 120 * np.cos(a), 120 + 120 * np.sin(a)) for a in np.linspace(0, 2 * np.pi, 6, endpoint=False)
    ),
}


def held_out(cfg) -> list:
    rng = np.random.default_rng(12345)
    noisy = dataclasses.replace(cfg, sensor=dataclasses.replace(cfg.sensor, noise_std=1.0))
    scenarios = []
    courses = [wfjax.CourseConfig(preset="custom", polygon=p) for p in HELD_OUT_ROOMS.values()]
    courses += [wfjax.CourseConfig(preset=p) for p in ("l_room", "rectangle", "corridor")]
    while len(scenarios) < 24:
        course = courses[len(scenarios) % len(courses)]
        base = dataclasses.replace(noisy, course=course)
        pose = base.geometry.start + rng.uniform(-1, 1, 3) * np.array([8.0, 8.0, 0.3])
        speed = cfg.robot.speed * (1 + 0.25 * rng.uniform(-1, 1))
        try:
            scenarios.append(
                dataclasses.replace(
                    base,
                    course=dataclasses.replace(course, start=tuple(pose.tolist())),
                    robot=dataclasses.replace(cfg.robot, speed=speed),
                    sensor=dataclasses.replace(noisy.sensor, noise_seed=len(scenarios)),
                )
            )
        except ValueError:
            continue
    return scenarios


def score(results, scenarios):
    gains = np.array([r.gains for r in results], np.float32)
    summaries = [wfjax.summarize(gains, s) for s in scenarios]
    fitness = np.stack([s.fitness for s in summaries])  # (scenarios, seeds)
    crashed = np.stack([s.crashed for s in summaries])
    return {
        "mean_fitness": float(np.median(fitness.mean(axis=0))),
        "worst_fitness": float(np.median(fitness.max(axis=0))),
        "crash_fraction": float(np.median(crashed.mean(axis=0))),
        "nominal_fitness": float(np.median([r.summary.get("nominal_fitness", r.fitness) for r in results])),
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--generations", type=int, default=100)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    cfg = wfjax.TuneConfig(generations=args.generations, requirements=wfjax.RequirementsConfig.none())
    robust = dataclasses.replace(
        cfg,
        robust=wfjax.RobustConfig(
            samples=12,
            courses=("l_room", "rectangle", "corridor"),
            start_jitter=(5.0, 5.0, 0.2),
            speed_jitter=0.2,
        ),
    )
    seeds = list(range(args.seeds))
    tests = held_out(cfg)
    out = {"seeds": args.seeds, "generations": args.generations, "held_out_scenarios": len(tests)}
    out["nominal"] = score(wfjax.tune_seeds(cfg, seeds), tests)
    out["robust"] = score(wfjax.tune_seeds(robust, seeds), tests)
    trained = _robust.scenarios(robust)
    rows = [
        f"ACA, {args.generations} generations, median over {args.seeds} seeds; held out: "
        f"{len(tests)} scenarios ({', '.join(HELD_OUT_ROOMS)}, presets with other jitter, speed +-25%, "
        f"1 cm sensor noise); robust training: {len(trained)} scenarios.",
        "",
        "| tuned on | nominal-course fitness | held-out mean fitness | held-out worst fitness | "
        "held-out runs with a collision |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, label in (("nominal", "default course only"), ("robust", "12 scenarios, mean")):
        r = out[name]
        rows.append(
            f"| {label} | {r['nominal_fitness']:.3f} | {r['mean_fitness']:.3f} | "
            f"{r['worst_fitness']:.3f} | {100 * r['crash_fraction']:.0f}% |"
        )
    print("\n".join(rows))
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
