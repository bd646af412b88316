"""experiments/router_summary.py: an analysis folder's numbers as docs/results/router/ reads them."""

import pathlib

from bench_scripts import run_bench

RESULT = pathlib.Path(__file__).resolve().parents[2] / "docs" / "results" / "router" / "walker2d-A-s0" / "600k"


def test_the_authors_count_mixes_and_probes_of_a_committed_analysis():
    out = run_bench("router_summary.py", RESULT)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert "    trained state_top1: JS(low, high) 0.138  I(expert; friction) 0.072" in lines
    assert "    initial state_top1: JS(low, high) 0.017  I(expert; friction) 0.012" in lines
    assert any(line.startswith("  friction 0.01: 0.56 / 0.11 / 0.23 / 0.10  (JS against the highest 0.138") for line in lines)
    assert "  probe from the tokens: accuracy 0.84 (commonest class 0.43, chance 0.20)" in lines


def test_a_folder_that_is_not_an_analysis_is_a_clear_error(tmp_path):
    out = run_bench("router_summary.py", tmp_path)
    assert out.returncode == 2 and "is it a `sacmoe analyze --out` folder" in out.stderr and "Traceback" not in out.stderr
    assert run_bench("router_summary.py").returncode == 2
