import os
import tempfile

from hypothesis import HealthCheck, settings

settings.register_profile(
    "wfjax", deadline=None, max_examples=60, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "wfjax"))

# The command line keeps a persistent compilation cache in the user's cache folder by default;
# the tests that run it in process must not write there (test_cli checks the default apart).
os.environ.setdefault("WFJAX_COMPILATION_CACHE", "off")

# The test processes (the xdist workers) share a persistent compilation cache in the temp folder:
# a rerun of the suite on the same machine loads what the last run compiled (4.8 -> 2.3 min on
# this 2-core box); a first run on a fresh machine gains little. Results do not change: a cache
# hit is the same executable.
_CACHE = os.environ.setdefault(
    "WFJAX_TEST_XLA_CACHE", os.path.join(tempfile.gettempdir(), f"wfjax-test-xla-{os.getuid()}")
)
# The child processes (the device-count children, the command lines, the notebook's kernel)
# share it through JAX's own environment variables, read when JAX is imported: a child that
# compiles a program the suite compiled already, or the last run did, loads it. The key holds
# XLA_FLAGS (the device count, wfjax's settings), so children of other settings compile their own.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _CACHE)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")


# The spinning gather (wfjax.native) is compiled once into the temp folder, not the user's cache.
os.environ.setdefault(
    "WFJAX_NATIVE_CACHE", os.path.join(tempfile.gettempdir(), f"wfjax-test-native-{os.getuid()}")
)


def pytest_configure(config):
    import wfjax
    from wfjax import xla

    # wfjax's XLA settings, as the command line and the API's entry points turn them on, before
    # any test computes: tests that drive wfjax.sim directly see the same XLA. With WFJAX_XLA=off
    # the suite runs plain JAX, and the tests marked ``xla`` (they pin what the settings do) skip.
    xla.apply()
    wfjax.enable_compilation_cache(_CACHE)


def pytest_collection_modifyitems(config, items):
    import pytest

    from wfjax import xla

    if xla.active():
        return
    skip = pytest.mark.skip(reason="pins wfjax's XLA settings, which are off (WFJAX_XLA)")
    for item in items:
        if item.get_closest_marker("xla"):
            item.add_marker(skip)


# A gain set that follows the default L-shaped room for more than one lap, inner and
# outer corners included, without touching a wall (checked in test_rollout.py).
GOOD_GAINS = (0.3, 0.0, 0.3)
