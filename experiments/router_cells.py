"""Issue 36: the racetrack's router ablations over seeds, cell by cell, from committed analyses.

    python experiments/router_cells.py [--csv FILE] CELL_DIR [CELL_DIR ...]

Each CELL_DIR holds one cell's `sacmoe analyze --out` folders: itself and / or its `seed_N`
subfolders (docs/results/router/track1-obs-router, track1-C, ...); every seed is read from the
`run` column of the specialisation.csv files (a file may hold several seeds' rows), and a seed
found twice is an error. For every cell, by the authors' count (each state's top-1 expert by
summed routing weight): each seed's JS divergence between the lowest and the highest friction's
mixes, the same network's at initialisation, the trained network's with untrained routers
(`untrained_router`, where the analysis has it: what any router makes of the trained tokens),
I(expert; friction | track stretch) (the position control), and the JS by routing mass; the
mean and 95% CI over seeds (Student's t) of each, the untrained routers' (and the trained
router's lead over them, seed by seed) over the seeds that have them.
Prints a Markdown table; --csv also writes one row per cell. Exit 2 with a message on a folder
that holds no analysis.
"""

import csv
import math
import pathlib
import re
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from benchlib import fail, folders_and_csv, mean_ci, write_csv  # noqa: E402

# (column of the output, router, count, column of specialisation.csv)
MEASURES = [
    ("state_top1", "trained", "state_top1", "js_low_high_bits"),
    ("initial", "initial", "state_top1", "js_low_high_bits"),
    ("stretch", "trained", "state_top1", "mi_friction_given_stretch_bits"),
    ("mass", "trained", "mass", "js_low_high_bits"),
]
# Where the analysis has it (`sacmoe analyze` since the baseline was added).
OPTIONAL = [("untrained_router", "untrained_router", "state_top1", "js_low_high_bits")]


def read_cell(d):
    """{seed: {measure: value}} of one cell's folder."""
    files = [p for p in [d / "specialisation.csv", *sorted(d.glob("seed_*/specialisation.csv"))] if p.is_file()]
    if not files:
        fail(f"{d} has no specialisation.csv, in itself or a seed_N folder: pass a cell's folder of analyses")
    seeds, source = {}, {}
    for path in files:
        with path.open() as f:
            rows = list(csv.DictReader(f))
        found = {}
        for r in rows:
            m = re.search(r"seed_(\d+)$", r.get("run") or "")
            if m:
                found.setdefault(int(m.group(1)), {})[(r["router"], r["count"])] = r
        if not found:
            fail(f"{path} names no run folder ending in seed_N in its run column")
        for seed, by in found.items():
            if seed in seeds:
                fail(f"seed {seed} of {d} is in both {source[seed]} and {path}")
            missing = [f"{router} {count}" for _, router, count, _ in MEASURES if (router, count) not in by]
            if missing:
                fail(f"{path} has no rows for {', '.join(missing)} (seed {seed}): written by an older "
                     "`sacmoe analyze`? rerun it")
            seeds[seed] = {
                name: float(by[(router, count)][col])
                for name, router, count, col in MEASURES + OPTIONAL
                if (router, count) in by
            }
            source[seed] = path
    return seeds


def fmt(values):
    mean, half = mean_ci(values)
    text = f"{mean:.3f}" if math.isnan(half) else f"{mean:.3f} ± {half:.3f}"
    return text if len(values) < 2 else f"{text} [{', '.join(f'{v:.3f}' for v in values)}]"


def main():
    csv_path, args = folders_and_csv(__doc__, "cell folders (docs/results/router/track1-C ...)")
    print("| cell | seeds | states' top-1: JS(low, high) | its initial network | its untrained routers (seeds) "
          "| I(· \\| stretch) | mass: JS(low, high) |")
    print("|---|---|---|---|---|---|---|")
    rows = []
    for d in map(pathlib.Path, args):
        seeds = read_cell(d)
        order = sorted(seeds)
        col = {name: [seeds[s][name] for s in order if name in seeds[s]] for name, *_ in MEASURES + OPTIONAL}
        have = [s for s in order if "untrained_router" in seeds[s]]
        diff = [seeds[s]["state_top1"] - seeds[s]["untrained_router"] for s in have]
        untrained = f"{fmt(col['untrained_router'])}; trained - untrained {fmt(diff)} (seeds {' '.join(map(str, have))})" \
            if have else "-"
        print(f"| {d.name} | {' '.join(map(str, order))} | {fmt(col['state_top1'])} | {mean_ci(col['initial'])[0]:.3f} "
              f"| {untrained} | {fmt(col['stretch'])} | {fmt(col['mass'])} |")
        row = {"cell": d.name, "seeds": " ".join(map(str, order)), "untrained_router_seeds": " ".join(map(str, have))}
        for name, values in [*col.items(), ("trained_minus_untrained_router", diff)]:
            row[f"{name}_mean"], row[f"{name}_ci95"] = mean_ci(values) if values else (math.nan, math.nan)
        rows.append(row)
    if csv_path:
        write_csv(csv_path, rows)


if __name__ == "__main__":
    main()
