"""Colonies per second of ``wfjax study`` on 1 process and on 2 processes (jax.distributed,
localhost), and the projected wall time of the issue's 18,750-colony grid.

Each configuration runs the same study (default: the paper's ACA, 300 generations, 4 values of
aca.beta x 16 seeds = 64 colonies) as a fresh ``python -m wfjax study`` command, twice: the
first fills a private persistent compilation cache, the second is timed (wall clock of the
whole command: start-up, loading the programs, the run, the table). Usage:

    python benchmarks/study_scaling.py [--quick] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from machine import cpu_name  # noqa: E402

GRID = 5**4 * 30  # the 5 x 5 x 5 x 5 grid over 30 seeds


def study_file(folder: Path, seeds: int, generations: int) -> Path:
    path = folder / "scaling.toml"
    path.write_text(
        f"seeds = {seeds}\nbatch = 16\n[base]\ngenerations = {generations}\n"
        '[axes]\n"aca.beta" = [1.0, 2.0, 5.0, 10.0]\n'
    )
    return path


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        return sock.getsockname()[1]


def run(path: Path, out: Path, processes: int, cores: int, cache: str) -> float:
    """Wall seconds of one ``wfjax study`` over ``processes`` processes of ``cores`` cores."""
    env = {**os.environ, "WFJAX_COMPILATION_CACHE": cache}
    base = [
        sys.executable,
        "-m",
        "wfjax",
        "study",
        str(path),
        "--out",
        str(out),
        "--force",
        "--cores",
        str(cores),
    ]
    port = free_port()
    commands = [
        base
        if processes == 1
        else [
            *base,
            "--coordinator",
            f"localhost:{port}",
            "--num-processes",
            str(processes),
            "--process-id",
            str(i),
        ]
        for i in range(processes)
    ]
    start = time.perf_counter()
    procs = [
        subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        for c in commands
    ]
    for p in procs:
        _, err = p.communicate()
        if p.returncode:
            raise RuntimeError(err[-3000:])
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="4 seeds, 50 generations")
    parser.add_argument("--json", help="write the numbers here")
    args = parser.parse_args()
    seeds, generations = (4, 50) if args.quick else (16, 300)
    colonies = 4 * seeds
    cores = os.cpu_count() or 1
    results = {
        "cpu": cpu_name(),
        "cores": cores,
        "colonies": colonies,
        "generations": generations,
        "runs": [],
    }
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        path = study_file(folder, seeds, generations)
        cache = str(folder / "xla")
        configs = [
            (1, cores, f"1 process, {cores} cores as devices"),
            (2, max(1, cores // 2), f"2 processes (jax.distributed), {max(1, cores // 2)} core each"),
        ]
        for processes, per, label in configs:
            run(path, folder / "warm", processes, per, cache)  # compiles into the cache
            wall = run(path, folder / "timed", processes, per, cache)
            rate = colonies / wall
            row = {
                "label": label,
                "processes": processes,
                "cores_per_process": per,
                "wall_s": round(wall, 2),
                "colonies_per_s": round(rate, 3),
                "grid_hours_this_machine": round(GRID / rate / 3600, 2),
            }
            results["runs"].append(row)
            print(
                f"{label}: {colonies} colonies in {wall:.1f} s = {rate:.2f} colonies/s; "
                f"the {GRID}-colony grid ({generations} generations): {GRID / rate / 3600:.1f} h here"
            )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
