"""experiments/router_seeds.py: Walker2d's specialisation over seeds from committed analyses."""

import csv
import pathlib

from bench_scripts import run_bench

ROUTER = pathlib.Path(__file__).resolve().parents[2] / "docs" / "results" / "router"


def test_the_seeds_of_each_budget_their_mean_interval_and_goal(tmp_path):
    out = run_bench("router_seeds.py", "--csv", tmp_path / "seeds.csv", ROUTER / "walker2d-A-s0", ROUTER / "walker2d-A-s1")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    # Seed 0 and seed 1 at 600k: 0.138 and 0.152 (docs/results/router/README.md).
    row = next(line for line in lines if line.startswith("| 600k | 2 | 0.138 / 0.152 | 0.145 ± 0.08"))
    assert row.endswith("| 0 / 2 of 2 |"), row
    assert any(line.startswith("| 800k | 1 | 0.160 | 0.160 |") for line in lines)
    rows = {int(r["steps"]): r for r in csv.DictReader(open(tmp_path / "seeds.csv"))}
    assert rows[600000]["seeds"] == "walker2d-A-s0 walker2d-A-s1"
    half = 12.706 * abs(float(rows[600000]["js_low_high_mean"]) - 0.138)  # t * s / sqrt(2), s = |a - b| / sqrt(2)
    assert abs(float(rows[600000]["js_low_high_ci95"]) - half) < 0.01
    assert float(rows[600000]["trained_minus_initial_mean"]) > 0.1
    assert rows[800000]["js_low_high_ci95"] == "nan"


def test_a_folder_without_budgets_is_a_clear_error(tmp_path):
    out = run_bench("router_seeds.py", tmp_path)
    assert out.returncode == 2 and "has no budget folders" in out.stderr and "Traceback" not in out.stderr
    (tmp_path / "300k").mkdir()
    out = run_bench("router_seeds.py", tmp_path)
    assert out.returncode == 2 and "is it a `sacmoe analyze --out` folder" in out.stderr
    assert run_bench("router_seeds.py").returncode == 2


def test_the_untrained_routers_baseline_where_the_analyses_have_it():
    out = run_bench("router_seeds.py", ROUTER / "walker2d-A-s0", ROUTER / "walker2d-A-s2")
    assert out.returncode == 0, out.stderr
    # Seed 2 at 500k: trained 0.048, its untrained routers 0.060; seed 0's analysis predates them.
    row = next(line for line in out.stdout.splitlines() if line.startswith("| 500k | 2 |"))
    assert "| - / 0.060 | -0.012 |" in row, row
