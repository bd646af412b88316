"""Running a script of experiments/ as its users do, for the tests of those scripts."""

import pathlib
import subprocess
import sys

BENCHES = pathlib.Path(__file__).resolve().parents[2] / "experiments"


def run_bench(name, *args, stdin=None):
    """`python experiments/NAME ARGS...` with `stdin`; its CompletedProcess (text stdout, stderr)."""
    return subprocess.run([sys.executable, str(BENCHES / name), *map(str, args)], input=stdin,
                          capture_output=True, text=True)
