"""experiments/benchlib.py and the bench scripts built on it: intervals by hand, clear errors."""

import json
import math
import sys

from bench_scripts import BENCHES, run_bench

sys.path.insert(0, str(BENCHES))
import benchlib  # noqa: E402


def test_mean_ci_by_hand():
    # 1, 2, 6: mean 3, sample variance 7, t(2) = 4.303, half-width 4.303 * sqrt(7 / 3).
    mean, half = benchlib.mean_ci([1.0, 2.0, 6.0])
    assert mean == 3.0 and math.isclose(half, 4.303 * math.sqrt(7 / 3), rel_tol=1e-12)
    # 31 values (0, 2 fifteen times and a 1): mean 1, variance 30 / 30 = 1, and 30 degrees of
    # freedom, the table's last entry (2.042); 32 values (0, 2 sixteen times): variance 32 / 31,
    # beyond the table (1.96).
    assert math.isclose(benchlib.mean_ci([0.0, 2.0] * 15 + [1.0])[1], 2.042 * math.sqrt(1 / 31), rel_tol=1e-12)
    assert math.isclose(benchlib.mean_ci([0.0, 2.0] * 16)[1], 1.96 * math.sqrt(32 / 31 / 32), rel_tol=1e-12)
    assert math.isnan(benchlib.mean_ci([4.0])[1]) and benchlib.mean_ci([4.0])[0] == 4.0


def test_summaries_name_a_missing_folder_and_a_broken_line(tmp_path):
    for name, rows in [("lq_summary.py", "results.jsonl"), ("bf16_parity_summary.py", "parity.jsonl")]:
        out = run_bench(name, tmp_path / "nope")
        assert out.returncode == 2 and f"cannot read {tmp_path / 'nope' / rows}" in out.stderr, out.stderr
        out = run_bench(name)
        assert out.returncode == 2 and "pass one argument, the OUT folder" in out.stderr, out.stderr
        folder = tmp_path / name
        folder.mkdir()
        (folder / rows).write_text('{"tag": "a"}\n{"tag": \n')
        out = run_bench(name, folder)
        assert out.returncode == 2 and f"{folder / rows} line 2 is not JSON" in out.stderr, out.stderr
        assert "Traceback" not in out.stderr


def test_eval_row_labels_and_metrics():
    evaluation = json.dumps({"metrics": {"crashed": {"mean": 0.25}, "laps": {"mean": 0.5}}, "mean_return": 3.5})
    out = run_bench("eval_row.py", "tag=sac-A", "seed=2", stdin=evaluation)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == {"tag": "sac-A", "seed": 2, "crash_rate": 0.25, "laps": 0.5, "return": 3.5}
    out = run_bench("eval_row.py", "seed", stdin=evaluation)
    assert out.returncode == 2 and "labels are KEY=VALUE, not 'seed'" in out.stderr, out.stderr
    out = run_bench("eval_row.py", "seed=0", stdin="sacmoe: no run folder\n")
    assert out.returncode == 2 and "stdin is not the JSON of `sacmoe eval --json`" in out.stderr, out.stderr
