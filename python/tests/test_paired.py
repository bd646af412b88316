"""experiments/paired.py: two cells of a reproduced table compared seed by seed."""

import math

from bench_scripts import run_bench

SEEDS_CSV = """cell,model,curriculum,seed,eval_set,distance,forward_velocity,return,train_wall_s
a,SAC-MoE,A,0,walker-eval:1.0,9.0,1.0,100,10
a,SAC-MoE,A,1,walker-eval:1.0,5.0,1.0,100,10
a,SAC-MoE,A,2,walker-eval:1.0,24.0,1.0,100,10
a,SAC-MoE,A,0,"walker-eval:0.1,1.0",3.0,1.0,100,10
a,SAC-MoE,A,1,"walker-eval:0.1,1.0",3.0,1.0,100,10
a,SAC-MoE,A,2,"walker-eval:0.1,1.0",9.0,1.0,100,10
b,SAC,A,0,walker-eval:1.0,5.0,1.0,100,10
b,SAC,A,1,walker-eval:1.0,3.0,1.0,100,10
b,SAC,A,2,walker-eval:1.0,17.0,1.0,100,10
b,SAC,A,0,"walker-eval:0.1,1.0",3.0,1.0,100,10
b,SAC,A,1,"walker-eval:0.1,1.0",2.0,1.0,100,10
"""


def run(tmp_path, *args):
    csv = tmp_path / "table3-seeds.csv"
    csv.write_text(SEEDS_CSV)
    return run_bench("paired.py", csv, *args)


def test_paired_differences_and_interval_by_hand(tmp_path):
    out = run(tmp_path, "a", "b")
    assert out.returncode == 0, out.stderr
    rows = {line.split("|")[2].strip(): line for line in out.stdout.splitlines()[2:]}
    # {1.0}: differences 4, 2, 7; mean 13/3; sd sqrt(19/3); t(2) = 4.303.
    mean, half = 13 / 3, 4.303 * math.sqrt(19 / 3 / 3)
    cells = [c.strip() for c in rows["walker-eval:1.0"].split("|")]
    assert cells[3] == "+4 / +2 / +7" and cells[4] == f"{mean:+.3g}", cells
    assert cells[5] == f"{mean - half:+.3g} to {mean + half:+.3g}" and cells[6] == "0, 1, 2", cells
    # The mixed set (a quoted name with a comma): b has no seed 2, so two pairs.
    mixed = [c.strip() for c in rows["walker-eval:0.1,1.0"].split("|")]
    assert mixed[3] == "+0 / +1" and mixed[6] == "0, 1", mixed


def test_an_unknown_cell_or_set_is_a_clear_error(tmp_path):
    out = run(tmp_path, "a", "nope")
    assert out.returncode == 2 and "no cell nope: it has a, b" in out.stderr, out.stderr
    out = run(tmp_path, "a", "b", "--set", "walker-eval:2.0")
    assert out.returncode == 2 and "no evaluation set walker-eval:2.0" in out.stderr, out.stderr
    out = run(tmp_path, "a", "b", "--metric", "laps")
    assert out.returncode == 2 and "no metric laps: it has distance, forward_velocity, return" in out.stderr


def test_an_unquoted_comma_is_a_clear_error(tmp_path):
    # A model name with an unquoted comma shifts the seed column: exit 2 naming the line.
    csv = tmp_path / "table3-seeds.csv"
    csv.write_text(SEEDS_CSV + "c,told [ours, privileged],A,0,walker-eval:1.0,6.0,1.0,100,10\n")
    out = run_bench("paired.py", csv, "a", "b")
    assert out.returncode == 2 and "line 13: the seed is not a number" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr
