"""wfjax: tune a wall-following robot's PID gains with an ant colony, in JAX."""

from wfjax._config import (
    ACAConfig,
    ControllerConfig,
    CourseConfig,
    EncodingConfig,
    GAConfig,
    RobotConfig,
    SensorConfig,
    SimulationConfig,
    TuneConfig,
    load_config,
)
from wfjax._evaluate import Trajectory, evaluate, simulate, summarize

__version__ = "0.1.0"

__all__ = [
    "ACAConfig",
    "ControllerConfig",
    "CourseConfig",
    "EncodingConfig",
    "GAConfig",
    "RobotConfig",
    "SensorConfig",
    "SimulationConfig",
    "Trajectory",
    "TuneConfig",
    "evaluate",
    "load_config",
    "simulate",
    "summarize",
]
