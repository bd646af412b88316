#!/usr/bin/env python3
"""The rounding control of the bf16 parity runs (experiments/bf16_parity.sh): every trained
Walker2d run evaluated again with its weights as they are and its products in the other number
format (a copy of its checkpoint whose recorded `sac.precision` is swapped), 10 deterministic
episodes per set as the parity runs. How far a policy's evaluation moves when only the
rounding of its products changes is the scale on which a bf16 - f32 difference of trained
runs means nothing. One JSON line per run and set into OUT/rounding.jsonl (trained=,
evaluated=), then the table on stdout: per run, distance in its own format and in the other.
Since actions are taken with f32 products whatever the format (docs/design.md §2, "Number
formats"; the change this control led to), the swap changes nothing for a binary of that
change or later: the control measures binaries before it (a frozen copy given as SACMOE).

    python3 experiments/bf16_rounding_control.py ~/.cache/sacmoe/experiments/bf16
"""
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import zlib

from benchlib import fail, out_folder, read_jsonl
from eval_row import metric_means

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SACMOE = os.environ.get("SACMOE", os.path.join(ROOT, "sacmoe"))
SETS = ["walker-eval:1.0", "walker-eval:0.1,1.0"]


def swap_precision(path, frm, to):
    """Rewrites the checkpoint at `path` (crates/sacmoe-agent/src/checkpoint.rs: magic, version, header length, JSON
    header, arrays, CRC-32) with its config's precision `frm` replaced by `to`."""
    b = open(path, "rb").read()
    if b[:8] != b"SACMOECK" or zlib.crc32(b[:-4]) != struct.unpack("<I", b[-4:])[0]:
        fail(f"{path} is not an intact sacmoe checkpoint")
    hlen = struct.unpack("<Q", b[12:20])[0]
    header = json.loads(b[20:20 + hlen])
    old = f'precision = "{frm}"'
    if old not in header["config"]:
        fail(f"{path}: its config does not say {old}")
    header["config"] = header["config"].replace(old, f'precision = "{to}"')
    hb = json.dumps(header, separators=(",", ":")).encode()
    out = b[:12] + struct.pack("<Q", len(hb)) + hb + b[20 + hlen:-4]
    open(path, "wb").write(out + struct.pack("<I", zlib.crc32(out)))


def evaluate(run, s):
    """The metric means of 10 deterministic episodes of `run` on set `s` (eval_row's reading)."""
    r = subprocess.run([SACMOE, "eval", "--run", run, "--contexts", s, "--episodes", "10", "--json"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        fail(f"sacmoe eval --run {run} failed: {r.stderr.strip()}")
    return metric_means(r.stdout, f"the output of sacmoe eval --run {run}")


out = out_folder(__doc__)
own = {(r["algo"], r["precision"], r["seed"], r["set"]): r
       for r in read_jsonl(os.path.join(out, "parity.jsonl"), "experiments/bf16_parity.sh") if r["env"] == "walker"}
rows = []
with tempfile.TemporaryDirectory() as tmp:
    for algo, p, seed in sorted({k[:3] for k in own}):
        q = "bf16" if p == "f32" else "f32"
        src, run = os.path.join(out, f"walker-{algo}-{p}", f"seed_{seed}"), os.path.join(tmp, f"{algo}-{p}-{seed}")
        os.makedirs(run)
        for f in ("checkpoint.ckpt", "config.toml", "meta.json"):
            shutil.copy(os.path.join(src, f), run)
        swap_precision(os.path.join(run, "checkpoint.ckpt"), p, q)
        for s in SETS:
            m = evaluate(run, s)
            rows.append({"algo": algo, "trained": p, "evaluated": q, "seed": seed, "set": s,
                         "distance": m["distance"], "return": m["return"]})
with open(os.path.join(out, "rounding.jsonl"), "w") as f:
    f.writelines(json.dumps(r) + "\n" for r in rows)
print("| algo | trained in | seed | set | distance, evaluated in its own format | in the other | moved by |")
print("|---|---|---|---|---|---|---|")
moved = []
for r in rows:
    mine = own[(r["algo"], r["trained"], r["seed"], r["set"])]["distance"]
    moved.append(r["distance"] - mine)
    print(f"| {r['algo']} | {r['trained']} | {r['seed']} | {r['set']} | {mine:.2f} | {r['distance']:.2f} | {moved[-1]:+.2f} |")
print(f"\nmean |moved by| {sum(map(abs, moved)) / len(moved):.2f} m over {len(moved)} evaluations", file=sys.stderr)
