"""experiments/router_cells.py: the racetrack's router ablations over seeds from committed analyses."""

import csv
import pathlib
import shutil

from bench_scripts import run_bench

ROUTER = pathlib.Path(__file__).resolve().parents[2] / "docs" / "results" / "router"


def test_each_cells_seeds_from_one_file_or_seed_folders(tmp_path):
    out = run_bench("router_cells.py", "--csv", tmp_path / "cells.csv", ROUTER / "track1-C", ROUTER / "track1-obs-router")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    # The paper's router: three seeds in one file (docs/results/router/README.md's table).
    assert "| track1-C | 0 1 2 | 0.037 ± 0.040 [0.046, 0.018, 0.046] | 0.001 |" in out.stdout, out.stdout
    # The observation router: seed 0 in the cell's folder, seeds 1 and 2 in seed_N folders.
    row = next(line for line in lines if line.startswith("| track1-obs-router | 0 1 2 |"))
    assert row.endswith("| 0.016 ± 0.015 [0.023, 0.013, 0.013] |"), row
    # Its seeds 1 and 2 have the untrained routers' baseline, and the trained router's lead
    # over it seed by seed (0.036 - 0.021, 0.035 - 0.012); the paper's cell's analyses predate it.
    assert "| 0.017 ± 0.058 [0.021, 0.012]; trained - untrained 0.019 ± 0.052 [0.015, 0.023] (seeds 1 2) |" in row, row
    assert "| 0.001 | - |" in next(line for line in lines if line.startswith("| track1-C |"))
    rows = {r["cell"]: r for r in csv.DictReader(open(tmp_path / "cells.csv"))}
    assert abs(float(rows["track1-C"]["state_top1_mean"]) - 0.037) < 0.0005
    assert float(rows["track1-C"]["initial_mean"]) < float(rows["track1-C"]["state_top1_mean"])
    assert rows["track1-obs-router"]["untrained_router_seeds"] == "1 2" and rows["track1-C"]["untrained_router_mean"] == "nan"


def test_a_seed_found_twice_or_no_analysis_is_a_clear_error(tmp_path):
    cell = tmp_path / "cell"
    shutil.copytree(ROUTER / "track1-load-0" / "seed_1", cell / "seed_1")
    shutil.copytree(ROUTER / "track1-load-0" / "seed_1", cell / "seed_3")
    out = run_bench("router_cells.py", cell)
    assert out.returncode == 2 and "seed 1 of" in out.stderr and "Traceback" not in out.stderr
    out = run_bench("router_cells.py", tmp_path / "empty")
    assert out.returncode == 2 and "has no specialisation.csv" in out.stderr
    assert run_bench("router_cells.py").returncode == 2
