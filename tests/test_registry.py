"""An optimiser from outside the package: registered before TuneConfig is built, it runs like any
other; registered later, it is refused with the reason. Each in a fresh interpreter."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

# The example of docs/optimisers.md, word for word (tests/test_readme.py runs the docs' blocks
# too); random search in the box.
EXAMPLE = textwrap.dedent(
    """
    from dataclasses import dataclass

    import jax
    import jax.numpy as jnp

    from wfjax.optimizers.base import Optimizer, factory, register


    @dataclass(frozen=True)
    class RandomConfig:  # the section [random]: its numbers would go here
        spread: float = 1.0


    @factory()
    def make_random(population: int, lower: tuple, upper: tuple) -> Optimizer:
        lo, hi = jnp.asarray(lower, jnp.float32), jnp.asarray(upper, jnp.float32)

        def init(key, params):
            return jnp.zeros((), jnp.int32)  # the state: generations told

        def ask(key, state, params):
            gains = lo + (hi - lo) * params * jax.random.uniform(key, (population, 3))
            return gains, gains

        def tell(key, state, gains, fitness, params, gradient=None):
            return state + 1

        return Optimizer(init, ask, tell)


    @register("random", RandomConfig, params=lambda cfg: jnp.float32(cfg.random.spread))
    def random_from_config(cfg) -> Optimizer:
        box = cfg.encoding
        return make_random(cfg.population, tuple(box.lower.tolist()), tuple(box.upper.tolist()))
    """
)


def run(code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "WFJAX_COMPILATION_CACHE": "off"}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)


def test_the_docs_example_is_the_one_tested():
    docs = (Path(__file__).parent.parent / "docs" / "optimisers.md").read_text()
    assert EXAMPLE.strip() in docs


def test_an_outside_optimiser_runs_as_any_other():
    proc = run(
        EXAMPLE
        + textwrap.dedent(
            """
            import numpy as np, wfjax
            # the unconstrained problem: the registry, not the margins' compile
            cfg = wfjax.TuneConfig(optimizer="random", population=16, generations=20, chunk=10,
                                   requirements=wfjax.RequirementsConfig.none())
            target = np.array([0.2, 0.4, 0.6], np.float32)
            result = wfjax.minimize(lambda g: jnp.sum((g - target) ** 2, axis=1), cfg)
            assert result.fitness < 0.05, result.fitness
            tuned = wfjax.tune(cfg)
            import pathlib, tempfile
            toml = pathlib.Path(tempfile.mkdtemp()) / "run.toml"
            toml.write_text('optimizer = "random"\\n[random]\\nspread = 0.5\\n')
            loaded = wfjax.load_config(toml).random.spread
            print("ok", tuned.config.random.spread, len(tuned.history.best_fitness), loaded)
            """
        )
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["ok", "1.0", "20", "0.5"]


def test_registering_after_tune_config_is_built_is_refused():
    proc = run("import wfjax; wfjax.TuneConfig\n" + EXAMPLE)
    assert proc.returncode != 0
    late = "RuntimeError: optimizer 'random' is registered too late: TuneConfig was built already"
    assert late in proc.stderr


def test_a_taken_name_is_refused():
    proc = run(EXAMPLE.replace('register("random"', 'register("aca"'))
    assert proc.returncode != 0
    assert "RuntimeError: optimizer 'aca' is registered already" in proc.stderr
