"""Where a generation's time goes, on 1 and on 2 CPU devices.

    python benchmarks/profile.py [--json PATH]

For each device count (each in its own process, since JAX fixes its devices at start):

- per step and per call: the fitness call the optimisers make, timed at 400 and 1600 steps for
  50 and 1000 candidates; the slope is the cost of one step of the whole batch, the intercept
  the cost of the call (dispatch, padding, collectives, the reduction back);
- ask/tell: the ACA's generation on a free objective (``minimize`` of a sum), so the
  optimiser alone;
- compile: the default ``tune``'s compile of its generation chunk (cold, in process), and the
  fitness call's compile alone.

Medians of repeated runs after a warm-up. Default configuration otherwise.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path


def _interleaved_ms(calls: dict, repeats: int) -> dict:
    """Median ms of each call, the calls alternated so that drift on a shared machine hits
    them alike."""
    import numpy as np

    for fn in calls.values():
        fn()
    times = {k: [] for k in calls}
    for _ in range(repeats):
        for k, fn in calls.items():
            start = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - start)
    return {k: 1000.0 * float(np.median(v)) for k, v in times.items()}


def measure(count: int) -> dict:
    import wfjax

    wfjax.use_cpu_cores(count)
    import jax.numpy as jnp
    import numpy as np

    from wfjax import objective

    cfg = wfjax.TuneConfig()
    out = {"devices": wfjax.device_count()}
    start = time.perf_counter()
    result = wfjax.tune(cfg)
    out["tune_wall_s"] = time.perf_counter() - start
    out["tune_compile_s"] = result.timing.compile_s
    out["tune_ms_per_generation"] = result.timing.ms_per_generation
    for n in (50, 1000):
        gains = jnp.asarray(np.random.default_rng(0).uniform(0, 1, (n, 3)), jnp.float32)
        calls = {}
        for steps in (400, 1600):
            c = dataclasses.replace(cfg, simulation=dataclasses.replace(cfg.simulation, steps=steps))
            obj, args = objective.nominal(c, batch=n)
            if steps == 400:
                begin = time.perf_counter()
                objective.fitness.lower(obj, gains, args).compile()
                out[f"fitness_compile_s_{n}"] = time.perf_counter() - begin
            calls[steps] = lambda o=obj, a=args, g=gains: objective.fitness(o, g, a).block_until_ready()
        times = _interleaved_ms(calls, 40 if n == 50 else 10)
        per_step = (times[1600] - times[400]) / 1200.0
        out[f"per_step_us_{n}"] = 1000.0 * per_step
        out[f"per_candidate_step_ns_{n}"] = 1e6 * per_step / n
        out[f"per_call_ms_{n}"] = times[400] - 400 * per_step
    free = wfjax.minimize(lambda g: jnp.sum(g, axis=1), dataclasses.replace(cfg, generations=300))
    out["ask_tell_ms_per_generation"] = free.timing.ms_per_generation
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, default=Path(__file__).with_name("profile.json"))
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(measure(args.child)))
        return
    rows = []
    for count in (1, 2):
        proc = subprocess.run(
            [sys.executable, __file__, "--child", str(count)], capture_output=True, text=True, check=True
        )
        rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    args.json.write_text(json.dumps(rows, indent=2) + "\n")
    keys = [k for k in rows[0] if k != "devices"]
    print("| quantity | " + " | ".join(f"{r['devices']} device(s)" for r in rows) + " |")
    print("|---|" + "---|" * len(rows))
    for k in keys:
        print(f"| {k} | " + " | ".join(f"{r[k]:.3g}" for r in rows) + " |")


if __name__ == "__main__":
    main()
