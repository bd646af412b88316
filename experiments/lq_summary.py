"""The learning-quality tables: per run tag and evaluation set, the mean over seeds (and the 95%
CI over seeds, Student's t) of laps, lap time, crash rate and return (racetrack) or distance,
forward velocity and return (Walker2d), from OUT/results.jsonl (experiments/lq_runs.sh) and
OUT/sb3-*-seed_*.json (experiments/sb3_racetrack.py). Writes Markdown to stdout and the rows as CSV
to OUT/summary.csv (racetrack) and OUT/summary-walker2d.csv.

  python experiments/lq_summary.py ~/.cache/sacmoe/experiments/lq
"""

import collections
import csv
import glob
import json
import math
import os

import benchlib

out = benchlib.out_folder(__doc__)
rows = collections.defaultdict(list)  # (tag, set) -> [per-seed dict]
latest = {}  # (tag, set, seed) -> the last evaluation (lq_runs.sh re-evaluates finished runs)
for r in benchlib.read_jsonl(os.path.join(out, "results.jsonl"), "experiments/lq_runs.sh"):
    latest[(r["tag"], r["set"], r["seed"])] = r
for (tag, s, _), r in latest.items():
    rows[(tag, s)].append(r)
for path in sorted(glob.glob(os.path.join(out, "sb3-*-seed_*.json"))):
    v = json.load(open(path))
    tag = "sb3-" + os.path.basename(path).split("-", 1)[1].rsplit("-seed_", 1)[0]
    for s, m in v["sets"].items():
        rows[(tag, s)].append({"seed": v["seed"], "laps": m["laps"], "lap_time": m["lap_time"],
                               "crash_rate": m["crash_rate"], "return": m["return"]})


def mean_ci(xs):
    """benchlib.mean_ci over the values present (None for a missing mean or interval)."""
    xs = [x for x in xs if x is not None and not (isinstance(x, float) and math.isnan(x))]
    if not xs:
        return None, None
    m, ci = benchlib.mean_ci(xs)
    return m, None if math.isnan(ci) else ci


def fmt(m, ci, d):
    if m is None:
        return "-"
    return f"{m:.{d}f}" + (f" ± {ci:.{d}f}" if ci is not None else "")


TABLES = [
    ("summary.csv", ["laps", "lap_time", "crash_rate", "return"], ["laps", "lap time (s)", "crash rate", "return"], [2, 1, 2, 0]),
    ("summary-walker2d.csv", ["distance", "forward_velocity", "return"], ["distance (m)", "forward velocity (m/s)", "return"], [1, 2, 0]),
]
for csv_name, keys, heads, digits in TABLES:
    chosen = {k: rs for k, rs in rows.items() if keys[0] in rs[0]}
    if not chosen:
        continue
    print("| run | set | seeds | " + " | ".join(heads) + " |")
    print("|---|---|---|" + "---|" * len(keys))
    with open(os.path.join(out, csv_name), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run", "set", "seeds"] + [f"{k}_{s}" for k in keys for s in ("mean", "ci95")])
        for (tag, s), rs in sorted(chosen.items()):
            stats = [mean_ci([r.get(k) for r in rs]) for k in keys]
            w.writerow([tag, s, len(rs)] + [x for st in stats for x in st])
            cells = [fmt(*st, d) for st, d in zip(stats, digits)]
            print(f"| {tag} | {s} | {len(rs)} | " + " | ".join(cells) + " |")
    print()
