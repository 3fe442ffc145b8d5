"""The optimiser interface and its registry.

An optimiser is a set of pure functions over a NamedTuple state of arrays (optax and evosax
are the models) that take their numeric hyperparameters as a ``params`` pytree of arrays
(evosax's habit): ``init(key, params)``, ``ask(key, state, params)``, ``tell(key, state,
population, fitness, params, gradient=None)``. Hyperparameters are never stored in the state, and the
functions close over structure only (population size, number of digits, archive size,
schedule kind): factories are cached on that structure, so changing a number (the ACA's
beta, the GA's mutation rate) reuses the compiled program, and colonies with different
numbers share one (``wfjax.tune_many``).

Adding an optimiser is one module in ``wfjax/optimizers/``: its configuration section (a
frozen dataclass, checked when built), a factory and a params function, registered with
``register``. ``TuneConfig`` gains the section as a field of the same name, the command
line and the TOML reader accept it, and the conformance test (tests/test_optimizers.py)
runs it through the shared checks.

A run may chain optimisers, ``"aca+adam"``: the first runs ``generations``, every later
stage starts from the best gains so far (its ``init_at``) and runs its section's ``steps``.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

State = Any
Params = Any
Population = Any


class Optimizer(NamedTuple):
    """Pure functions of one optimiser (structure only: no hyperparameter values inside).

    Attributes:
        init: ``(key, params) -> state``.
        ask: ``(key, state, params) -> (gains (N, 3) float32, population)``; ``population`` is
            the optimiser's own representation (digit paths, genomes) passed back to ``tell``.
        tell: ``(key, state, population, fitness (N,), params, gradient=None) -> state``;
            ``key`` is the colony's own for this generation (not the ask's); fitness has NaN
            replaced by +inf by the caller; ``gradient`` is d fitness / d gains (N, 3) when
            ``uses_gradient``, else None.
        uses_gradient: whether ``tell`` needs d fitness / d gains.
        init_at: ``(gains (3,), params) -> state`` starting at given gains, or None; an
            optimiser with it can be a later stage of a chain.
        structure: a hashable key of the structure the functions close over (``factory``
            sets it to the factory's name and arguments): two optimisers with equal keys
            compile to the same program. () where unknown.
    """

    init: Callable[[jax.Array, Params], State]
    ask: Callable[[jax.Array, State, Params], tuple[jax.Array, Population]]
    tell: Callable[..., State]
    uses_gradient: bool = False
    init_at: Callable[[jax.Array, Params], State] | None = None
    structure: tuple = ()


def factory(maxsize: int = 64):
    """Decorator on an optimiser factory ``make(*structure) -> Optimizer`` (hashable arguments:
    sizes, tuples, names): cached on its arguments, and the Optimizer it returns records them
    as its ``structure``, so that "same program" is a comparison of keys, not of objects."""

    def wrap(make):
        @functools.lru_cache(maxsize=maxsize)
        @functools.wraps(make)
        def cached(*args, **kwargs):
            key = (make.__module__, make.__qualname__, args, tuple(sorted(kwargs.items())))
            return make(*args, **kwargs)._replace(structure=key)

        return cached

    return wrap


@dataclasses.dataclass(frozen=True)
class Entry:
    """A registered optimiser.

    Attributes:
        name: ``optimizer = name`` in a config; also the name of its config section.
        section: the section's dataclass (its defaults are the optimiser's defaults).
        build: ``cfg -> Optimizer``, cached on the structure it reads.
        params: ``cfg -> params`` pytree of arrays (the numbers; traced, vmappable).
        stage_steps: ``cfg -> int`` generations when the optimiser follows another in a
            chain, or None when it cannot follow one.
    """

    name: str
    section: type
    build: Callable[[Any], Optimizer]
    params: Callable[[Any], Params]
    stage_steps: Callable[[Any], int] | None = None


_REGISTRY: dict[str, Entry] = {}
_SEALED: list[str] = []  # set once ``TuneConfig`` is built from the registry (wfjax.config)


def register(name: str, section: type, params: Callable, stage_steps: Callable | None = None):
    """Decorator on ``build(cfg) -> Optimizer``: make it available as ``optimizer = name``,
    with its config section ``cfg.<name>`` of type ``section``.

    An optimiser from outside wfjax registers the same way, before ``wfjax.config`` loads
    (``TuneConfig`` gains a field per registered section when it is built: the first use of
    ``wfjax.TuneConfig``, ``tune`` or the command line); importing ``wfjax`` or this module
    does not load it. docs/optimisers.md has a ten-line example.

    Raises:
        RuntimeError: ``TuneConfig`` is built already, or ``name`` is taken.
    """

    def wrap(build):
        if _SEALED:
            raise RuntimeError(
                f"optimizer {name!r} is registered too late: TuneConfig was built already (by {_SEALED[0]}); "
                "register optimisers before wfjax.config loads (before the first use of wfjax.TuneConfig)"
            )
        if name in _REGISTRY:
            taken = _REGISTRY[name].build.__module__
            raise RuntimeError(f"optimizer {name!r} is registered already (by {taken})")
        _REGISTRY[name] = Entry(name, section, build, params, stage_steps)
        return build

    return wrap


def seal(by: str) -> None:
    """Close the registry: ``TuneConfig`` was built from it (``by`` names where)."""
    _SEALED.append(by)


def registered() -> tuple[str, ...]:
    """Names of the registered optimisers, sorted."""
    return tuple(sorted(_REGISTRY))


def entry(name: str) -> Entry:
    if name not in _REGISTRY:
        raise ValueError(f"optimizer={name!r} is invalid: must be one of {registered()}")
    return _REGISTRY[name]


def sections() -> dict[str, type]:
    """{name: section class} of every registered optimiser, in registration order."""
    return {name: e.section for name, e in _REGISTRY.items()}


def stages(name: str) -> tuple[str, ...]:
    """The optimisers of ``name`` ("aca" or a chain "aca+adam"), checked.

    Raises:
        ValueError: an unknown optimiser, or a later stage that cannot start from given gains.
    """
    parts = tuple(name.split("+")) if isinstance(name, str) else ()
    followers = tuple(n for n in registered() if _REGISTRY[n].stage_steps)
    allowed = (
        f"one of {registered()} or a chain such as 'aca+{followers[0]}'"
        if followers
        else f"one of {registered()}"
    )
    if not parts or any(p not in _REGISTRY for p in parts):
        raise ValueError(f"optimizer={name!r} is invalid: must be {allowed}")
    for later in parts[1:]:
        if _REGISTRY[later].stage_steps is None:
            raise ValueError(
                f"optimizer={name!r} is invalid: {later!r} cannot follow another optimiser "
                f"(it cannot start from given gains); must be {allowed}"
            )
    return parts


def make(cfg, name: str | None = None) -> Optimizer:
    """The Optimizer ``name`` (default ``cfg.optimizer``, a single stage) for a TuneConfig."""
    name = cfg.optimizer if name is None else name
    if "+" in name:
        raise ValueError(f"optimizer={name!r} is a chain: make each stage (wfjax.optimizers.stages)")
    return entry(name).build(cfg)


def params(cfg, name: str | None = None) -> Params:
    """The params pytree of optimiser ``name`` (default ``cfg.optimizer``) for a TuneConfig."""
    return entry(cfg.optimizer if name is None else name).params(cfg)


def scalar(value) -> jax.Array:
    """A () float32 hyperparameter (a host value moved, not converted by a compiled call)."""
    return jax.device_put(np.asarray(value, np.float32))


def sanitize(fitness: jax.Array) -> jax.Array:
    """NaN -> +inf, so that a failed evaluation can never become the best."""
    return jnp.where(jnp.isnan(fitness), jnp.inf, fitness)
