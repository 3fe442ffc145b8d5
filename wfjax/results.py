"""What a run returns: ``TuneResult`` (gains, fitness, History, Timing, config, summary,
versions) and its JSON form, which reloads to an equal result."""

from __future__ import annotations

import dataclasses
import json
import platform
from typing import NamedTuple

import jax
import numpy as np

from wfjax import files
from wfjax.config import TuneConfig


class History(NamedTuple):
    """Per-generation records, NumPy arrays of length G = generations.

    Attributes:
        best_fitness: (G,) best-so-far fitness.
        mean_fitness: (G,) mean of the generation's finite fitness values.
        generation_best: (G,) best fitness within the generation.
        best_gains: (G, 3) best-so-far gains.
    """

    best_fitness: np.ndarray
    mean_fitness: np.ndarray
    generation_best: np.ndarray
    best_gains: np.ndarray


class Timing(NamedTuple):
    """Wall-clock seconds: ``compile_s`` (0 when the program was already compiled),
    ``run_s`` (all generations, compile excluded) and ``ms_per_generation``."""

    compile_s: float
    run_s: float
    ms_per_generation: float


def versions() -> dict:
    """Versions of wfjax, JAX, NumPy and Python."""
    from wfjax import __version__

    return {
        "wfjax": __version__,
        "jax": jax.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """Outcome of a run.

    Attributes:
        gains: (Kp, Ki, Kd) best gains found (the float32 values that were scored).
        fitness: fitness of ``gains``, equal to ``evaluate(gains, config)`` (or ``fn``).
        history: per-generation History.
        timing: Timing.
        config: the TuneConfig of the run (its ``seed`` and ``optimizer`` included).
        summary: scalar results of the best run (objective, true_mse, crashed, progress, ...);
            empty for ``minimize``.
        versions: package versions that produced it.
        diagnostics: checks of the result (``wfjax.diagnostics``): gains on a bound, clamp
            fraction and heading RMS on the straights, perturbation spread, and ``warnings``;
            empty for ``minimize``.
    """

    gains: tuple
    fitness: float
    history: History
    timing: Timing
    config: TuneConfig
    summary: dict
    versions: dict
    diagnostics: dict = dataclasses.field(default_factory=dict)

    @property
    def seed(self) -> int:
        return self.config.seed

    @property
    def optimizer(self) -> str:
        return self.config.optimizer

    def to_dict(self) -> dict:
        return {
            "format": "wfjax.TuneResult/1",
            "gains": list(self.gains),
            "fitness": self.fitness,
            "history": {k: np.asarray(v).tolist() for k, v in self.history._asdict().items()},
            "timing": self.timing._asdict(),
            "config": self.config.to_dict(),
            "summary": self.summary,
            "versions": self.versions,
            "diagnostics": self.diagnostics,
        }

    def to_json(self, path) -> None:
        """Write the result (config, seed and versions included) to ``path``, whole."""
        files.write_text(path, json.dumps(self.to_dict(), indent=1, allow_nan=True))

    @classmethod
    def from_dict(cls, data: dict) -> TuneResult:
        if data.get("format") != "wfjax.TuneResult/1":
            raise ValueError(f"not a wfjax result: format={data.get('format')!r}")
        history = History(**{k: np.asarray(v, dtype=np.float64) for k, v in data["history"].items()})
        return cls(
            gains=tuple(float(g) for g in data["gains"]),
            fitness=float(data["fitness"]),
            history=history,
            timing=Timing(**data["timing"]),
            config=TuneConfig.from_dict(data["config"]),
            summary=dict(data["summary"]),
            versions=dict(data["versions"]),
            diagnostics=dict(data.get("diagnostics", {})),  # absent in results of the first round
        )

    @classmethod
    def from_json(cls, path) -> TuneResult:
        """Read a result written by ``to_json``."""
        text = files.read_text(path, "result file")
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: not valid JSON: {err}") from None
        return cls.from_dict(data)
