"""Two cells of a reproduced table compared seed by seed: per evaluation set, each seed's
difference A - B of one metric, their mean and its paired 95% CI (Student's t over the seeds
both cells have). The cells' runs of one seed share its named streams (warm-up, resets,
training contexts), so the paired interval is narrower than the two cells' intervals when the
seed moves both alike. Reads OUT/tableN-seeds.csv (or -partial-seeds.csv), which
`sacmoe reproduce` writes beside the table.

  python experiments/paired.py OUT/table3-seeds.csv sac-moe-A sac-uptrue-A [--metric distance] [--set walker-eval:1.0 ...]

Prints a Markdown table; with several B cells, one row per B and set. The metric defaults to
the CSV's first one (laps on the racetrack, distance on Walker2d). Exit code 2 names an unknown
cell, metric or set.
"""

import argparse
import csv
import math

from benchlib import fail, mean_ci


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("csv", help="OUT/tableN-seeds.csv from sacmoe reproduce")
    p.add_argument("a", help="cell A (its name in the table file, e.g. sac-moe-A)")
    p.add_argument("b", nargs="+", help="cell(s) B, each compared with A")
    p.add_argument("--metric", help="column to compare (default: the first metric)")
    p.add_argument("--set", action="append", dest="sets", help="evaluation set(s) (default: every set)")
    a = p.parse_args()
    if not a.csv.endswith("seeds.csv"):
        fail(f"{a.csv} is not a per-seed table: pass OUT/tableN-seeds.csv, which sacmoe reproduce writes beside tableN.csv")
    try:
        with open(a.csv, newline="") as f:
            reader = csv.DictReader(f)
            cols = reader.fieldnames or []
            rows = list(reader)
    except OSError as e:
        fail(f"cannot read {a.csv}: {e.strerror}; run sacmoe reproduce (or its --status) first")
    if cols[:5] != ["cell", "model", "curriculum", "seed", "eval_set"]:
        fail(f"{a.csv} is not a per-seed table of sacmoe reproduce (its columns: {', '.join(cols)})")
    metric = a.metric or cols[5]
    if metric not in cols[5:-1]:
        fail(f"{a.csv} has no metric {metric}: it has {', '.join(cols[5:-1])}")
    value = {}
    for line, r in enumerate(rows, 2):
        if not (r["seed"] or "").isdigit():
            fail(f"{a.csv} line {line}: the seed is not a number (a field with a comma that is not quoted?)")
        value[(r["cell"], r["eval_set"], int(r["seed"]))] = r[metric]
    cells = list(dict.fromkeys(r["cell"] for r in rows))
    sets = list(dict.fromkeys(r["eval_set"] for r in rows))
    for c in [a.a] + a.b:
        if c not in cells:
            fail(f"{a.csv} has no cell {c}: it has {', '.join(cells)}")
    for s in a.sets or []:
        if s not in sets:
            fail(f"{a.csv} has no evaluation set {s}: it has {', '.join(sets)}")
    print(f"| {a.a} - B | eval set | {metric} per seed (A - B) | mean | paired 95% CI | seeds |")
    print("|---|---|---|---|---|---|")
    for b in a.b:
        for s in a.sets or sets:
            seeds = sorted(k[2] for k in value if k[0] == a.a and k[1] == s and (b, s, k[2]) in value)
            diffs = {}
            for seed in seeds:
                va, vb = value[(a.a, s, seed)], value[(b, s, seed)]
                if va != "" and vb != "":
                    diffs[seed] = float(va) - float(vb)
            if not diffs:
                print(f"| {b} | {s} | | | | 0 |")
                continue
            mean, ci = mean_ci(list(diffs.values()))
            per = " / ".join(f"{d:+.3g}" for d in diffs.values())
            interval = "" if math.isnan(ci) else f"{mean - ci:+.3g} to {mean + ci:+.3g}"
            print(f"| {b} | {s} | {per} | {mean:+.3g} | {interval} | {', '.join(map(str, diffs))} |")


if __name__ == "__main__":
    main()
