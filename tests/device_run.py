"""Helper for test_devices.py: run with N devices, print results as JSON.

Usage: python device_run.py N
"""

import dataclasses
import json
import os
import sys

import wfjax

assert wfjax.use_cpu_cores(int(sys.argv[1])) == int(sys.argv[1])

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from wfjax import objective  # noqa: E402

UNCONSTRAINED = wfjax.RequirementsConfig.none()


def run() -> dict:
    cfg = wfjax.TuneConfig(generations=12, chunk=6, requirements=UNCONSTRAINED)
    # 203 candidates: padded, and past the ~64 per device where XLA's YNNPACK fusion (off under
    # wfjax's flags) would take over the ray-wall reduction
    gains = np.random.default_rng(0).uniform(0, 1, (203, 3)).astype(np.float32)
    out = {
        "devices": wfjax.device_count(),
        "ynn_fusion_off": "ynn_fusion_type" in os.environ.get("XLA_FLAGS", ""),
        "evaluate": np.asarray(wfjax.evaluate(gains, cfg)).tolist(),
    }
    out["small_batch"] = np.asarray(wfjax.evaluate(gains[:20], cfg)).tolist()  # below CROSSOVER
    out["placement"] = [objective.nominal(cfg, batch=n)[0].devices for n in (20, 203)]
    # 30 colonies of every optimiser that follows its seed (adam starts at adam.start; evosax
    # matches only to rounding), short runs: 240 candidates per call, split on two devices (gains
    # and the best and mean per generation); test_optimizers runs 30 colonies of each against
    # the run alone. The ACA's below, with the default [requirements].
    for name in ("mmas", "ga", "acor"):
        short = wfjax.TuneConfig(
            optimizer=name, population=8, generations=6, chunk=6, requirements=UNCONSTRAINED
        )
        short = dataclasses.replace(short, simulation=dataclasses.replace(short.simulation, steps=200))
        out[f"{name}_30_colonies"] = [
            {
                "gains": list(r.gains),
                "best": r.history.best_fitness.tolist(),
                "mean": r.history.mean_fitness.tolist(),
            }
            for r in wfjax.tune_seeds(short, range(30))
        ]
    # robust: every candidate on 3 scenarios (jittered starts), split on two devices
    robust = dataclasses.replace(cfg, robust=wfjax.RobustConfig(samples=3, start_jitter=(3.0, 3.0, 0.05)))
    out["robust"] = np.asarray(wfjax.evaluate(gains[:40], robust)).tolist()
    # the ACA's 30 colonies with the default [requirements]: the penalty of an infeasible
    # candidate is computed on the whole batch after the gather and may differ in its last bit
    # with the device count; the gains and every feasible fitness may not
    short = wfjax.TuneConfig(population=8, generations=6, chunk=6)
    short = dataclasses.replace(short, simulation=dataclasses.replace(short.simulation, steps=200))
    out["required"] = [
        {"gains": list(r.gains), "best": r.history.best_fitness.tolist()}
        for r in wfjax.tune_seeds(short, range(30))
    ]
    # evaluate runs each device's rollouts as one function (Objective.one_call): the bits of
    # the plain program, with the default [requirements] and without, in one block and in blocks
    out["one_function_same_bits"] = []
    for c, batch in ((wfjax.TuneConfig(), gains[:50]), (cfg, gains)):
        with objective.precision_scope(c):
            obj, args = objective.from_config(c, None, len(batch), unrolled_cast=True)
            plain = np.asarray(objective.fitness(obj, objective.as_gain_batch(batch, np.float32), args))
        same = plain.tobytes() == np.asarray(wfjax.evaluate(batch, c)).tobytes()
        out["one_function_same_bits"].append(same)
    # gains and a key that a user put on one device (the last), split over every device (203)
    # or run on the first alone (20): placed where the call runs, the host's results
    last = jax.devices()[-1]
    out["committed_inputs"] = [
        np.array_equal(wfjax.evaluate(jax.device_put(g, last), cfg), wfjax.evaluate(g, cfg))
        for g in (gains, gains[:20])
    ] + [
        np.array_equal(
            wfjax.evaluate(gains, cfg, jax.device_put(jax.random.key(7), last)),
            wfjax.evaluate(gains, cfg, jax.random.key(7)),
        )
    ]
    target = jnp.array([0.2, 0.4, 0.6])
    r = wfjax.minimize(lambda g: jnp.sum((g - target) ** 2, axis=1), cfg)
    out["minimize"] = {"gains": list(r.gains), "fitness": r.fitness}
    return out


if __name__ == "__main__":
    print(json.dumps(run()))
