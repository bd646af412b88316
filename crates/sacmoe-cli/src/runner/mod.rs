//! The job runner that `reproduce`'s tables and examples share: an experiment is a matrix of
//! runs (a cell or policy x a seed, each in its own folder under `OUT/runs/`), and a run's
//! work (train or continue it, then, for a table, evaluate it) goes to one of two back-ends:
//! local worker threads ([`local`]) or a Slurm job array ([`slurm`]). Either way a run's
//! training is the same call ([`run_train`]), so a table is the same wherever it ran.

pub(crate) mod local;
pub(crate) mod slurm;

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context as _, Result};
use serde::{Deserialize, Serialize};

use sacmoe_agent::device::parse_device;
use sacmoe_agent::run_folder;
use sacmoe_agent::switching;
use sacmoe_agent::train::{self, Progress, RunOptions, TrainError};
use sacmoe_core::config::{Algo, Config, RawConfig};
use sacmoe_core::logs::{read_csv, write_atomic};

pub(crate) use local::run_tasks;

/// The arguments of `reproduce` (a table, or an example with `--example`).
#[derive(clap::Args)]
pub struct ReproduceArgs {
    /// Table number (1, 2, 3) or a table file (configs/tables/*.toml). Table 3 (Walker2d) needs
    /// MuJoCo (./sacmoe sets it up).
    #[arg(long, required_unless_present = "example", conflicts_with = "example")]
    pub table: Option<String>,
    /// An example of the paper instead of a table: `switching` (Example 2, Figure 3: pi_1,
    /// pi_2, pi_opt and the switching policy pi_sw on the perturbed bicycle), or a file
    /// (configs/examples/*.toml).
    #[arg(long)]
    pub example: Option<String>,
    /// Budget: smoke (minutes), quick (about 100 minutes on 2 cores for Table 1 with 3 seeds and --jobs 2),
    /// medium (where the agents have learned: Track 1 60k steps, Walker2d 300k, the cells the
    /// paper's claims rest on first), paper.
    #[arg(long, default_value = "quick")]
    pub preset: String,
    /// Seeds per cell (0..N).
    #[arg(long, default_value_t = 3)]
    pub seeds: u64,
    /// Output folder (runs, evaluations, tables, figures); rerun the same command to continue.
    #[arg(long)]
    pub out: PathBuf,
    /// Keep runs in OUT made with other settings than their cell now gives (a warning names the
    /// difference), instead of refusing them: for a table file edited on purpose after its
    /// runs were made.
    #[arg(long)]
    pub keep_changed_runs: bool,
    #[command(flatten)]
    pub runner: RunnerArgs,
}

/// Where and how the runs of `reproduce` are done.
#[derive(clap::Args, Debug, Clone)]
pub struct RunnerArgs {
    /// Trainings and evaluations run at once on this machine.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// libtorch threads per training (on Slurm: --cpus-per-task); results are bit-identical for
    /// a given count.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// cpu, cuda or cuda:N (on Slurm add --slurm-arg=--gres=gpu:1).
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Hand the unfinished runs to Slurm as one job array instead of running them here: writes
    /// OUT/slurm/N/ (jobs.tsv, array.sbatch) and submits it with sbatch; rerun to resubmit what
    /// is unfinished or failed.
    #[arg(long, conflicts_with = "status")]
    pub slurm: bool,
    /// One sbatch option for the array, as --name=value (repeatable): --slurm-arg=--partition=gpu,
    /// --slurm-arg=--account=proj, --slurm-arg=--gres=gpu:1, --slurm-arg=--time=4:00:00.
    #[arg(long = "slurm-arg", value_name = "OPTION", allow_hyphen_values = true, requires = "slurm")]
    pub slurm_args: Vec<String>,
    /// At most K array tasks run at once (--array=...%K).
    #[arg(long, value_name = "K", requires = "slurm")]
    pub max_parallel: Option<usize>,
    /// Write OUT/slurm/N/ and print the sbatch command, but submit nothing.
    #[arg(long, requires = "slurm")]
    pub dry_run: bool,
    /// Report every run from its folder (done / running with step and steps/s / pending /
    /// failed with its error / stopped / not started) and write the table when everything is
    /// done, else the table so far (OUT/<table>-partial.md and .csv: each cell over its
    /// evaluated seeds).
    #[arg(long)]
    pub status: bool,
    /// One Slurm array task: does the work of run UNIT/SEED (what OUT/slurm/N/array.sbatch runs).
    #[arg(long, value_name = "UNIT/SEED", hide = true, conflicts_with_all = ["slurm", "status"])]
    pub task: Option<String>,
}

/// What this `reproduce` command does with its matrix.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Mode {
    /// Run what is unfinished here, then write the results.
    Local,
    /// Submit what is unfinished to Slurm.
    Submit,
    /// Report, and write the results when all is done.
    Status,
    /// Do one run's work (a Slurm array task).
    Task { unit: String, seed: u64 },
}

/// The device and thread count every training of a `reproduce` command uses.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Machine {
    pub device: tch::Device,
    pub threads: usize,
}

impl RunnerArgs {
    /// The mode, the machine, and the arguments checked.
    pub(crate) fn mode(&self) -> Result<(Mode, Machine)> {
        if self.jobs == 0 || self.threads == 0 {
            bail!("--jobs and --threads must be at least 1");
        }
        if self.max_parallel == Some(0) {
            bail!("--max-parallel must be at least 1");
        }
        for arg in &self.slurm_args {
            slurm::check_arg(arg)?;
        }
        let machine = Machine { device: parse_device(&self.device)?, threads: self.threads };
        let mode = if let Some(task) = &self.task {
            let (unit, seed) = task
                .rsplit_once('/')
                .and_then(|(u, s)| Some((u.to_string(), s.parse().ok()?)))
                .with_context(|| format!("--task {task}: expected UNIT/SEED, e.g. sac-moe-C/0"))?;
            Mode::Task { unit, seed }
        } else if self.slurm {
            Mode::Submit
        } else if self.status {
            Mode::Status
        } else {
            Mode::Local
        };
        // Threads and jobs run here in these modes; a Slurm array's threads are its nodes'
        // --cpus-per-task, which sbatch checks (and the task checks again on its node).
        if matches!(mode, Mode::Local | Mode::Task { .. }) {
            crate::limits::parallel("--threads", self.threads)?;
        }
        if mode == Mode::Local {
            crate::limits::parallel("--jobs", self.jobs)?;
        }
        Ok((mode, machine))
    }
}

/// What is left of one run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Todo {
    /// Train (or continue) it, then evaluate it where the experiment evaluates per run.
    Train,
    /// Trained; this many evaluations are missing.
    Evaluate(usize),
    Nothing,
}

/// One run of an experiment's matrix, as the back-ends see it.
#[derive(Debug, Clone)]
pub(crate) struct Run {
    /// The cell or policy it belongs to.
    pub unit: String,
    pub seed: u64,
    pub dir: PathBuf,
    /// Environment steps its training takes in all (SAC-Sw trains one SAC per mode).
    pub train_steps: usize,
    pub todo: Todo,
    /// Its algorithm (`sac-moe`, ...): a cell with no run started goes by the speed of another
    /// cell's runs of the same one.
    pub algo: &'static str,
}

impl Run {
    /// `UNIT/SEED`, as `--task` takes it.
    pub(crate) fn id(&self) -> String {
        format!("{}/{}", self.unit, self.seed)
    }
}

/// An experiment's matrix, for the Slurm back-end.
#[derive(Debug, Clone)]
pub(crate) struct Plan {
    /// For messages: `table1 --preset smoke --seeds 2`.
    pub title: String,
    /// The `reproduce` arguments that name the experiment, with absolute paths (a task's
    /// command is `sacmoe reproduce ARGS --task UNIT/SEED`).
    pub args: Vec<String>,
    pub out: PathBuf,
    pub runs: Vec<Run>,
    /// The preset's training speed on one core, as measured (for the array's --time).
    pub steps_per_s: Option<f64>,
}

/// The `reproduce` arguments a Slurm task repeats: the experiment (`--table FILE` or
/// `--example FILE`, absolute), the preset, the seeds, the output folder and the machine.
pub(crate) fn task_args(
    what: &str,
    file: &Path,
    preset: &str,
    seeds: u64,
    out: &Path,
    r: &RunnerArgs,
) -> Result<Vec<String>> {
    let abs = |p: &Path| std::path::absolute(p).with_context(|| format!("{}", p.display()));
    Ok(vec![
        what.to_string(),
        abs(file)?.display().to_string(),
        "--preset".into(),
        preset.into(),
        "--seeds".into(),
        seeds.to_string(),
        "--out".into(),
        abs(out)?.display().to_string(),
        "--threads".into(),
        r.threads.to_string(),
        "--device".into(),
        r.device.clone(),
    ])
}

/// The environment steps a run of `cfg` trains in all: SAC-Sw trains one SAC per single-mode
/// training context.
pub(crate) fn train_steps(cfg: &Config) -> usize {
    let members = if cfg.algo == Algo::SacSw {
        train::train_contexts(cfg).ok().flatten().map_or(1, |c| c.ids.len().max(1))
    } else {
        1
    };
    cfg.train.steps * members
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Preset {
    pub steps: usize,
    pub eval_episodes: usize,
    #[serde(default)]
    pub set: Vec<String>,
    /// Training steps per second of one run on one core at this preset, as measured (the Slurm
    /// back-end sizes the array's --time from it).
    #[serde(default)]
    pub steps_per_s: Option<f64>,
    /// A table's cells this preset runs, in groups run one after another (every seed of a
    /// group before the next group starts), the most informative first; the table's other
    /// cells are left out of this preset's table. Absent: every cell, seed by seed.
    #[serde(default)]
    pub cells: Option<Vec<Vec<String>>>,
}

/// Written into a run folder when its training is complete.
#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct Finished {
    pub steps: usize,
    pub wall_s: f64,
}

const FINISHED: &str = "finished.json";

/// An experiment file: a path as given, or `NAME.toml` in `configs/<folder>/` of the current
/// folder (the repository root, where `./sacmoe` runs) or else of the checkout the binary was
/// built in.
pub(crate) fn spec_path(folder: &str, name: &str) -> PathBuf {
    if name.ends_with(".toml") {
        return PathBuf::from(name);
    }
    let file = format!("{name}.toml");
    let here = Path::new("configs").join(folder).join(&file);
    if here.exists() {
        return here;
    }
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs")).join(folder).join(file)
}

/// A unit of work for [`run_tasks`]: its name (for the progress view and errors) and the work,
/// which reports its progress (trainings do, evaluations need not).
pub(crate) struct Task<'a> {
    pub name: String,
    pub work: Work<'a>,
}

/// The work of a [`Task`]: given a progress callback, runs to completion.
pub(crate) type Work<'a> = Box<dyn FnOnce(&mut dyn FnMut(Progress)) -> Result<()> + Send + 'a>;

/// The finished marker of the run in `dir`, if it is finished; an error when it was trained
/// for another number of steps.
pub(crate) fn finished(dir: &Path, steps: usize) -> Result<Option<Finished>> {
    let path = dir.join(FINISHED);
    let Ok(text) = std::fs::read_to_string(&path) else { return Ok(None) };
    let f: Finished = serde_json::from_str(&text).with_context(|| format!("{} is damaged", path.display()))?;
    if f.steps != steps {
        bail!(
            "{} was trained for {} steps, this preset trains {steps}: use another --out for another preset",
            dir.display(),
            f.steps
        );
    }
    Ok(Some(f))
}

/// Trains (or continues) the run in `dir` to `cfg.train.steps` and marks it finished, unless
/// it is finished already.
pub(crate) fn run_train(
    cfg: Config,
    dir: &Path,
    seed: u64,
    on: &Machine,
    report: &mut dyn FnMut(Progress),
) -> Result<()> {
    let t = Instant::now();
    let steps = cfg.train.steps;
    if finished(dir, steps)?.is_some() {
        return Ok(());
    }
    let opts = RunOptions {
        out: dir.to_path_buf(),
        seed,
        device: on.device,
        threads: on.threads,
        command_line: format!("sacmoe reproduce (cell {}, seed {seed})", dir.display()),
    };
    if cfg.algo == Algo::SacSw {
        let mut sw = |i: usize, n: usize, p: Progress| {
            report(Progress {
                step: i * p.total + p.step,
                total: n * p.total,
                recent_return: p.recent_return,
                episodes: p.episodes,
            })
        };
        if switching::sw_config(dir).is_some() {
            switching::resume_sw(opts, Some(steps), &mut sw)?;
        } else {
            switching::train_sw(cfg, opts, &mut sw)?;
        }
    } else if run_folder::has_checkpoint(dir) || run_folder::restartable(dir) {
        // A run killed before its first checkpoint restarts from step 0 (its own seed and config).
        match train::resume(opts, Some(steps), report) {
            Ok(_) => {}
            Err(TrainError::AlreadyAt { .. }) => {}
            Err(e) => return Err(e.into()),
        }
    } else {
        train::train(cfg, opts, report)?;
    }
    let marker = serde_json::to_string(&Finished { steps, wall_s: t.elapsed().as_secs_f64() })?;
    write_atomic(&dir.join(FINISHED), marker.as_bytes())?;
    Ok(())
}

/// The preset `name` of an experiment file at `path`, or an error listing the file's presets.
pub(crate) fn pick_preset(presets: &BTreeMap<String, Preset>, name: &str, path: &Path) -> Result<Preset> {
    let preset = presets.get(name).cloned().with_context(|| {
        format!("--preset {name}: {} has {}", path.display(), presets.keys().cloned().collect::<Vec<_>>().join(", "))
    })?;
    crate::limits::episodes("eval_episodes", preset.eval_episodes)
        .with_context(|| format!("{} [preset.{name}]", path.display()))?;
    Ok(preset)
}

/// The base config an experiment file at `path` names (relative to the file).
pub(crate) fn read_base(path: &Path, base: &str) -> Result<RawConfig> {
    let base_path = path.parent().unwrap_or(Path::new(".")).join(base);
    let text = std::fs::read_to_string(&base_path).with_context(|| format!("reading {}", base_path.display()))?;
    Ok(RawConfig::from_toml(&text, &base_path.display().to_string())?)
}

/// The order in which an experiment's runs (unit, seed) are done: group by group, and within
/// a group seed by seed (seed 0 of every unit of the group, then seed 1, ...), so that the
/// first group's cells have all their seeds before the next group starts.
pub(crate) fn run_order(groups: &[Vec<usize>], seeds: u64) -> Vec<(usize, u64)> {
    groups.iter().flat_map(|g| (0..seeds).flat_map(move |seed| g.iter().map(move |&u| (u, seed)))).collect()
}

/// What a run's task does once its training has finished (a table evaluates the run): given
/// the run's index in `configs` and its seed.
pub(crate) type Then<'a> = &'a (dyn Fn(usize, u64) -> Result<()> + Sync);

/// The trainings of `configs` not finished yet, in `order` (from [`run_order`]), as tasks for
/// [`run_tasks`], each followed by `then` if given; `run(i, seed)` gives run `i`'s folder and
/// task name. Also returns how many were already finished.
pub(crate) fn training_tasks<'a>(
    configs: &[Config],
    order: &[(usize, u64)],
    steps: usize,
    on: Machine,
    run: &dyn Fn(usize, u64) -> (PathBuf, String),
    then: Option<Then<'a>>,
) -> Result<(VecDeque<Task<'a>>, usize)> {
    // The trainings not finished, and the disk they take (per config, from its environment's
    // sizes), checked before any task is made.
    let mut pending = Vec::new();
    let mut disk_each: BTreeMap<usize, f64> = BTreeMap::new();
    let mut need = 0.0;
    for &(i, seed) in order {
        let (dir, name) = run(i, seed);
        if finished(&dir, steps)?.is_some() {
            continue;
        }
        if let std::collections::btree_map::Entry::Vacant(e) = disk_each.entry(i) {
            let env = run_folder::make_env(&configs[i])?;
            let (obs, act) = (env.observation_space().dim(), env.action_space().dim());
            // A SAC-Sw run holds one training per mode.
            let members = (train_steps(&configs[i]) / configs[i].train.steps.max(1)).max(1) as f64;
            e.insert(members * crate::limits::run_disk_bytes(&configs[i], obs, act));
        }
        need += disk_each[&i];
        pending.push((i, seed, dir, name));
    }
    if let Some((_, _, dir, _)) = pending.first() {
        crate::limits::disk(dir, pending.len(), need)?;
    }
    let done = order.len() - pending.len();
    let mut tasks = VecDeque::new();
    for (i, seed, dir, name) in pending {
        let cfg = configs[i].clone();
        tasks.push_back(Task {
            name,
            work: Box::new(move |report| {
                run_train(cfg, &dir, seed, &on, report)?;
                then.map_or(Ok(()), |f| f(i, seed))
            }),
        });
    }
    Ok((tasks, done))
}

/// A run's file `name` and its members' (a SAC-Sw run's `mode-*/name`), those that exist, the
/// run's own first and the members' in path order.
pub(crate) fn run_files(dir: &Path, name: &str) -> Vec<PathBuf> {
    let mut members: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|entries| entries.filter_map(|e| e.ok().map(|e| e.path().join(name))).filter(|p| p.exists()).collect())
        .unwrap_or_default();
    members.sort();
    let own = dir.join(name);
    own.exists().then_some(own).into_iter().chain(members).collect()
}

/// How long a stretch of a progress log [`logged_progress`] measures the recent speed over.
const RECENT_S: f64 = 60.0;

/// One progress log row: environment steps, steps/s and seconds elapsed, as logged.
type ProgressRow = [f64; 3];

/// Each progress log of the run in `dir` ([`run_files`]: a SAC-Sw run's members', one after
/// another), as the parts written by the processes that trained it: a resumed process starts
/// `time/time_elapsed` from 0 again. Logs without a complete row are left out.
fn logged_parts(dir: &Path) -> Vec<Vec<Vec<ProgressRow>>> {
    let parts = |log: &Path| -> Option<Vec<Vec<ProgressRow>>> {
        let (cols, rows) = read_csv(log).ok()?;
        let at = |name: &str| cols.iter().position(|c| c == name);
        let (steps, fps, elapsed) = (at("time/total_timesteps")?, at("time/fps")?, at("time/time_elapsed")?);
        let mut parts: Vec<Vec<ProgressRow>> = Vec::new();
        for r in rows {
            let cell = |i: usize| r.get(i).copied().flatten();
            let (Some(s), Some(f), Some(t)) = (cell(steps), cell(fps), cell(elapsed)) else { continue };
            let row = [s, f, t];
            match parts.last_mut() {
                Some(part) if part.last().is_some_and(|prev| row[2] >= prev[2]) => part.push(row),
                _ => parts.push(vec![row]),
            }
        }
        (!parts.is_empty()).then_some(parts)
    };
    run_files(dir, "progress.csv").iter().filter_map(|log| parts(log)).collect()
}

/// What a run's progress logs ([`logged_parts`], a SAC-Sw run's members' summed) say: the
/// environment steps logged, the recent steps/s (over the last minute of the process that is
/// logging; where that process has logged less than a minute, over its last log interval, as
/// the log's own figure averages from the process's start and so counts the fast random steps
/// before learning starts; with one row, that figure), and the time it has trained, summed
/// over the processes that trained it.
struct Logged {
    steps: usize,
    fps: Option<f64>,
    train_s: f64,
}

/// The run in `dir`'s progress logs, read once; None before its first log row.
fn logged(dir: &Path) -> Option<Logged> {
    let logs = logged_parts(dir);
    let steps = logs.iter().filter_map(|log| Some(log.last()?.last()?[0] as usize)).reduce(|a, b| a + b)?;
    let fps = logs.last().and_then(|log| log.last()).and_then(|part| {
        let &[step, logged, now] = part.last()?;
        let since = |r: &ProgressRow| (step - r[0]) / (now - r[2]);
        let recent = part.iter().rev().find(|r| now - r[2] >= RECENT_S);
        let last = part.iter().rev().nth(1).filter(|r| now > r[2]);
        Some(recent.or(last).map_or(logged, since))
    });
    let train_s = logs.iter().flatten().filter_map(|part| Some(part.last()?[2])).sum();
    Some(Logged { steps, fps, train_s })
}

/// How far the training in `dir` has got ([`Logged`]): the environment steps logged and the
/// recent steps/s. None before its first log row.
pub(crate) fn logged_progress(dir: &Path) -> Option<(usize, Option<f64>)> {
    logged(dir).map(|l| (l.steps, l.fps))
}

/// The time the run in `dir` has trained, in seconds, summed over the processes that trained
/// it ([`Logged`]). None without a progress log row.
pub(crate) fn logged_train_s(dir: &Path) -> Option<f64> {
    logged(dir).map(|l| l.train_s)
}

/// A finished run's training wall time, over all the processes that trained it (its progress
/// logs; the finished marker's, which counts only the last one, where there are none). None
/// before it is finished.
pub(crate) fn wall_s(dir: &Path, steps: usize) -> Result<Option<f64>> {
    Ok(finished(dir, steps)?.map(|f| logged_train_s(dir).unwrap_or(f.wall_s)))
}

/// The training time `plan`'s unfinished runs still need, in seconds summed over them (runs
/// side by side take a fraction of it), and how many they are: each run's steps left at its
/// cell's speed, that of the cell's finished runs (their steps over their training time), else
/// the recent speed of its runs in progress, else that of the finished runs of the same
/// algorithm's other cells, else the preset's. None when nothing is left, or a cell has no
/// speed to go by.
pub(crate) fn training_left(plan: &Plan) -> Option<(f64, usize)> {
    // Every run's logs, read once.
    let logs: Vec<Option<Logged>> = plan.runs.iter().map(|r| logged(&r.dir)).collect();
    let runs = || plan.runs.iter().zip(&logs);
    let mean = |v: Vec<f64>| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    // The mean speed of the finished runs that `pick` keeps.
    let finished = |pick: &dyn Fn(&Run) -> bool| {
        mean(
            runs()
                .filter(|(r, _)| r.todo != Todo::Train && pick(r))
                .filter_map(|(r, l)| Some(r.train_steps as f64 / l.as_ref().map(|l| l.train_s).filter(|t| *t > 0.0)?))
                .collect(),
        )
    };
    let speed = |of: &Run| {
        let running = runs()
            .filter(|(r, _)| r.unit == of.unit && r.todo == Todo::Train)
            .filter_map(|(_, l)| l.as_ref()?.fps)
            .filter(|f| *f > 0.0);
        finished(&|r| r.unit == of.unit)
            .or_else(|| mean(running.collect()))
            .or_else(|| finished(&|r| r.algo == of.algo))
            .or(plan.steps_per_s.filter(|s| *s > 0.0))
    };
    let todo: Vec<(&Run, &Option<Logged>)> = runs().filter(|(r, _)| r.todo == Todo::Train).collect();
    if todo.is_empty() {
        return None;
    }
    let mut speeds: BTreeMap<&str, Option<f64>> = BTreeMap::new();
    for (r, _) in &todo {
        speeds.entry(r.unit.as_str()).or_insert_with(|| speed(r));
    }
    let left = todo.iter().map(|(r, l)| {
        let done = l.as_ref().map_or(0, |l| l.steps);
        Some(r.train_steps.saturating_sub(done) as f64 / speeds[r.unit.as_str()]?)
    });
    Some((left.sum::<Option<f64>>()?, todo.len()))
}

/// `--task UNIT/SEED`: the index of `unit` among `units` (an experiment's cells or policies),
/// or an error naming what the experiment file at `path` has; the seed must be one of its runs.
pub(crate) fn task_unit<'a>(
    units: impl IntoIterator<Item = &'a str>,
    unit: &str,
    seed: u64,
    seeds: u64,
    path: &Path,
) -> Result<usize> {
    let i = units
        .into_iter()
        .position(|u| u == unit)
        .with_context(|| format!("--task {unit}/{seed}: {} has no cell or policy {unit}", path.display()))?;
    if seed >= seeds {
        bail!("--task {unit}/{seed}: only seeds 0..{seeds} are run");
    }
    Ok(i)
}
/// A stop asked for by a signal while `reproduce` ran its queue (between tasks).
#[derive(Debug)]
pub(crate) struct Interrupted(pub i32);

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "interrupted by {}; finished runs and checkpoints are kept",
            sacmoe_core::interrupt::signal_name(self.0)
        )
    }
}

impl std::error::Error for Interrupted {}

/// A stop by a signal, found in an error's chain: a training that checkpointed (its step and
/// run folder) or `reproduce`'s queue stopping between tasks (neither).
pub(crate) struct Stop<'a> {
    pub signal: i32,
    pub step: Option<usize>,
    pub dir: Option<&'a str>,
}

/// The stop by a signal that `e` reports, if it is one.
pub(crate) fn stop_of(e: &anyhow::Error) -> Option<Stop<'_>> {
    use sacmoe_agent::error::{EvalError, EvalInterrupted};
    let between = |signal: i32| Some(Stop { signal, step: None, dir: None });
    e.chain().find_map(|c| match c.downcast_ref::<TrainError>() {
        Some(TrainError::Interrupted { signal, step, dir, .. }) => {
            Some(Stop { signal: *signal, step: Some(*step), dir: Some(dir.as_str()) })
        }
        Some(TrainError::EvalInterrupted(i)) => between(i.signal),
        _ => match (c.downcast_ref::<EvalError>(), c.downcast_ref::<EvalInterrupted>()) {
            (Some(EvalError::Interrupted(i)), _) | (_, Some(i)) => between(i.signal),
            _ => c.downcast_ref::<Interrupted>().and_then(|i| between(i.0)),
        },
    })
}

/// Locks `out` (creating it) for this process: two `reproduce` commands on one folder would
/// train the same runs twice and race on its caches.
pub(crate) fn lock_out(out: &Path) -> Result<sacmoe_core::runlock::RunLock> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    Ok(sacmoe_core::runlock::RunLock::acquire(out)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn progress(dir: &Path, elapsed: &[u32]) {
        std::fs::create_dir_all(dir).unwrap();
        let mut text = String::from("time/total_timesteps,time/fps,time/time_elapsed,rollout/ep_rew_mean\n");
        for (i, t) in elapsed.iter().enumerate() {
            text.push_str(&format!("{},100,{t},\n", (i + 1) * 1000));
        }
        std::fs::write(dir.join("progress.csv"), text).unwrap();
    }

    #[test]
    fn the_speed_of_a_running_training_is_its_recent_one() {
        let d = tempfile::tempdir().unwrap();
        let run = d.path().join("run");
        let log = |rows: &[(u32, u32, u32)]| {
            let mut text = String::from("time/total_timesteps,time/episodes,time/fps,time/time_elapsed\n");
            for (step, fps, t) in rows {
                text.push_str(&format!("{step},1,{fps},{t}\n"));
            }
            std::fs::write(run.join("progress.csv"), text).unwrap();
        };
        std::fs::create_dir_all(&run).unwrap();
        // 10k steps before learning starts in 2 s, then 50 steps/s: the log's own figure
        // (steps since the start over time since the start) says 79 at 200 s.
        let mut rows = vec![(5000, 5000, 1), (10000, 5000, 2)];
        rows.extend((1..=10).map(|k| (10000 + 1000 * k, 0, 2 + 20 * k)));
        rows.last_mut().unwrap().1 = 79;
        log(&rows);
        assert_eq!(logged_progress(&run), Some((20000, Some(50.0))));
        // Less than a minute in, the last log interval: 1000 steps in 20 s, where the log says
        // 11000 steps in 22 s, 500 steps/s.
        log(&rows[..3]);
        assert_eq!(logged_progress(&run), Some((11000, Some(50.0))));
        // A resumed process: one row, its figure; then its last interval.
        rows.push((21000, 40, 25));
        log(&rows);
        assert_eq!(logged_progress(&run), Some((21000, Some(40.0))));
        rows.push((22000, 36, 50));
        log(&rows);
        assert_eq!(logged_progress(&run), Some((22000, Some(40.0))));
    }

    /// Each unfinished run's steps left at its cell's speed: its finished runs' (a: 3000 steps
    /// in 30 s, 100 steps/s), else its running runs' recent one (b: 100 steps/s, its last
    /// log interval within its first minute), else the finished runs' of its algorithm's other
    /// cells (d, sac-moe as a), else the preset's (c: 50 steps/s).
    #[test]
    fn the_training_left_goes_by_each_cells_measured_speed() {
        let d = tempfile::tempdir().unwrap();
        let run = |unit: &str, seed: u64, todo: Todo, elapsed: &[u32]| {
            let algo = if unit == "a" || unit == "d" { "sac-moe" } else { "sac" };
            let dir = d.path().join(format!("{unit}-{seed}"));
            if elapsed.is_empty() {
                std::fs::create_dir_all(&dir).unwrap();
            } else {
                progress(&dir, elapsed);
            }
            Run { unit: unit.into(), seed, dir, train_steps: 3000, todo, algo }
        };
        let mut plan = Plan {
            title: "t".into(),
            args: Vec::new(),
            out: d.path().into(),
            runs: vec![
                run("a", 0, Todo::Nothing, &[10, 20, 30]),
                run("a", 1, Todo::Train, &[40]),         // 2000 steps left at 100 steps/s
                run("b", 0, Todo::Train, &[10, 20, 30]), // 0 left
                run("b", 1, Todo::Train, &[]),           // 3000 at 100 steps/s
                run("c", 0, Todo::Train, &[]),           // 3000 at 50
                run("d", 0, Todo::Train, &[]),           // 3000 at a's 100
            ],
            steps_per_s: Some(50.0),
        };
        assert_eq!(training_left(&plan), Some((20.0 + 30.0 + 60.0 + 30.0, 5)));
        plan.steps_per_s = None;
        assert_eq!(training_left(&plan), None, "c has no speed to go by");
        plan.runs.retain(|r| r.todo != Todo::Train);
        assert_eq!(training_left(&plan), None, "nothing left");
    }

    #[test]
    fn the_wall_time_of_a_resumed_run_sums_its_parts() {
        let d = tempfile::tempdir().unwrap();
        let run = d.path().join("run");
        // Trained by three processes (stopped at 30 s and at 25 s), 61 s in all; the marker,
        // written by the last, knows only its 6 s.
        progress(&run, &[10, 20, 30, 5, 15, 25, 3, 6]);
        assert_eq!(wall_s(&run, 8000).unwrap(), None, "not finished");
        write_atomic(&run.join(FINISHED), br#"{"steps":8000,"wall_s":6.4}"#).unwrap();
        assert_eq!(wall_s(&run, 8000).unwrap(), Some(61.0));
        // SAC-Sw: the members', one after another.
        let sw = d.path().join("sw");
        progress(&sw.join("mode-0"), &[7, 14]);
        progress(&sw.join("mode-1"), &[9, 2, 4]);
        write_atomic(&sw.join(FINISHED), br#"{"steps":2000,"wall_s":4.2}"#).unwrap();
        assert_eq!(wall_s(&sw, 2000).unwrap(), Some(27.0));
        // No progress log: the marker's.
        let bare = d.path().join("bare");
        std::fs::create_dir_all(&bare).unwrap();
        write_atomic(&bare.join(FINISHED), br#"{"steps":1000,"wall_s":4.5}"#).unwrap();
        assert_eq!(wall_s(&bare, 1000).unwrap(), Some(4.5));
    }
}
