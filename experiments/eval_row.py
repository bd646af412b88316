"""One JSON line from `sacmoe eval --json` (read on stdin) for the bench scripts' result files:
the given KEY=VALUE labels (integers as numbers), each metric's mean under its own name
(`crashed` as `crash_rate`), and the mean return.

    sacmoe eval --run RUN --contexts SET --json | python3 experiments/eval_row.py tag=T seed=0 set=SET
"""

import json
import sys

from benchlib import fail


def label(value):
    try:
        return int(value)
    except ValueError:
        return value


def metric_means(text, source="stdin"):
    """Each metric's mean (`crashed` as `crash_rate`) and the mean return (`return`) of the
    output of `sacmoe eval --json` read from `source`, or a clear error naming it."""
    try:
        v = json.loads(text)
        means = {("crash_rate" if k == "crashed" else k): m["mean"] for k, m in v["metrics"].items()}
        return {**means, "return": v["mean_return"]}
    except (json.JSONDecodeError, KeyError, TypeError, AttributeError):
        fail(f"{source} is not the JSON of `sacmoe eval --json` (did the eval fail?)")


def main():
    bad = [a for a in sys.argv[1:] if "=" not in a]
    if bad:
        fail(f"labels are KEY=VALUE, not {bad[0]!r}")
    row = {k: label(v) for k, v in (a.split("=", 1) for a in sys.argv[1:])}
    print(json.dumps({**row, **metric_means(sys.stdin.read())}))


if __name__ == "__main__":
    main()
