//! `reproduce --slurm` against a real Slurm: `scripts/slurm-local.sh start` (a one-node Slurm
//! on this machine), then `cargo test --test slurm -- --ignored --test-threads=1` with
//! SLURM_CONF set, as `scripts/test.sh` does. Without a Slurm these tests are skipped there
//! (and ignored by a plain `cargo test`), not passed.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::{assert_clean_error, sacmoe, stderr, write_table_base};

const NEEDS: &str = "needs a local Slurm (scripts/slurm-local.sh start; scripts/test.sh runs these)";

fn stdout(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The job ids in Slurm's queue (one line per array task).
fn queue() -> Vec<String> {
    let o = Command::new("squeue").args(["-h", "-r", "-o", "%i"]).output().expect("squeue");
    assert!(o.status.success(), "squeue: {}", String::from_utf8_lossy(&o.stderr));
    stdout(&o).lines().map(String::from).collect()
}

/// Waits until no task of `job` is queued or running.
fn wait_for(job: &str, limit: Duration) {
    let t = Instant::now();
    while queue().iter().any(|id| id == job || id.starts_with(&format!("{job}_"))) {
        assert!(t.elapsed() < limit, "job {job} still in the queue after {limit:?}: {:?}", queue());
        std::thread::sleep(Duration::from_millis(500));
    }
}

/// Submits with `reproduce ... --slurm` (and `extra`), returns the job id it printed.
fn submit(args: &[&str], extra: &[&str]) -> String {
    let mut all: Vec<&str> = args.to_vec();
    all.push("--slurm");
    all.extend_from_slice(extra);
    let o = sacmoe(&all);
    assert!(o.status.success(), "{}", stderr(&o));
    let job = stdout(&o).trim().to_string();
    assert!(!job.is_empty() && job.chars().all(|c| c.is_ascii_digit()), "job id {job:?}; {}", stderr(&o));
    job
}

/// A table's CSV without its wall-time column (the last), and its Markdown without the wall
/// times: what must be byte-identical between a local and a Slurm run.
fn numbers(dir: &Path, stem: &str) -> (String, String) {
    let csv = std::fs::read_to_string(dir.join(format!("{stem}.csv"))).unwrap();
    let csv: Vec<String> = csv.lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect();
    let md = std::fs::read_to_string(dir.join(format!("{stem}.md"))).unwrap();
    // Rows layout: the last column; columns layout: the last row.
    let md: Vec<String> = md
        .lines()
        .filter(|l| !l.starts_with("| train wall time"))
        .map(|l| match l.rsplit_once(" | ") {
            Some((head, last)) if last.ends_with(" s |") => head.to_string(),
            _ => l.to_string(),
        })
        .collect();
    (csv.join("\n"), md.join("\n"))
}

fn state(run: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(run.join("slurm.json")).unwrap()).unwrap()
}

fn reproduce_args<'a>(table: &'a str, seeds: &'a str, out: &'a Path) -> Vec<&'a str> {
    vec!["reproduce", "--table", table, "--preset", "smoke", "--seeds", seeds, "--out", out.to_str().unwrap()]
}

#[test]
#[ignore = "needs a local Slurm (scripts/slurm-local.sh start; scripts/test.sh runs these)"]
fn the_smoke_table_1_through_slurm_equals_the_local_table() {
    let _ = NEEDS;
    let d = tempfile::tempdir().unwrap();
    let (local, cluster) = (d.path().join("local"), d.path().join("slurm"));
    let mut args = reproduce_args("1", "2", &local);
    args.extend(["--jobs", "2"]);
    let o = sacmoe(&args);
    assert!(o.status.success(), "{}", stderr(&o));

    let args = reproduce_args("1", "2", &cluster);
    let job = submit(&args, &["--max-parallel", "2"]);
    let list = std::fs::read_to_string(cluster.join("slurm/1/jobs.tsv")).unwrap();
    assert_eq!(list.lines().count(), 1 + 22, "header + 11 cells x 2 seeds:\n{list}");
    assert!(list.contains("\tsac-moe-C\t1\t") && list.contains("--task sac-moe-C/1"), "{list}");
    let script = std::fs::read_to_string(cluster.join("slurm/1/array.sbatch")).unwrap();
    for needle in ["--array=0-21%2", "--cpus-per-task=1", "--signal=B:USR1@300", "--requeue", "--output="] {
        assert!(script.contains(needle), "{needle} not in\n{script}");
    }
    wait_for(&job, Duration::from_secs(600));
    let o = sacmoe(&[&args[..], &["--status"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("22 runs: 22 done"), "{}", stdout(&o));
    assert_eq!(numbers(&cluster, "table1"), numbers(&local, "table1"));
    // Each task left its state and Slurm's output in its run folder.
    let run = cluster.join("runs/sac-sw/seed_1");
    assert_eq!(state(&run)["state"], "done");
    assert_eq!(state(&run)["exit_code"], 0);
    assert!(std::fs::read_dir(&run).unwrap().flatten().any(|e| e.file_name().to_string_lossy().starts_with("slurm-")));
    // Nothing is left to submit; Table 2 shares the trained cells and submits evaluations only.
    let o = sacmoe(&[&args[..], &["--slurm"]].concat());
    assert!(o.status.success() && stderr(&o).contains("nothing to submit"), "{}", stderr(&o));
    let o = sacmoe(&reproduce_args("2", "2", &local));
    assert!(o.status.success(), "{}", stderr(&o));
    let args2 = reproduce_args("2", "2", &cluster);
    let job = submit(&args2, &[]);
    let list = std::fs::read_to_string(cluster.join("slurm/2/jobs.tsv")).unwrap();
    assert_eq!(list.matches("\tevaluate (7)\t").count(), 6, "{list}");
    wait_for(&job, Duration::from_secs(300));
    let o = sacmoe(&[&args2[..], &["--status"]].concat());
    assert!(stdout(&o).contains("6 runs: 6 done"), "{}", stdout(&o));
    assert_eq!(numbers(&cluster, "table2"), numbers(&local, "table2"));
}

/// A table of one SAC cell on Track 1 long enough to be stopped mid-training (in f32: `auto`
/// would resolve by what each task is told its node has, so a run stopped on a node without
/// bf16 and resumed on one with it would change format), and a second cell whose runs ask for
/// bf16 (refused on a node without bf16 instructions, which the tasks are told they are on).
fn long_table(dir: &Path, steps: usize) -> PathBuf {
    write_table_base(dir);
    let table = dir.join("long.toml");
    let text = format!(
        r#"title = "long"
base = "base.toml"
layout = "rows"
eval_env = "racetrack-track1"
eval_sets = ["track1-eval:H", "track1-eval:LM"]
[[cell]]
name = "sac-C"
label = "SAC"
algo = "sac"
curriculum = "C"
set = ['sac.precision = "f32"']
[[cell]]
name = "sac-bf16"
label = "SAC bf16"
algo = "sac"
curriculum = "A"
set = ['sac.precision = "bf16"']
[preset.smoke]
steps = {steps}
eval_episodes = 2
set = ["sac.actor_hidden = [16]", "sac.critic_hidden = [16]", "sac.batch_size = 16", "train.eval_every = 0", "train.eval_episodes = 1", "train.log_every = 100", "train.checkpoint_every = 2000"]
"#
    );
    std::fs::write(&table, text).unwrap();
    table
}

/// Waits until the run's task reports a step past `step`.
fn wait_for_step(run: &Path, step: u64, limit: Duration) {
    let t = Instant::now();
    loop {
        if let Ok(text) = std::fs::read_to_string(run.join("slurm.json")) {
            let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
            if v["state"] == "running" && v["step"].as_u64().is_some_and(|s| s >= step) {
                return;
            }
            assert!(v["state"] != "done", "{} finished before it could be stopped: {v}", run.display());
        }
        assert!(t.elapsed() < limit, "{} did not reach step {step}", run.display());
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
#[ignore = "needs a local Slurm (scripts/slurm-local.sh start; scripts/test.sh runs these)"]
fn stopped_tasks_checkpoint_usr1_requeues_a_failure_is_reported_and_the_table_is_unchanged() {
    let d = tempfile::tempdir().unwrap();
    let table = long_table(d.path(), 40_000);
    let table = table.to_str().unwrap();
    let (local, cluster) = (d.path().join("local"), d.path().join("slurm"));
    // The failing cell aside (the local run would stop at it), the same table locally.
    let local_table = d.path().join("local.toml");
    let text = std::fs::read_to_string(table).unwrap();
    let cut = text.find("[[cell]]\nname = \"sac-bf16\"").unwrap();
    let preset = text.find("[preset.smoke]").unwrap();
    std::fs::write(&local_table, format!("{}{}", &text[..cut], &text[preset..])).unwrap();
    let mut args = reproduce_args(local_table.to_str().unwrap(), "2", &local);
    args.extend(["--jobs", "2"]);
    let o = sacmoe(&args);
    assert!(o.status.success(), "{}", stderr(&o));

    // The tasks see a CPU without bf16 (the test hook), as a node without AMX would be.
    let args = reproduce_args(table, "2", &cluster);
    let job = submit(&args, &["--slurm-arg=--export=ALL,SACMOE_TEST_NO_BF16=1"]);
    let list = std::fs::read_to_string(cluster.join("slurm/1/jobs.tsv")).unwrap();
    let task = |unit: &str, seed: u64| {
        let line = list.lines().find(|l| l.contains(&format!("\t{unit}\t{seed}\t"))).unwrap();
        format!("{job}_{}", line.split('\t').next().unwrap())
    };
    let (r0, r1) = (cluster.join("runs/sac-C/seed_0"), cluster.join("runs/sac-C/seed_1"));
    wait_for_step(&r0, 2000, Duration::from_secs(300));
    wait_for_step(&r1, 2000, Duration::from_secs(300));
    // Slurm's time-limit warning to task 0 (what --signal=B:USR1@300 sends); scancel (SIGTERM) to 1.
    let o = Command::new("scancel").args(["--signal=USR1", "--batch", &task("sac-C", 0)]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = Command::new("scancel").arg(task("sac-C", 1)).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    wait_for(&job, Duration::from_secs(600));

    let log0 = std::fs::read_to_string(r0.join(format!("slurm-{}.out", task("sac-C", 0)))).unwrap();
    assert!(log0.contains("SIGUSR1") && log0.contains("requeued"), "{log0}");
    assert_eq!(state(&r0)["state"], "done", "task 0 ran again after its requeue and finished");
    let s1 = state(&r1);
    assert_eq!(s1["state"], "stopped", "{s1}");
    assert!(s1["message"].as_str().unwrap().contains("SIGTERM"), "{s1}");
    let o = sacmoe(&[&args[..], &["--status"]].concat());
    let report = stdout(&o);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(report.contains("4 runs: 1 done, 2 failed, 1 stopped"), "{report}");
    assert!(report.contains("sac-bf16 seed 0: failed (exit 2)") && report.contains("--precision f32"), "{report}");
    assert!(report.contains("sac-C seed 1: stopped by SIGTERM"), "{report}");
    assert!(!cluster.join("long.csv").exists(), "no table before every run is done");

    // The failing cell fixed (its bf16 override dropped from the table), a resubmission runs
    // what is left: the stopped run from its checkpoint, the failed ones anew.
    std::fs::write(table, text.replace("set = ['sac.precision = \"bf16\"']\n", "")).unwrap();
    let job = submit(&args, &[]);
    let list = std::fs::read_to_string(cluster.join("slurm/2/jobs.tsv")).unwrap();
    assert_eq!(list.lines().count(), 1 + 3, "{list}");
    wait_for(&job, Duration::from_secs(600));
    let o = sacmoe(&[&args[..], &["--status"]].concat());
    assert!(stdout(&o).contains("4 runs: 4 done"), "{}", stdout(&o));
    let (csv, _) = numbers(&cluster, "long");
    let (local_csv, _) = numbers(&local, "local");
    let sac_rows = |c: &str| c.lines().filter(|l| l.starts_with("sac-C,")).collect::<Vec<_>>().join("\n");
    assert_eq!(sac_rows(&csv), sac_rows(&local_csv), "the stopped runs' table equals the uninterrupted one");
}

#[test]
#[ignore = "needs a local Slurm (scripts/slurm-local.sh start; scripts/test.sh runs these)"]
fn dry_run_writes_the_scripts_and_submits_nothing_and_bad_options_lose_nothing() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("results");
    let before = queue();
    let args = reproduce_args("1", "1", &out);
    let o = sacmoe(&[&args[..], &["--slurm", "--dry-run", "--slurm-arg=--partition=local"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("nothing submitted"), "{}", stderr(&o));
    assert_eq!(queue(), before);
    let script = out.join("slurm/1/array.sbatch");
    assert!(std::fs::read_to_string(&script).unwrap().contains("#SBATCH --partition=local"));
    assert_eq!(std::fs::read_to_string(out.join("slurm/1/jobs.tsv")).unwrap().lines().count(), 1 + 11);
    assert!(!out.join("runs/sac-A/seed_0/slurm.json").exists(), "a dry run records no state");
    // Slurm accepts the script as written.
    let o = Command::new("sbatch").arg("--test-only").arg(&script).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(queue(), before);
    // An option sbatch refuses: a clear error, nothing submitted, no state recorded.
    let o = sacmoe(&[&args[..], &["--slurm", "--slurm-arg=--partition=no-such-partition"]].concat());
    assert_clean_error(&o, &["sbatch refused", "no-such-partition", "nothing was submitted"]);
    assert_eq!(queue(), before);
    assert!(!out.join("runs/sac-A/seed_0/slurm.json").exists());
    // --status before anything ran: every run not started.
    let o = sacmoe(&[&args[..], &["--status"]].concat());
    assert!(stdout(&o).contains("11 runs: 11 not started"), "{}", stdout(&o));
}

#[test]
#[ignore = "needs a local Slurm (scripts/slurm-local.sh start; scripts/test.sh runs these)"]
fn the_switching_example_through_slurm_equals_the_local_one() {
    let d = tempfile::tempdir().unwrap();
    let (local, cluster) = (d.path().join("local"), d.path().join("slurm"));
    let args = |out: &Path| {
        ["reproduce", "--example", "switching", "--preset", "smoke", "--seeds", "2", "--out"]
            .into_iter()
            .map(String::from)
            .chain([out.to_str().unwrap().to_string()])
            .collect::<Vec<_>>()
    };
    let o = sacmoe(&args(&local));
    assert!(o.status.success(), "{}", stderr(&o));
    let a = args(&cluster);
    let a: Vec<&str> = a.iter().map(String::as_str).collect();
    let job = submit(&a, &[]);
    wait_for(&job, Duration::from_secs(300));
    // --status makes the figures once every training is done.
    let o = sacmoe(&[&a[..], &["--status"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stdout(&o).contains("6 runs: 6 done"), "{}", stdout(&o));
    for f in ["returns.csv", "trajectories.csv", "switching_trace.csv"] {
        let read = |dir: &Path| std::fs::read_to_string(dir.join(f)).unwrap();
        assert_eq!(read(&cluster), read(&local), "{f}");
    }
    assert!(cluster.join("returns.png").exists());
}
