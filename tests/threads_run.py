"""Helper for test_devices.py: many threads calling wfjax at once on 2 CPU devices; prints JSON.

Without a bound on the calls in flight (``wfjax.devices.admitted``), XLA's CPU client aborts
the process when 36 or more split calls are in flight at once (its gather waits 40 s for a
launch that waits for a slot); this child then dies with SIGABRT.

Usage: python threads_run.py
"""

import dataclasses
import json
import threading

import wfjax

assert wfjax.use_cpu_cores(2) == 2

import numpy as np  # noqa: E402

EVALUATING, TUNING, CALLS = 48, 4, 10

cfg = wfjax.TuneConfig(requirements=wfjax.RequirementsConfig.none())
gains = np.random.default_rng(0).uniform(0, 1, (50, 3))  # 50: split over the 2 devices
alone = wfjax.evaluate(gains, cfg)
short = dataclasses.replace(cfg, generations=8, chunk=4)
run_alone = wfjax.tune(short)
outcomes = []  # list.append is atomic


def evaluate_repeatedly():
    outcomes.append(all(np.array_equal(wfjax.evaluate(gains, cfg), alone) for _ in range(CALLS)))


def tune_evaluating_in_progress():
    inside = []  # a call from inside a call on the same thread (the progress callback)

    def progress(*_):
        inside.append(np.array_equal(wfjax.evaluate(gains, cfg), alone))

    result = wfjax.tune(short, progress=progress)
    outcomes.append(result.gains == run_alone.gains and len(inside) == 2 and all(inside))


threads = [threading.Thread(target=evaluate_repeatedly) for _ in range(EVALUATING)]
threads += [threading.Thread(target=tune_evaluating_in_progress) for _ in range(TUNING)]
for thread in threads:
    thread.start()
for thread in threads:
    thread.join()
print(json.dumps({"calls": len(outcomes), "as_alone": sum(outcomes)}))
