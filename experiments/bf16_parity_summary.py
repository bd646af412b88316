#!/usr/bin/env python3
"""The bf16 parity table from OUT/parity.jsonl (experiments/bf16_parity.sh): for each environment,
algorithm, precision and evaluation set, every metric's mean over seeds with its 95% CI
(Student t), and each run's training returns from its progress.csv (the last, and their mean
from learning_starts on), as a Markdown table on stdout, and the rows as
OUT/parity-summary.csv. Then seed by seed, for every metric: each seed's bf16 - f32 (both runs
of a seed share its named streams), their mean with its paired 95% CI and whether it covers
zero (the test docs/results/speed reads), and whether every bf16 seed lies inside the f32
seeds' range (the issue's rule, printed beside it: with three seeds a side it fails 4 times in
5 even with no difference); rows as OUT/parity-paired.csv.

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

def training_row(env, algo, precision, seed):
    """The run's training returns from its progress.csv (the mean of the last 100 episodes at
    each log): the last one, and their mean over the logs from learning_starts on (an area
    under the curve, less noisy than a few evaluation episodes); None without the file."""
    path = os.path.join(out, f"{env}-{algo}-{precision}", f"seed_{seed}", "progress.csv")
    try:
        with open(path, newline="") as f:
            logs = [r for r in csv.DictReader(f) if r.get("train/n_updates") and r.get("rollout/ep_rew_mean")]
    except OSError:
        return None
    returns = [float(r["rollout/ep_rew_mean"]) for r in logs if float(r["train/n_updates"]) > 0]
    if not returns:
        return None
    return {"env": env, "algo": algo, "precision": precision, "seed": seed, "set": "training",
            "final_return": returns[-1], "mean_return": sum(returns) / len(returns)}


for env, algo, precision, seed in sorted({(r["env"], r["algo"], r["precision"], r["seed"]) for r in latest.values()}):
    row = training_row(env, algo, precision, seed)
    if row:
        latest[(env, algo, precision, "training", seed)] = row
groups = collections.defaultdict(list)
for (env, algo, precision, s, _), r in sorted(latest.items()):
    groups[(env, algo, s, precision)].append(r)

keys = {"walker": ["distance", "forward_velocity", "return"], "racetrack": ["laps", "crash_rate", "return"]}


def metrics(env, s):
    return ["final_return", "mean_return"] if s == "training" else keys[env]


rows = []
print("| env | algo | set | precision | seeds | " + " | ".join(["metric 1", "metric 2", "metric 3"]) + " | per seed (metric 1) |")
print("|---|---|---|---|---|---|---|---|---|")
for (env, algo, s, precision), rs in sorted(groups.items()):
    ks = metrics(env, s)
    stats = [mean_ci([r[k] for r in rs]) for k in ks]
    cells = [f"{k} {m:.2f} ± {c:.2f}" if not math.isnan(c) else f"{k} {m:.2f}" for k, (m, c) in zip(ks, stats)]
    per_seed = " / ".join(f"{r[ks[0]]:.2f}" for r in sorted(rs, key=lambda r: r["seed"]))
    cells += [""] * (3 - len(cells))
    stats += [(math.nan, math.nan)] * (3 - len(stats))
    print(f"| {env} | {algo} | {s} | {precision} | {len(rs)} | " + " | ".join(cells) + f" | {per_seed} |")
    rows.append([env, algo, s, precision, len(rs)] + [x for st in stats for x in st])
with open(os.path.join(out, "parity-summary.csv"), "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["env", "algo", "set", "precision", "seeds", "m1_mean", "m1_ci95", "m2_mean", "m2_ci95", "m3_mean", "m3_ci95"])
    w.writerows(rows)

paired_rows = []
print()
print("| env | algo | set | metric | seeds | bf16 - f32 per seed | mean ± 95% CI (paired) | covers 0 | f32 range | bf16 inside |")
print("|---|---|---|---|---|---|---|---|---|---|")
for env, algo, s in sorted({(e, a, st) for (e, a, st, _) in groups}):
    by_seed = {p: {r["seed"]: r for r in groups.get((env, algo, s, p), [])} for p in ("f32", "bf16")}
    seeds = sorted(set(by_seed["f32"]) & set(by_seed["bf16"]))
    if not seeds:
        continue
    for k in metrics(env, s):
        diffs = [by_seed["bf16"][n][k] - by_seed["f32"][n][k] for n in seeds]
        m, c = mean_ci(diffs)
        lo, hi = min(by_seed["f32"][n][k] for n in seeds), max(by_seed["f32"][n][k] for n in seeds)
        inside = all(lo <= by_seed["bf16"][n][k] <= hi for n in seeds)
        covers = "" if math.isnan(c) else ("yes" if m - c <= 0 <= m + c else "no")
        ci = f"{m:+.2f}" if math.isnan(c) else f"{m:+.2f} ± {c:.2f}"
        per = " / ".join(f"{d:+.2f}" for d in diffs)
        print(f"| {env} | {algo} | {s} | {k} | {len(seeds)} | {per} | {ci} | {covers} | {lo:.2f} - {hi:.2f} | {'yes' if inside else 'no'} |")
        paired_rows.append([env, algo, s, k, len(seeds), m, c, covers, lo, hi, inside])
with open(os.path.join(out, "parity-paired.csv"), "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["env", "algo", "set", "metric", "seeds", "diff_mean", "diff_ci95", "covers_zero", "f32_min", "f32_max", "bf16_inside"])
    w.writerows(paired_rows)
