"""What a run returns: ``TuneResult`` (gains, fitness, History, Timing, config, summary,
versions) and its JSON form, which reloads to an equal result."""

from __future__ import annotations

import dataclasses
import json
import platform
import warnings
from typing import NamedTuple

import jax
import numpy as np

from wfjax import files
from wfjax.config import TuneConfig


def _numbers(name: str, value, shape: tuple, allow_inf: bool = True) -> np.ndarray:
    """``value`` as a float64 array of ``shape``: real numbers, never NaN (nor inf unless allowed)."""
    try:
        kind = np.asarray(value).dtype.kind
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        kind = "O"
    if kind not in "biuf":  # strings ("0.3") would convert: a number is written as a number
        raise ValueError(f"{name}={value!r:.80} is invalid: must be numbers of shape {shape}")
    if isinstance(value, bool) or np.asarray(value).dtype == bool or arr.shape != shape:
        raise ValueError(f"{name} has shape {arr.shape}: must be real numbers of shape {shape}")
    bad = np.isnan(arr) | (~np.isfinite(arr) if not allow_inf else False)
    if np.any(bad):
        raise ValueError(f"{name} holds {'NaN' if np.any(np.isnan(arr)) else 'inf'}: must be finite numbers")
    return arr


def _check_consistent(gains: np.ndarray, fitness: float, history: History, config) -> None:
    """A result's gains inside its search box, and its gains and fitness those of the last
    entry of its history (what every run writes): an edited file fails here."""
    lower, upper = config.gain_bounds
    slack = 1e-6 * (upper - lower)
    if np.any(gains < lower - slack) or np.any(gains > upper + slack):
        raise ValueError(
            f"result.gains={tuple(gains.tolist())} is invalid: must lie in the config's search box "
            f"{tuple(lower.tolist())} .. {tuple(upper.tolist())}"
        )
    if len(history.best_gains) == 0:
        return
    last = history.best_gains[-1]
    if np.any(np.abs(gains - last) > 1e-6 * np.maximum(1.0, np.abs(last))):
        raise ValueError(
            f"result.gains={tuple(gains.tolist())} is invalid: must be the run's best, "
            f"result.history.best_gains[-1] = {tuple(last.tolist())} (was the file edited?)"
        )
    best = float(history.best_fitness[-1])
    if np.isfinite(best) and abs(fitness - best) > 1e-6 * max(1.0, abs(best)):
        raise ValueError(
            f"result.fitness={fitness!r} is invalid: must be the run's best, "
            f"result.history.best_fitness[-1] = {best!r} (was the file edited?)"
        )


def _warn_versions(stored: dict) -> None:
    here = versions()
    differ = [
        f"{k} {stored.get(k)} (this is {here[k]})" for k in ("wfjax", "jax") if stored.get(k) != here[k]
    ]
    if differ:
        warnings.warn(
            "wfjax: this result was written by " + ", ".join(differ) + "; numbers may differ if rerun",
            stacklevel=3,
        )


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
        """A result from its ``to_dict`` form, validated whole: types, shapes, finiteness and
        history lengths that agree with the stored config; the first problem is a ValueError
        that names it. Results of another wfjax or JAX version load with a warning."""
        if not isinstance(data, dict):
            raise ValueError(f"not a wfjax result: a JSON {type(data).__name__}, not an object")
        if data.get("format") != "wfjax.TuneResult/1":
            raise ValueError(f"not a wfjax result: format={data.get('format')!r}")
        for key in ("gains", "fitness", "history", "timing", "config", "summary", "versions"):
            if key not in data:
                raise ValueError(f"result has no '{key}'")
        for key in ("history", "timing", "config", "summary", "versions"):
            if not isinstance(data[key], dict):
                raise ValueError(f"result.{key} is a {type(data[key]).__name__}: must be an object")
        config = TuneConfig.from_dict(data["config"])
        gains = _numbers("result.gains", data["gains"], (3,), allow_inf=False)
        fitness = _numbers("result.fitness", data["fitness"], (), allow_inf=False)
        from wfjax.plan import stage_generations

        length = sum(steps for _, steps in stage_generations(config))
        fields = History._fields
        if set(data["history"]) != set(fields):
            raise ValueError(f"result.history has keys {sorted(data['history'])}: must be {list(fields)}")
        history = History(
            *(
                _numbers(
                    f"result.history.{k}",
                    data["history"][k],
                    (length, 3) if k == "best_gains" else (length,),
                    allow_inf=k != "best_gains",  # +inf before a first finite fitness
                )
                for k in fields
            )
        )
        if set(data["timing"]) != set(Timing._fields):
            raise ValueError(
                f"result.timing has keys {sorted(data['timing'])}: must be {list(Timing._fields)}"
            )
        timing = Timing(
            *(float(_numbers(f"result.timing.{k}", data["timing"][k], ())) for k in Timing._fields)
        )
        _check_consistent(gains, float(fitness), history, config)
        diagnostics = data.get("diagnostics", {})  # absent in results written before diagnostics existed
        if not isinstance(diagnostics, dict):
            raise ValueError(f"result.diagnostics is a {type(diagnostics).__name__}: must be an object")
        _warn_versions(data["versions"])
        return cls(
            gains=tuple(float(g) for g in gains),
            fitness=float(fitness),
            history=history,
            timing=timing,
            config=config,
            summary=dict(data["summary"]),
            versions=dict(data["versions"]),
            diagnostics=dict(diagnostics),
        )

    @classmethod
    def from_json(cls, path) -> TuneResult:
        """Read a result written by ``to_json``."""
        text = files.read_text(path, "result file")
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: not valid JSON: {err}") from None
        try:
            return cls.from_dict(data)
        except ValueError as err:  # which file it was, as the JSON and TOML errors say
            raise ValueError(f"{path}: {err}") from None
