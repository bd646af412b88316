"""The share of training episodes each context got, from run folders' checkpoints (the
curriculum's exact visit counts) and, over training, from progress.csv's `curriculum/context`
column (the context of the episode running at each log row), in quarters of the run.

  python benches/curriculum_share.py RUN [RUN ...]      # prints one JSON line per run
"""

import csv
import json
import struct
import sys


def checkpoint_header(path):
    with open(path, "rb") as f:
        head = f.read(20)
        assert head[:8] == b"SACMOECK", f"{path} is not a sacmoe checkpoint"
        (n,) = struct.unpack("<Q", head[12:20])
        return json.loads(f.read(n))


for run in sys.argv[1:]:
    cur = checkpoint_header(f"{run}/checkpoint.ckpt")["trainer"]["schedule"]["curriculum"]
    visits = cur["visits"]
    total = sum(visits)
    with open(f"{run}/progress.csv") as f:
        rows = [r for r in csv.DictReader(f) if r.get("curriculum/context")]
    quarters = []
    for q in range(4):
        part = rows[q * len(rows) // 4 : (q + 1) * len(rows) // 4]
        ids = [int(float(r["curriculum/context"])) for r in part]
        quarters.append({str(k): round(ids.count(k) / max(len(ids), 1), 3) for k in range(len(visits))})
    print(json.dumps({
        "run": run, "kind": cur["kind"], "episodes": total,
        "share": [round(v / total, 3) for v in visits], "share_by_quarter": quarters,
    }))
