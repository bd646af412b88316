"""Issue 36: Walker2d's specialisation over seeds, budget by budget, from committed analyses.

    python experiments/router_seeds.py [--csv FILE] SEED_DIR [SEED_DIR ...]

Each SEED_DIR holds one seed's `sacmoe analyze --out` folders named by budget (`300k`, `400k`,
...; docs/results/router/walker2d-A-s0, -s1, ...). For every budget that at least one seed
has, by the authors' count (each state's top-1 expert by summed routing weight): each seed's
JS divergence between the mixes at the lowest and the highest friction, the same network's at
initialisation on the same states, the trained-minus-initial difference, the trained network's
with untrained routers (`untrained_router`, where the analysis has it: what any router makes
of the trained tokens) and the trained router's lead over them, seed by seed, and the JS
between the second-lowest and the highest friction; the mean and 95% CI over seeds (Student's
t) of each, and how many seeds reach the issue's goal (0.3 and 0.08 bits). Prints a Markdown table;
--csv also writes one row per budget. Exit 2 with a message on a folder that is not a seed's.
"""

import math
import pathlib
import re
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from benchlib import fail, folders_and_csv, mean_ci, read_analysis, write_csv  # noqa: E402

GOAL_LOW, GOAL_SECOND = 0.3, 0.08


def read_budget(d):
    """(JS low/high trained, initial, JS second/high, frictions, untrained routers' JS low/high
    or None) of one analysis folder."""
    rows, act = read_analysis(d)
    spec = {(r["router"], r["count"]): r for r in rows}
    if ("trained", "state_top1") not in spec or ("initial", "state_top1") not in spec:
        fail(f"{d / 'specialisation.csv'} has no state_top1 rows for both routers: written by an older "
             "`sacmoe analyze`? rerun it")
    js_vs_highest = {float(r["friction"]): float(r["js_vs_highest_bits"]) for r in act}
    frictions = sorted(js_vs_highest)
    if len(frictions) < 3:
        fail(f"{d / 'expert_activation.csv'} has {len(frictions)} frictions; the table needs at least three")
    return (
        float(spec[("trained", "state_top1")]["js_low_high_bits"]),
        float(spec[("initial", "state_top1")]["js_low_high_bits"]),
        js_vs_highest[frictions[1]],
        frictions,
        float(spec[("untrained_router", "state_top1")]["js_low_high_bits"])
        if ("untrained_router", "state_top1") in spec else None,
    )


def fmt(mean, half):
    return f"{mean:.3f}" if math.isnan(half) else f"{mean:.3f} ± {half:.3f}"


def main():
    csv_path, args = folders_and_csv(__doc__, "seed folders (docs/results/router/walker2d-A-s0 ...)")
    seeds = {}
    for d in map(pathlib.Path, args):
        budgets = {int(m.group(1)): p for p in d.glob("*k") if (m := re.fullmatch(r"(\d+)k", p.name)) and p.is_dir()}
        if not budgets:
            fail(f"{d} has no budget folders (300k, 400k, ...): pass a seed's folder of analyses")
        seeds[d.name] = {k: read_budget(p) for k, p in budgets.items()}
    frictions = next(iter(next(iter(seeds.values())).values()))[3]
    low, second, high = frictions[0], frictions[1], frictions[-1]
    print(f"| steps | seeds | JS({low}, {high}) per seed | mean ± 95% CI | initial (mean) | trained - initial "
          f"| untrained routers per seed | trained - untrained routers "
          f"| JS({second}, {high}) per seed | mean ± 95% CI | seeds at >= {GOAL_LOW} / >= {GOAL_SECOND} |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    for k in sorted({k for s in seeds.values() for k in s}):
        at = [(name, s[k]) for name, s in seeds.items() if k in s]
        trained = [v[0] for _, v in at]
        initial = [v[1] for _, v in at]
        diff = [t - i for t, i in zip(trained, initial)]
        sec = [v[2] for _, v in at]
        (tm, th), (im, _), (dm, dh), (sm, sh) = map(mean_ci, (trained, initial, diff, sec))
        reach = (sum(t >= GOAL_LOW for t in trained), sum(s >= GOAL_SECOND for s in sec))
        # The untrained routers' baseline, over the seeds whose analysis has it.
        untrained = [(v[0], v[4]) for _, v in at if v[4] is not None]
        lead = [t - u for t, u in untrained]
        um, uh = mean_ci(lead) if lead else (math.nan, math.nan)
        per_seed = " / ".join(f"{v[4]:.3f}" if v[4] is not None else "-" for _, v in at)
        print(f"| {k}k | {len(at)} | {' / '.join(f'{t:.3f}' for t in trained)} | {fmt(tm, th)} | {im:.3f} "
              f"| {fmt(dm, dh)} | {per_seed} | {fmt(um, uh) if lead else '-'} "
              f"| {' / '.join(f'{s:.3f}' for s in sec)} | {fmt(sm, sh)} "
              f"| {reach[0]} / {reach[1]} of {len(at)} |")
        rows.append({
            "steps": k * 1000, "seeds": " ".join(name for name, _ in at), "js_low_high_mean": tm,
            "js_low_high_ci95": th, "initial_mean": im, "trained_minus_initial_mean": dm,
            "trained_minus_initial_ci95": dh, "untrained_router_seeds": len(lead),
            "trained_minus_untrained_router_mean": um, "trained_minus_untrained_router_ci95": uh,
            "js_second_high_mean": sm, "js_second_high_ci95": sh,
            "seeds_at_goal_low": reach[0], "seeds_at_goal_second": reach[1],
        })
    if csv_path:
        write_csv(csv_path, rows)


if __name__ == "__main__":
    main()
