#!/usr/bin/env python3
"""The bf16 parity table from OUT/parity.jsonl (experiments/bf16_parity.sh): for each environment,
algorithm, precision and evaluation set, every metric's mean over seeds with its 95% CI
(Student t), as a Markdown table on stdout, and the rows as OUT/parity-summary.csv.

    python3 experiments/bf16_parity_summary.py ~/.cache/sacmoe/experiments/bf16
"""
import collections
import csv
import math
import os

from benchlib import mean_ci, out_folder, read_jsonl

out = out_folder(__doc__)
latest = {}
for r in read_jsonl(os.path.join(out, "parity.jsonl"), "experiments/bf16_parity.sh"):
    latest[(r["env"], r["algo"], r["precision"], r["set"], r["seed"])] = r
groups = collections.defaultdict(list)
for (env, algo, precision, s, _), r in sorted(latest.items()):
    groups[(env, algo, s, precision)].append(r)

keys = {"walker": ["distance", "forward_velocity", "return"], "racetrack": ["laps", "crash_rate", "return"]}
rows = []
print("| env | algo | set | precision | seeds | " + " | ".join(["metric 1", "metric 2", "return"]) + " | per seed (metric 1) |")
print("|---|---|---|---|---|---|---|---|---|")
for (env, algo, s, precision), rs in sorted(groups.items()):
    ks = keys[env]
    stats = [mean_ci([r[k] for r in rs]) for k in ks]
    cells = [f"{k} {m:.2f} ± {c:.2f}" if not math.isnan(c) else f"{k} {m:.2f}" for k, (m, c) in zip(ks, stats)]
    per_seed = " / ".join(f"{r[ks[0]]:.2f}" for r in sorted(rs, key=lambda r: r["seed"]))
    print(f"| {env} | {algo} | {s} | {precision} | {len(rs)} | " + " | ".join(cells) + f" | {per_seed} |")
    rows.append([env, algo, s, precision, len(rs)] + [x for st in stats for x in st])
with open(os.path.join(out, "parity-summary.csv"), "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["env", "algo", "set", "precision", "seeds", "m1_mean", "m1_ci95", "m2_mean", "m2_ci95", "return_mean", "return_ci95"])
    w.writerows(rows)
