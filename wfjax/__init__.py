"""wfjax: tune a wall-following robot's PID gains with an ant colony, in JAX.

Data flows config -> sim (the traceable core) -> objective -> optimizers -> driver -> results;
``wfjax.api`` holds the entry points re-exported here.
"""

import importlib

__version__ = "0.1.0"

# The public names and the module each lives in. They load on first use (PEP 562), so that
# ``import wfjax`` (and the command line's start, before it installs its signal handlers) does
# not import JAX. Importing wfjax or any of its modules changes nothing in the process: wfjax's
# XLA settings are turned on by ``wfjax.xla.apply``, which the entry points call.
_EXPORTS = {
    "Trajectory": "wfjax.api",
    "evaluate": "wfjax.api",
    "gradient": "wfjax.api",
    "lap_length": "wfjax.api",
    "minimize": "wfjax.api",
    "minimize_seeds": "wfjax.api",
    "simulate": "wfjax.api",
    "summarize": "wfjax.api",
    "tune": "wfjax.api",
    "tune_many": "wfjax.api",
    "tune_seeds": "wfjax.api",
    "value_and_gradient": "wfjax.api",
    "TuneConfig": "wfjax.config",
    "load_config": "wfjax.config",
    "device_count": "wfjax.devices",
    "enable_compilation_cache": "wfjax.devices",
    "use_cpu_cores": "wfjax.devices",
    "RequirementsConfig": "wfjax.margins",
    "ACAConfig": "wfjax.optimizers.aca",
    "ACORConfig": "wfjax.optimizers.acor",
    "AdamConfig": "wfjax.optimizers.adam",
    "EncodingConfig": "wfjax.optimizers.encoding",
    "EvosaxConfig": "wfjax.optimizers.evosax_strategy",
    "GAConfig": "wfjax.optimizers.ga",
    "MMASConfig": "wfjax.optimizers.mmas",
    "History": "wfjax.results",
    "Timing": "wfjax.results",
    "TuneResult": "wfjax.results",
    "RobustConfig": "wfjax.robust",
    "ControllerConfig": "wfjax.sim.config",
    "CourseConfig": "wfjax.sim.config",
    "RobotConfig": "wfjax.sim.config",
    "SensorConfig": "wfjax.sim.config",
    "SimulationConfig": "wfjax.sim.config",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:  # a submodule: wfjax.sim, wfjax.export, ...
        try:
            return importlib.import_module(f"wfjax.{name}")
        except ModuleNotFoundError as err:
            if err.name != f"wfjax.{name}":
                raise
            raise AttributeError(f"module 'wfjax' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
