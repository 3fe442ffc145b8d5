"""wfjax: tune a wall-following robot's PID gains with an ant colony, in JAX.

Data flows config -> sim (the traceable core) -> objective -> optimizers -> driver -> results;
``wfjax.api`` holds the entry points re-exported here.
"""

from wfjax import devices as _devices

_devices.use_cpu_flags()  # before JAX starts its backend: see wfjax.devices.CPU_FLAGS
_devices.unroll_threefry_on_cpu()  # the hash's rolled loop would be hoisted: see there

from wfjax.api import (
    Trajectory,
    evaluate,
    gradient,
    lap_length,
    minimize,
    minimize_seeds,
    simulate,
    summarize,
    tune,
    tune_many,
    tune_seeds,
    value_and_gradient,
)
from wfjax.config import TuneConfig, load_config
from wfjax.devices import device_count, enable_compilation_cache, use_cpu_cores
from wfjax.margins import RequirementsConfig
from wfjax.optimizers.aca import ACAConfig
from wfjax.optimizers.acor import ACORConfig
from wfjax.optimizers.adam import AdamConfig
from wfjax.optimizers.encoding import EncodingConfig
from wfjax.optimizers.evosax_strategy import EvosaxConfig
from wfjax.optimizers.ga import GAConfig
from wfjax.optimizers.mmas import MMASConfig
from wfjax.results import History, Timing, TuneResult
from wfjax.robust import RobustConfig
from wfjax.sim.config import ControllerConfig, CourseConfig, RobotConfig, SensorConfig, SimulationConfig

__version__ = "0.1.0"

__all__ = [
    "ACAConfig",
    "ACORConfig",
    "AdamConfig",
    "ControllerConfig",
    "CourseConfig",
    "EncodingConfig",
    "EvosaxConfig",
    "GAConfig",
    "History",
    "MMASConfig",
    "RobotConfig",
    "RequirementsConfig",
    "RobustConfig",
    "SensorConfig",
    "SimulationConfig",
    "Timing",
    "Trajectory",
    "TuneConfig",
    "TuneResult",
    "device_count",
    "enable_compilation_cache",
    "evaluate",
    "gradient",
    "lap_length",
    "load_config",
    "minimize",
    "minimize_seeds",
    "simulate",
    "summarize",
    "tune",
    "tune_many",
    "tune_seeds",
    "use_cpu_cores",
    "value_and_gradient",
]
