"""Which of the paper's claims hold: ACA and GA with the paper's settings over many seeds.

``reproduce`` runs both optimisers on the same seeds (one compiled program each, via
``tune_seeds``), measures each claim, tests each comparison with a two-sided Mann-Whitney
U test, and writes a Markdown report with figures like the paper's.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from wfjax import api, files, xla
from wfjax.config import TuneConfig
from wfjax.margins import RequirementsConfig
from wfjax.report import stats
from wfjax.report.metrics import corner_metrics, first_within
from wfjax.results import TuneResult

PAPER = {
    "aca_fitness": 10.2104,
    "ga_fitness": 10.234,
    "aca_stabilises": 10,
    "ga_stabilises": 30,
    "aca_ms": 5375.713,
    "ga_ms": 60441.706,
}
OPTIMIZERS = ("aca", "ga", "acor")  # ACOR: beyond the paper, with the same evaluations
REPORT_FILES = [
    "reproduction.md",
    "reproduction-convergence.png",
    "reproduction-path.png",
    "reproduction-error.png",
    "reproduction.json",
]


def _per_seed(results, cfg):
    rows = []
    for r in results:
        traj = api.simulate(r.gains, cfg)
        rows.append(
            {
                "seed": r.seed,
                "gains": list(r.gains),
                "fitness": r.fitness,
                "stabilises": first_within(r.history.best_fitness),
                "crashed": bool(r.summary["crashed"]),
                **corner_metrics(traj, cfg),
            }
        )
    return rows


def euler_model(cfg: TuneConfig) -> TuneConfig:
    """``cfg`` with the Euler model and objective: forward Euler (the paper's eq. 2 as
    printed), ideal wheels, the plain objective (no turn effort)."""
    return dataclasses.replace(
        cfg,
        robot=dataclasses.replace(cfg.robot, motor_tau=0.0),
        simulation=dataclasses.replace(cfg.simulation, integrator="euler", effort_weight=0.0),
    )


def _stage(checkpoint, key: str, cfg: TuneConfig, seeds: list, run):
    """``run() -> (results, extra)`` for one stage of the report, or its saved outcome.

    With a ``checkpoint`` folder the stage's results (and ``extra``, its timings) are saved in
    ``<checkpoint>/<key>.json`` once it finishes and loaded from there by a resumed run, which
    checks that they are of the same config and seeds. A finished stage's results are the
    JSON round trip either way, so a resumed report equals an uninterrupted one.
    """
    path = None if checkpoint is None else Path(checkpoint) / f"{key}.json"
    expected = [dataclasses.replace(cfg, seed=s) for s in seeds]
    if path is not None and path.exists():
        data = json.loads(files.read_text(path, "checkpoint"))
        results = [TuneResult.from_dict(d) for d in data["results"]]
        if [r.config for r in results] != expected:
            raise ValueError(
                f"{path} is from another reproduce run (other config or seeds): remove it, or run "
                "without --resume"
            )
        return results, data["extra"]
    results, extra = run()
    results = [TuneResult.from_dict(r.to_dict()) for r in results]
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        files.write_text(path, json.dumps({"results": [r.to_dict() for r in results], "extra": extra}))
    return results, extra


@xla.entry
def reproduce(
    seeds: int = 30,
    generations: int = 300,
    cfg: TuneConfig | None = None,
    progress=None,
    checkpoint=None,
    stage_progress=None,
) -> dict:
    """Run the ACA and the GA on seeds 0..seeds-1 and measure each of the paper's claims, on
    ``cfg``'s model and (unless ``cfg`` is it already) on the Euler model (``euler_model``), without
    stability requirements (the paper's unconstrained problem, whatever ``cfg`` says).

    Args:
        checkpoint: a folder where each finished stage (one optimiser on one model) is saved and
            from which a rerun resumes (``_stage``); None: nothing saved.
        stage_progress: ``stage name -> progress callback`` (so progress can say which optimiser
            runs); overrides ``progress``.

    Returns:
        dict with per-seed rows, histories and a ``claims`` list (one dict per claim); under
        ``euler_model`` the same rows and claims (timing excluded) on the Euler model.
    """
    cfg = dataclasses.replace(  # the paper's problem: no stability requirements
        TuneConfig() if cfg is None else cfg, generations=generations, requirements=RequirementsConfig.none()
    )
    seed_list = list(range(seeds))

    def _report(name):
        return stage_progress(name) if stage_progress is not None else progress

    out = {"seeds": seeds, "generations": generations, "config": cfg.to_dict()}
    for name in OPTIMIZERS:
        stage_cfg = dataclasses.replace(cfg, optimizer=name)

        def run(stage_cfg=stage_cfg, name=name):
            start = time.perf_counter()
            results = api.tune_seeds(stage_cfg, seed_list, _report(name))
            wall = time.perf_counter() - start
            # Per-generation time of one colony: median of 5 runs after a compiling one.
            timed = dataclasses.replace(cfg, optimizer=name, generations=min(generations, 100))
            per_generation = [api.tune(timed).timing.ms_per_generation for _ in range(6)][1:]
            return results, {"wall_s": wall, "ms_per_generation": float(np.median(per_generation))}

        results, extra = _stage(checkpoint, name, stage_cfg, seed_list, run)
        out[name] = {
            "rows": _per_seed(results, cfg),
            "best_fitness": np.stack([r.history.best_fitness for r in results]).tolist(),
            **extra,
        }
        out[name]["results"] = results
    out["claims"] = _claims(out)
    euler = euler_model(cfg)
    if euler != cfg:
        first = {}
        for name in ("aca", "ga"):
            stage_cfg = dataclasses.replace(euler, optimizer=name)
            results, _ = _stage(
                checkpoint,
                f"euler_{name}",
                stage_cfg,
                seed_list,
                lambda c=stage_cfg, n=name: (
                    api.tune_seeds(c, seed_list, _report(f"{n}, Euler model")),
                    {},
                ),
            )
            first[name] = {"rows": _per_seed(results, euler)}
        first["claims"] = _claims(first, timing=False)
        out["euler_model"] = first
    return out


def _column(out, name, key):
    return np.array([row[key] for row in out[name]["rows"]], dtype=np.float64)


def _claims(out, timing: bool = True) -> list[dict]:
    claims = []

    def compare(claim, key, paper, holds_if, unit=""):
        aca, ga = _column(out, "aca", key), _column(out, "ga", key)
        test = stats.mann_whitney_u(aca, ga)
        a_med, a_lo, a_hi = stats.median_iqr(aca)
        g_med, g_lo, g_hi = stats.median_iqr(ga)
        holds = holds_if(a_med, g_med, test)
        claims.append(
            {
                "claim": claim,
                "paper": paper,
                "metric": key,
                "unit": unit,
                "aca": [a_med, a_lo, a_hi],
                "ga": [g_med, g_lo, g_hi],
                "u": test.u,
                "p": test.p,
                "p_aca_lower": test.effect,
                "holds": holds,
            }
        )

    significant = 0.05
    compare(
        "ACA's final fitness is at least as good as the GA's",
        "fitness",
        f"{PAPER['aca_fitness']} vs {PAPER['ga_fitness']}",
        lambda a, g, t: a <= g or t.p >= significant,
    )
    compare(
        "ACA stabilises in about 10 generations, the GA needs at least 30",
        "stabilises",
        f"about {PAPER['aca_stabilises']} vs at least {PAPER['ga_stabilises']}",
        lambda a, g, t: a <= 20 and g >= 30,
        "generations",
    )
    compare(
        "ACA path is smoother at corners: peak absolute error near corners",
        "corner_peak_error",
        "smoother (Fig. 9 vs 10)",
        lambda a, g, t: a < g and t.p < significant,
        "cm",
    )
    compare(
        "ACA path settles sooner after corners",
        "settling_distance",
        "shorter adjustment time",
        lambda a, g, t: a < g and t.p < significant,
        "cm",
    )
    compare(
        "ACA path is smoother: total variation of omega",
        "omega_variation",
        "smoother",
        lambda a, g, t: a < g and t.p < significant,
        "rad/s",
    )
    if not timing:
        return claims
    aca_ms, ga_ms = out["aca"]["ms_per_generation"], out["ga"]["ms_per_generation"]
    claims.append(
        {
            "claim": "ACA needs less time per generation than the GA",
            "paper": f"{PAPER['aca_ms'] / 1000:.3f} s vs {PAPER['ga_ms'] / 1000:.3f} s",
            "metric": "ms_per_generation",
            "unit": "ms",
            "aca": [aca_ms] * 3,
            "ga": [ga_ms] * 3,
            "u": float("nan"),
            "p": float("nan"),
            "p_aca_lower": float("nan"),
            "holds": aca_ms < 0.9 * ga_ms,
        }
    )
    return claims


def _fmt(triple, unit):
    med, lo, hi = triple
    if med == lo == hi:
        return f"{med:.4g}{' ' + unit if unit else ''}"
    return f"{med:.4g} [{lo:.4g}, {hi:.4g}]{' ' + unit if unit else ''}"


def write_report(out: dict, folder, command: str) -> None:
    """Markdown report and figures into ``folder`` (files written whole)."""
    import matplotlib

    matplotlib.use("Agg")
    from wfjax import plotting

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cfg = TuneConfig.from_dict(out["config"])
    # Figures: convergence bands, median runs' paths and errors.
    curves = {name: np.asarray(out[name]["best_fitness"]) for name in ("aca", "ga")}
    plotting.save(
        plotting.plot_convergence_bands(curves, {"aca": "ACA", "ga": "GA"}),
        folder / "reproduction-convergence.png",
    )
    medians = {}
    for name in ("aca", "ga"):
        fitness = _column(out, name, "fitness")
        k = int(np.argsort(fitness)[len(fitness) // 2])
        medians[name] = out[name]["rows"][k]
    trajectories = [api.simulate(medians[n]["gains"], cfg) for n in ("aca", "ga")]
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5), constrained_layout=True)
    for ax, tr, name in zip(axes, trajectories, ("aca", "ga"), strict=True):
        row = medians[name]
        plotting.plot_path(
            tr,
            [f"seed {row['seed']}, fitness {row['fitness']:.3f}"],
            ax=ax,
            title=f"{name.upper()}: median run",
        )
    plotting.save(fig, folder / "reproduction-path.png")
    plotting.save(
        plotting.plot_error(trajectories, ["ACA median run", "GA median run"]),
        folder / "reproduction-error.png",
    )

    lines = [
        "# Reproduction of the paper's claims",
        "",
        f"Made by `{command}`: the paper's settings (50 candidates, alpha 1, beta 5, evaporation 0.1,",
        f"Q 0.5; GA: same population and search space) on the default course, {out['seeds']} seeds",
        f"(0..{out['seeds'] - 1}), {out['generations']} generations each. Numbers are median "
        "[25th, 75th percentile] over seeds;",
        "p is a two-sided Mann-Whitney U test of ACA against GA; P(ACA lower) is the probability that a",
        "random ACA run scores lower than a random GA run.",
        "",
        "The paper's fitness 10.2104 depends on walls, speed, sensor and time step that the paper does not",
        "give; wfjax's course is its own (see README), so compare shapes and orders, not digits.",
        "",
        "| claim | paper | ACA | GA | p | P(ACA lower) | holds? |",
        "|---|---|---|---|---:|---:|---|",
    ]
    for c in out["claims"]:
        p = "" if np.isnan(c["p"]) else f"{c['p']:.2g}"
        eff = "" if np.isnan(c["p_aca_lower"]) else f"{c['p_aca_lower']:.2f}"
        lines.append(
            f"| {c['claim']} | {c['paper']} | {_fmt(c['aca'], c['unit'])} | "
            f"{_fmt(c['ga'], c['unit'])} | {p} | {eff} | {'yes' if c['holds'] else 'no'} |"
        )
    aca_ms, ga_ms = out["aca"]["ms_per_generation"], out["ga"]["ms_per_generation"]
    lines += [
        "",
        f"Per generation wfjax's ACA takes {aca_ms:.2f} ms and its GA {ga_ms:.2f} ms ({ga_ms / aca_ms:.1f}x, "
        "median of 5 runs of one colony); the paper reports 11.2x. Scoring the 50 robots dominates both, so",
        "the paper's gap says more about its implementation than about the algorithms.",
    ]
    if "euler_model" in out:
        lines += [
            "",
            "## The same claims under the Euler model",
            "",
            "Forward Euler (eq. 2 as printed), ideal wheels and the paper's plain MSE, the same seeds and",
            "settings: how much of each verdict belongs to the model rather than to the optimisers.",
            "",
            "| claim | ACA | GA | p | holds? | holds on the default model? |",
            "|---|---|---|---:|---|---|",
        ]
        for c, default in zip(out["euler_model"]["claims"], out["claims"], strict=False):
            lines.append(
                f"| {c['claim']} | {_fmt(c['aca'], c['unit'])} | {_fmt(c['ga'], c['unit'])} | "
                f"{c['p']:.2g} | {'yes' if c['holds'] else 'no'} | {'yes' if default['holds'] else 'no'} |"
            )
    lines += [
        "",
        "## Beyond the paper: ACOR, the continuous ant colony, with the same evaluations",
        "",
        "| | ACA (digit graph) | ACOR | p | P(ACOR lower) |",
        "|---|---|---|---:|---:|",
    ]
    for key, label, unit in (
        ("fitness", "final fitness", ""),
        ("stabilises", "stabilises at", "generations"),
        ("omega_variation", "total variation of omega", "rad/s"),
    ):
        aca, acor = _column(out, "aca", key), _column(out, "acor", key)
        test = stats.mann_whitney_u(acor, aca)
        lines.append(
            f"| {label} | {_fmt(stats.median_iqr(aca), unit)} | {_fmt(stats.median_iqr(acor), unit)} | "
            f"{test.p:.2g} | {test.effect:.2f} |"
        )
    crashed = {n: sum(r["crashed"] for r in out[n]["rows"]) for n in OPTIMIZERS}
    lines += [
        "",
        f"Runs whose best gains touch a wall: ACA {crashed['aca']}/{out['seeds']}, "
        f"GA {crashed['ga']}/{out['seeds']}, ACOR {crashed['acor']}/{out['seeds']}.",
        f"Wall time for all seeds in one compiled program: ACA {out['aca']['wall_s']:.1f} s, "
        f"GA {out['ga']['wall_s']:.1f} s, ACOR {out['acor']['wall_s']:.1f} s.",
        "",
        "Stabilisation is the first generation at which the best-so-far fitness is within 1% of its final",
        "value. Corner metrics are taken on the best gains' run: a corner visit is the stretch within",
        "2 x setpoint of a vertex; settling distance is the distance driven after a visit until |error|",
        "stays below 1 cm for 1 s.",
        "",
        "![convergence](reproduction-convergence.png)",
        "",
        "![paths of the median runs](reproduction-path.png)",
        "",
        "![error per step](reproduction-error.png)",
        "",
    ]
    files.write_text(folder / "reproduction.md", "\n".join(lines))
    import json

    plain = {k: v for k, v in out.items() if k not in OPTIMIZERS}
    for name in OPTIMIZERS:
        plain[name] = {k: v for k, v in out[name].items() if k != "results"}
    files.write_text(folder / "reproduction.json", json.dumps(plain, indent=1, default=float))
