//! What we promise when people and machines misbehave, one test per promise: a signal
//! (SIGINT, SIGTERM) leaves a checkpoint and the resumed run writes exactly the rows of an
//! uninterrupted one; kill -9 before the first checkpoint leaves a run that `--resume`
//! restarts; a full disk (an injected ENOSPC: `SACMOE_TEST_FAIL_WRITE`) says "cannot write",
//! leaves no partial or orphan file, and the run resumes; `reproduce --jobs 2` names every
//! training a signal stopped, and a failure at once; two writers on one folder: one runs,
//! the other exits 2 naming it; stale temporaries are cleaned; a corrupted checkpoint, replay
//! buffer or evaluation cache is noticed; a policy on an environment of other sizes, absurd
//! sizes, frictions outside the models' range and keys that do nothing get a clear message; a
//! diverged training stops and keeps its last good checkpoint.
//! Every error exits with code 2 and one message, never a backtrace.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

mod common;
use common::{assert_clean_error, pendulum_train_args, racetrack_train, sacmoe, small_train, stderr, write_table_base};

use sacmoe_core::logs::read_csv;

/// A Pendulum SAC run with small networks and batches, logging every 500 steps.
fn pendulum_args(out: &Path, steps: usize, extra: &[&str]) -> Vec<String> {
    let mut sets = vec!["--set", "sac.batch_size=32", "--set", "train.log_every=500", "--set", "train.eval_every=0"];
    sets.extend_from_slice(extra);
    pendulum_train_args(out, steps, 4, &sets)
}

fn spawn(args: &[String]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_sacmoe"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn sacmoe")
}

/// Waits until the run in `out` has logged at least `rows` rows of progress.csv.
fn wait_for_rows(out: &Path, rows: usize, child: &mut Child) {
    let t = Instant::now();
    loop {
        let n = std::fs::read_to_string(out.join("progress.csv")).map(|s| s.lines().count()).unwrap_or(0);
        if n > rows {
            return;
        }
        assert!(child.try_wait().unwrap().is_none(), "the run ended before it logged {rows} rows");
        assert!(t.elapsed() < Duration::from_secs(120), "no progress in {}", out.display());
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn signal(child: &Child, sig: i32) {
    // SAFETY: sending a signal to our own child process.
    assert_eq!(unsafe { libc::kill(child.id() as i32, sig) }, 0);
}

fn finish(child: Child) -> (Option<i32>, String) {
    let o = child.wait_with_output().unwrap();
    (o.status.code(), String::from_utf8_lossy(&o.stderr).into_owned())
}

/// The logs of a run without their wall-time columns: progress.csv, monitor.csv's r and l,
/// eval.csv.
fn logs(out: &Path) -> Vec<Vec<Vec<Option<f64>>>> {
    let (cols, rows) = read_csv(&out.join("progress.csv")).unwrap();
    let keep: Vec<usize> =
        (0..cols.len()).filter(|&i| !["time/fps", "time/time_elapsed"].contains(&&*cols[i])).collect();
    let progress = rows.iter().map(|r| keep.iter().map(|&i| r[i]).collect()).collect();
    let (_, monitor) = read_csv(&out.join("monitor.csv")).unwrap();
    let monitor = monitor.iter().map(|r| r[..2].to_vec()).collect();
    let (_, eval) = read_csv(&out.join("eval.csv")).unwrap();
    vec![progress, monitor, eval]
}

fn files(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    names
}

fn temporaries(dir: &Path) -> Vec<String> {
    files(dir).into_iter().filter(|n| n.ends_with(".tmp")).collect()
}

fn replays(dir: &Path) -> Vec<String> {
    files(dir).into_iter().filter(|n| n.starts_with("replay-")).collect()
}

const LONG: usize = 60_000;

#[test]
fn sigint_and_sigterm_checkpoint_and_the_resumed_run_equals_an_uninterrupted_one() {
    let d = tempfile::tempdir().unwrap();
    for (sig, name, code) in [(libc::SIGINT, "SIGINT", 130), (libc::SIGTERM, "SIGTERM", 143)] {
        let out = d.path().join(name);
        let mut child = spawn(&pendulum_args(&out, LONG, &[]));
        wait_for_rows(&out, 3, &mut child);
        signal(&child, sig);
        let (status, err) = finish(child);
        assert_eq!(status, Some(code), "{err}");
        assert!(err.contains(&format!("interrupted by {name} at step")), "{err}");
        assert!(err.contains(&format!("sacmoe train --resume {}", out.display())), "{err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(out.join("checkpoint.ckpt").exists() && temporaries(&out).is_empty(), "{:?}", files(&out));
        // Continued a little past the step it stopped at, it has the rows of an uninterrupted
        // run of that many steps.
        let at: usize = err.split("at step ").nth(1).unwrap().split(' ').next().unwrap().parse().unwrap();
        let total = (at / 500 + 2) * 500;
        let o = sacmoe(&["train", "--resume", out.to_str().unwrap(), "--steps", &total.to_string()]);
        assert!(o.status.success(), "{}", stderr(&o));
        let whole = d.path().join(format!("{name}-whole"));
        let o = sacmoe(&pendulum_args(&whole, total, &[]));
        assert!(o.status.success(), "{}", stderr(&o));
        assert_eq!(logs(&out), logs(&whole), "{name}: resumed logs differ from an uninterrupted run's");
        assert_eq!(replays(&out).len(), 1, "{:?}", files(&out));
    }
}

/// Waits until progress.csv has a row for step `step`.
fn wait_for_step(out: &Path, step: usize, child: &mut Child) {
    let t = Instant::now();
    let row = format!("\n{step},");
    while !std::fs::read_to_string(out.join("progress.csv")).is_ok_and(|s| s.contains(&row)) {
        assert!(child.try_wait().unwrap().is_none(), "the run ended before it logged step {step}");
        assert!(t.elapsed() < Duration::from_secs(120), "no step {step} in {}", out.display());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The final checkpoint is written before the final evaluation, and a signal stops an
/// evaluation at the end of the episode it is in: SIGINT during a training's final evaluation
/// exits 130 with the checkpoint, and `--resume` runs only the evaluation (logs equal to an
/// uninterrupted run's); kill -9 there loses no training either; a run continued past its
/// final evaluation has the rows of an uninterrupted longer run; `eval` and `drive` stop at
/// the next episode on SIGTERM / SIGINT, saying so, with the shell's code.
#[test]
fn a_signal_stops_an_evaluation_at_the_next_episode_and_the_final_one_follows_the_checkpoint() {
    let d = tempfile::tempdir().unwrap();
    // 600 steps: the last progress row (logged every 500) is off the grid; 600 evaluation
    // episodes of Pendulum take a few seconds.
    let eval = ["--set", "train.eval_episodes=600"];
    let whole = d.path().join("whole");
    assert!(sacmoe(&pendulum_args(&whole, 600, &eval)).status.success());
    for (sig, code) in [(libc::SIGINT, Some(130)), (libc::SIGKILL, None)] {
        let out = d.path().join(format!("stopped-{sig}"));
        let mut child = spawn(&pendulum_args(&out, 600, &eval));
        wait_for_step(&out, 600, &mut child);
        std::thread::sleep(Duration::from_millis(800));
        signal(&child, sig);
        let (status, err) = finish(child);
        assert_eq!(status, code, "{err}");
        if sig == libc::SIGINT {
            assert!(err.contains("interrupted by SIGINT at step 600 of 600; checkpoint written"), "{err}");
        }
        assert_eq!(std::fs::read_to_string(out.join("eval.csv")).unwrap().lines().count(), 1, "no evaluation row yet");
        let o = sacmoe(&["train", "--resume", out.to_str().unwrap()]);
        assert!(o.status.success(), "{}", stderr(&o));
        assert_eq!(logs(&out), logs(&whole), "signal {sig}: the resumed run's logs differ");
        // Finished now: a second resume to the same steps has nothing to do.
        assert_clean_error(&sacmoe(&["train", "--resume", out.to_str().unwrap()]), &["already at step 600"]);
    }
    // Continued past its final evaluation, a run has the rows of an uninterrupted longer one.
    let longer = d.path().join("longer");
    assert!(sacmoe(&pendulum_args(&longer, 1100, &eval)).status.success());
    let out = d.path().join(format!("stopped-{}", libc::SIGINT));
    assert!(sacmoe(&["train", "--resume", out.to_str().unwrap(), "--steps", "1100"]).status.success());
    assert_eq!(logs(&out), logs(&longer), "a continued run keeps an evaluation the longer run does not have");

    let w = whole.to_str().unwrap();
    let commands: [(&[&str], i32, Option<i32>, &str); 2] = [
        (&["eval", "--run", w, "--episodes", "100000"], libc::SIGTERM, Some(143), "SIGTERM"),
        (&["drive", "--env", "racetrack-track1", "--episodes", "1000000"], libc::SIGINT, Some(130), "SIGINT"),
    ];
    for (args, sig, code, name) in commands {
        let args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
        let child = spawn(&args);
        std::thread::sleep(Duration::from_millis(1500));
        let t = Instant::now();
        signal(&child, sig);
        let (status, err) = finish(child);
        assert!(t.elapsed() < Duration::from_secs(10), "{args:?} took {:?} to stop", t.elapsed());
        assert_eq!(status, code, "{args:?}: {err}");
        assert!(err.contains(&format!("evaluation interrupted by {name} after")) && !err.contains("panicked"), "{err}");
    }
}

/// A copy of run folder `from` at `to` (its files; a run folder has no subfolders).
fn copy_run(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

/// The files a resume reads are checked against the checkpoint: a log cut inside a row, or
/// with another header, and another run's replay file of the same name and sizes are refused
/// (exit 2, the file named, nothing changed); a meta.json that says another seed is rewritten
/// from the checkpoint, with a warning.
#[test]
fn files_a_resume_reads_are_checked_against_the_checkpoint() {
    let d = tempfile::tempdir().unwrap();
    let (a, b) = (d.path().join("a"), d.path().join("b"));
    assert!(sacmoe(&pendulum_args(&a, 1000, &[])).status.success());
    let o = sacmoe(&pendulum_train_args(&b, 1000, 5, &["--set", "sac.batch_size=32", "--set", "train.log_every=500"]));
    assert!(o.status.success(), "{}", stderr(&o));
    let resume = |dir: &Path| sacmoe(&["train", "--resume", dir.to_str().unwrap(), "--steps", "1500"]);

    let cut = |text: &str| text[..text.len() - 7].to_string();
    let swapped = |text: &str| text.replacen("eval/mean_reward,eval/std_reward", "eval/std_reward,eval/mean_reward", 1);
    type Edit<'a> = (&'a str, &'a dyn Fn(&str) -> String, &'a str);
    let edits: [Edit; 2] = [
        ("progress.csv", &cut, "2 whole lines where the checkpoint counts 3"),
        ("eval.csv", &swapped, "its header is not this run's"),
    ];
    for (file, edit, needle) in edits {
        let c = d.path().join(format!("edited-{file}"));
        copy_run(&a, &c);
        let text = edit(&std::fs::read_to_string(c.join(file)).unwrap());
        std::fs::write(c.join(file), &text).unwrap();
        assert_clean_error(&resume(&c), &[&format!("{file}: "), needle]);
        assert_eq!(std::fs::read_to_string(c.join(file)).unwrap(), text, "{file} was changed");
    }

    let c = d.path().join("other-replay");
    copy_run(&a, &c);
    std::fs::copy(b.join("replay-1000.bin"), c.join("replay-1000.bin")).unwrap();
    assert_clean_error(&resume(&c), &["replay-1000.bin is not the replay buffer checkpoint.ckpt was written with"]);

    let c = d.path().join("edited-meta");
    copy_run(&a, &c);
    let meta = std::fs::read_to_string(c.join("meta.json")).unwrap().replace("\"seed\": 4", "\"seed\": 5");
    std::fs::write(c.join("meta.json"), meta).unwrap();
    let o = resume(&c);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("warning") && stderr(&o).contains("seed 4 (it said 5)"), "{}", stderr(&o));
    let meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(c.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["seed"], 4);
}

#[test]
fn a_run_killed_before_its_first_checkpoint_is_restarted_by_resume() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("killed");
    let mut child = spawn(&pendulum_args(&out, LONG, &["--set", "train.checkpoint_minutes=0"]));
    wait_for_rows(&out, 2, &mut child);
    signal(&child, libc::SIGKILL);
    let _ = finish(child);
    assert!(!out.join("checkpoint.ckpt").exists());
    // `train --out` points to --resume, and --resume restarts from step 0 with the run's seed.
    assert_clean_error(&sacmoe(&pendulum_args(&out, 2000, &[])), &["--resume"]);
    let o = sacmoe(&["train", "--resume", out.to_str().unwrap(), "--steps", "2000"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("restarting it from step 0"), "{}", stderr(&o));
    let whole = d.path().join("whole");
    assert!(sacmoe(&pendulum_args(&whole, 2000, &[])).status.success());
    assert_eq!(logs(&out), logs(&whole));
}

#[test]
fn a_second_writer_is_refused_naming_the_first() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("busy");
    let mut child = spawn(&pendulum_args(&out, LONG, &[]));
    wait_for_rows(&out, 1, &mut child);
    let pid = format!("in use by process {}", child.id());
    assert_clean_error(&sacmoe(&pendulum_args(&out, 1000, &[])), &[&pid, "started"]);
    assert_clean_error(&sacmoe(&["train", "--resume", out.to_str().unwrap()]), &[&pid]);
    // Two `reproduce` on one folder: the second is refused the same way.
    let results = d.path().join("results");
    let mut first = Command::new(env!("CARGO_BIN_EXE_sacmoe"))
        .args(["reproduce", "--table", "1", "--preset", "smoke", "--seeds", "1", "--out", results.to_str().unwrap()])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while !results.join(".sacmoe.lock").exists() && t.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(200));
    let second =
        sacmoe(&["reproduce", "--table", "1", "--preset", "smoke", "--seeds", "1", "--out", results.to_str().unwrap()]);
    if first.try_wait().unwrap().is_none() {
        assert_clean_error(&second, &["is in use by process"]);
    }
    let _ = first.kill();
    let _ = first.wait();
    signal(&child, libc::SIGTERM);
    let (status, err) = finish(child);
    assert_eq!(status, Some(143), "{err}");
    // Once the first is gone, the folder is free again (the OS released the lock).
    let o = sacmoe(&["train", "--resume", out.to_str().unwrap(), "--steps", "3000"]);
    assert!(o.status.success() || stderr(&o).contains("already at step"), "{}", stderr(&o));
}

#[test]
fn a_full_disk_says_cannot_write_leaves_no_partial_file_and_the_run_resumes() {
    let d = tempfile::tempdir().unwrap();
    let whole = d.path().join("whole");
    let every = ["--set", "train.checkpoint_every=1000"];
    assert!(sacmoe(&pendulum_args(&whole, 3000, &every)).status.success());
    for (hook, needle) in
        [("replay-:2", "cannot write replay buffer file"), ("checkpoint.ckpt:2", "cannot write checkpoint")]
    {
        let out = d.path().join(hook.replace(':', "_"));
        let o = Command::new(env!("CARGO_BIN_EXE_sacmoe"))
            .args(pendulum_args(&out, 3000, &every))
            .env("SACMOE_TEST_FAIL_WRITE", hook)
            .output()
            .unwrap();
        assert_clean_error(&o, &[needle, "No space left on device"]);
        assert!(!stderr(&o).contains("cannot read"), "{}", stderr(&o));
        // The second checkpoint failed: the first one and its replay file are what is left.
        assert!(temporaries(&out).is_empty(), "{:?}", files(&out));
        assert_eq!(replays(&out), vec!["replay-1000.bin"], "{hook}");
        // A killed writer's temporaries and an orphan replay file are cleaned on resume.
        for junk in [".checkpoint.ckpt.999999.tmp", ".replay-2000.bin.999999.tmp", "replay-1500.bin"] {
            std::fs::write(out.join(junk), b"partial").unwrap();
        }
        let o = sacmoe(&["train", "--resume", out.to_str().unwrap()]);
        assert!(o.status.success(), "{hook}: {}", stderr(&o));
        assert!(temporaries(&out).is_empty(), "{:?}", files(&out));
        assert_eq!(replays(&out), vec!["replay-3000.bin"]);
        assert_eq!(logs(&out), logs(&whole), "{hook}");
    }
}

/// A training whose networks stop being finite (here a learning rate of 1e12) stops at once
/// with "diverged", exit 2, and writes no checkpoint from then on: the folder keeps the last
/// good one (a checkpoint every step here, so the diverged weights meet one), which evaluates.
#[test]
fn a_diverged_training_stops_and_keeps_its_last_good_checkpoint() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("run");
    let sets = ["sac.learning_rate=1e12", "sac.learning_starts=100", "train.checkpoint_every=1"];
    let extra: Vec<&str> = sets.iter().flat_map(|s| ["--set", s]).collect();
    let o = sacmoe(&pendulum_args(&out, 3000, &extra).iter().map(String::as_str).collect::<Vec<_>>());
    assert_clean_error(&o, &["training diverged at step", "lower sac.learning_rate"]);
    let err = stderr(&o);
    let kept: usize = err.split("the checkpoint of step ").nth(1).unwrap().split(' ').next().unwrap().parse().unwrap();
    assert!((100..110).contains(&kept), "{err}");
    assert_eq!(replays(&out), [format!("replay-{kept}.bin")], "{:?}", files(&out));
    let ckpt = sacmoe_agent::checkpoint::Checkpoint::load(&out.join("checkpoint.ckpt")).unwrap();
    assert_eq!(ckpt.non_finite(), None, "the kept checkpoint holds diverged values");
    let o = sacmoe(&["eval", "--run", out.to_str().unwrap(), "--episodes", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn a_corrupted_replay_buffer_is_named() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("run");
    assert!(sacmoe(&pendulum_args(&out, 600, &[])).status.success());
    let replay = out.join(&replays(&out)[0]);
    let mut bytes = std::fs::read(&replay).unwrap();
    bytes[100] ^= 0xff;
    std::fs::write(&replay, bytes).unwrap();
    assert_clean_error(
        &sacmoe(&["train", "--resume", out.to_str().unwrap(), "--steps", "900"]),
        &["replay-600.bin", "checksum"],
    );
}

/// A table of one cell and three evaluation sets, smoke-sized, for the cache checks.
/// Every count a user gives is checked against the machine before any work starts: episodes
/// against the memory their outcomes take (a huge `train.eval_episodes` before training, not
/// at the final evaluation), threads and jobs against the CPUs, seeds against the memory of
/// their bookkeeping (with `--status` too) and the disk of their runs. Each is one message,
/// exit 2, at once, and no run folder is created.
#[test]
fn huge_counts_are_refused_before_any_work_starts() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("huge");
    let o = out.to_str().unwrap();
    let table = tiny_table(d.path());
    let t = table.to_str().unwrap();
    // Runs of a billion steps with a buffer as large: 1000 of them need petabytes of disk.
    let big = d.path().join("big.toml");
    let text = std::fs::read_to_string(&table).unwrap();
    let text = text
        .replace("steps = 200", "steps = 1_000_000_000")
        .replace("set = [", "set = [\"sac.buffer_size = 1_000_000_000\", ");
    std::fs::write(&big, text).unwrap();
    let demo = d.path().join("demo");
    let cases: Vec<(Vec<&str>, Vec<&str>)> = vec![
        (vec!["eval", "--run", o, "--episodes", "1000000000000"], vec!["--episodes 1000000000000", "lower --episodes"]),
        (
            vec!["train", "--env", "pendulum", "--out", o, "--set", "train.eval_episodes=1000000000000"],
            vec!["mostly the outcomes of 1000000000000 evaluation episodes", "lower train.eval_episodes"],
        ),
        (
            vec!["train", "--env", "pendulum", "--out", o, "--threads", "100000"],
            vec!["--threads 100000", "give at most"],
        ),
        (vec!["reproduce", "--table", t, "--preset", "smoke", "--out", o, "--jobs", "100000"], vec!["--jobs 100000"]),
        (
            vec!["reproduce", "--table", t, "--preset", "smoke", "--out", o, "--threads", "100000"],
            vec!["--threads 100000"],
        ),
        (
            vec!["reproduce", "--table", t, "--preset", "smoke", "--out", o, "--seeds", "1000000000000", "--status"],
            vec!["--seeds 1000000000000: the bookkeeping of 1000000000000 runs", "lower --seeds"],
        ),
        (
            vec!["reproduce", "--table", big.to_str().unwrap(), "--preset", "smoke", "--out", o, "--seeds", "1000"],
            vec!["the 1000 trainings to run would take about", "lower --seeds"],
        ),
        (vec!["demo", "--episodes", "1000000000000", "--out", demo.to_str().unwrap()], vec!["lower --episodes"]),
        (vec!["bench", "--threads", "1,100000"], vec!["--threads 100000"]),
    ];
    for (args, needles) in cases {
        let t0 = Instant::now();
        assert_clean_error(&sacmoe(&args), &needles);
        assert!(t0.elapsed() < Duration::from_secs(60), "{args:?} took {:?}", t0.elapsed());
        // `reproduce` takes OUT's lock before it looks at the runs: no run folder is made.
        let made = if args[0] == "reproduce" { out.join("runs") } else { out.clone() };
        assert!(!made.exists() && !demo.exists(), "{args:?} created {}", made.display());
        let _ = std::fs::remove_dir_all(&out);
    }
}

fn tiny_table(dir: &Path) -> PathBuf {
    write_table_base(dir);
    let table = dir.join("tiny.toml");
    std::fs::write(
        &table,
        r#"title = "tiny"
base = "base.toml"
layout = "rows"
eval_env = "racetrack-track1"
eval_sets = ["track1-eval:H", "track1-eval:L", "track1-eval:LM"]
[[cell]]
name = "sac-C"
label = "SAC"
algo = "sac"
curriculum = "C"
[preset.smoke]
steps = 200
eval_episodes = 2
set = ["sac.actor_hidden = [16]", "sac.critic_hidden = [16]", "sac.batch_size = 16", "train.eval_every = 0", "train.eval_episodes = 1", "train.log_every = 100"]
"#,
    )
    .unwrap();
    table
}

/// `reproduce --jobs 2`: a signal stops both trainings it runs, each writes its checkpoint and
/// is named on stderr (the second one too), and the same command continues both; a training
/// that fails while the other runs is said at once.
#[test]
fn reproduce_with_two_jobs_names_every_training_a_signal_stopped_or_that_failed() {
    let d = tempfile::tempdir().unwrap();
    write_table_base(d.path());
    let table = d.path().join("two.toml");
    let cell = |name: &str, curriculum: &str| {
        format!("[[cell]]\nname = \"{name}\"\nlabel = \"SAC\"\nalgo = \"sac\"\ncurriculum = \"{curriculum}\"\n")
    };
    let text = format!(
        "title = \"two\"\nbase = \"base.toml\"\nlayout = \"rows\"\neval_env = \"racetrack-track1\"\n\
         eval_sets = [\"track1-eval:H\"]\n{}{}[preset.smoke]\nsteps = 200_000\neval_episodes = 1\n\
         set = [\"sac.actor_hidden = [8]\", \"sac.critic_hidden = [8]\", \"sac.batch_size = 8\", \
         \"sac.learning_starts = 100\", \"train.eval_every = 0\", \"train.log_every = 100\"]\n",
        cell("sac-A", "A"),
        cell("sac-C", "C")
    );
    std::fs::write(&table, text).unwrap();
    let out = d.path().join("results");
    let args: Vec<String> = ["reproduce", "--table", table.to_str().unwrap(), "--preset", "smoke", "--seeds", "1"]
        .into_iter()
        .chain(["--jobs", "2", "--out", out.to_str().unwrap()])
        .map(String::from)
        .collect();
    let mut child = spawn(&args);
    let runs = ["sac-A", "sac-C"].map(|c| out.join(format!("runs/{c}/seed_0")));
    for run in &runs {
        wait_for_rows(run, 2, &mut child);
    }
    signal(&child, libc::SIGINT);
    let (status, err) = finish(child);
    assert_eq!(status, Some(130), "{err}");
    for (cell, run) in ["sac-A", "sac-C"].iter().zip(&runs) {
        let said = format!("train {cell} seed 0: interrupted by SIGINT at step");
        assert_eq!(err.matches(&said).count(), 1, "{said}: {err}");
        assert!(run.join("checkpoint.ckpt").exists() && temporaries(run).is_empty(), "{:?}", files(run));
    }
    assert_eq!(err.matches("rerun the same command to continue").count(), 1, "{err}");
    // The same command continues both (a checkpoint this early, before curriculum A has given
    // every context an episode, could not be read back once); stopped again when both have.
    let mut child = spawn(&args);
    for run in &runs {
        let logged = read_csv(&run.join("progress.csv")).unwrap().1.len();
        wait_for_rows(run, logged + 2, &mut child);
    }
    signal(&child, libc::SIGINT);
    let (status, err) = finish(child);
    assert_eq!(status, Some(130), "{err}");
    assert!(err.contains("2 trainings to run (0 done)") && !err.contains("error"), "{err}");
    // A task that fails while another runs is said at once (the queue's second, so the first
    // has started); the other runs on until stopped, and the failure is what the command exits
    // with.
    std::fs::write(runs[1].join("checkpoint.ckpt"), b"damaged").unwrap();
    let mut child = spawn(&args);
    let logged = read_csv(&runs[0].join("progress.csv")).unwrap().1.len();
    wait_for_rows(&runs[0], logged + 2, &mut child);
    signal(&child, libc::SIGINT);
    let (status, err) = finish(child);
    assert_eq!(status, Some(2), "{err}");
    assert!(err.contains("waiting for the 1 running task(s) to finish"), "{err}");
    assert!(err.contains("train sac-A seed 0: interrupted by SIGINT"), "{err}");
    assert_eq!(err.matches("sacmoe: error: train sac-C seed 0: checkpoint").count(), 2, "{err}");
}

#[test]
fn a_damaged_or_edited_evaluation_cache_is_re_evaluated() {
    let d = tempfile::tempdir().unwrap();
    let table = tiny_table(d.path());
    let out = d.path().join("results");
    let args = [
        "reproduce",
        "--table",
        table.to_str().unwrap(),
        "--preset",
        "smoke",
        "--seeds",
        "1",
        "--out",
        out.to_str().unwrap(),
    ];
    let o = sacmoe(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let table_csv = std::fs::read_to_string(out.join("tiny.csv")).unwrap();
    let cache = out.join("evals/racetrack-track1/sac-C-ep2/seed_0");
    let [h, l, lm] = ["track1-eval_H.json", "track1-eval_L.json", "track1-eval_LM.json"].map(|f| cache.join(f));
    let text = std::fs::read_to_string(&h).unwrap();
    std::fs::write(&h, &text[..text.len() / 2]).unwrap(); // truncated
    std::fs::write(&l, "{}").unwrap(); // empty object
    let edited = std::fs::read_to_string(&lm).unwrap();
    let v: serde_json::Value = serde_json::from_str(&edited).unwrap();
    let mean = v["summary"]["mean_return"].as_f64().unwrap();
    let changed = edited.replace(&format!("{mean}"), &format!("{}", mean + 100.0));
    assert_ne!(changed, edited);
    std::fs::write(&lm, changed).unwrap(); // edited
    let o = sacmoe(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert_eq!(err.matches("re-evaluating").count(), 3, "{err}");
    for needle in ["not valid JSON", "no inputs recorded", "checksum mismatch"] {
        assert!(err.contains(needle), "{needle}: {err}");
    }
    assert_eq!(std::fs::read_to_string(out.join("tiny.csv")).unwrap(), table_csv);
    // The rewritten entries are trusted again.
    let o = sacmoe(&args);
    assert!(!stderr(&o).contains("re-evaluating"), "{}", stderr(&o));
}

#[test]
fn a_policy_on_an_environment_of_other_sizes_is_refused_before_the_first_forward_pass() {
    let d = tempfile::tempdir().unwrap();
    let r = d.path().join("pendulum");
    assert!(small_train(&r, &[]).status.success());
    let want = "was trained on pendulum (obs 3, act 1); racetrack-track1 has obs 294, act 2";
    assert_clean_error(&sacmoe(&["eval", "--run", r.to_str().unwrap(), "--env", "racetrack-track1"]), &[want]);
    let png = d.path().join("x.png");
    let render = sacmoe(&["render", "--policy", r.to_str().unwrap(), "--out", png.to_str().unwrap()]);
    assert_clean_error(&render, &[want]);
    assert!(!png.exists());
}

#[test]
fn absurd_sizes_name_the_key_and_the_bytes_and_create_nothing() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("absurd");
    for (sets, needles) in [
        (vec!["sac.buffer_size=100000000000", "train.steps=100000000000"], ["lower sac.buffer_size", "B of memory"]),
        (
            vec!["sac.batch_size=1000000000", "sac.buffer_size=1000000000", "train.steps=1000000000"],
            ["lower sac.batch_size", "available"],
        ),
        (vec!["sac.actor_hidden=[10000000000]"], ["sac.actor_hidden", "at most 1048576"]),
        (vec!["moe.encoder_hidden=[10000000000]"], ["moe.encoder_hidden", "at most 1048576"]),
    ] {
        let mut args = vec!["train", "--env", "pendulum", "--out", out.to_str().unwrap()];
        for s in &sets {
            args.extend(["--set", s]);
        }
        assert_clean_error(&sacmoe(&args), &needles);
        assert!(!out.exists(), "{sets:?} left a folder");
    }
}

#[test]
fn frictions_outside_the_models_range_and_layouts_for_another_track_are_refused() {
    for mu in ["1e30", "100", "0"] {
        let o = sacmoe(&["drive", "--contexts", &format!("uniform:{mu}"), "--episodes", "2"]);
        assert_clean_error(&o, &["outside the models' range (0, 2]", "--contexts"]);
        assert!(!String::from_utf8_lossy(&o.stdout).contains("NaN"));
    }
    assert_clean_error(&sacmoe(&["drive", "--assumed-mu", "50"]), &["--assumed-mu", "(0, 2]"]);
    let layout = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/contexts/track1-example.toml");
    assert_clean_error(
        &sacmoe(&["drive", "--env", "racetrack-track2", "--contexts", layout]),
        &["is for track1, not track2", "track1-example.toml"],
    );
    let o = sacmoe(&["drive", "--contexts", layout, "--episodes", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn settings_that_do_nothing_are_refused_or_warned_and_messages_are_said_once() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("x");
    let o = out.to_str().unwrap();
    let train = |sets: &[&str]| {
        let mut args = vec!["train", "--env", "pendulum", "--steps", "300", "--out", o];
        for s in sets {
            args.extend(["--set", s]);
        }
        sacmoe(&args)
    };
    assert_clean_error(&train(&["sac.buffer_size=100"]), &["sac.batch_size", "sac.buffer_size = 100"]);
    assert_clean_error(&train(&["sac.gradient_steps=0"]), &["sac.gradient_steps"]);
    assert!(!out.exists());
    let uptrue = sacmoe(&["train", "--env", "pendulum", "--algo", "sac-uptrue", "--steps", "300", "--out", o]);
    assert_eq!(uptrue.status.code(), Some(2), "{}", stderr(&uptrue));
    assert!(!out.exists(), "sac-uptrue on pendulum left {}", out.display());
    let warned = train(&["moe.experts=8", "sac.actor_hidden=[16]", "sac.critic_hidden=[16]"]);
    assert!(warned.status.success(), "{}", stderr(&warned));
    assert!(
        stderr(&warned).contains("warning: moe.experts is ignored: algo = \"sac\" has no MoE actor"),
        "{}",
        stderr(&warned)
    );
    assert_clean_error(&sacmoe(&["train", "--resume", o, "--seed", "3"]), &["--seed"]);
    // An OS error is said once, not once per layer of the error chain.
    let e = stderr(&sacmoe(&["train", "--env", "pendulum", "--steps", "300", "--out", "/dev/null/run"]));
    assert_eq!(e.matches("Not a directory").count(), 1, "{e}");
    assert_eq!(e.matches("sacmoe: error").count(), 1, "{e}");
    // eval --json and drive --json write the same null lap time when no lap was completed.
    let rt = d.path().join("rt");
    let o = racetrack_train(&rt, "sac", "50", &["sac.actor_hidden=[8]", "sac.critic_hidden=[8]", "sac.batch_size=8"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let ev = sacmoe(&["eval", "--run", rt.to_str().unwrap(), "--episodes", "1", "--contexts", "uniform:0.3", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&ev.stdout).unwrap();
    assert_eq!(v["metrics"]["lap_time"]["n"], 0, "{v}");
    assert!(v["metrics"]["lap_time"]["mean"].is_null(), "{v}");
    let dr = sacmoe(&["drive", "--contexts", "uniform:0.3", "--assumed-mu", "1.0", "--episodes", "1", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&dr.stdout).unwrap();
    assert!(v["summary"]["lap_time"]["mean"].is_null() && v["summary"]["lap_time"]["n"] == 0, "{v}");
}

#[test]
fn the_launcher_keeps_a_walker2d_model_the_user_chose() {
    let env_sh = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scripts/env.sh");
    let o = Command::new("bash")
        .args(["-c", &format!("source {env_sh} >/dev/null 2>&1; printf %s \"$SACMOE_WALKER2D_XML\"")])
        .env("SACMOE_WALKER2D_XML", "/my/walker.xml")
        .output()
        .unwrap();
    assert_eq!(String::from_utf8_lossy(&o.stdout), "/my/walker.xml");
}

#[test]
fn bf16_on_a_cpu_without_bf16_instructions_is_refused_before_the_run_folder_exists() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("bf16");
    let o = Command::new(env!("CARGO_BIN_EXE_sacmoe"))
        .args(pendulum_train_args(&out, 300, 0, &["--precision", "bf16"]))
        .env("SACMOE_TEST_NO_BF16", "1")
        .output()
        .unwrap();
    assert_clean_error(&o, &["sac.precision = \"bf16\" needs a CPU with bfloat16", "--precision f32"]);
    assert!(!out.exists(), "no run folder is left");
    let o = sacmoe(&["train", "--env", "pendulum", "--precision", "f16", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("possible values: auto, f32, bf16"), "{}", stderr(&o));
    // The default, auto, is not refused there: it trains in f32, and meta.json says so.
    let o = Command::new(env!("CARGO_BIN_EXE_sacmoe"))
        .args(pendulum_train_args(&out, 300, 0, &[]))
        .env("SACMOE_TEST_NO_BF16", "1")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let meta = std::fs::read_to_string(out.join("meta.json")).unwrap();
    assert!(meta.contains("\"precision\": \"f32\""), "{meta}");
}

/// `serve-env` answers a bad request with an error reply and goes on: reset seeds that are not
/// whole numbers from 0 to 2^64 - 1 (or null), misspelt keys, and a line that is not UTF-8;
/// none of them becomes a reset with seed 0 or ends the server.
#[test]
fn serve_env_answers_bad_requests_with_an_error_and_goes_on() {
    use std::io::Write;
    let mut child = Command::new(env!("CARGO_BIN_EXE_sacmoe"))
        .args(["serve-env", "--env", "racetrack-track1", "--set", "env.racetrack.observation=\"state\""])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let bad =
        [r#"{"cmd": "reset", "seed": -1}"#, r#"{"cmd": "reset", "seed": 1.5}"#, r#"{"cmd": "reset", "seed": "x"}"#];
    let bad = [&bad[..], &[r#"{"cmd": "reset", "seed": 1e30}"#, r#"{"cmd": "reset", "sed": 3}"#]].concat();
    for req in &bad {
        writeln!(stdin, "{req}").unwrap();
    }
    stdin.write_all(b"\xff\xfe{}\n").unwrap();
    writeln!(stdin, r#"{{"cmd": "reset", "seed": 0}}"#).unwrap();
    writeln!(stdin, r#"{{"cmd": "close"}}"#).unwrap();
    drop(stdin);
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success());
    let replies: Vec<serde_json::Value> =
        String::from_utf8(o.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(replies.len(), bad.len() + 2, "{replies:?}");
    for (req, reply) in bad.iter().zip(&replies) {
        let e = reply["error"].as_str().unwrap_or_else(|| panic!("{req} got {reply}"));
        assert!(e.contains("reset takes \"seed\": a whole number"), "{req}: {e}");
    }
    assert!(replies[bad.len()]["error"].as_str().unwrap().contains("not UTF-8"));
    assert!(replies[bad.len() + 1]["obs"].is_array(), "the server goes on after them");
}

/// Messages name the file and give the right advice: a resume without progress.csv names that
/// file; another environment's replay file names it and its sizes; an oversized MoE names the
/// moe.* keys; a context id out of range gives the ids there are; a number too large for TOML
/// says so; an unknown table names no build path; a tiny friction prints in scientific form.
#[test]
fn messages_name_the_file_and_give_the_right_advice() {
    let d = tempfile::tempdir().unwrap();
    let (p, r) = (d.path().join("pendulum"), d.path().join("racetrack"));
    assert!(small_train(&p, &[]).status.success());
    assert!(racetrack_train(&r, "sac", "300", &["sac.actor_hidden=[16]", "sac.critic_hidden=[16]"]).status.success());
    let resume = |dir: &Path| sacmoe(&["train", "--resume", dir.to_str().unwrap(), "--steps", "400"]);

    let c = d.path().join("no-progress");
    copy_run(&p, &c);
    std::fs::remove_file(c.join("progress.csv")).unwrap();
    assert_clean_error(&resume(&c), &[&format!("{}: No such file", c.join("progress.csv").display())]);

    let c = d.path().join("other-env-replay");
    copy_run(&p, &c);
    std::fs::copy(r.join("replay-300.bin"), c.join("replay-300.bin")).unwrap();
    assert_clean_error(&resume(&c), &[&format!("{} holds transitions of obs", c.join("replay-300.bin").display())]);

    let out = d.path().join("new");
    let o = out.to_str().unwrap();
    let moe = ["train", "--env", "racetrack-track1", "--algo", "sac-moe", "--out", o, "--set", "moe.tokens=100000"];
    assert_clean_error(&sacmoe(&moe), &["lower moe.tokens"]);
    let ids = ["train", "--env", "racetrack-track1", "--out", o, "--set", "env.racetrack.context_ids=[9]"];
    assert_clean_error(&sacmoe(&ids), &["track1-train has contexts 0 to 8"]);
    let big = ["train", "--env", "pendulum", "--out", o, "--set", "sac.batch_size=99999999999999999999"];
    assert_clean_error(&sacmoe(&big), &["sac.batch_size: 99999999999999999999 is too large for a whole number"]);
    assert!(!out.exists());
    let o = sacmoe(&["reproduce", "--table", "9", "--out", o]);
    assert_clean_error(&o, &["--table 9: no such table (1, 2, 3"]);
    assert!(!stderr(&o).contains(env!("CARGO_MANIFEST_DIR")), "{}", stderr(&o));
    let o = sacmoe(&["drive", "--env", "racetrack-track1", "--assumed-mu", "1e-300", "--episodes", "1"]);
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success() && text.contains("assuming mu 1e-300,") && text.lines().all(|l| l.len() < 200),
        "{text}"
    );
}

/// Deleting `.sacmoe.lock` while a training runs does not let a second writer in unnoticed:
/// with nobody else there the training locks the folder again and says so; once another
/// process has locked a new file, the first stops without writing more (exit 2, named), and
/// the run resumes from its checkpoint.
#[test]
fn a_deleted_lock_file_is_taken_again_or_the_first_writer_stops() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("run");
    let mut first = spawn(&pendulum_args(&out, LONG, &["--set", "train.checkpoint_every=500"]));
    wait_for_rows(&out, 2, &mut first);
    let lock = out.join(".sacmoe.lock");
    std::fs::remove_file(&lock).unwrap();
    wait_for_rows(&out, 4, &mut first);
    assert!(lock.exists(), "the training took its lock again");
    // A second holder (this test) locks a new file; the training may lock one first, so retry.
    let held = loop {
        std::fs::remove_file(&lock).unwrap();
        let f = std::fs::OpenOptions::new().write(true).create(true).truncate(true).open(&lock).unwrap();
        if f.try_lock().is_ok() {
            break f;
        }
    };
    let (status, err) = finish(first);
    assert_eq!(status, Some(2), "{err}");
    assert!(err.contains("was deleted or replaced while this process wrote the folder; locked again"), "{err}");
    assert!(err.contains("has locked it since: stopped without writing more"), "{err}");
    drop(held);
    let mut again = spawn(&["train".into(), "--resume".into(), out.to_str().unwrap().into()]);
    wait_for_rows(&out, 5, &mut again);
    signal(&again, libc::SIGINT);
    let (status, err) = finish(again);
    assert_eq!(status, Some(130), "{err}");
}
