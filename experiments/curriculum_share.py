"""The share of training episodes each context got, from run folders' checkpoints (the
curriculum's exact visit counts) and, over training, from progress.csv's `curriculum/context`
column (the context of the episode running at each log row), in quarters of the run.

  python experiments/curriculum_share.py RUN [RUN ...]      # prints one JSON line per run

Exit code 2 names a folder that is not a run with a checkpoint, or a checkpoint without a
curriculum.
"""

import argparse
import csv
import json
import pathlib
import struct

from benchlib import fail

MAGIC = b"SACMOECK"


def checkpoint_header(path):
    """The JSON header of a sacmoe checkpoint: magic, a u32 version, a u64 length, the JSON."""
    try:
        with open(path, "rb") as f:
            head = f.read(20)
            if len(head) < 20 or head[:8] != MAGIC:
                fail(f"{path} is not a sacmoe checkpoint")
            (n,) = struct.unpack("<Q", head[12:20])
            return json.loads(f.read(n))
    except OSError as e:
        fail(f"cannot read {path}: {e.strerror}; pass run folders (RUN/checkpoint.ckpt, RUN/progress.csv)")
    except (UnicodeDecodeError, json.JSONDecodeError):
        fail(f"{path}: the checkpoint's header is not JSON (a truncated or foreign file)")


def share(run):
    run = pathlib.Path(run)
    header = checkpoint_header(run / "checkpoint.ckpt")
    try:
        cur = header["trainer"]["schedule"]["curriculum"]
        visits = cur["visits"]
    except (KeyError, TypeError):
        fail(f"{run}: its checkpoint has no curriculum (not a run trained over contexts)")
    total = sum(visits)
    if total == 0:
        fail(f"{run}: no episode has finished yet")
    try:
        with open(run / "progress.csv") as f:
            rows = [r for r in csv.DictReader(f) if r.get("curriculum/context")]
    except OSError as e:
        fail(f"cannot read {run / 'progress.csv'}: {e.strerror}")
    quarters = []
    for q in range(4):
        part = rows[q * len(rows) // 4 : (q + 1) * len(rows) // 4]
        ids = [int(float(r["curriculum/context"])) for r in part]
        quarters.append({str(k): round(ids.count(k) / max(len(ids), 1), 3) for k in range(len(visits))})
    return {
        "run": str(run), "kind": cur["kind"], "episodes": total,
        "share": [round(v / total, 3) for v in visits], "share_by_quarter": quarters,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", metavar="RUN", help="run folder(s) of sacmoe train or reproduce")
    for run in parser.parse_args().runs:
        print(json.dumps(share(run)))


if __name__ == "__main__":
    main()
