"""What the bench scripts share: a clear error (exit 2, never a backtrace), JSON-lines files
read with the line that is wrong named, and the mean with its 95% CI over seeds (Student's t,
as crates/sacmoe-core/src/stats.rs), the rows of an `analyze` folder. A script in experiments/ imports it as `benchlib` (Python
puts the script's own folder first on the path)."""

import csv
import json
import math
import os
import sys

# Two-sided 97.5% quantiles of Student's t, 1..30 degrees of freedom; 1.96 beyond.
T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042]


def fail(message):
    """Print `script.py: message` to stderr and exit with code 2."""
    print(f"{os.path.basename(sys.argv[0])}: {message}", file=sys.stderr)
    sys.exit(2)


def mean_ci(values):
    """The mean of `values` and the half-width of its 95% CI (NaN with fewer than two)."""
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, math.nan
    var = sum((v - mean) ** 2 for v in values) / (n - 1)
    t = T975[n - 2] if n - 2 < len(T975) else 1.96
    return mean, t * math.sqrt(var / n)


def read_jsonl(path, producer):
    """Every line of the JSON-lines file `path` (written by `producer`), or a clear error."""
    try:
        with open(path) as f:
            lines = f.readlines()
    except OSError as e:
        fail(f"cannot read {path}: {e.strerror}; pass the OUT folder of {producer}")
    rows = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as e:
            fail(f"{path} line {n} is not JSON ({e.msg}): a run stopped mid-write? remove that line and rerun")
    return rows


def read_analysis(d):
    """The rows of a `sacmoe analyze --out` folder `d` (a pathlib.Path): specialisation.csv's
    all, expert_activation.csv's by the authors' count (`state_top1`); or a clear error."""
    spec_path, act_path = d / "specialisation.csv", d / "expert_activation.csv"
    if not spec_path.is_file() or not act_path.is_file():
        fail(f"{d} has no specialisation.csv / expert_activation.csv: is it a `sacmoe analyze --out` folder?")
    with spec_path.open() as f:
        spec = list(csv.DictReader(f))
    with act_path.open() as f:
        act = [r for r in csv.DictReader(f) if r["count"] == "state_top1"]
    return spec, act


def folders_and_csv(doc, hint):
    """The arguments of a table script, `[--csv FILE] FOLDER [FOLDER ...]`: (FILE or None, the
    folders); -h / --help prints `doc`; no folder is an error whose message gives `hint`."""
    args = sys.argv[1:]
    if args[:1] in (["-h"], ["--help"]):
        print(doc.strip())
        sys.exit(0)
    csv_path = None
    if args[:1] == ["--csv"]:
        if len(args) < 2:
            fail("--csv needs a file name")
        csv_path, args = args[1], args[2:]
    if not args:
        fail(f"give one or more {hint}")
    return csv_path, args


def write_csv(path, rows):
    """`rows` (dicts with the same keys, the first's order) as a CSV file with a header."""
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def out_folder(doc):
    """The one argument of a summary script, OUT; -h / --help prints `doc`."""
    if len(sys.argv) == 2 and sys.argv[1] in ("-h", "--help"):
        print(doc.strip())
        sys.exit(0)
    if len(sys.argv) != 2:
        print(doc.strip(), file=sys.stderr)
        fail("pass one argument, the OUT folder")
    return sys.argv[1]
