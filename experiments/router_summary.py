"""Issue 36: the numbers of `sacmoe analyze` folders as docs/results/router/ tabulates them.

    python experiments/router_summary.py ANALYSIS_DIR [ANALYSIS_DIR ...]

For each: JS(lowest, highest friction) and I(expert; friction) by every count, trained and at
initialisation; each friction's mix by the authors' count (each state's top-1 expert by summed
routing weight) with its JS against the highest friction; the held-out probes. Exit 2 with a
message for a folder that is not an analysis.
"""

import csv
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from benchlib import fail, read_analysis  # noqa: E402


def main():
    if len(sys.argv) < 2:
        fail("give one or more folders written by `sacmoe analyze --out`")
    for d in map(pathlib.Path, sys.argv[1:]):
        spec, act = read_analysis(d)
        print(f"== {d.name}")
        for r in spec:
            print(f"  {r['router']:>9} {r['count']:>10}: JS(low, high) {float(r['js_low_high_bits']):.3f}  "
                  f"I(expert; friction) {float(r['mi_friction_bits']):.3f}")
        for f in dict.fromkeys(r["friction"] for r in act):
            rows = sorted((r for r in act if r["friction"] == f), key=lambda r: int(r["expert"]))
            mix = " / ".join(f"{float(r['fraction']):.2f}" for r in rows)
            print(f"  friction {f}: {mix}  (JS against the highest {float(rows[0]['js_vs_highest_bits']):.3f}, "
                  f"{rows[0]['states']} states)")
        probes = d / "probes.csv"
        if probes.is_file():
            for r in csv.DictReader(probes.open()):
                print(f"  probe from the {r['features']}: accuracy {float(r['accuracy']):.2f} "
                      f"(commonest class {float(r['majority_share']):.2f}, chance {float(r['chance']):.2f})")


if __name__ == "__main__":
    main()
