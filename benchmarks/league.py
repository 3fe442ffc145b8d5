"""An equal-budget league: every wfjax optimiser and the peers a user would pick instead.

    python benchmarks/league.py [--quick] [--seeds N] [--json PATH] [--md PATH]

Each method gets the same budget of evaluations (population 50 x 300 generations = 15,000; a
budget counter stops a peer that asks for more, mid-batch) on five problems: the default
wall-following problem (``wfjax.evaluate``, default model) and 3-D sphere, Rosenbrock,
Rastrigin and Ackley with their optimum off-centre in the gain box. Peers (the ``bench``
extra): the ``cma`` package (CMA-ES, popsize 50, the box as bounds), scipy's
``differential_evolution`` (``vectorized=True``, 51 per generation, no polish), mealpy's ACOR
when installed (``pip install --no-deps mealpy``: its numpy<=1.26 pin conflicts with jax's
numpy>=2, and it runs on numpy 2; it scores one candidate per call, so on the robot problem it
gets the first 10 seeds), and uniform random search; all score through the same functions.

Reported per method and problem over the seeds: median, quartiles and worst final best;
evaluations until the best so far is within 5% of the best any method found (5% of |best| +
1e-3, so that optima at 0 have a scale); the Mann-Whitney U test's two-sided p against the
method with the lowest median. ``docs/league.md`` (the table) and ``docs/league.png``
(median and quartile bands of the best so far against evaluations) are written by this script.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import wfjax

DEVICES = wfjax.use_cpu_cores()

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from machine import cpu_name  # noqa: E402

POPULATION = 50
MEALPY_ROBOT_SEEDS = 10
ROOT = Path(__file__).resolve().parent.parent

BOX = wfjax.TuneConfig().encoding
UNCONSTRAINED = wfjax.RequirementsConfig.none()  # the league scores the paper's problem
LOWER, UPPER = np.asarray(BOX.lower, np.float64), np.asarray(BOX.upper, np.float64)
OPTIMUM = np.array([0.71, 0.23, 0.58])  # off-centre, inside the box


def _unit(g):
    return (g - LOWER) / (UPPER - LOWER)


def sphere(g):
    z = 10.0 * (_unit(g) - OPTIMUM)
    return jnp.sum(z * z, axis=1)


def rosenbrock(g):
    z = 4.0 * (_unit(g) - OPTIMUM) + 1.0  # optimum at z = (1, 1, 1)
    return jnp.sum(100.0 * (z[:, 1:] - z[:, :-1] ** 2) ** 2 + (1.0 - z[:, :-1]) ** 2, axis=1)


def rastrigin(g):
    z = 10.24 * (_unit(g) - OPTIMUM)  # the usual [-5.12, 5.12] spread over the box
    return 10.0 * 3 + jnp.sum(z * z - 10.0 * jnp.cos(2.0 * jnp.pi * z), axis=1)


def ackley(g):
    z = 65.536 * (_unit(g) - OPTIMUM) / 2.0
    a = -20.0 * jnp.exp(-0.2 * jnp.sqrt(jnp.mean(z * z, axis=1)))
    return a - jnp.exp(jnp.mean(jnp.cos(2.0 * jnp.pi * z), axis=1)) + 20.0 + jnp.e


FUNCTIONS = {"sphere": sphere, "rosenbrock": rosenbrock, "rastrigin": rastrigin, "ackley": ackley}
WFJAX_METHODS = {
    "wfjax aca (paper)": {"optimizer": "aca"},
    "wfjax mmas": {"optimizer": "mmas"},
    "wfjax ga": {"optimizer": "ga"},
    "wfjax acor": {"optimizer": "acor"},
    "wfjax evosax CMA_ES": {"optimizer": "evosax"},
}


class BudgetSpent(Exception):
    pass


class Budget:
    """Counts evaluations of a batched objective and records the best so far after each batch;
    a batch that would exceed the budget is cut to it and ends the run."""

    def __init__(self, fn, limit: int):
        self.fn, self.limit, self.used = fn, limit, 0
        self.best = np.inf
        self.curve = []  # (evaluations, best so far)

    def __call__(self, gains):
        gains = np.atleast_2d(np.asarray(gains, np.float64))
        room = self.limit - self.used
        if room <= 0:
            raise BudgetSpent
        cut = gains[:room]
        values = np.asarray(self.fn(np.clip(cut, LOWER, UPPER)), np.float64)
        values = np.where(np.isfinite(values), values, np.inf)
        self.used += len(cut)
        self.best = min(self.best, float(values.min()))
        self.curve.append((self.used, self.best))
        if len(cut) < len(gains):
            raise BudgetSpent
        return values


def _problem_fn(problem, cfg):
    if problem == "robot":
        return lambda g: wfjax.evaluate(np.asarray(g, np.float32), cfg)
    fn = FUNCTIONS[problem]
    return lambda g: np.asarray(fn(jnp.asarray(g, jnp.float32)))


def run_wfjax(problem, method, seeds, generations):
    cfg = wfjax.TuneConfig(
        population=POPULATION, generations=generations, requirements=UNCONSTRAINED, **WFJAX_METHODS[method]
    )
    if problem == "robot":
        results = wfjax.tune_seeds(cfg, seeds)
    else:
        results = wfjax.minimize_seeds(FUNCTIONS[problem], cfg, seeds)
    evaluations = POPULATION * np.arange(1, generations + 1)
    return [(r.fitness, evaluations, np.asarray(r.history.best_fitness, np.float64)) for r in results]


def run_peer(problem, method, seed, budget_size, cfg):
    budget = Budget(_problem_fn(problem, cfg), budget_size)
    rng = np.random.default_rng(seed)
    try:
        if method == "random search":
            while True:
                budget(rng.uniform(LOWER, UPPER, (POPULATION, 3)))
        elif method == "cma (CMA-ES)":
            import cma

            es = cma.CMAEvolutionStrategy(
                (LOWER + UPPER) / 2,
                0.3 * float(np.max(UPPER - LOWER)),
                {
                    "popsize": POPULATION,
                    "bounds": [list(LOWER), list(UPPER)],
                    "seed": seed + 1,
                    "verbose": -9,
                },
            )
            while True:
                xs = es.ask()
                es.tell(xs, list(budget(np.asarray(xs))))
        elif method == "scipy differential_evolution":
            from scipy.optimize import differential_evolution

            differential_evolution(
                lambda x: budget(np.asarray(x).T),
                list(zip(LOWER, UPPER, strict=True)),
                popsize=17,  # 17 x 3 = 51 per generation
                maxiter=budget_size,
                tol=0.0,
                polish=False,
                vectorized=True,
                updating="deferred",
                seed=seed,
            )
        elif method == "mealpy ACOR":
            from mealpy import FloatVar
            from mealpy.swarm_based.ACOR import OriginalACOR

            model = OriginalACOR(epoch=budget_size, pop_size=POPULATION)
            model.solve(
                {
                    "obj_func": lambda x: float(budget(np.asarray(x)[None])[0]),
                    "bounds": FloatVar(lb=list(LOWER), ub=list(UPPER)),
                    "minmax": "min",
                    "log_to": None,
                },
                seed=seed,
            )
    except BudgetSpent:
        pass
    curve = np.asarray(budget.curve)
    return budget.best, curve[:, 0], curve[:, 1]


def peers_available():
    names = ["random search"]
    for module, name in (
        ("cma", "cma (CMA-ES)"),
        ("scipy", "scipy differential_evolution"),
        ("mealpy", "mealpy ACOR"),
    ):
        try:
            __import__(module)
            names.append(name)
        except ImportError:
            print(f"league: {module} not installed, {name} left out", file=sys.stderr)
    return names


def evaluations_to(target, evaluations, best):
    reached = np.nonzero(best <= target)[0]
    return float(evaluations[reached[0]]) if reached.size else np.nan


def summarise(runs_by_method):
    from scipy.stats import mannwhitneyu

    finals = {m: np.array([r[0] for r in runs]) for m, runs in runs_by_method.items()}
    best_found = min(float(np.min(f)) for f in finals.values())
    target = best_found + 0.05 * abs(best_found) + 1e-3
    leader = min(finals, key=lambda m: np.median(finals[m]))
    rows = {}
    for method, runs in runs_by_method.items():
        f = finals[method]
        to_target = [evaluations_to(target, ev, b) for _, ev, b in runs]
        reached = [t for t in to_target if np.isfinite(t)]
        p = (
            1.0
            if method == leader
            else float(mannwhitneyu(f, finals[leader], alternative="two-sided").pvalue)
        )
        rows[method] = {
            "median": float(np.median(f)),
            "q1": float(np.percentile(f, 25)),
            "q3": float(np.percentile(f, 75)),
            "worst": float(np.max(f)),
            "evaluations_to_within_5pct_median": float(np.median(reached)) if reached else None,
            "reached": len(reached),
            "p_vs_leader": p,
        }
    return {"best_found": best_found, "target": target, "leader": leader, "rows": rows}


def band(runs, grid):
    values = np.stack([np.interp(grid, ev, b, left=np.nan) for _, ev, b in runs])
    with warnings.catch_warnings():  # before a method's first batch every seed is NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanpercentile(values, [25, 50, 75], axis=0)


def figure(all_runs, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    problems = list(all_runs)
    fig, axes = plt.subplots(1, len(problems), figsize=(4.2 * len(problems), 3.6), squeeze=False)
    for ax, problem in zip(axes[0], problems, strict=True):
        runs_by_method = all_runs[problem]
        budget = max(float(ev[-1]) for runs in runs_by_method.values() for _, ev, _ in runs)
        grid = np.linspace(POPULATION, budget, 120)
        floor = min(float(np.min(b)) for runs in runs_by_method.values() for _, _, b in runs)
        for method, runs in runs_by_method.items():
            q1, med, q3 = band(runs, grid)
            shift = 0.0 if problem == "robot" else 1e-12 - min(floor, 0.0)
            (line,) = ax.plot(grid, med + shift, label=method, lw=1.2)
            ax.fill_between(grid, q1 + shift, q3 + shift, color=line.get_color(), alpha=0.15)
        if problem != "robot":
            ax.set_yscale("log")
        ax.set_title(problem)
        ax.set_xlabel("evaluations")
    axes[0][0].set_ylabel("best so far (median, quartiles)")
    axes[0][-1].legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(out) -> str:
    lines = [
        "# Equal-budget league",
        "",
        f"Written by `python benchmarks/league.py` ({out['seeds']} seeds, {out['budget']} evaluations each, "
        f"population {POPULATION}; {out['machine']}; {out['wall_s']:.0f} s). Lower is better. "
        '"to 5%": median evaluations until the best so far is within 5% of the best any method found '
        "(5% of |best| + 1e-3), over the seeds that reach it (how many in brackets). p: Mann-Whitney U, "
        "two-sided, against the method with the lowest median (bold). mealpy's ACOR scores one "
        f"candidate per call and runs {MEALPY_ROBOT_SEEDS} seeds on the robot problem.",
        "",
        "![convergence](league.png)",
        "",
    ]
    for problem, s in out["problems"].items():
        lines += [
            f"## {problem}",
            "",
            f"Best found {s['best_found']:.6g}; target {s['target']:.6g}.",
            "",
            "| method | median | quartiles | worst | to 5% | p |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        for method, r in sorted(s["rows"].items(), key=lambda kv: kv[1]["median"]):
            name = f"**{method}**" if method == s["leader"] else method
            reach = r["evaluations_to_within_5pct_median"]
            reach = f"{reach:.0f} ({r['reached']})" if reach is not None else f"never (0/{out['seeds']})"
            lines.append(
                f"| {name} | {r['median']:.6g} | {r['q1']:.6g} - {r['q3']:.6g} | {r['worst']:.6g} | {reach} "
                f"| {r['p_vs_leader']:.2g} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="5 seeds, 60 generations")
    parser.add_argument("--seeds", type=int, help="seeds per method (default 30; 5 with --quick)")
    parser.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "league.json")
    parser.add_argument("--md", type=Path, default=ROOT / "docs" / "league.md")
    parser.add_argument("--problems", nargs="*", default=["robot", *FUNCTIONS])
    args = parser.parse_args(argv)
    seeds = list(range(args.seeds or (5 if args.quick else 30)))
    generations = 60 if args.quick else 300
    budget = POPULATION * generations
    cfg = wfjax.TuneConfig(requirements=UNCONSTRAINED)
    start = time.perf_counter()
    peers = peers_available()
    all_runs, problems = {}, {}
    for problem in args.problems:
        runs = {}
        for method in WFJAX_METHODS:
            t = time.perf_counter()
            runs[method] = run_wfjax(problem, method, seeds, generations)
            print(f"{problem}: {method} {time.perf_counter() - t:.1f} s", file=sys.stderr)
        for method in peers:
            t = time.perf_counter()
            # mealpy scores one candidate per call: on the robot, 15,000 calls of about 1.5 ms
            # each per seed, so it gets the first MEALPY_ROBOT_SEEDS seeds there
            mine = seeds[:MEALPY_ROBOT_SEEDS] if (method == "mealpy ACOR" and problem == "robot") else seeds
            runs[method] = [run_peer(problem, method, s, budget, cfg) for s in mine]
            print(f"{problem}: {method} {time.perf_counter() - t:.1f} s", file=sys.stderr)
        all_runs[problem] = runs
        problems[problem] = summarise(runs)
    out = {
        "seeds": len(seeds),
        "budget": budget,
        "devices": DEVICES,
        "machine": f"{DEVICES} CPU device(s)",
        "problems": problems,
        "wall_s": time.perf_counter() - start,
    }
    out["machine"] = f"{cpu_name()}, {DEVICES} CPU device(s)"
    args.json.write_text(json.dumps(out, indent=1) + "\n")
    args.md.parent.mkdir(parents=True, exist_ok=True)
    figure(all_runs, args.md.with_suffix(".png"))
    args.md.write_text(markdown(out) + "\n")
    print(markdown(out))
    return out


if __name__ == "__main__":
    main()
