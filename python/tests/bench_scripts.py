"""Running a script of benches/ as its users do, for the tests of those scripts."""

import pathlib
import subprocess
import sys

BENCHES = pathlib.Path(__file__).resolve().parents[2] / "benches"


def run_bench(name, *args, stdin=None):
    """`python benches/NAME ARGS...` with `stdin`; its CompletedProcess (text stdout, stderr)."""
    return subprocess.run([sys.executable, str(BENCHES / name), *map(str, args)], input=stdin,
                          capture_output=True, text=True)
