//! The Slurm back-end: the unfinished runs of an experiment become one job array.
//!
//! `reproduce ... --slurm` writes `OUT/slurm/N/` (N counts the submissions): `jobs.tsv`, one
//! line per task (index, unit, seed, run folder, the exact command the task runs), and
//! `array.sbatch`, whose task `i` runs `sacmoe reproduce ... --task UNIT/SEED` for line `i`;
//! then it submits the script with `sbatch --parsable`. Each task writes its state into its run
//! folder (`slurm.json`: submitted / running with step and steps/s / requeued / stopped /
//! failed with its error / done, and its exit code) and Slurm's output next to it
//! (`slurm-JOB_TASK.out`, through the `tasks/i` links to the run folders), so `--status`
//! reads the run folders and never needs `sacct`. Slurm's time-limit warning (USR1, asked for
//! with `--signal=B:USR1@300`) makes the training checkpoint and the task requeue itself, so a
//! run longer than the partition's limit finishes over several allocations; SIGTERM (`scancel`,
//! preemption) makes it checkpoint and stop: a cancelled task is not revived, a preempted one is
//! requeued by Slurm itself (`--requeue`).

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context as _, Result};
use serde::{Deserialize, Serialize};

use sacmoe_agent::train::Progress;
use sacmoe_core::interrupt::signal_name;
use sacmoe_core::logs::write_atomic;
use sacmoe_core::runlock::{now_utc, Holder, RunLock};

use super::{logged_progress, Plan, Run, Todo};

/// A task's state file in its run folder.
pub(crate) const STATE_FILE: &str = "slurm.json";
/// Seconds before the time limit at which Slurm sends the warning signal.
const WARNING_S: u64 = 300;

/// What a task last wrote about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct TaskState {
    pub state: State,
    /// `JOB_TASK` (the array job and task ids).
    pub job: String,
    #[serde(default)]
    pub host: Option<String>,
    #[serde(default)]
    pub step: Option<usize>,
    #[serde(default)]
    pub total: Option<usize>,
    #[serde(default)]
    pub steps_per_s: Option<f64>,
    #[serde(default)]
    pub exit_code: Option<i32>,
    /// The error (failed) or the signal (requeued, stopped).
    #[serde(default)]
    pub message: Option<String>,
    pub updated: String,
    pub updated_unix: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub(crate) enum State {
    Submitted,
    Running,
    Requeued,
    Stopped,
    Failed,
    Done,
}

impl TaskState {
    fn new(state: State, job: &str) -> Self {
        let unix = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
        Self {
            state,
            job: job.into(),
            host: std::env::var("SLURMD_NODENAME").ok(),
            step: None,
            total: None,
            steps_per_s: None,
            exit_code: None,
            message: None,
            updated: now_utc(),
            updated_unix: unix,
        }
    }

    fn write(&self, run: &Path) -> Result<()> {
        let path = run.join(STATE_FILE);
        write_atomic(&path, serde_json::to_string_pretty(self)?.as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))
    }

    /// The state in `run`, if a task or a submission wrote one (a damaged file reads as none).
    pub(crate) fn read(run: &Path) -> Option<Self> {
        serde_json::from_str(&std::fs::read_to_string(run.join(STATE_FILE)).ok()?).ok()
    }
}

/// Checks a `--slurm-arg`: one sbatch option, `--name=value` or a flag.
pub(crate) fn check_arg(arg: &str) -> Result<()> {
    if !arg.starts_with("--") || arg.contains(char::is_whitespace) && !arg.contains('=') {
        bail!("--slurm-arg {arg:?}: give one long sbatch option, as --name=value (e.g. --slurm-arg=--partition=gpu)");
    }
    Ok(())
}

fn option_name(arg: &str) -> &str {
    arg.split_once('=').map_or(arg, |(n, _)| n)
}

/// The ids of the jobs this user has in Slurm's queue (`squeue -r`: one line per array task,
/// `JOB_TASK` or `JOB`); an error when Slurm cannot be asked.
fn queued() -> Result<BTreeSet<String>> {
    let user = std::env::var("USER").ok().or_else(|| {
        Command::new("id").arg("-un").output().ok().map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    });
    let mut cmd = Command::new("squeue");
    cmd.args(["-h", "-r", "-o", "%i"]);
    if let Some(user) = user.filter(|u| !u.is_empty()) {
        cmd.args(["-u", &user]);
    }
    let out = cmd.output().context("cannot run squeue (is Slurm installed here, and on the PATH?)")?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        bail!(
            "Slurm does not answer here: squeue failed ({}); submit from a node of the cluster (or set SLURM_CONF), \
             or run without --slurm",
            err.lines().last().unwrap_or("no message").trim()
        );
    }
    Ok(String::from_utf8_lossy(&out.stdout).lines().map(|l| l.trim().to_string()).filter(|l| !l.is_empty()).collect())
}

/// Whether a run's recorded state is a task Slurm still holds (pending, running, requeued).
fn in_queue(state: &TaskState, queue: &BTreeSet<String>) -> bool {
    matches!(state.state, State::Submitted | State::Running | State::Requeued) && queue.contains(&state.job)
}

/// The `--time` for tasks of `runs`: the longest training at the measured speed, times 1.5, plus
/// 10 minutes for start-up, checkpoints and evaluations; none without a speed.
fn time_limit(runs: &[&Run], steps_per_s: Option<f64>) -> Option<String> {
    let speed = steps_per_s.filter(|s| *s > 0.0)?;
    let steps = runs.iter().map(|r| if r.todo == Todo::Train { r.train_steps } else { 0 }).max()?;
    let minutes = (steps as f64 / speed * 1.5 / 60.0).ceil() as u64 + 10 + WARNING_S / 60;
    Some(format!("{}:{:02}:00", minutes / 60, minutes % 60))
}

/// `words` as one shell command line, each quoted where it needs it.
fn shell_line<S: AsRef<str>>(words: &[S]) -> String {
    words.iter().map(|w| quote(w.as_ref())).collect::<Vec<_>>().join(" ")
}

fn quote(s: &str) -> String {
    if !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c)) {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// The next submission folder `OUT/slurm/N`.
fn next_folder(out: &Path) -> Result<PathBuf> {
    let root = out.join("slurm");
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let mut n = 1;
    for e in std::fs::read_dir(&root).with_context(|| format!("reading {}", root.display()))?.flatten() {
        if let Some(k) = e.file_name().to_str().and_then(|s| s.parse::<usize>().ok()) {
            n = n.max(k + 1);
        }
    }
    Ok(root.join(n.to_string()))
}

/// The options of the batch script: ours (unless a `--slurm-arg` names the same option), then
/// the user's.
fn sbatch_options(plan: &Plan, n: usize, folder: &Path, time: Option<&str>, a: &super::RunnerArgs) -> Vec<String> {
    let stem = Path::new(&plan.args[1]).file_stem().map_or("sacmoe".into(), |s| s.to_string_lossy().into_owned());
    let array = match a.max_parallel {
        Some(k) => format!("0-{}%{k}", n - 1),
        None => format!("0-{}", n - 1),
    };
    let mut ours =
        vec![format!("--job-name=sacmoe-{stem}"), format!("--array={array}"), format!("--cpus-per-task={}", a.threads)];
    if let Some(t) = time {
        ours.push(format!("--time={t}"));
    }
    ours.extend([
        format!("--signal=B:USR1@{WARNING_S}"),
        "--requeue".into(),
        "--open-mode=append".into(),
        format!("--output={}/tasks/%a/slurm-%A_%a.out", folder.display()),
    ]);
    let user: Vec<&str> = a.slurm_args.iter().map(|s| option_name(s)).collect();
    let mut all: Vec<String> = ours.into_iter().filter(|o| !user.contains(&option_name(o))).collect();
    all.extend(a.slurm_args.iter().cloned());
    all
}

/// The runs of `plan` to submit (unfinished, not held by Slurm), with how many are already
/// queued and how many are done.
fn unsubmitted<'p>(plan: &'p Plan, queue: &BTreeSet<String>) -> (Vec<&'p Run>, usize, usize) {
    let mut held = 0;
    let todo: Vec<&Run> = plan
        .runs
        .iter()
        .filter(|r| r.todo != Todo::Nothing)
        .filter(|r| {
            let q = TaskState::read(&r.dir).is_some_and(|s| in_queue(&s, queue));
            held += usize::from(q);
            !q
        })
        .collect();
    let done = plan.runs.iter().filter(|r| r.todo == Todo::Nothing).count();
    (todo, held, done)
}

/// Writes `folder/jobs.tsv` (a line per task; task `i` runs `reproduce --task` for line `i`)
/// and the `folder/tasks/i` links to the run folders, which it creates.
fn write_tasks(folder: &Path, todo: &[&Run], reproduce: &str) -> Result<()> {
    let mut tsv = String::from("index\tunit\tseed\trun\twork\tcommand\n");
    for (i, r) in todo.iter().enumerate() {
        let work = match r.todo {
            Todo::Train => "train".to_string(),
            Todo::Evaluate(n) => format!("evaluate ({n})"),
            Todo::Nothing => unreachable!(),
        };
        let _ = writeln!(
            tsv,
            "{i}\t{}\t{}\t{}\t{work}\t{reproduce} --task {}",
            r.unit,
            r.seed,
            r.dir.display(),
            quote(&r.id())
        );
        std::fs::create_dir_all(&r.dir).with_context(|| format!("creating {}", r.dir.display()))?;
        let link = folder.join("tasks").join(i.to_string());
        let target = std::path::absolute(&r.dir)?;
        std::os::unix::fs::symlink(&target, &link).with_context(|| format!("linking {}", link.display()))?;
    }
    Ok(write_atomic(&folder.join("jobs.tsv"), tsv.as_bytes())?)
}

/// `array.sbatch`: the `#SBATCH` `options`, then task `i` runs `reproduce --task` for `todo[i]`.
fn array_script(plan: &Plan, todo: &[&Run], folder: &Path, options: &[String], reproduce: &str) -> Result<String> {
    let cwd = std::env::current_dir().context("the current folder")?;
    let mut script = format!(
        "#!/bin/bash\n# sacmoe reproduce {}: {} tasks, one per line of jobs.tsv (written by sacmoe {}).\n\
         # Submit again with `sbatch {}`; follow with `sacmoe reproduce {} --status`.\n",
        plan.title,
        todo.len(),
        env!("CARGO_PKG_VERSION"),
        folder.join("array.sbatch").display(),
        shell_line(&plan.args),
    );
    for o in options {
        let _ = writeln!(script, "#SBATCH {o}");
    }
    let _ = writeln!(script, "#SBATCH --chdir={}", cwd.display());
    let _ = writeln!(script, "set -euo pipefail");
    let ids: Vec<String> = todo.iter().map(|r| r.id()).collect();
    let _ = writeln!(script, "tasks=({})", shell_line(&ids));
    let _ = writeln!(
        script,
        "# exec: the training is the batch step's main process and gets Slurm's signals itself.\n\
         exec {reproduce} --task \"${{tasks[$SLURM_ARRAY_TASK_ID]}}\""
    );
    Ok(script)
}

/// Submits `sbatch` (held when `hold`), returns the job id.
fn sbatch(sbatch: &Path, hold: bool) -> Result<String> {
    let mut cmd = Command::new("sbatch");
    cmd.arg("--parsable");
    if hold {
        cmd.arg("--hold");
    }
    let out = cmd.arg(sbatch).output().context("cannot run sbatch (is Slurm installed here, and on the PATH?)")?;
    if !out.status.success() {
        bail!(
            "sbatch refused {}: {}; nothing was submitted (fix the --slurm-arg options and rerun)",
            sbatch.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let job = text.trim().split(';').next().unwrap_or_default().to_string();
    if job.is_empty() || !job.chars().all(|c| c.is_ascii_digit()) {
        bail!("sbatch printed no job id ({:?})", text.trim());
    }
    Ok(job)
}

/// Submits the unfinished runs of `plan` that Slurm does not already hold, as one array.
pub(crate) fn submit(plan: &Plan, a: &super::RunnerArgs) -> Result<()> {
    let _lock = super::lock_out(&plan.out)?;
    let queue = if a.dry_run { queued().unwrap_or_default() } else { queued()? };
    let (todo, held, done) = unsubmitted(plan, &queue);
    if todo.is_empty() {
        eprintln!(
            "reproduce {}: nothing to submit ({done} of {} runs done, {held} in Slurm's queue); see --status",
            plan.title,
            plan.runs.len()
        );
        return Ok(());
    }
    let folder = next_folder(&plan.out)?;
    std::fs::create_dir_all(folder.join("tasks")).with_context(|| format!("creating {}", folder.display()))?;
    let exe = std::env::current_exe().context("cannot find the sacmoe binary's path")?;
    // `sacmoe reproduce ARGS`, which every task runs with its `--task UNIT/SEED`.
    let reproduce = shell_line(&[&[exe.display().to_string(), "reproduce".into()], &plan.args[..]].concat());
    write_tasks(&folder, &todo, &reproduce)?;
    let speed = plan.steps_per_s.map(|s| s * a.threads as f64);
    let time = time_limit(&todo, speed);
    let options = sbatch_options(plan, todo.len(), &folder, time.as_deref(), a);
    let sbatch_file = folder.join("array.sbatch");
    write_atomic(&sbatch_file, array_script(plan, &todo, &folder, &options, &reproduce)?.as_bytes())?;
    let time_note = match (a.slurm_args.iter().find(|o| option_name(o) == "--time"), &time) {
        (Some(yours), _) => format!("{yours}, yours"),
        (None, Some(t)) => format!("--time={t} from {:.0} steps/s per run", speed.unwrap_or(0.0)),
        (None, None) => "no --time (the partition's default; pass --slurm-arg=--time=...)".into(),
    };
    if a.dry_run {
        eprintln!(
            "reproduce {}: dry run: {} tasks in {} ({time_note}); nothing submitted. Submit with\n  sbatch --parsable {}",
            plan.title,
            todo.len(),
            folder.join("jobs.tsv").display(),
            sbatch_file.display()
        );
        return Ok(());
    }
    // Held until every run's state says submitted: a task that starts at once must not have its
    // first state overwritten.
    let hold = !a.slurm_args.iter().any(|o| option_name(o) == "--hold");
    let job = sbatch(&sbatch_file, hold)?;
    for (i, r) in todo.iter().enumerate() {
        TaskState::new(State::Submitted, &format!("{job}_{i}")).write(&r.dir)?;
    }
    if hold {
        let o = Command::new("scontrol").args(["release", &job]).output().context("cannot run scontrol")?;
        if !o.status.success() {
            bail!(
                "job {job} was submitted held and `scontrol release {job}` failed: {}; release it by hand",
                String::from_utf8_lossy(&o.stderr).trim()
            );
        }
    }
    let max = a.max_parallel.map(|k| format!(", at most {k} at once")).unwrap_or_default();
    println!("{job}");
    eprintln!(
        "reproduce {}: submitted job {job}: {} tasks{max} ({done} runs done, {held} already queued; {time_note}).\n\
         Follow it with `squeue -j {job}` and `sacmoe reproduce {} --status`; the same command writes the \
         results when every task is done. Task logs: each run folder's slurm-{job}_<task>.out",
        plan.title,
        todo.len(),
        shell_line(&plan.args),
    );
    Ok(())
}

/// `JOB_TASK` of this Slurm task, when the process is one.
fn this_task() -> Option<String> {
    let job = std::env::var("SLURM_ARRAY_JOB_ID").or_else(|_| std::env::var("SLURM_JOB_ID")).ok()?;
    Some(match std::env::var("SLURM_ARRAY_TASK_ID") {
        Ok(t) => format!("{job}_{t}"),
        Err(_) => job,
    })
}

/// Does one run's work (in the run folder `dir`) as a Slurm task, or by hand: records the state
/// in the run folder as it goes; on the time-limit warning (USR1) checkpoints and requeues the
/// task.
pub(crate) fn run_task(dir: &Path, work: super::Work<'_>) -> Result<()> {
    let job = this_task().unwrap_or_else(|| "local".into());
    // A submission lays the run folders out; a task run by hand on a fresh OUT makes its own.
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    TaskState::new(State::Running, &job).write(dir)?;
    let (start, mut last) = (Instant::now(), Instant::now());
    let mut first: Option<usize> = None;
    let mut report = |p: Progress| {
        let from = *first.get_or_insert(p.step);
        if last.elapsed().as_secs_f64() < 5.0 && p.step < p.total {
            return;
        }
        last = Instant::now();
        let mut s = TaskState::new(State::Running, &job);
        s.step = Some(p.step);
        s.total = Some(p.total);
        s.steps_per_s = Some((p.step - from) as f64 / start.elapsed().as_secs_f64().max(1e-9));
        // A failed write is noticed at the end (the final state write reports it).
        let _ = s.write(dir);
    };
    let result = work(&mut report);
    let mut end = TaskState::new(State::Done, &job);
    match &result {
        Ok(()) => end.exit_code = Some(0),
        Err(e) => match super::stop_of(e) {
            Some(stop) => {
                end.step = stop.step;
                end.exit_code = Some(128 + stop.signal);
                let what = format!(
                    "{}{}",
                    signal_name(stop.signal),
                    stop.step.map(|s| format!(" at step {s}")).unwrap_or_default()
                );
                end.state = State::Stopped;
                end.message = Some(format!("{what}: checkpointed"));
                if stop.signal == libc::SIGUSR1 && job != "local" {
                    end.state = State::Requeued;
                    end.message = Some(format!("{what}: checkpointed, requeued"));
                    end.write(dir)?;
                    let why = match Command::new("scontrol").args(["requeue", &job]).output() {
                        Ok(o) if o.status.success() => {
                            eprintln!("sacmoe: {what}: checkpoint written; task {job} requeued");
                            return result;
                        }
                        Ok(o) => {
                            format!("`scontrol requeue {job}` failed: {}", String::from_utf8_lossy(&o.stderr).trim())
                        }
                        Err(err) => format!("scontrol could not run: {err}"),
                    };
                    end.state = State::Stopped;
                    end.message = Some(format!("{what}: checkpointed, but {why}"));
                }
            }
            None => {
                end.state = State::Failed;
                end.exit_code = Some(2);
                end.message = Some(crate::shared::error_message(e));
            }
        },
    }
    end.write(dir)?;
    result
}

/// `95 s`, `12 min`, `3.4 h`.
fn duration(s: f64) -> String {
    if s < 120.0 {
        format!("{s:.0} s")
    } else if s < 7200.0 {
        format!("{:.0} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}

/// A run that a Slurm task recorded: its kind for the summary and its line, if any.
fn task_line(r: &Run, s: &TaskState, queue: Option<&BTreeSet<String>>, now: u64) -> (&'static str, Option<String>) {
    let alive = queue.is_none_or(|q| q.contains(&s.job));
    let log = r.dir.join(format!("slurm-{}.out", s.job));
    match s.state {
        State::Done => ("not started", Some("not started".to_string())),
        State::Failed => (
            "failed",
            Some(format!(
                "failed (exit {}): {}; log {}",
                s.exit_code.unwrap_or(2),
                s.message.as_deref().unwrap_or("no error recorded"),
                log.display()
            )),
        ),
        State::Running | State::Submitted | State::Requeued if !alive => (
            "lost",
            Some(format!(
                "lost: task {} ({}) is no longer in Slurm's queue (cancelled, or its node failed); its checkpoint \
                 is kept: resubmit with --slurm",
                s.job,
                format!("{:?}", s.state).to_lowercase()
            )),
        ),
        State::Running => {
            let progress = match (s.step, s.total) {
                (Some(st), Some(t)) => format!("step {st} of {t}, {:.0} steps/s, ", s.steps_per_s.unwrap_or(0.0)),
                _ => String::new(),
            };
            let host = s.host.as_ref().map(|h| format!(" on {h}")).unwrap_or_default();
            let ago = now.saturating_sub(s.updated_unix);
            ("running", Some(format!("running: {progress}task {}{host} (updated {ago} s ago)", s.job)))
        }
        State::Submitted | State::Requeued => {
            let why = s.message.as_ref().map(|m| format!(" ({m})")).unwrap_or_default();
            ("pending", Some(format!("pending: task {} waits in the queue{why}", s.job)))
        }
        State::Stopped => (
            "stopped",
            Some(format!(
                "stopped by {}; resubmit with --slurm to continue from its checkpoint",
                s.message.as_deref().unwrap_or("a signal")
            )),
        ),
    }
}

/// A run trained here rather than by a Slurm task: running while a process holds the run
/// folder (`here` is the output folder's own reproduce), else stopped (its log says how far it
/// got).
fn local_line(r: &Run, here: Option<&Holder>) -> (&'static str, Option<String>) {
    match (RunLock::holder(&r.dir), logged_progress(&r.dir)) {
        (Some(holder), progress) => {
            let at = progress.map_or(String::new(), |(step, fps)| {
                let rate = fps.filter(|f| *f > 0.0).map_or(String::new(), |f| {
                    let left = r.train_steps.saturating_sub(step) as f64 / f / 60.0;
                    format!(", {f:.0} steps/s, about {left:.0} min left")
                });
                format!(": step {step} of {}{rate}", r.train_steps)
            });
            // The folder's own reproduce, or another process (named).
            let ours = holder.pid.is_some() && here.is_some_and(|h| h.pid == holder.pid);
            let by = if ours { String::new() } else { format!(" by {holder}") };
            ("running", Some(format!("running here{at}{by}")))
        }
        (None, Some((step, _))) => (
            "stopped",
            Some(format!(
                "stopped after step {step} of {}: rerun the same reproduce command to continue from its last \
                 checkpoint",
                r.train_steps
            )),
        ),
        (None, None) => ("not started", Some("not started".to_string())),
    }
}

/// Prints the state of every run; returns whether all are done. `queue` failing (no Slurm
/// here) is not an error: states are then shown as last recorded.
pub(crate) fn status(plan: &Plan) -> bool {
    let queue = queued().ok();
    // A local `reproduce` holding the output folder (its runs' own locks name the same process).
    let here = RunLock::holder(&plan.out);
    let now = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    let mut lines = Vec::new();
    let mut any_task = false;
    for r in &plan.runs {
        let state = TaskState::read(&r.dir);
        any_task |= state.is_some();
        let (kind, text) = match (r.todo, &state) {
            (Todo::Nothing, _) => ("done", None),
            (Todo::Evaluate(n), Some(s)) if s.state == State::Done => {
                ("not started", Some(format!("trained; {n} evaluation(s) not started")))
            }
            (_, Some(s)) => task_line(r, s, queue.as_ref(), now),
            (Todo::Evaluate(n), None) => ("not started", Some(format!("trained; {n} evaluation(s) not started"))),
            (Todo::Train, None) => local_line(r, here.as_ref()),
        };
        *counts.entry(kind).or_default() += 1;
        if let Some(t) = text {
            lines.push(format!("  {} seed {}: {t}", r.unit, r.seed));
        }
    }
    let summary: Vec<String> = counts.iter().map(|(k, v)| format!("{v} {k}")).collect();
    println!("reproduce {}: {} runs: {}", plan.title, plan.runs.len(), summary.join(", "));
    if let Some(holder) = &here {
        println!("  running here: {holder}");
    } else if queue.is_none() && any_task {
        println!("  (squeue is not reachable: states as the tasks last recorded them)");
    }
    for l in &lines {
        println!("{l}");
    }
    if let Some((left, n)) = super::training_left(plan) {
        println!(
            "  training left: about {} summed over the {n} unfinished run(s), each at its cell's speed so far (N \
             side by side: about 1/N of it)",
            duration(left)
        );
    }
    counts.get("done").copied().unwrap_or(0) == plan.runs.len()
}
