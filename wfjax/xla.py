"""Every non-public JAX / XLA setting wfjax uses, in one place, applied by one function.

wfjax is correct on plain JAX. On the CPU it is faster, compiles sooner, and a colony's result
does not depend on how many colonies share a call, with the settings below, none of which is
JAX's public API. ``apply()`` turns them on; the command line and the entry points
(``wfjax.tune``, ``evaluate``, ``simulate``, ..., ``study.run_study``, ``validate.validate``,
``report.reproduce``: the ``entry`` decorator) and ``use_cpu_cores`` call it before they use
JAX, and a user who drives ``wfjax.sim`` or ``wfjax.plan`` directly can call it too. ``import wfjax`` (or any
of its modules) changes nothing in the process.

Guards:

- **Versions**: the settings are applied only with the JAX releases they were measured on
  (``TESTED_JAX``). XLA aborts the whole process on an ``XLA_FLAGS`` entry it does not know,
  and children inherit the variable, so a flag renamed in a JAX release would kill every
  user's run. With another JAX, ``apply`` warns once and leaves JAX as it is.
- **Opt-out**: ``WFJAX_XLA=off`` (also ``0``, ``false``, ``no``) in the environment: plain JAX,
  no warning. CI runs the core tests that way too.
- **Too late**: XLA reads its flags when its backend starts (JAX's first computation). Where
  that has happened, ``apply`` warns once and sets nothing but the lowering (below).
- A flag the user has set in ``XLA_FLAGS`` is left as the user set it.

The settings (gains measured on this project's 2-vCPU AVX-512 Xeon, JAX 0.10.2):

===========================  ==================================================  ===========
setting                      why / measured gain                                 fallback
===========================  ==================================================  ===========
``YNN_OFF`` (flag)           XLA's YNNPACK fusion takes over reductions above    plain XLA
                             ~64 candidates a device: 2-2.5x slower at 200-1000
                             candidates, and its rounding depends on the batch
                             (a colony's result on the colonies beside it)
``WIDE_VECTORS`` (flag,      512-bit vectors: a generation at 1000 candidates    256-bit
AVX-512 hosts only)          0.7-0.85x as long; 50 candidates unchanged; same
                             bits
``SMALL_LOOP_OPTION``        the rollout loop compiled as one function (XLA's    one kernel
(backend option)             small-while-loop hoisting, up to 1 GiB instead of   call per op
                             1 KiB): removes ~30 kernel calls of 25-30 ns each
                             per step, the larger part of a step at 50
``threefry`` lowering        JAX's straight-line threefry on the CPU instead of  the rolled
(``jax._src``)               a rolled loop that the hoisting compiles slowly:    loop (same
                             GA generation compile 9.6 -> 3.6 s, ACA 2.7 -> 1.7  bits)
``one_shot_options``         XLA's older loop emitters for the program that      default
(compile option)             scores a result once: 0.5 against 0.95 s compile,   emitters
                             same bits
``one_function``             a lone ``evaluate``'s rollouts and the margins'     the plain
(a loop of one trip)         first stage in a loop of one trip, which the        program
                             hoisting above compiles as one kernel: XLA's
                             runtime then runs each device's program in order
                             on its launch thread; 50 gain sets on 2 devices
                             0.74-0.92x (the rollouts), then 0.88x (the
                             margins' stage too; 2-vCPU EPYC), same bits
``repeat`` (a loop the      the margins' refinement as one hoisted kernel:      the steps
hoisting compiles whole)     compile 4.1 -> 1.2 s at 50 candidates, run 0.91x    unrolled
                             (2-vCPU EPYC); the same bits at every batch size
``backends_started``         whether the flags can still take effect             assume not
(``jax._src.xla_bridge``)
``tracing``                  an entry point called inside jit, vmap or grad is   not refused
(``jax._src.core``; read     refused with one line: it returns NumPy, and it     (JAX's own
with the settings off too)   built its caches from tracers, which broke every    error; the
                             later call in the process; 0.5 us a call            caches may
                                                                                 hold tracers)
===========================  ==================================================  ===========

The spinning gather between CPU devices (``wfjax.native``, a C++ XLA FFI call) is native code
with its own switch (``WFJAX_SPIN_GATHER=off``) and is used only while these settings are on.
"""

from __future__ import annotations

import functools
import os
import warnings

import jax

ENV_SWITCH = "WFJAX_XLA"
OFF = ("off", "0", "false", "no")
TESTED_JAX = ((0, 10),)  # (major, minor) releases the settings were measured on

YNN_OFF = "--xla_cpu_experimental_ynn_fusion_type="
WIDE_VECTORS = "--xla_cpu_prefer_vector_width=512"
SMALL_LOOP_OPTION = "xla_cpu_small_while_loop_byte_threshold"
SMALL_LOOP_BYTES = 1 << 30
EXTRA_OPTIONS = "--xla_backend_extra_options"

_state = {"applied": False, "warned": False, "refused": False}


def opted_out() -> bool:
    """Whether ``WFJAX_XLA`` asks for plain JAX."""
    return os.environ.get(ENV_SWITCH, "").strip().lower() in OFF


def tested(version: str | None = None) -> bool:
    """Whether ``version`` (default: the installed JAX) is one the settings were measured on."""
    try:
        major, minor = (int(part) for part in (version or jax.__version__).split(".")[:2])
    except ValueError:
        return False
    return (major, minor) in TESTED_JAX


def host_has_avx512() -> bool:
    """Whether this machine's CPU has AVX-512 (Linux's /proc/cpuinfo; False where unknown)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return "avx512f" in line.split()
    except OSError:
        pass
    return False


def with_flags(flags: str, wide: bool | None = None) -> str:
    """``flags`` (an ``XLA_FLAGS`` value) with wfjax's flags added where the user has not set
    them; the small-loop option joins any backend extra options the user gave.
    ``wide``: add ``WIDE_VECTORS`` (default: ``host_has_avx512()``)."""
    wide = host_has_avx512() if wide is None else wide
    for flag in (YNN_OFF,) + ((WIDE_VECTORS,) if wide else ()):
        if flag.split("=")[0] not in flags:
            flags = f"{flags} {flag}".strip()
    option = f"{SMALL_LOOP_OPTION}={SMALL_LOOP_BYTES}"
    if SMALL_LOOP_OPTION in flags:
        return flags
    words = flags.split()
    for i, word in enumerate(words):
        if word.startswith(EXTRA_OPTIONS + "="):
            words[i] = f"{word},{option}" if word != EXTRA_OPTIONS + "=" else word + option
            return " ".join(words)
    return f"{flags} {EXTRA_OPTIONS}={option}".strip()


def backends_started() -> bool:
    """Whether JAX's backend has started (then ``XLA_FLAGS`` is read already); False where
    JAX's internals do not say."""
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):
        return False


def unroll_threefry() -> bool:
    """Lower JAX's threefry hash on the CPU as it is lowered elsewhere (straight-line code, not
    a rolled loop of its 5 rounds): the same hash, compiled faster. Returns False, changing
    nothing, where JAX's lowering registry is not where it was."""
    try:
        from jax._src.interpreters import mlir
        from jax._src.random import threefry2x32
    except ImportError:
        return False
    rule = getattr(threefry2x32, "_threefry2x32_lowering_rule", None)
    primitive = getattr(threefry2x32, "threefry2x32_p", None)
    if rule is None or primitive is None:
        return False
    mlir.register_lowering(primitive, rule, platform="cpu")
    return True


def tracing() -> bool:
    """Whether the caller runs inside a JAX transformation (jit, vmap, grad, eval_shape, ...:
    JAX's trace context is not at its top level); False where JAX's internals do not say."""
    clean = _trace_state_clean()
    return clean is not None and not clean()


@functools.cache
def _trace_state_clean():
    try:
        from jax._src import core

        return core.trace_state_clean
    except (ImportError, AttributeError):
        return None


def _warn_once(message: str) -> None:
    if not _state["warned"]:
        _state["warned"] = True
        warnings.warn(message, stacklevel=3)


def apply() -> bool:
    """Turn wfjax's XLA settings on, once per process (later calls are free, as they are once it
    has refused). Call it before JAX's first computation.

    Returns:
        Whether the settings are on: False with ``WFJAX_XLA=off`` (silently), with a JAX
        release not in ``TESTED_JAX`` or after JAX's backend has started (each with a warning,
        once).
    """
    if _state["applied"]:
        return True
    if opted_out():
        return False
    if _state["refused"]:  # too late or an untested JAX: it stays so (120 us a call to find again)
        return False
    if not tested():
        _warn_once(
            f"wfjax: JAX {jax.__version__} is not a release wfjax's XLA settings were measured on "
            f"({', '.join(f'{a}.{b}' for a, b in TESTED_JAX)}); running plain JAX (slower on the CPU; "
            f"set {ENV_SWITCH}=off to silence this)"
        )
        _state["refused"] = True
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    wanted = with_flags(flags)
    if wanted != flags and backends_started():
        unroll_threefry()  # a lowering: it still applies to what is compiled from now on
        _warn_once(
            "wfjax: JAX started before wfjax could set its XLA flags, so rollouts run slower and a "
            "colony's result may depend on how many colonies share the call; call wfjax.use_cpu_cores() "
            f"(or wfjax.xla.apply()) before using JAX, or set {ENV_SWITCH}=off for plain JAX"
        )
        _state["refused"] = True
        return False
    os.environ["XLA_FLAGS"] = wanted
    unroll_threefry()
    _state["applied"] = True
    return True


def entry(fn):
    """Decorator on a public entry point (``wfjax.tune``, ``evaluate``, ``study.run_study``, ...):
    ``apply()`` before it runs; a RuntimeError inside a JAX transformation (``tracing``); and it
    runs admitted (``wfjax.devices.admitted``: a bound on the calls in flight at once, which
    XLA's CPU client needs)."""

    @functools.wraps(fn)
    def applied(*args, **kwargs):
        apply()
        if tracing():
            raise RuntimeError(
                f"wfjax.{fn.__name__} was called inside a JAX transformation (jit, vmap, grad, ...): "
                "it runs compiled calls of its own and returns NumPy, so call it outside; inside "
                "traced code use the traceable core (wfjax.sim.rollouts, wfjax.sim.rollout)"
            )
        from wfjax import devices  # devices imports this module

        return devices.admitted(fn, *args, **kwargs)

    return applied


def one_function(fn, *args):
    """``fn(*args)`` (arrays in, a pytree of arrays out) compiled as one function where the
    settings are on: the body of a while loop of one trip, which ``SMALL_LOOP_OPTION``
    compiles as a single kernel. XLA's CPU runtime runs a program of few kernels in order on
    the thread that launched it, but hands the ready kernels of a program of many (a
    rollout's parameters are prepared in about 40) to its intra-op threads, which on a 2-core
    machine wait for a core while the other device computes. The optimisation barriers keep
    XLA from dropping the loop or hoisting the work back out of it (tests/test_xla.py). The
    rollouts' bits are the same either way (tests/test_devices.py); the margins' are not (the
    hoisted loop compiles with XLA's older emitters, which round products of complex numbers
    otherwise), so only their first stage, real arithmetic, goes in with them
    (``wfjax.objective.Objective.one_call``; tests/test_margins.py). Off: ``fn(*args)``. Not
    differentiable in reverse mode."""
    if not active():
        return fn(*args)
    import jax.numpy as jnp

    from wfjax.sim.params import traced_once, zeros_like

    computed, shapes = traced_once(fn, *args)

    def body(state):
        trip, _ = state
        inputs, _ = jax.lax.optimization_barrier((args, trip))
        return trip + 1, computed(*inputs)

    trips = jax.lax.optimization_barrier(jnp.int32(1))
    start = (jnp.int32(0), zeros_like(shapes))
    return jax.lax.while_loop(lambda state: state[0] < trips, body, start)[1]


def repeat(trips: int, body, state):
    """``body`` applied ``trips`` times to ``state`` (a pytree of arrays; ``trips`` a Python
    int). Where the settings are on, a ``fori_loop``, which ``SMALL_LOOP_OPTION`` compiles as one
    kernel at every batch size; otherwise the steps unrolled: XLA's default threshold hoists
    such a loop only while its state is small, and a hoisted loop rounds complex arithmetic
    otherwise (XLA's older emitters), so a loop there would make a candidate's bits depend on
    its batch. The margins' refinement (``wfjax.margins``): compile 4.1 -> 1.2 s at 50
    candidates, run 0.91x."""
    if not active():
        for _ in range(trips):
            state = body(state)
        return state
    return jax.lax.fori_loop(0, trips, lambda _, state: body(state), state)


def active() -> bool:
    """Whether ``apply`` has turned the settings on in this process."""
    return _state["applied"]


def one_shot_options() -> dict:
    """XLA compile options of a program run once (``wfjax.objective.compiled_summaries``): on
    the CPU with the settings on, XLA's older loop emitters (``xla_cpu_use_fusion_emitters``),
    which compile it in about half the time with the same bits; the MLIR fusion emitters stay
    for the optimisers' calls, which they run up to 1.4x faster at 1000 candidates. Empty
    otherwise."""
    return {"xla_cpu_use_fusion_emitters": False} if active() and jax.default_backend() == "cpu" else {}
