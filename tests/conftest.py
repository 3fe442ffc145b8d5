import os

from hypothesis import HealthCheck, settings

settings.register_profile(
    "wfjax", deadline=None, max_examples=60, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "wfjax"))

# The command line keeps a persistent compilation cache in the user's cache folder by default;
# the tests that run it in process must not write there (test_cli checks the default apart).
os.environ.setdefault("WFJAX_COMPILATION_CACHE", "off")

# A gain set that follows the default L-shaped room for more than one lap, inner and
# outer corners included, without touching a wall (checked in test_rollout.py).
GOOD_GAINS = (0.3, 0.0, 0.3)
