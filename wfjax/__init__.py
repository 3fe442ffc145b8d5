"""wfjax: tune a wall-following robot's PID gains with an ant colony, in JAX."""

from wfjax._config import (
    ACAConfig,
    ACORConfig,
    AdamConfig,
    ControllerConfig,
    CourseConfig,
    EncodingConfig,
    GAConfig,
    RobotConfig,
    RobustConfig,
    SensorConfig,
    SimulationConfig,
    TuneConfig,
    load_config,
)
from wfjax._devices import device_count, enable_compilation_cache, use_cpu_cores
from wfjax._evaluate import Trajectory, evaluate, lap_length, simulate, summarize
from wfjax._gradient import gradient, value_and_gradient
from wfjax._tune import History, Timing, TuneResult, minimize, minimize_seeds, tune, tune_many, tune_seeds

__version__ = "0.1.0"

__all__ = [
    "ACAConfig",
    "ACORConfig",
    "AdamConfig",
    "ControllerConfig",
    "CourseConfig",
    "EncodingConfig",
    "GAConfig",
    "History",
    "RobotConfig",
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
