//! The `sacmoe` binary end to end: train then eval, and bad input giving a clear message
//! (exit code 2, no panic, nothing half-written).

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

mod common;
use common::{assert_clean_error, racetrack_train, sacmoe, small_train, stderr};

#[test]
fn train_then_eval_json() {
    let d = tempfile::tempdir().unwrap();
    let run = d.path().join("run");
    let o = small_train(&run, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["config.toml", "command.txt", "meta.json", "progress.csv", "monitor.csv", "eval.csv", "checkpoint.ckpt"] {
        assert!(run.join(f).exists(), "{f} missing");
    }
    let cmd = std::fs::read_to_string(run.join("command.txt")).unwrap();
    assert!(cmd.contains("train --env pendulum"), "{cmd}");
    let monitor = std::fs::read_to_string(run.join("monitor.csv")).unwrap();
    assert!(monitor.starts_with("#{") && monitor.lines().nth(1) == Some("r,l,t"), "{monitor}");
    let o = sacmoe(&["eval", "--run", run.to_str().unwrap(), "--episodes", "3", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["returns"].as_array().unwrap().len(), 3);
    assert_eq!(v["lengths"], serde_json::json!([200, 200, 200]));
    assert!(v["mean_return"].as_f64().unwrap().is_finite() && v["std_return"].as_f64().is_some());
    assert_eq!(v["mean_length"], 200.0);
    // Same seed, same numbers.
    let again = sacmoe(&["eval", "--run", run.to_str().unwrap(), "--episodes", "3", "--json"]);
    assert_eq!(again.stdout, o.stdout);
    // A second train into the same folder refuses and leaves the run alone.
    let before = std::fs::read(run.join("checkpoint.ckpt")).unwrap();
    assert_clean_error(&small_train(&run, &[]), &["already holds a run", "--resume"]);
    assert_eq!(std::fs::read(run.join("checkpoint.ckpt")).unwrap(), before);
}

#[test]
fn bad_config_input_names_the_key() {
    let d = tempfile::tempdir().unwrap();
    let run = d.path().join("run");
    assert_clean_error(&small_train(&run, &["--set", "sac.gama=0.9"]), &["sac.gama", "unknown field"]);
    assert_clean_error(&small_train(&run, &["--set", "sac.gamma=1.5"]), &["sac.gamma", "[0, 1]"]);
    assert_clean_error(&small_train(&run, &["--set", "sac.batch_size=many"]), &["sac.batch_size"]);
    let cfg = d.path().join("c.toml");
    std::fs::write(&cfg, "[train]\nstepz = 5\n").unwrap();
    let o = sacmoe(&["train", "--config", cfg.to_str().unwrap(), "--out", run.to_str().unwrap()]);
    assert_clean_error(&o, &["c.toml", "stepz"]);
    let o = sacmoe(&["train", "--env", "pendullum", "--out", run.to_str().unwrap()]);
    assert_clean_error(&o, &["unknown environment", "pendulum"]);
    assert!(!run.exists(), "no run folder is created for rejected input");
}

#[test]
fn damaged_run_folders_are_clear_errors() {
    let d = tempfile::tempdir().unwrap();
    let run = d.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    let o = sacmoe(&["eval", "--run", run.to_str().unwrap()]);
    assert_clean_error(&o, &["no checkpoint.ckpt"]);
    std::fs::write(run.join("checkpoint.ckpt"), b"SACMOECK\x01\x00\x00\x00truncated").unwrap();
    let o = sacmoe(&["eval", "--run", run.to_str().unwrap()]);
    assert_clean_error(&o, &["truncated or corrupted"]);
    let o = sacmoe(&["train", "--resume", run.to_str().unwrap()]);
    assert_clean_error(&o, &["truncated or corrupted"]);
    let o = sacmoe(&["train", "--env", "pendulum", "--out", "x", "--device", "cuda:7"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

#[test]
fn check_env_reports_every_check() {
    let o = sacmoe(&["check-env", "--env", "pendulum"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("pass  reward") || out.contains("reward = sum of its terms"), "{out}");
    assert!(out.contains("pendulum: all checks passed"), "{out}");
    assert!(!out.contains("FAIL"));
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A short training on Track 1 with the state observation and one evaluation episode, plus
/// the `--set` overrides in `sets`.
/// A PNG's signature and IHDR size.
/// The size of the PNG at `path`, after checking that it decodes and is not blank (it has
/// at least `MIN_COLOURS` distinct colours: drawn content, not an empty canvas).
fn png_size(path: &Path) -> (u32, u32) {
    const MIN_COLOURS: usize = 4;
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{} is not a PNG", path.display());
    let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
        .unwrap_or_else(|e| panic!("{} does not decode: {e}", path.display()))
        .to_rgb8();
    let colours: std::collections::HashSet<[u8; 3]> = img.pixels().map(|p| p.0).collect();
    assert!(colours.len() >= MIN_COLOURS, "{} is nearly blank: {} colours", path.display(), colours.len());
    img.dimensions()
}

#[test]
fn drive_reports_laps_and_crashes_as_json() {
    let o = sacmoe(&["drive", "--context", "track1-eval:H", "--assumed-mu", "1.0", "--episodes", "3", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(v["contexts"], "track1-eval:H");
    assert_eq!(v["episodes"].as_array().unwrap().len(), 3);
    assert!(v["summary"]["laps"]["mean"].as_f64().unwrap() >= 1.0);
    assert_eq!(v["summary"]["crash_rate"]["mean"].as_f64().unwrap(), 0.0);
    // The same seed gives the same episodes.
    let again = sacmoe(&["drive", "--context", "track1-eval:H", "--assumed-mu", "1.0", "--episodes", "3", "--json"]);
    assert_eq!(stdout(&o), stdout(&again));
}

#[test]
fn racetrack_bad_input_is_a_clear_error() {
    assert_clean_error(&sacmoe(&["drive", "--context", "track1-eval:Q"]), &["track1-eval:LMH", "track1-train"]);
    assert_clean_error(&sacmoe(&["drive", "--env", "pendulum"]), &["not a racetrack"]);
    assert_clean_error(&sacmoe(&["drive", "--assumed-mu", "0"]), &["--assumed-mu"]);
    let dir = tempfile::tempdir().unwrap();
    let layout = dir.path().join("bad.toml");
    std::fs::write(&layout, "track = \"track1\"\n[[context]]\nregions = [{ start = 0.0, end = 100.0, mu = 1.0 }]\n")
        .unwrap();
    assert_clean_error(&sacmoe(&["drive", "--context", layout.to_str().unwrap()]), &["bad.toml", "not covered"]);
    let o = sacmoe(&[
        "train",
        "--env",
        "racetrack-track1",
        "--steps",
        "10",
        "--out",
        dir.path().join("r").to_str().unwrap(),
        "--set",
        "env.racetrack.observation=\"pixels\"",
    ]);
    assert_clean_error(&o, &["observation"]);
    assert!(!dir.path().join("r").exists(), "no run folder for a bad config");
    let o = sacmoe(&[
        "train",
        "--env",
        "racetrack-track1",
        "--steps",
        "10",
        "--out",
        dir.path().join("r").to_str().unwrap(),
        "--set",
        "env.racetrack.contexts=\"track1-eval:X\"",
    ]);
    assert_clean_error(&o, &["env.racetrack.contexts", "track1-eval:LMH"]);
    assert!(!dir.path().join("r").exists(), "no run folder for unknown contexts");
}

#[test]
fn render_writes_a_png_and_a_gif() {
    let dir = tempfile::tempdir().unwrap();
    let (png, gif) = (dir.path().join("t1.png"), dir.path().join("t1.gif"));
    // Asphalt assumed on low friction: a short episode ending in a crash (a short GIF).
    let o = sacmoe(&[
        "render",
        "--context",
        "track1-eval:L",
        "--assumed-mu",
        "1.0",
        "--out",
        png.to_str().unwrap(),
        "--gif",
        gif.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (w, h) = png_size(&png);
    assert!(w >= 800 && h >= 400, "{w} x {h}");
    let g = std::fs::read(&gif).unwrap();
    assert_eq!(&g[..6], b"GIF89a");
    assert!(stdout(&o).contains("crashed") && stdout(&o).contains("frames"), "{}", stdout(&o));
    let o =
        sacmoe(&["render", "--env", "racetrack-track2", "--context", "track2-eval:LM", "--out", png.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(png_size(&png).0 >= 800);
}

#[test]
fn check_env_passes_on_both_racetracks() {
    for env in ["racetrack-track1", "racetrack-track2"] {
        let o = sacmoe(&["check-env", "--env", env]);
        assert!(o.status.success(), "{env}: {}{}", stdout(&o), stderr(&o));
        assert!(stdout(&o).contains("all checks passed"));
    }
}

#[test]
fn sac_sw_trains_its_members_and_evaluates_on_a_context_set() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("sw");
    let o = racetrack_train(&run, "sac-sw", "200", &["sac.actor_hidden=[16]", "sac.critic_hidden=[16]"]);
    assert!(o.status.success(), "{}", stderr(&o));
    for k in 0..3 {
        assert!(run.join(format!("mode-{k}/checkpoint.ckpt")).exists(), "member {k}");
    }
    let o =
        sacmoe(&["eval", "--run", run.to_str().unwrap(), "--contexts", "track1-eval:LM", "--episodes", "4", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let first = stdout(&o);
    let v: serde_json::Value = serde_json::from_str(first.trim()).unwrap();
    assert_eq!(v["contexts"], "track1-eval:LM");
    assert_eq!(v["per_episode"].as_array().unwrap().len(), 4);
    for m in ["laps", "crashed", "progress_laps"] {
        assert!(v["metrics"][m]["mean"].is_number(), "{m}: {v}");
    }
    // Resuming a finished SAC-Sw run trains nothing more and succeeds.
    let o = sacmoe(&["train", "--resume", run.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    // The same evaluation, the same episodes.
    let again =
        sacmoe(&["eval", "--run", run.to_str().unwrap(), "--contexts", "track1-eval:LM", "--episodes", "4", "--json"]);
    assert!(again.status.success(), "{}", stderr(&again));
    assert_eq!(stdout(&again), first);
    // render draws SAC-Sw (switching by the friction under the car) beside another policy on
    // the same episode, and its episode is the evaluation's episode 0.
    let sac = dir.path().join("sac");
    let o = racetrack_train(&sac, "sac", "150", &["sac.actor_hidden=[16]", "sac.critic_hidden=[16]"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let png = dir.path().join("both.png");
    let (r, s, p) = (run.to_str().unwrap(), sac.to_str().unwrap(), png.to_str().unwrap());
    let o = sacmoe(&["render", "--contexts", "track1-eval:LM", "--policy", r, "--policy", s, "--out", p]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    let sw_line = text.lines().find(|l| l.starts_with("sac-sw (sw): ")).unwrap_or_else(|| panic!("{text}"));
    assert!(text.lines().any(|l| l.starts_with("sac (sac): ")), "{text}");
    assert!(png_size(&png).0 >= 800);
    let ep0 = &v["per_episode"][0];
    let metric = |k: &str| {
        let m = ep0["metrics"].as_array().unwrap().iter().find(|m| m[0] == k);
        m.and_then(|m| m[1].as_f64()).unwrap_or_else(|| panic!("{k}: {ep0}"))
    };
    let (laps, crashed) = (metric("laps"), metric("crashed") > 0.5);
    assert!(sw_line.contains(&format!(": {laps} lap")), "{sw_line} against {ep0}");
    assert_eq!(sw_line.ends_with("no crash"), !crashed, "{sw_line} against {ep0}");
}

/// The numbers of a reproduced table's CSV: every (cell, set) row, its laps and crash rate.
fn table_rows(csv: &Path) -> Vec<Vec<String>> {
    let mut reader = csv::Reader::from_path(csv).unwrap();
    reader.records().map(|r| r.unwrap().iter().map(String::from).collect()).collect()
}

#[test]
fn reproduce_smoke_tables_are_complete_and_resumable() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("results");
    let o = sacmoe(&[
        "reproduce",
        "--table",
        "1",
        "--preset",
        "smoke",
        "--seeds",
        "2",
        "--out",
        out.to_str().unwrap(),
        "--jobs",
        "2",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows = table_rows(&out.join("table1.csv"));
    assert_eq!(rows.len(), 11 * 5, "11 cells x 5 evaluation sets");
    for r in &rows {
        assert_eq!(r[4], "2", "seeds: {r:?}");
        for k in [5, 9, 11] {
            let v: f64 = r[k].parse().unwrap_or_else(|_| panic!("column {k} not a number: {r:?}"));
            assert!(v.is_finite());
        }
    }
    // Every run's numbers: the table's means are their means over the seeds.
    let runs = table_rows(&out.join("table1-seeds.csv"));
    assert_eq!(runs.len(), 11 * 2 * 5, "11 cells x 2 seeds x 5 evaluation sets");
    for r in &rows {
        let of: Vec<&Vec<String>> = runs.iter().filter(|s| s[0] == r[0] && s[4] == r[3]).collect();
        assert_eq!(of.iter().map(|s| s[3].as_str()).collect::<Vec<_>>(), ["0", "1"], "{r:?}");
        for (k, seed_k) in [(5, 5), (7, 6), (9, 7), (11, 8)] {
            // Empty where no seed has a value (a lap time without laps); means over those that do.
            let values: Vec<f64> = of.iter().filter_map(|s| s[seed_k].parse().ok()).collect();
            let Ok(table) = r[k].parse::<f64>() else {
                assert!(values.is_empty(), "column {k}: {values:?} against {r:?}");
                continue;
            };
            let mean = values.iter().sum::<f64>() / values.len() as f64;
            assert!((mean - table).abs() <= 1e-9 * table.abs().max(1.0), "column {k}: {mean} against {r:?}");
        }
        assert_eq!(of[0][1..3], r[1..3], "model and curriculum");
    }
    let md = std::fs::read_to_string(out.join("table1.md")).unwrap();
    for needle in ["SAC-Sw", "SAC-SM", "SAC-UPTrue", "SAC-MoE", "{L, M, H}", "{H}", "train wall time"] {
        assert!(md.contains(needle), "{needle} missing from\n{md}");
    }
    assert_eq!(md.lines().filter(|l| l.starts_with("| SAC")).count(), 11);
    // Table 2 shares the trained cells of Table 1 (same names) and only evaluates on Track 2.
    let o = sacmoe(&["reproduce", "--table", "2", "--preset", "smoke", "--seeds", "2", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("0 trainings to run (6 done)"), "{}", stderr(&o));
    let rows2 = table_rows(&out.join("table2.csv"));
    assert_eq!(rows2.len(), 3 * 7);
    let md2 = std::fs::read_to_string(out.join("table2.md")).unwrap();
    assert!(md2.contains("| {L, M} |") && md2.contains("SAC-MoE (C)"), "{md2}");
    // A rerun trains and evaluates nothing and writes the same table.
    let o = sacmoe(&["reproduce", "--table", "1", "--preset", "smoke", "--seeds", "2", "--out", out.to_str().unwrap()]);
    assert!(stderr(&o).contains("0 trainings to run (22 done)"), "{}", stderr(&o));
    assert_eq!(table_rows(&out.join("table1.csv")), rows);
    // Another preset into the same folder is refused with the reason.
    assert_clean_error(
        &sacmoe(&["reproduce", "--table", "1", "--preset", "quick", "--seeds", "1", "--out", out.to_str().unwrap()]),
        &["trained for 300 steps", "another --out"],
    );
    assert_clean_error(
        &sacmoe(&["reproduce", "--table", "1", "--preset", "huge", "--out", out.to_str().unwrap()]),
        &["smoke", "quick", "paper"],
    );
}

/// A preset that names its cells runs only those, group by group (every seed of a group
/// first), and its table has only their rows, in the table's order; a name the table lacks, or
/// one named twice, is a clean error.
/// A table of three tiny SAC cells a, b, c (curricula A, B, C) on Track 1's {H}, whose smoke
/// preset (150 steps, one evaluation episode) runs the cells `cells` names.
fn three_cell_table(cells: &str) -> String {
    let cell = |name: &str, curriculum: &str| {
        format!("[[cell]]\nname = \"{name}\"\nlabel = \"SAC\"\nalgo = \"sac\"\ncurriculum = \"{curriculum}\"\n")
    };
    format!(
        "title = \"t\"\nbase = \"base.toml\"\nlayout = \"rows\"\neval_env = \"racetrack-track1\"\n\
         eval_sets = [\"track1-eval:H\"]\n{}{}{}[preset.smoke]\nsteps = 150\neval_episodes = 1\ncells = {cells}\n\
         set = [\"sac.actor_hidden = [8]\", \"sac.critic_hidden = [8]\", \"sac.batch_size = 8\", \
         \"train.eval_every = 0\", \"train.eval_episodes = 1\", \"train.log_every = 50\"]\n",
        cell("a", "A"),
        cell("b", "B"),
        cell("c", "C")
    )
}

/// The table base and a [`three_cell_table`] as `dir/t.toml`, whose path it returns.
fn write_three_cell_table(dir: &Path, cells: &str) -> PathBuf {
    common::write_table_base(dir);
    let path = dir.join("t.toml");
    std::fs::write(&path, three_cell_table(cells)).unwrap();
    path
}

#[test]
fn a_preset_runs_the_cells_it_names_group_by_group() {
    let d = tempfile::tempdir().unwrap();
    common::write_table_base(d.path());
    let table = three_cell_table;
    let path = d.path().join("t.toml");
    std::fs::write(&path, table(r#"[["c"], ["a"]]"#)).unwrap();
    let out = d.path().join("results");
    let args = ["reproduce", "--table", path.to_str().unwrap(), "--preset", "smoke", "--seeds", "2"];
    let args = [&args[..], &["--out", out.to_str().unwrap()]].concat();
    // The order the runs go in (a Slurm array lists them as they would run here).
    let o = sacmoe(&[&args[..], &["--slurm", "--dry-run"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let jobs = std::fs::read_to_string(out.join("slurm/1/jobs.tsv")).unwrap();
    let order: Vec<String> =
        jobs.lines().skip(1).map(|l| l.split('\t').skip(1).take(2).collect::<Vec<_>>().join("/")).collect();
    assert_eq!(order, ["c/0", "c/1", "a/0", "a/1"], "{jobs}");
    let o = sacmoe(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("2 cells x 2 seeds, 4 trainings to run"), "{}", stderr(&o));
    assert!(!out.join("runs/b").exists());
    let md = std::fs::read_to_string(out.join("t.md")).unwrap();
    let rows: Vec<&str> = md.lines().filter(|l| l.starts_with("| SAC")).collect();
    assert_eq!(rows.len(), 2, "{md}");
    assert!(rows[0].starts_with("| SAC | A |") && rows[1].starts_with("| SAC | C |"), "{md}");
    // Each run is evaluated as soon as it is trained: the first group's evaluations are on disk
    // before the second group trains.
    let mtime =
        |p: PathBuf| std::fs::metadata(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())).modified().unwrap();
    let eval_c1 = out.join("evals/racetrack-track1/c-ep1/seed_1/track1-eval_H.json");
    assert!(mtime(eval_c1.clone()) < mtime(out.join("runs/a/seed_0/finished.json")));
    // Each run's evaluations are keyed by its own checkpoints: one run's cached evaluation
    // copied over another's is noticed and evaluated again, and the table stays right.
    let key = |p: &PathBuf| -> String {
        let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
        v["key"]["checkpoints"].as_str().unwrap().to_string()
    };
    let eval_c0 = out.join("evals/racetrack-track1/c-ep1/seed_0/track1-eval_H.json");
    assert!(key(&eval_c0).starts_with("sha256:") && key(&eval_c0) != key(&eval_c1), "{}", key(&eval_c0));
    std::fs::copy(&eval_c1, &eval_c0).unwrap();
    let o = sacmoe(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(stderr(&o).matches("re-evaluating").count(), 1, "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(out.join("t.md")).unwrap(), md, "the same table as before");
    // A cell whose settings change is not served its old runs: refused with the difference
    // named, kept on purpose with --keep-changed-runs, retrained once its folders are gone.
    let changed =
        table(r#"[["c"], ["a"]]"#).replace("curriculum = \"A\"\n", "curriculum = \"A\"\nset = [\"sac.gamma = 0.5\"]\n");
    std::fs::write(&path, &changed).unwrap();
    assert_clean_error(&sacmoe(&args), &["2 run(s)", "runs/a/seed_0", "sac.gamma: 0.99 -> 0.5", "--keep-changed-runs"]);
    assert_eq!(std::fs::read_to_string(out.join("t.md")).unwrap(), md, "nothing rewritten");
    let o = sacmoe(&[&args[..], &["--keep-changed-runs"]].concat());
    assert!(
        o.status.success() && stderr(&o).contains("keeping") && stderr(&o).contains("0 trainings to run"),
        "{}",
        stderr(&o)
    );
    std::fs::remove_dir_all(out.join("runs/a")).unwrap();
    let o = sacmoe(&args);
    assert!(o.status.success() && stderr(&o).contains("2 trainings to run (2 done)"), "{}", stderr(&o));
    let cfg = std::fs::read_to_string(out.join("runs/a/seed_0/config.toml")).unwrap();
    assert!(cfg.contains("gamma = 0.5"), "{cfg}");
    std::fs::write(&path, table(r#"[["c"], ["a"]]"#)).unwrap();
    for (cells, needles) in [
        (r#"[["c"], ["x"]]"#, &["names cell x", "cells: a, b, c"][..]),
        (r#"[["c", "a"], ["c"]]"#, &["names cell c twice"][..]),
    ] {
        std::fs::write(&path, table(cells)).unwrap();
        assert_clean_error(&sacmoe(&args), needles);
    }
}

/// A cell with `seeds = 1` runs seed 0 only of the table's seeds, here and in a Slurm array;
/// its row says so, and the table so far counts the runs there are; a task for a seed it does
/// not run, and `seeds = 0`, are clean errors.
#[test]
fn a_cell_may_run_fewer_seeds_than_the_table() {
    let d = tempfile::tempdir().unwrap();
    common::write_table_base(d.path());
    let path = d.path().join("t.toml");
    let table = |seeds: &str| {
        three_cell_table(r#"[["a", "c"]]"#)
            .replace("curriculum = \"A\"\n", &format!("curriculum = \"A\"\nseeds = {seeds}\n"))
    };
    std::fs::write(&path, table("1")).unwrap();
    let out = d.path().join("results");
    let args = |seeds: &'static str| {
        let mut v = vec!["reproduce", "--table", path.to_str().unwrap(), "--preset", "smoke", "--seeds", seeds];
        v.extend(["--out", out.to_str().unwrap()]);
        v
    };
    let o = sacmoe(&[&args("2")[..], &["--slurm", "--dry-run"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let jobs = std::fs::read_to_string(out.join("slurm/1/jobs.tsv")).unwrap();
    let order: Vec<String> =
        jobs.lines().skip(1).map(|l| l.split('\t').skip(1).take(2).collect::<Vec<_>>().join("/")).collect();
    assert_eq!(order, ["a/0", "c/0", "c/1"], "{jobs}");
    let o = sacmoe(&args("2"));
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("2 cells x 2 seeds (a: 1), 3 trainings to run"), "{}", stderr(&o));
    assert!(!out.join("runs/a/seed_1").exists());
    let md = std::fs::read_to_string(out.join("t.md")).unwrap();
    assert!(md.contains("| SAC (1 seed) | A |") && md.contains("| SAC | C |"), "{md}");
    let seeds: Vec<String> = table_rows(&out.join("t.csv")).iter().map(|r| r[4].clone()).collect();
    assert_eq!(seeds, ["1", "2"]);
    // With a third seed asked for, the table so far: a is complete with its one seed.
    let o = sacmoe(&[&args("3")[..], &["--status"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("4 runs: 3 done, 1 not started"), "{}", stdout(&o));
    let md = std::fs::read_to_string(out.join("t-partial.md")).unwrap();
    assert!(md.contains("3 of 4 runs trained") && md.contains("| SAC (1 of 1 seed) | A |"), "{md}");
    assert!(md.contains("| SAC (2 of 3 seeds) | C |"), "{md}");
    // Under the table, where its runs were trained: one way here, two once a run says it was
    // trained on another CPU.
    let precision = sacmoe_agent::device::resolve_precision(sacmoe_core::config::Precision::Auto, tch::Device::Cpu);
    assert!(
        md.contains(&format!("\nTrained in {} (", precision.name())) && md.contains("), 1 thread, Cpu on "),
        "{md}"
    );
    let meta_path = out.join("runs/c/seed_1/meta.json");
    let mut meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&meta_path).unwrap()).unwrap();
    meta["machine"]["cpu"] = "Another CPU".into();
    std::fs::write(&meta_path, meta.to_string()).unwrap();
    assert!(sacmoe(&[&args("3")[..], &["--status"]].concat()).status.success());
    let md = std::fs::read_to_string(out.join("t-partial.md")).unwrap();
    assert!(md.contains("Trained in 2 ways, whose runs are not bit-identical to each other: "), "{md}");
    assert!(md.contains("Cpu on Another CPU (") && md.contains(" (1 run)") && md.contains(" (2 runs)"), "{md}");
    assert_clean_error(&sacmoe(&[&args("2")[..], &["--task", "a/1"]].concat()), &["cell a runs only seeds 0..1"]);
    std::fs::write(&path, table("0")).unwrap();
    assert_clean_error(&sacmoe(&args("2")), &["cell a has seeds = 0"]);
}

/// `--task` by hand on an OUT no submission has laid out (a script that runs one cell's seed):
/// the task makes its run folder, trains, evaluates and records its state there.
#[test]
fn a_task_runs_in_a_fresh_out() {
    let d = tempfile::tempdir().unwrap();
    let path = write_three_cell_table(d.path(), r#"[["a", "c"]]"#);
    let out = d.path().join("fresh");
    let mut args = vec!["reproduce", "--table", path.to_str().unwrap(), "--preset", "smoke", "--seeds", "1"];
    args.extend(["--out", out.to_str().unwrap(), "--task", "c/0"]);
    let o = sacmoe(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let run = out.join("runs/c/seed_0");
    assert!(run.join("finished.json").exists() && run.join("checkpoint.ckpt").exists());
    let state = std::fs::read_to_string(run.join("slurm.json")).unwrap();
    assert!(state.contains("\"done\"") && state.contains("\"exit_code\": 0"), "{state}");
}

/// `--status` on a local table: each run's state from its folder (done, running here while a
/// process holds its lock, stopped at its last logged step, not started), and the table so far
/// (`t-partial.md` / `.csv`): each cell over its evaluated seeds, the same numbers as the table
/// of those seeds alone.
#[test]
fn status_reports_local_runs_and_writes_the_table_so_far() {
    let d = tempfile::tempdir().unwrap();
    let path = write_three_cell_table(d.path(), r#"[["a", "c"]]"#);
    let out = d.path().join("results");
    let args = |seeds: &str| {
        ["reproduce", "--table", path.to_str().unwrap(), "--preset", "smoke", "--seeds", seeds, "--out"]
            .into_iter()
            .map(String::from)
            .chain([out.to_str().unwrap().to_string()])
            .collect::<Vec<_>>()
    };
    let run = |a: &[String]| sacmoe(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let o = run(&args("1"));
    assert!(o.status.success(), "{}", stderr(&o));
    let one_seed = table_rows(&out.join("t.csv"));
    assert_eq!(one_seed.len(), 2);
    // Seed 1 of a: a training stopped at step 100 (its log, no finished marker); seed 1 of c
    // not started. Then a process holds a's run folder as a training would.
    let a1 = out.join("runs/a/seed_1");
    let o =
        racetrack_train(&a1, "sac", "100", &["sac.actor_hidden=[8]", "sac.critic_hidden=[8]", "train.log_every=50"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let status = [&args("2")[..], &["--status".to_string()]].concat();
    let o = run(&status);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert!(text.contains("4 runs: 2 done, 1 not started, 1 stopped"), "{text}");
    assert!(text.contains("a seed 1: stopped after step 100 of 150"), "{text}");
    assert!(text.contains("c seed 1: not started"), "{text}");
    assert_eq!(table_rows(&out.join("t.csv")), one_seed, "the complete table is left as it was");
    let partial = table_rows(&out.join("t-partial.csv"));
    assert_eq!(partial.len(), 2, "{partial:?}");
    for (p, full) in partial.iter().zip(&one_seed) {
        assert_eq!(p[4], "1", "{p:?}");
        assert_eq!(p[..4], full[..4]);
        assert_eq!(p[5..], full[5..], "the partial table's numbers are those of the evaluated seed");
    }
    let runs = table_rows(&out.join("t-partial-seeds.csv"));
    assert_eq!(runs.iter().map(|r| (r[0].as_str(), r[3].as_str())).collect::<Vec<_>>(), [("a", "0"), ("c", "0")]);
    let md = std::fs::read_to_string(out.join("t-partial.md")).unwrap();
    assert!(md.contains("2 of 4 runs trained and evaluated") && md.contains("| SAC (1 of 2 seeds) | A |"), "{md}");
    let lock =
        std::fs::OpenOptions::new().create(true).truncate(false).write(true).open(a1.join(".sacmoe.lock")).unwrap();
    lock.try_lock().unwrap();
    std::fs::write(a1.join(".sacmoe.lock"), "pid 4242\nstarted 2026-01-01 00:00:00 UTC\ncommand sacmoe train\n")
        .unwrap();
    let o = run(&status);
    let text = stdout(&o);
    assert!(text.contains("a seed 1: running here: step 100 of 150"), "{text}");
    assert!(text.contains("by process 4242"), "{text}");
    drop(lock);
}

#[test]
fn demo_trains_on_the_racetrack_evaluates_on_unseen_contexts_and_draws_a_png() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let o = sacmoe(&["demo", "--steps", "300", "--episodes", "2", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("track1-eval:LMH") && stdout(&o).contains("crash rate"), "{}", stdout(&o));
    assert!(stderr(&o).contains("track1-eval-LMH.png"), "{}", stderr(&o));
    assert!(png_size(&out.join("track1-eval-LMH.png")).0 >= 800);
}

#[test]
fn plot_draws_mean_and_ci_over_seed_folders() {
    let dir = tempfile::tempdir().unwrap();
    let cell = dir.path().join("cell");
    for seed in ["0", "1"] {
        let out = cell.join(format!("seed_{seed}"));
        let o = sacmoe(&[
            "train",
            "--env",
            "identity",
            "--steps",
            "300",
            "--seed",
            seed,
            "--out",
            out.to_str().unwrap(),
            "--set",
            "sac.actor_hidden=[16]",
            "--set",
            "sac.critic_hidden=[16]",
            "--set",
            "train.log_every=100",
            "--set",
            "train.eval_every=100",
            "--set",
            "train.eval_episodes=2",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let png = dir.path().join("curves.png");
    let o = sacmoe(&[
        "plot",
        cell.to_str().unwrap(),
        cell.join("seed_0").to_str().unwrap(),
        "--eval",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(png_size(&png).0 >= 800);
    let csv = std::fs::read_to_string(png.with_extension("csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 6, "3 evaluations x 2 curves:\n{csv}");
    assert!(rows[0].starts_with("cell,2,100,") && rows[0].ends_with(",2"), "{}", rows[0]);
    assert_clean_error(
        &sacmoe(&["plot", cell.to_str().unwrap(), "--metric", "nope", "--out", png.to_str().unwrap()]),
        &["no column \"nope\""],
    );
}

#[test]
fn analyze_writes_expert_activations_that_sum_to_one_per_friction() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("moe");
    let o = racetrack_train(
        &run,
        "sac-moe",
        "200",
        &[
            "moe.tokens=4",
            "moe.token_dim=8",
            "moe.expert_hidden=16",
            "moe.encoder_hidden=[32]",
            "sac.critic_hidden=[32]",
        ],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let figs = dir.path().join("figs");
    let o = sacmoe(&[
        "analyze",
        "--run",
        run.to_str().unwrap(),
        "--contexts",
        "track1-eval:LMH",
        "--episodes",
        "4",
        "--out",
        figs.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for png in ["expert_activation.png", "trajectory_experts.png", "tsne.png", "traces.png"] {
        assert!(png_size(&figs.join(png)).0 >= 800, "{png}");
    }
    let tsne = std::fs::read_to_string(figs.join("tsne.csv")).unwrap();
    let coords: Vec<(f64, f64)> = tsne
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            (f[4], f[5])
        })
        .collect();
    let visited = std::fs::read_to_string(figs.join("traces.csv")).unwrap().lines().count() - 1;
    assert_eq!(coords.len(), visited.min(800), "every visited state (at most --tsne-points) embedded");
    assert!(coords.iter().all(|c| c.0.is_finite() && c.1.is_finite()));
    let spread = coords.iter().map(|c| c.0.abs().max(c.1.abs())).fold(0.0, f64::max);
    assert!(spread > 1.0, "the embedding moved away from its 1e-4 start: {spread}");
    // expert_activation.csv: every count's mix per friction sums to 1; specialisation.csv's
    // JS divergence between the lowest and highest friction's mixes, recomputed here.
    let csv = std::fs::read_to_string(figs.join("expert_activation.csv")).unwrap();
    assert!(csv.starts_with("count,friction,expert,fraction,states,js_vs_highest_bits\n"), "{csv}");
    let mut mixes: std::collections::BTreeMap<(String, String), Vec<f64>> = Default::default();
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        mixes.entry((f[0].to_string(), f[1].to_string())).or_default().push(f[3].parse::<f64>().unwrap());
    }
    let counts: std::collections::BTreeSet<&str> = mixes.keys().map(|k| k.0.as_str()).collect();
    assert_eq!(counts, ["mass", "slots", "state_top1", "token_top1"].into(), "four counts");
    assert!(mixes.len() >= 2 * 4, "several friction classes: {mixes:?}");
    for (key, mix) in &mixes {
        assert_eq!(mix.len(), 4, "four experts");
        assert!((mix.iter().sum::<f64>() - 1.0).abs() < 1e-9, "{key:?}: fractions sum to {mix:?}");
    }
    // Friction labels sort as the surface types do (0.25-0.35, 0.45-0.6, 0.8-1).
    let top1: Vec<&Vec<f64>> = mixes.iter().filter(|(k, _)| k.0 == "state_top1").map(|(_, m)| m).collect();
    let (lo, hi) = (top1[0], top1[top1.len() - 1]);
    let kl = |p: &[f64], q: &[f64]| -> f64 {
        p.iter().zip(q).filter(|(x, _)| **x > 0.0).map(|(x, y)| x * (2.0 * x / (x + y)).log2()).sum()
    };
    let js = 0.5 * (kl(lo, hi) + kl(hi, lo));
    let spec = std::fs::read_to_string(figs.join("specialisation.csv")).unwrap();
    assert!(spec.starts_with("run,router,count,lowest_friction,highest_friction,js_low_high_bits,mi_friction_bits"));
    let row_of = |spec: &str, router: &str, count: &str| -> Vec<f64> {
        let line = spec.lines().find(|l| l.split(',').nth(1) == Some(router) && l.split(',').nth(2) == Some(count));
        line.unwrap_or_else(|| panic!("{router} {count}: {spec}"))
            .split(',')
            .skip(3)
            .map(|x| x.parse().unwrap())
            .collect()
    };
    let row = row_of(&spec, "trained", "state_top1");
    assert_eq!(row[0], 0.25, "{spec}");
    assert!((row[2] - js).abs() < 1e-9 && row[3] >= 0.0, "{spec}: JS {js}");
    assert!(row[4].is_nan(), "a per-state count has no per-token mix: {spec}");
    assert!(row[5] >= 0.0 && row[5].is_finite(), "a within-stretch dependence on the racetrack: {spec}");
    assert_eq!(row[7] as usize, visited);
    assert!(row_of(&spec, "trained", "slots")[4] >= 0.0, "I(expert; token) for slots: {spec}");
    assert_eq!(spec.lines().count(), 1 + 3 * 4, "trained, initial and untrained routers, four counts each: {spec}");
    let untrained = row_of(&spec, "untrained_router", "state_top1");
    assert!(untrained[2] >= 0.0 && untrained[2].is_finite() && untrained[7] as usize == visited, "{spec}");
    // probes.csv: three feature sets, scores between 0 and 1.
    let probes = std::fs::read_to_string(figs.join("probes.csv")).unwrap();
    let names: Vec<&str> = probes.lines().skip(1).map(|l| l.split(',').nth(1).unwrap()).collect();
    assert_eq!(names, ["observation", "tokens", "history"], "{probes}");
    for l in probes.lines().skip(1) {
        let acc: f64 = l.split(',').nth(6).unwrap().parse().unwrap();
        assert!((0.0..=1.0).contains(&acc), "{l}");
    }
    // Several runs (two seeds): each analysed into its own folder, and their mean.
    let run2 = dir.path().join("moe2");
    let small = [
        "moe.tokens=4",
        "moe.token_dim=8",
        "moe.expert_hidden=16",
        "moe.encoder_hidden=[32]",
        "sac.critic_hidden=[32]",
    ];
    let mut args = vec!["train", "--env", "racetrack-track1", "--algo", "sac-moe", "--steps", "200", "--seed", "1"];
    args.extend(["--out", run2.to_str().unwrap(), "--set", "env.racetrack.observation=\"state\""]);
    args.extend(small.iter().flat_map(|s| ["--set", s]));
    let o = sacmoe(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let figs2 = dir.path().join("figs2");
    let (r1, r2, f2) = (run.to_str().unwrap(), run2.to_str().unwrap(), figs2.to_str().unwrap());
    let o =
        sacmoe(&["analyze", "--run", r1, "--run", r2, "--contexts", "track1-eval:LMH", "--episodes", "3", "--out", f2]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("over 2 runs"));
    assert_eq!(std::fs::read_to_string(figs2.join("moe/specialisation.csv")).ok(), None, "one summary, in OUT");
    assert!(figs2.join("moe/expert_activation.png").exists() && figs2.join("moe2/tsne.png").exists());
    let spec2 = std::fs::read_to_string(figs2.join("specialisation.csv")).unwrap();
    let lines: Vec<&str> = spec2.lines().collect();
    assert_eq!(lines.len(), 1 + 2 * 12 + 2 * 12, "header, 2 runs x 12, mean and ci95 x 12: {spec2}");
    let js_of = |l: &str| l.split(',').nth(5).unwrap().parse::<f64>().unwrap();
    let top1: Vec<&str> = lines.iter().copied().filter(|l| l.contains(",trained,state_top1,")).collect();
    assert_eq!(js_of(top1[0]), row[2], "the same run, the same numbers");
    assert!(top1[2].starts_with("mean,") && (js_of(top1[2]) - 0.5 * (js_of(top1[0]) + js_of(top1[1]))).abs() < 1e-12);
    let probes2 = std::fs::read_to_string(figs2.join("probes.csv")).unwrap();
    assert_eq!(probes2.lines().count(), 1, "3 episodes are too few to hold one in four out: {probes2}");
    // The untrained routers are the routers as initialised: initialised at zero (every logit
    // equal, so every state goes to expert 0) they depend on nothing, where the trained router,
    // moved from zero by training, does.
    let run3 = dir.path().join("zero-router");
    let mut args = vec!["train", "--env", "racetrack-track1", "--algo", "sac-moe", "--steps", "200", "--seed", "2"];
    args.extend(["--out", run3.to_str().unwrap(), "--set", "env.racetrack.observation=\"state\""]);
    args.extend(small.iter().chain(&["moe.router_init_scale=0"]).flat_map(|s| ["--set", s]));
    assert!(sacmoe(&args).status.success());
    let figs3 = dir.path().join("figs3");
    let (r3, f3) = (run3.to_str().unwrap(), figs3.to_str().unwrap());
    let o = sacmoe(&["analyze", "--run", r3, "--contexts", "track1-eval:LMH", "--episodes", "3", "--out", f3]);
    assert!(o.status.success(), "{}", stderr(&o));
    let spec3 = std::fs::read_to_string(figs3.join("specialisation.csv")).unwrap();
    for count in ["state_top1", "mass"] {
        let (untrained, initial) = (row_of(&spec3, "untrained_router", count), row_of(&spec3, "initial", count));
        assert_eq!((untrained[2], untrained[3], initial[2]), (0.0, 0.0, 0.0), "{count}: {spec3}");
    }
    assert!(row_of(&spec3, "trained", "mass")[2] > 0.0, "the trained router moved: {spec3}");
    // An MLP run has no router.
    let sac = dir.path().join("sac");
    let o = racetrack_train(&sac, "sac", "150", &["sac.actor_hidden=[16]", "sac.critic_hidden=[16]"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_clean_error(
        &sacmoe(&["analyze", "--run", sac.to_str().unwrap(), "--out", figs.to_str().unwrap()]),
        &["needs a SAC-MoE run"],
    );
}

#[test]
fn reproduce_switching_example_writes_its_figures_and_table() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sw");
    let args =
        ["reproduce", "--example", "switching", "--preset", "smoke", "--seeds", "1", "--out", out.to_str().unwrap()];
    let o = sacmoe(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    for png in ["returns.png", "trajectories.png", "switching_trace.png"] {
        assert!(png_size(&out.join(png)).0 >= 600, "{png}");
    }
    let rows = table_rows(&out.join("returns.csv"));
    assert_eq!(rows.len(), 4 * 4, "4 policies x 4 runs: {rows:?}");
    for p in ["pi_1", "pi_2", "pi_opt", "pi_sw"] {
        assert_eq!(rows.iter().filter(|r| r[0] == p).count(), 4, "{p}");
    }
    assert!(rows.iter().all(|r| r[3].parse::<f64>().unwrap().is_finite()));
    let md = std::fs::read_to_string(out.join("switching.md")).unwrap();
    assert!(md.contains("| pi_sw |") && md.contains("pi_sw scores below pi_1"), "{md}");
    let trace = std::fs::read_to_string(out.join("switching_trace.csv")).unwrap();
    assert!(trace.lines().count() > 1 && trace.contains("pi_"), "{trace}");
    // A second call trains nothing and writes the same numbers.
    let again = sacmoe(&args);
    assert!(again.status.success(), "{}", stderr(&again));
    assert!(stderr(&again).contains("0 trainings to run"), "{}", stderr(&again));
    assert_eq!(table_rows(&out.join("returns.csv")), rows);
    assert_clean_error(
        &sacmoe(&["reproduce", "--example", "nope", "--preset", "smoke", "--out", out.to_str().unwrap()]),
        &["--example nope", "switching"],
    );
}

#[cfg(feature = "mujoco")]
#[test]
fn reproduce_table_3_smoke_on_walker2d_is_complete_and_resumable() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("results");
    let args = ["reproduce", "--table", "3", "--preset", "smoke", "--seeds", "2", "--jobs", "2", "--out"];
    let o = sacmoe(&[&args[..], &[out.to_str().unwrap()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let text = std::fs::read_to_string(out.join("table3.csv")).unwrap();
    assert!(
        text.starts_with("cell,model,curriculum,eval_set,seeds,distance,distance_ci95,forward_velocity,"),
        "{text}"
    );
    let rows = table_rows(&out.join("table3.csv"));
    assert_eq!(rows.len(), 4 * 8, "4 cells x 8 evaluation sets");
    // A mixed set's name holds a comma: quoted, so every row keeps its columns.
    assert_eq!(rows[4][3], "walker-eval:1.0,0.5", "{:?}", rows[4]);
    let runs = table_rows(&out.join("table3-seeds.csv"));
    assert_eq!(runs.len(), 4 * 2 * 8, "4 cells x 2 seeds x 8 evaluation sets");
    assert!(rows.iter().all(|r| r.len() == 12) && runs.iter().all(|r| r.len() == 9), "{rows:?}\n{runs:?}");
    assert!(runs.iter().any(|r| r[4] == "walker-eval:0.05,0.5"), "{runs:?}");
    for r in &rows {
        assert_eq!(r[4], "2", "seeds: {r:?}");
        for k in [5, 7, 9] {
            let v: f64 = r[k].parse().unwrap_or_else(|_| panic!("column {k} not a number: {r:?}"));
            assert!(v.is_finite(), "{r:?}");
        }
    }
    let md = std::fs::read_to_string(out.join("table3.md")).unwrap();
    for needle in ["| {0.05, 0.5} |", "| {1.0} |", "SAC-Sw (C)", "SAC-UPTrue (C)", "SAC-MoE (C)", "distance"] {
        assert!(md.contains(needle), "{needle} missing from\n{md}");
    }
    // SAC-Sw trained one member per single-mode training context (1.0 and 0.1).
    for member in ["mode-0", "mode-1"] {
        assert!(
            out.join("runs/sac-sw/seed_0").join(member).join("finished.json").exists()
                || out.join("runs/sac-sw/seed_0").join(member).exists(),
            "{member}"
        );
    }
    let o = sacmoe(&[&args[..], &[out.to_str().unwrap()]].concat());
    assert!(stderr(&o).contains("0 trainings to run (8 done)"), "{}", stderr(&o));
    assert_eq!(table_rows(&out.join("table3.csv")), rows);
    // The router analysis of the Walker2d SAC-MoE cell: torso-angle traces per context.
    let figs = dir.path().join("figs");
    let run = out.join("runs/sac-moe-C/seed_0");
    let o = sacmoe(&[
        "analyze",
        "--run",
        run.to_str().unwrap(),
        "--contexts",
        "walker-eval:0.05,0.5",
        "--episodes",
        "3",
        "--tsne-points",
        "60",
        "--out",
        figs.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let traces = std::fs::read_to_string(figs.join("traces.csv")).unwrap();
    assert!(traces.starts_with("episode,step,friction,torso_angle_rad,forward_velocity_mps,dominant_expert"));
    let frictions: std::collections::BTreeSet<&str> =
        traces.lines().skip(1).map(|l| l.split(',').nth(2).unwrap()).collect();
    assert!(frictions.iter().all(|f| *f == "0.05" || *f == "0.5"), "{frictions:?}");
    for png in ["expert_activation.png", "tsne.png", "traces.png"] {
        let (w, h) = png_size(&figs.join(png));
        assert!(w > 100 && h > 100, "{png}");
    }
    // The paper's figure's way: single surfaces pooled, 0.01 and 0.05 counted apart.
    let pooled = dir.path().join("pooled");
    let mut args = vec!["analyze", "--run", run.to_str().unwrap(), "--episodes", "1", "--tsne-points", "20"];
    args.extend([
        "--contexts",
        "walker-eval:0.01",
        "--contexts",
        "walker-eval:0.05",
        "--out",
        pooled.to_str().unwrap(),
    ]);
    let o = sacmoe(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(pooled.join("expert_activation.csv")).unwrap();
    let surfaces: std::collections::BTreeSet<&str> =
        csv.lines().skip(1).filter(|l| l.starts_with("state_top1,")).map(|l| l.split(',').nth(1).unwrap()).collect();
    assert_eq!(surfaces, ["0.01", "0.05"].into(), "{csv}");
    assert!(stdout(&o).contains("walker-eval:0.01 + walker-eval:0.05"), "{}", stdout(&o));
    // Figure 5: render's torso-angle traces of three policies (SAC-Sw's switch too) on the
    // same episode; SAC-MoE's is analyze's episode 0, read from the simulator's state there.
    let png = dir.path().join("fig5.png");
    let runs = ["sac-uptrue-C", "sac-sw", "sac-moe-C"].map(|c| out.join("runs").join(c).join("seed_0"));
    let mut args = vec!["render", "--env", "walker2d", "--contexts", "walker-eval:0.05,0.5", "--out"];
    args.push(png.to_str().unwrap());
    args.extend(runs.iter().flat_map(|r| ["--policy", r.to_str().unwrap()]));
    let o = sacmoe(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("sac-sw (sac-sw/seed_0): ") && stdout(&o).contains("sac-uptrue (sac-uptrue-C/seed_0)"));
    assert!(png_size(&png).1 > 3 * 200, "a panel per policy");
    let csv = std::fs::read_to_string(png.with_extension("csv")).unwrap();
    let angles = |who: &str| -> Vec<f64> {
        csv.lines().filter(|l| l.starts_with(who)).map(|l| l.split(',').nth(3).unwrap().parse().unwrap()).collect()
    };
    let analyzed: Vec<f64> = traces
        .lines()
        .skip(1)
        .filter(|l| l.starts_with("0,"))
        .map(|l| l.split(',').nth(3).unwrap().parse().unwrap())
        .collect();
    let drawn = angles("sac-moe (sac-moe-C/seed_0)");
    assert!(!drawn.is_empty() && drawn.len() == analyzed.len(), "{} against {}", drawn.len(), analyzed.len());
    assert!(drawn.iter().zip(&analyzed).all(|(d, a)| (d - a).abs() < 1e-6), "{drawn:?} against {analyzed:?}");
    for who in ["sac-uptrue", "sac-sw"] {
        assert!(!angles(who).is_empty(), "{who}");
    }
    assert_clean_error(&sacmoe(&["render", "--env", "walker2d", "--out", png.to_str().unwrap()]), &["--policy RUN"]);
}

#[cfg(feature = "mujoco")]
#[test]
fn walker2d_bad_input_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("w");
    let o = sacmoe(&[
        "train",
        "--env",
        "walker2d",
        "--steps",
        "10",
        "--out",
        out.to_str().unwrap(),
        "--set",
        "env.walker2d.contexts=\"walker-eval:ice\"",
    ]);
    assert_clean_error(&o, &["env.walker2d.contexts", "walker-eval:0.1,1.0"]);
    assert!(!out.exists(), "a refused run leaves no folder");
    let o = sacmoe(&[
        "train",
        "--env",
        "walker2d",
        "--steps",
        "10",
        "--out",
        out.to_str().unwrap(),
        "--set",
        "env.walker2d.floor=\"ice\"",
    ]);
    assert_clean_error(&o, &["env.walker2d.floor"]);
    // Without the model path the message says how to get it.
    let o = Command::new(env!("CARGO_BIN_EXE_sacmoe"))
        .args(["check-env", "--env", "walker2d"])
        .env_remove("SACMOE_WALKER2D_XML")
        .output()
        .unwrap();
    assert_clean_error(&o, &["SACMOE_WALKER2D_XML", "./sacmoe"]);
}

#[cfg(not(feature = "mujoco"))]
#[test]
fn walker2d_without_mujoco_says_how_to_get_it() {
    let o = sacmoe(&["check-env", "--env", "walker2d"]);
    assert_clean_error(&o, &["needs MuJoCo", "./sacmoe", "--features mujoco"]);
}

#[test]
fn serve_env_answers_the_line_protocol() {
    use std::io::{BufRead, BufReader, Write};
    let mut child = Command::new(env!("CARGO_BIN_EXE_sacmoe"))
        .args(["serve-env", "--env", "racetrack-track1", "--set", "env.racetrack.observation=\"state\""])
        .args(["--eval-contexts", "track1-eval:LMH"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut ask = |req: &str| -> serde_json::Value {
        writeln!(stdin, "{req}").unwrap();
        serde_json::from_str(&lines.next().unwrap().unwrap()).unwrap()
    };
    let sp = ask(r#"{"cmd": "spaces"}"#);
    assert_eq!(sp["obs_low"].as_array().unwrap().len(), 14);
    assert_eq!(sp["act_low"], serde_json::json!([-1.0, -1.0]));
    let r = ask(r#"{"cmd": "reset", "seed": 3}"#);
    assert_eq!(r["obs"].as_array().unwrap().len(), 14);
    let s = ask(r#"{"cmd": "step", "action": [0.5, 0.0]}"#);
    let terms = s["info"]["terms"].as_object().unwrap();
    let sum: f64 = terms.values().map(|v| v.as_f64().unwrap()).sum();
    assert_eq!(sum, s["reward"].as_f64().unwrap(), "the reward is the sum of its terms");
    assert!(s["info"]["mode"].as_f64().unwrap() > 0.0);
    // The same evaluation episode twice gives the same start and context.
    let (a, b) = (
        ask(r#"{"cmd": "eval_reset", "seed": 0, "episode": 2}"#),
        ask(r#"{"cmd": "eval_reset", "seed": 0, "episode": 2}"#),
    );
    assert_eq!(a, b);
    assert!(ask(r#"{"cmd": "step", "action": [1.0]}"#)["error"].as_str().unwrap().contains("components"));
    assert!(ask(r#"{"cmd": "fly"}"#)["error"].as_str().unwrap().contains("unknown cmd"));
    writeln!(stdin, r#"{{"cmd": "close"}}"#).unwrap();
    assert!(child.wait().unwrap().success());
}

/// `--slurm` where Slurm cannot be reached (no squeue on the PATH, or one that cannot find its
/// controller): a clear error, exit 2, nothing written for the cluster; a malformed
/// `--slurm-arg` is refused before anything.
#[test]
fn reproduce_slurm_without_slurm_is_a_clean_error() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("results");
    let args =
        ["reproduce", "--table", "1", "--preset", "smoke", "--seeds", "1", "--out", out.to_str().unwrap(), "--slurm"];
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_sacmoe")).args(args).env("PATH", d.path()).output().unwrap();
    assert_clean_error(&o, &["cannot run squeue", "Slurm installed"]);
    assert!(!out.join("slurm").exists());
    assert_clean_error(&sacmoe(&[&args[..], &["--slurm-arg", "partition=gpu"]].concat()), &["--name=value"]);
    assert_clean_error(&sacmoe(&[&args[..1], &["--status", "--slurm-arg=--partition=x"]].concat()), &["--slurm"]);
}

/// `bench` runs every workload (no speed is asserted: that is the benchmark's job), reports the
/// device in its JSON, and a GPU that is not there is a clean error.
#[test]
fn bench_reports_every_workload_and_its_device() {
    let o = sacmoe(&["bench", "--updates", "3", "--train-steps", "20", "--rounds", "1", "--threads", "1", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert_eq!(v["device"], "cpu");
    for key in [
        "sac_updates_per_s_obs17_act6_1t",
        "sac_updates_per_s_obs288_act2_1t",
        "sac_moe_gathered_updates_per_s_obs17_act6_1t",
        "sac_train_steps_per_s_1t",
        "matmul_peak_gflops_1t",
    ] {
        assert!(v[key].as_f64().is_some_and(|x| x > 0.0), "{key}: {v}");
    }
    // SAC-MoE's update has more multiply-adds than SAC's at both sizes (1.26x and 1.14x).
    for key in ["sac_moe_gathered_products_ratio_obs17_act6_1t", "sac_moe_gathered_products_ratio_obs288_act2_1t"] {
        assert!(v[key].as_f64().is_some_and(|x| x > 1.0 && x < 2.0), "{key}: {v}");
    }
    assert!(v.get("sbx_updates_per_s_obs17").is_none(), "no peers without --peers: {v}");
    // As `--device cuda` does, so that a GPU machine is told apart from one without.
    let _ = sacmoe_agent::device::load_cuda_library();
    if !tch::Cuda::is_available() {
        assert_clean_error(&sacmoe(&["bench", "--device", "cuda"]), &["no CUDA GPU here"]);
    }
}

/// Every shipped table (configs/tables/*.toml) loads with every preset it defines: each cell's
/// settings name keys this build knows and values it accepts, so that a typo in a cell shows
/// here and not hours into a run (a Slurm dry run builds every task's config and submits nothing).
#[test]
fn every_shipped_table_builds_every_preset() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/tables");
    let d = tempfile::tempdir().unwrap();
    let mut checked = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let presets: Vec<&str> =
            text.lines().filter_map(|l| l.strip_prefix("[preset.").and_then(|r| r.split(']').next())).collect();
        assert!(!presets.is_empty(), "{} defines no preset", path.display());
        for preset in presets {
            let out = d.path().join(format!("{}-{preset}", path.file_stem().unwrap().to_string_lossy()));
            let o = sacmoe(&[
                "reproduce",
                "--table",
                path.to_str().unwrap(),
                "--preset",
                preset,
                "--seeds",
                "1",
                "--out",
                out.to_str().unwrap(),
                "--slurm",
                "--dry-run",
            ]);
            assert!(o.status.success(), "{} --preset {preset}: {}", path.display(), stderr(&o));
            checked += 1;
        }
    }
    assert!(checked >= 5, "{checked} table presets");
}
