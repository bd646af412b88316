"""One JSON line from `sacmoe eval --json` (read on stdin) for the bench scripts' result files:
the given KEY=VALUE labels (integers as numbers), each metric's mean under its own name
(`crashed` as `crash_rate`), and the mean return.

    sacmoe eval --run RUN --contexts SET --json | python3 benches/eval_row.py tag=T seed=0 set=SET
"""

import json
import sys


def label(value):
    try:
        return int(value)
    except ValueError:
        return value


def main():
    row = {k: label(v) for k, v in (a.split("=", 1) for a in sys.argv[1:])}
    v = json.load(sys.stdin)
    row.update({("crash_rate" if k == "crashed" else k): m["mean"] for k, m in v["metrics"].items()})
    row["return"] = v["mean_return"]
    print(json.dumps(row))


if __name__ == "__main__":
    main()
