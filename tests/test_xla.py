"""wfjax's XLA settings (wfjax.xla): applied by one function, never by an import, only with the
JAX releases they were measured on, and each giving the bits of plain JAX where it claims to."""

import os
import subprocess
import sys

import chex
import numpy as np
import pytest

from wfjax import xla

pytestmark = pytest.mark.xla

# A child without the suite's settings: no XLA_FLAGS, no opt-out.
CLEAN = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", xla.ENV_SWITCH)}


def child(code: str, **env) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, "-W", "default", "-c", code], capture_output=True, text=True, env={**CLEAN, **env}
    )
    assert proc.returncode == 0, proc.stderr
    return proc


# What the process looks like: its XLA_FLAGS | whether the settings are on | whether threefry
# compiles to JAX's rolled loop.
ROLLED = "jax.jit(lambda k: jax.random.uniform(k, (64,))).lower(jax.random.key(0)).compile().as_text()"
STATE = (
    "import os, jax; from wfjax import xla; "
    f"print(os.environ.get('XLA_FLAGS', ''), '|', xla.active(), '|', ' while(' in {ROLLED})"
)
# Two calls of an entry point.
EVALUATE = (
    "import numpy as np, wfjax; g = np.array([[0.3, 0.0, 0.3]]); "
    "c = wfjax.TuneConfig(requirements=wfjax.RequirementsConfig.none()); "
    "wfjax.evaluate(g, c); wfjax.evaluate(g, c); "
)


def test_importing_every_module_changes_nothing_in_the_process():
    modules = (
        "wfjax, wfjax.api, wfjax.sim, wfjax.cli, wfjax.devices, wfjax.objective, wfjax.study, wfjax.export"
    )
    out = child(f"import {modules}; {STATE}").stdout.split("|")
    assert out[0].strip() == "" and out[1].strip() == "False"
    assert out[2].strip() == "True"  # JAX's own lowering: threefry's rolled loop


def test_an_entry_point_turns_the_settings_on_before_jax_starts():
    out = child(EVALUATE + STATE).stdout.split("|")
    assert xla.YNN_OFF in out[0].split() and f"{xla.SMALL_LOOP_OPTION}={xla.SMALL_LOOP_BYTES}" in out[0]
    assert out[1].strip() == "True" and out[2].strip() == "False"  # threefry unrolled


def test_the_environment_switch_gives_plain_jax_silently(monkeypatch):
    proc = child("import wfjax; wfjax.use_cpu_cores(); " + EVALUATE + STATE, WFJAX_XLA="off")
    out = proc.stdout.split("|")
    assert out[0].strip() == "" and out[1].strip() == "False" and out[2].strip() == "True"
    assert "wfjax" not in proc.stderr
    for value, off in [("0", True), ("False", True), (" no ", True), ("on", False), ("", False)]:
        monkeypatch.setenv(xla.ENV_SWITCH, value)
        assert xla.opted_out() == off, value


def test_an_untested_jax_release_gets_plain_jax_and_one_warning():
    proc = child("import jax; jax.__version__ = '0.99.0'; " + EVALUATE + STATE)
    out = proc.stdout.split("|")
    assert out[0].strip() == "" and out[1].strip() == "False"
    assert proc.stderr.count("JAX 0.99.0 is not a release wfjax's XLA settings were measured on") == 1
    assert xla.tested("0.10.2") and not xla.tested("0.11.0") and not xla.tested("dev")


def test_after_jax_started_the_settings_warn_once_and_stay_off():
    proc = child("import jax.numpy as jnp; jnp.ones(1).block_until_ready(); " + EVALUATE + STATE)
    assert proc.stdout.split("|")[1].strip() == "False"
    assert proc.stderr.count("JAX started before wfjax could set its XLA flags") == 1
    assert "WFJAX_XLA=off" in proc.stderr


def test_flags_join_the_users_xla_flags_without_overriding_them():
    ours = f"{xla.EXTRA_OPTIONS}={xla.SMALL_LOOP_OPTION}={xla.SMALL_LOOP_BYTES}"
    assert xla.with_flags("", wide=False).split() == [xla.YNN_OFF, ours]
    wide = xla.with_flags("", wide=True).split()
    assert wide[:2] == [xla.YNN_OFF, xla.WIDE_VECTORS]
    # a vector width the user chose wins
    assert xla.with_flags("--xla_cpu_prefer_vector_width=256", wide=True).count("vector_width") == 1
    # the user's own extra options keep theirs and gain ours; their own threshold wins
    joined = xla.with_flags("--xla_backend_extra_options=a,b=2").split()
    assert joined[0] == f"--xla_backend_extra_options=a,b=2,{xla.SMALL_LOOP_OPTION}={xla.SMALL_LOOP_BYTES}"
    theirs = (
        f"--xla_backend_extra_options={xla.SMALL_LOOP_OPTION}=1024 --xla_cpu_experimental_ynn_fusion_type=x"
    )
    assert xla.with_flags(theirs, wide=False) == theirs
    assert xla.with_flags(xla.with_flags("--foo=1")) == xla.with_flags("--foo=1")  # idempotent


def test_wide_vectors_give_the_same_bits():
    # xla.WIDE_VECTORS (512-bit vectors where the CPU has AVX-512) must not change a result:
    # one batch of one block (the reduction form of the ray cast) and one in blocks (unrolled).
    code = (
        "import numpy as np, wfjax; g = np.random.default_rng(3).uniform(0, 1.2, (300, 3)); "
        "c = wfjax.TuneConfig(); "
        "print(*(np.asarray(wfjax.evaluate(b, c)).tobytes().hex() for b in (g[:40], g)))"
    )
    out = [
        child(code, XLA_FLAGS=f"--xla_cpu_prefer_vector_width={width}").stdout.split() for width in (256, 512)
    ]
    assert out[0] == out[1] and len(out[0]) == 2


def test_threefry_is_unrolled_on_the_cpu_with_the_same_bits():
    # xla.unroll_threefry lowers the hash as straight-line code: no while loop for XLA to
    # hoist, and the same numbers as JAX's rolled loop.
    import jax
    from jax._src.random import threefry2x32 as T

    assert xla.active()  # the suite's conftest applied the settings
    key = np.array([0x12345678, 0x9ABCDEF0], np.uint32)
    count = np.arange(4096, dtype=np.uint32).reshape(2, 2048)
    hashed = jax.jit(lambda k, c: T.threefry2x32_p.bind(k[0], k[1], c[0], c[1]))
    rolled = jax.jit(lambda k, c: T._threefry2x32_lowering(k[0], k[1], c[0], c[1], use_rolled_loops=True))
    assert " while(" not in hashed.lower(key, count).compile().as_text()
    chex.assert_trees_all_equal(tuple(hashed(key, count)), tuple(rolled(key, count)))


def test_threefry_unrolling_does_nothing_where_jax_internals_are_missing(monkeypatch):
    from jax._src.random import threefry2x32 as T

    monkeypatch.delattr(T, "_threefry2x32_lowering_rule")
    assert xla.unroll_threefry() is False
    monkeypatch.undo()
    assert xla.unroll_threefry() is True


def test_a_late_apply_decides_once(monkeypatch):
    # After a late start every entry point calls apply() again: it must not redo the checks,
    # re-register the lowering or warn again (it cost 120 us a call)
    for name, value in (("applied", False), ("warned", False), ("refused", False)):
        monkeypatch.setitem(xla._state, name, value)
    monkeypatch.setattr(xla, "with_flags", lambda flags: flags + " --a-flag-not-set-yet")
    monkeypatch.setattr(xla, "backends_started", lambda: True)
    lowered = []
    monkeypatch.setattr(xla, "unroll_threefry", lambda: lowered.append(1) or True)
    with pytest.warns(UserWarning, match="JAX started before wfjax could set its XLA flags"):
        assert xla.apply() is False
    assert xla.apply() is False and xla.apply() is False
    assert lowered == [1] and xla._state["refused"] and not xla.active()


def test_backends_started_falls_back_to_not_started_without_jax_internals(monkeypatch):
    import jax.numpy as jnp
    from jax._src import xla_bridge

    jnp.ones(1).block_until_ready()  # JAX has started in this process
    assert xla.backends_started() is True
    monkeypatch.delattr(xla_bridge, "backends_are_initialized")
    assert xla.backends_started() is False


@pytest.mark.xla
def test_repeat_is_one_hoisted_loop_at_every_batch_size():
    # xla.repeat (the margins' refinement): with the settings on, a fori_loop that the
    # small-loop hoisting compiles as one kernel at every size (so a candidate's bits do not
    # depend on its batch); each row's values are the same alone and in a batch of 2,000
    import jax
    import jax.numpy as jnp

    def step(state):
        x, y = state
        return y, jnp.sin(x) * y + jnp.cos(y) / (1.5 + x * x)

    rows = np.random.default_rng(4).uniform(-2, 2, (2000, 8)).astype(np.float32)
    run = jax.jit(lambda x: xla.repeat(7, step, (x, 0.5 * x)))
    for size in (1, 26, 2000):
        text = run.lower(rows[:size]).compile().as_text()
        entry = text[text.index("ENTRY") :]
        assert 'xla_cpu_small_call="true"' in entry and " while(" not in entry, size
    whole = run(rows)
    for i in (0, 13, 1999):
        chex.assert_trees_all_equal(run(rows[i : i + 1]), tuple(a[i : i + 1] for a in whole))


@pytest.mark.xla
def test_one_function_compiles_the_work_as_one_kernel_with_the_same_bits():
    # xla.one_function: a loop of one trip that the small-loop hoisting compiles as one
    # function; XLA may neither drop the loop (its trip count is hidden) nor hoist the work
    # out of it (nothing in it is loop-invariant to XLA)
    import jax
    import jax.numpy as jnp

    def work(x, y):
        return jnp.sum(jnp.sin(x) * y), jnp.cos(x) - y, jnp.max(x * y)

    x, y = (np.random.default_rng(k).uniform(-2, 2, (26, 8)).astype(np.float32) for k in (1, 2))

    def entry(fn):
        text = jax.jit(fn).lower(x, y).compile().as_text()
        return text[text.index("ENTRY") :]

    plain, one = entry(work), entry(lambda a, b: xla.one_function(work, a, b))
    assert plain.count(" fusion(") >= 2 and " call(" not in plain
    # one hoisted call (besides, at most the loop's initial zeros)
    assert one.count(" call(") == 1 and 'xla_cpu_small_call="true"' in one and " while(" not in one
    assert one.count(" fusion(") <= 1
    chex.assert_trees_all_equal(jax.jit(work)(x, y), jax.jit(lambda a, b: xla.one_function(work, a, b))(x, y))
