"""experiments/curriculum_share.py: the curriculum's shares from a run's checkpoint and progress.csv."""

import json
import struct

from bench_scripts import run_bench


def make_run(folder, visits, contexts, header=None):
    """A run folder with a checkpoint whose header holds `visits` and a progress.csv whose
    `curriculum/context` column is `contexts` (one log row each)."""
    folder.mkdir()
    if header is None:
        header = {"trainer": {"schedule": {"curriculum": {"kind": "C", "visits": visits}}}}
    body = json.dumps(header).encode()
    (folder / "checkpoint.ckpt").write_bytes(b"SACMOECK" + struct.pack("<IQ", 1, len(body)) + body + b"\0tensors")
    rows = ["time/total_timesteps,curriculum/context"] + [f"{i * 1000},{c}" for i, c in enumerate(contexts)]
    (folder / "progress.csv").write_text("\n".join(rows) + "\n")
    return folder


def run(*args):
    return run_bench("curriculum_share.py", *args)


def test_shares_and_quarters_by_hand(tmp_path):
    # 8 log rows, two per quarter: quarter 0 both context 0, quarter 1 one each of 0 and 1,
    # quarters 2 and 3 context 2 only.
    r = make_run(tmp_path / "seed_0", [1, 3, 6], [0, 0, 0, 1, 2, 2, 2, 2])
    out = run(r)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert got["kind"] == "C" and got["episodes"] == 10 and got["share"] == [0.1, 0.3, 0.6]
    assert got["share_by_quarter"] == [
        {"0": 1.0, "1": 0.0, "2": 0.0}, {"0": 0.5, "1": 0.5, "2": 0.0},
        {"0": 0.0, "1": 0.0, "2": 1.0}, {"0": 0.0, "1": 0.0, "2": 1.0},
    ]


def test_one_json_line_per_run(tmp_path):
    a = make_run(tmp_path / "a", [2, 2], [0, 1, 0, 1])
    b = make_run(tmp_path / "b", [4, 0], [0, 0, 0, 0])
    out = run(a, b)
    assert out.returncode == 0, out.stderr
    lines = [json.loads(line) for line in out.stdout.splitlines()]
    assert [l["share"] for l in lines] == [[0.5, 0.5], [1.0, 0.0]]


def test_bad_folders_are_clear_errors(tmp_path):
    out = run(tmp_path / "missing")
    assert out.returncode == 2 and "cannot read" in out.stderr and "pass run folders" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "checkpoint.ckpt").write_bytes(b"PK\x03\x04 not a checkpoint at all")
    out = run(foreign)
    assert out.returncode == 2 and "is not a sacmoe checkpoint" in out.stderr, out.stderr
    plain = make_run(tmp_path / "plain", None, [], header={"trainer": {"schedule": {}}})
    out = run(plain)
    assert out.returncode == 2 and "has no curriculum" in out.stderr, out.stderr
    fresh = make_run(tmp_path / "fresh", [0, 0], [])
    out = run(fresh)
    assert out.returncode == 2 and "no episode has finished yet" in out.stderr, out.stderr
