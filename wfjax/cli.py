"""The ``wfjax`` command line.

Bad input exits with status 2 and one line on stderr naming the problem; no traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

USAGE_ERROR = 2


class UsageError(Exception):
    """A problem with the user's input, reported in one line."""


def _load(args):
    import wfjax

    cfg = wfjax.load_config(args.config) if args.config else wfjax.TuneConfig()
    return cfg


def _prepare_out(out: Path, force: bool, names: list[str]) -> None:
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    existing = [n for n in names if (out / n).exists()]
    if existing and not force:
        raise UsageError(f"{out} already holds results ({', '.join(existing)}); use --force to overwrite")
    out.mkdir(parents=True, exist_ok=True)


def cmd_simulate(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import wfjax
    from wfjax import plotting

    cfg = _load(args)
    out = Path(args.out)
    _prepare_out(out, args.force, ["path.png", "error.png"])
    tr = wfjax.simulate(tuple(args.gains), cfg)
    s = tr.summary
    plotting.save(
        plotting.plot_path(tr, [f"Kp={args.gains[0]:g} Ki={args.gains[1]:g} Kd={args.gains[2]:g}"]),
        out / "path.png",
    )
    plotting.save(plotting.plot_error(tr), out / "error.png")
    print(
        f"course {cfg.course.preset}: fitness {s['fitness']:.4f} ({cfg.simulation.objective}), "
        f"crashed {bool(s['crashed'])}, lost {s['lost_steps']} steps, progress {s['progress']:.0f} cm"
    )
    print(f"wrote {out / 'path.png'} and {out / 'error.png'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wfjax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="simulate one gain set and draw its path")
    sim.add_argument("--config", help="TOML file mirroring TuneConfig")
    sim.add_argument("--gains", type=float, nargs=3, default=(0.3, 0.0, 0.3), metavar=("KP", "KI", "KD"))
    sim.add_argument("--out", default="wfjax-out", help="output folder (default: wfjax-out)")
    sim.add_argument("--force", action="store_true", help="overwrite results already in --out")
    sim.set_defaults(func=cmd_simulate)
    return parser


class _Parser(argparse.ArgumentParser):
    pass


def main(argv=None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed its one-line usage error
        return int(exc.code or 0)
    try:
        return args.func(args)
    except (UsageError, ValueError, FileNotFoundError) as err:
        print(f"wfjax: error: {err}", file=sys.stderr)
        return USAGE_ERROR
