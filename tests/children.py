"""Python child processes (other device counts, other environment variables), run side by side."""

import json
import os
import subprocess
import sys


def run_json(*jobs: tuple[list[str], dict], timeout: float | None = None) -> list:
    """Each job, (the interpreter's arguments, environment variables to add), run at once; the
    JSON document each prints, in order (a failed child fails the test with its stderr; one
    still running after ``timeout`` s is killed and fails it too)."""
    procs = [
        subprocess.Popen(
            [sys.executable, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, **env},
        )
        for args, env in jobs
    ]  # fmt: skip
    outs = []
    for proc in procs:
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            raise AssertionError(f"still running after {timeout} s (killed): {err}") from None
        assert proc.returncode == 0, err
        outs.append(json.loads(out))
    return outs
