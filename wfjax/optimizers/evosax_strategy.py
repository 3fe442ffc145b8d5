"""evosax's distribution-based strategies (CMA-ES, Sep-CMA-ES, SNES, xNES, ...) as wfjax optimisers.

``optimizer = "evosax"`` with ``[evosax] strategy = "CMA_ES"`` runs that evosax 0.3 strategy
in wfjax's generation loop (many colonies in one compiled call, like every optimiser). evosax
is an optional extra (``pip install "wfjax[evosax]"``), imported only when this optimiser is
built; without it the configuration fails with a message that says how to install it.

How the box is kept: the strategy searches ``z`` in R^3, the unit cube's coordinates of the
gains, and every sample is mapped into the box by **reflection**, ``x = tri(z)`` (the triangle
wave: identity on [0, 1], mirrored at each face), ``gains = lower + (upper - lower) x``.
Reflection is continuous, leaves samples inside the box untouched and does not pile them on
the faces as clipping does; the strategy sees the mirrored landscape, which is consistent
because ``tri`` is a function of ``z``. The search starts at the centre of the box with
``std_init`` (unit-cube units).

Fitness: the driver hands NaN as +inf; infinite values are replaced by the batch's worst
finite value plus one (rank-preserving and finite, since some strategies shape fitness by
value). The strategy's own numbers (its evosax ``Params``, such as ``std_min`` or a learning
rate) can be set by name in ``params``; they are traced, so colonies with other values share
the program.
"""

from __future__ import annotations

import functools
import importlib
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from wfjax.checks import fail, number
from wfjax.optimizers.base import Optimizer, factory, register

# Distribution-based strategies of evosax 0.3 known to work here (tests/test_evosax.py runs
# the first four); others of that family are accepted too.
TESTED = ("CMA_ES", "Sep_CMA_ES", "SNES", "xNES")


def _evosax():
    try:
        return importlib.import_module("evosax.algorithms")
    except ImportError as err:
        raise ValueError(
            "optimizer='evosax' needs the optional evosax package: pip install 'wfjax[evosax]' "
            f"(evosax 0.3; import failed: {err})"
        ) from err


@dataclass(frozen=True)
class EvosaxConfig:
    """An evosax strategy: ``strategy`` (its class name in ``evosax.algorithms``), ``std_init``
    (initial step size in unit-cube coordinates of the gain box) and ``params``, overrides of
    the strategy's own evosax params by name (a table in TOML, a dict or (name, value) pairs
    in Python)."""

    strategy: str = "CMA_ES"
    std_init: float = 0.3
    params: tuple = ()

    def __post_init__(self):
        if not isinstance(self.strategy, str) or not self.strategy:
            fail("evosax.strategy", self.strategy, f"an evosax strategy name such as {TESTED}")
        number("evosax.std_init", self.std_init, 0.0, low_open=True)
        pairs = self.params.items() if isinstance(self.params, dict) else self.params
        try:
            pairs = tuple(sorted((str(k), float(v)) for k, v in pairs))
        except (TypeError, ValueError):
            fail("evosax.params", self.params, "a table of numbers by name, e.g. {std_min = 1e-6}")
        object.__setattr__(self, "params", pairs)

    def check(self, cfg) -> None:
        """Checks that need evosax (run only when this optimiser is chosen)."""
        strategy_class(self.strategy)
        defaults = _strategy(self.strategy, cfg.population).default_params
        for name, _ in self.params:
            if not hasattr(defaults, name):
                known = sorted(k for k in vars(defaults) if not k.startswith("_"))
                fail(f"evosax.params.{name}", dict(self.params)[name], f"a param of {self.strategy}: {known}")


def strategy_class(name: str):
    """The evosax class ``name``; a ValueError naming the allowed ones otherwise."""
    module = _evosax()
    family = getattr(module, "distribution_based_algorithms", {})
    if name not in family:
        fail("evosax.strategy", name, f"a distribution-based evosax strategy, one of {sorted(family)}")
    return family[name]


@functools.lru_cache(maxsize=32)
def _strategy(name: str, population: int):
    """One strategy object per (name, population): evosax jits its methods on the instance."""
    return strategy_class(name)(population_size=population, solution=jnp.zeros(3, jnp.float32))


class EvosaxParams(NamedTuple):
    """The strategy's evosax params (a pytree, overrides applied) and ``std_init``."""

    strategy: object
    std_init: jax.Array


def evosax_params(cfg) -> EvosaxParams:
    e = cfg.evosax
    defaults = _strategy(e.strategy, cfg.population).default_params
    overrides = {k: jnp.asarray(v, jnp.float32) for k, v in e.params}
    if "std_init" in vars(defaults):
        overrides.setdefault("std_init", jnp.asarray(e.std_init, jnp.float32))
    params = defaults.replace(**overrides)
    params = jax.tree_util.tree_map(
        lambda a: jnp.asarray(a, jnp.float32) if jnp.issubdtype(jnp.asarray(a).dtype, jnp.floating) else a,
        params,
    )
    return EvosaxParams(params, jnp.asarray(e.std_init, jnp.float32))


def reflect(z):
    """The triangle wave: identity on [0, 1], mirrored at every integer, so R -> [0, 1]."""
    t = jnp.mod(z, 2.0)
    # the clip only mends rounding (jnp.mod of a tiny negative z can return a negative denormal)
    return jnp.clip(jnp.where(t > 1.0, 2.0 - t, t), 0.0, 1.0)


def finite_fitness(fitness):
    """+inf (and NaN) -> the worst finite value of the batch + 1 (1e30 if none is finite)."""
    finite = jnp.isfinite(fitness)
    worst = jnp.max(jnp.where(finite, fitness, -jnp.inf))
    worst = jnp.where(jnp.any(finite), worst + 1.0, 1e30)
    return jnp.where(finite, fitness, worst)


@factory(32)
def make_evosax(name: str, population: int, lower: tuple, upper: tuple) -> Optimizer:
    """The adapter of evosax strategy ``name`` with ``population`` samples on the box."""
    strategy = _strategy(name, population)
    lo, span = np.asarray(lower, np.float32), np.asarray(upper, np.float32) - np.asarray(lower, np.float32)

    def init(key, params):
        mean = jnp.full((3,), 0.5, jnp.float32)
        return strategy.init(key, mean, params.strategy)

    def ask(key, state, params):
        z, asked = strategy.ask(key, state, params.strategy)
        gains = lo + span * reflect(z)
        return gains.astype(jnp.float32), (z, asked)

    def tell(key, state, population, fitness, params, gradient=None):
        del gradient
        z, asked = population
        new, _ = strategy.tell(key, z, finite_fitness(fitness), asked, params.strategy)
        return new

    return Optimizer(init, ask, tell)


@register("evosax", EvosaxConfig, evosax_params)
def evosax_from_config(cfg) -> Optimizer:
    enc = cfg.encoding
    return make_evosax(
        cfg.evosax.strategy, cfg.population, tuple(enc.lower.tolist()), tuple(enc.upper.tolist())
    )
