//! `sacmoe reproduce --table N --preset P --seeds S --out DIR [--jobs J]`: trains every cell
//! of a results table (the matrix lives in `configs/tables/tableN.toml`), evaluates each run
//! on the table's context sets, and writes `tableN.md` (the paper's layout, mean over seeds ±
//! 95% CI, the best per column in bold) and `tableN.csv`. Finished trainings and evaluations
//! are kept (`DIR/runs/<cell>/seed_<s>/`, `DIR/evals/...`), so a killed run continues where it
//! stopped; cells with the same name are shared between tables written to the same `DIR`.

use std::collections::{BTreeMap, VecDeque};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{bail, Context as _, Result};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};

use sacmoe_agent::device::parse_device;
use sacmoe_agent::eval::{eval_run, EvalSummary};
use sacmoe_agent::switching;
use sacmoe_agent::train::{self, Progress, RunOptions, TrainError};
use sacmoe_core::config::{Algo, Config, RawConfig};
use sacmoe_core::logs::write_atomic;
use sacmoe_core::stats::MeanCi;

/// The evaluation seed: every policy of every cell meets the same contexts and starts.
const EVAL_SEED: u64 = 0;

#[derive(clap::Args)]
pub struct ReproduceArgs {
    /// Table number (1, 2, 3) or a table file (configs/tables/*.toml). Table 3 (Walker2d) needs
    /// MuJoCo (./sacmoe sets it up).
    #[arg(long, required_unless_present = "example", conflicts_with = "example")]
    table: Option<String>,
    /// An example of the paper instead of a table: `switching` (Example 2, Figure 3: pi_1,
    /// pi_2, pi_opt and the switching policy pi_sw on the perturbed bicycle), or a file
    /// (configs/examples/*.toml).
    #[arg(long)]
    example: Option<String>,
    /// Budget: smoke (minutes), quick (about 100 minutes on 2 cores for Table 1 with 3 seeds and --jobs 2),
    /// paper.
    #[arg(long, default_value = "quick")]
    pub preset: String,
    /// Seeds per cell (0..N).
    #[arg(long, default_value_t = 3)]
    pub seeds: u64,
    /// Output folder (runs, evaluations, tables, figures); rerun the same command to continue.
    #[arg(long)]
    pub out: PathBuf,
    /// Trainings and evaluations run at once (each on one thread).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    #[arg(long, default_value = "cpu")]
    device: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TableSpec {
    title: String,
    base: String,
    layout: Layout,
    eval_env: String,
    eval_sets: Vec<String>,
    /// The entries of each table cell, from the evaluation's episode metrics (default: the
    /// racing tables' laps / lap time / crash rate).
    #[serde(default = "racing_metrics")]
    metrics: Vec<MetricSpec>,
    cell: Vec<CellSpec>,
    preset: BTreeMap<String, Preset>,
}

/// One entry of a table cell: an episode metric's mean over the evaluation episodes.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct MetricSpec {
    /// The metric's name in the evaluation summary (`laps`, `distance`, ...).
    key: String,
    /// Its column in the CSV (and its `_ci95`).
    column: String,
    /// Which value is bold in a column: the largest or the smallest.
    best: Best,
    digits: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(rename_all = "lowercase")]
enum Best {
    Max,
    Min,
}

fn racing_metrics() -> Vec<MetricSpec> {
    let m = |key: &str, column: &str, best, digits| MetricSpec { key: key.into(), column: column.into(), best, digits };
    vec![
        m("laps", "laps", Best::Max, 2),
        m("lap_time", "lap_time", Best::Min, 1),
        m("crashed", "crash_rate", Best::Min, 2),
    ]
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(rename_all = "lowercase")]
enum Layout {
    /// A row per cell, a column per evaluation set (Table 1).
    Rows,
    /// A row per evaluation set, a column per cell (Table 2).
    Columns,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct CellSpec {
    name: String,
    label: String,
    algo: String,
    curriculum: String,
    #[serde(default)]
    set: Vec<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Preset {
    pub steps: usize,
    pub eval_episodes: usize,
    #[serde(default)]
    pub set: Vec<String>,
}

/// Written into a run folder when its training is complete.
#[derive(Debug, Serialize, Deserialize)]
pub(crate) struct Finished {
    steps: usize,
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

/// A cell's config: the table's base config with the cell's algo, curriculum and overrides
/// and the preset's budget and overrides.
fn cell_config(base: &RawConfig, cell: &CellSpec, preset: &Preset) -> Result<Config> {
    let mut sets = vec![
        format!("algo={:?}", cell.algo),
        format!("train.curriculum={:?}", cell.curriculum),
        format!("train.steps={}", preset.steps),
    ];
    sets.extend(preset.set.iter().cloned());
    sets.extend(cell.set.iter().cloned());
    let cfg = base.with_overrides(&sets).with_context(|| format!("cell {}", cell.name))?.validate()?;
    Ok(cfg)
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

/// Trains (or continues) the run in `dir` to `cfg.train.steps`, on one thread, and marks it
/// finished; returns the wall time of this call.
pub(crate) fn run_train(
    cfg: Config,
    dir: &Path,
    seed: u64,
    device: tch::Device,
    report: &mut dyn FnMut(Progress),
) -> Result<f64> {
    let t = Instant::now();
    let steps = cfg.train.steps;
    let opts = RunOptions {
        out: dir.to_path_buf(),
        seed,
        device,
        threads: 1,
        command_line: format!("sacmoe reproduce (cell {}, seed {seed})", dir.display()),
    };
    if cfg.algo == Algo::SacSw {
        let mut sw = |i: usize, n: usize, p: Progress| {
            report(Progress { step: i * p.total + p.step, total: n * p.total, recent_return: p.recent_return })
        };
        if switching::sw_config(dir).is_some() {
            switching::resume_sw(opts, Some(steps), &mut sw)?;
        } else {
            switching::train_sw(cfg, opts, &mut sw)?;
        }
    } else if train::has_checkpoint(dir) || train::restartable(dir) {
        // A run killed before its first checkpoint restarts from step 0 (its own seed and config).
        match train::resume(opts, Some(steps), report) {
            Ok(_) => {}
            Err(TrainError::Resume(m)) if m.contains("already at step") => {}
            Err(e) => return Err(e.into()),
        }
    } else {
        train::train(cfg, opts, report)?;
    }
    let wall = t.elapsed().as_secs_f64();
    let marker = serde_json::to_string(&Finished { steps, wall_s: wall })?;
    write_atomic(&dir.join(FINISHED), marker.as_bytes())?;
    Ok(wall)
}

/// The preset `name` of an experiment file at `path`, or an error listing the file's presets.
pub(crate) fn pick_preset(presets: &BTreeMap<String, Preset>, name: &str, path: &Path) -> Result<Preset> {
    presets.get(name).cloned().with_context(|| {
        format!("--preset {name}: {} has {}", path.display(), presets.keys().cloned().collect::<Vec<_>>().join(", "))
    })
}

/// The base config an experiment file at `path` names (relative to the file).
pub(crate) fn read_base(path: &Path, base: &str) -> Result<RawConfig> {
    let base_path = path.parent().unwrap_or(Path::new(".")).join(base);
    let text = std::fs::read_to_string(&base_path).with_context(|| format!("reading {}", base_path.display()))?;
    Ok(RawConfig::from_toml(&text, &base_path.display().to_string())?)
}

/// The trainings of `configs` x seeds `0..seeds` not finished yet, as tasks for [`run_tasks`];
/// `run(i, seed)` gives run `i`'s folder and task name. Every run's wall time (the finished
/// ones' from their marker) goes into `walls`; also returns how many were already finished.
pub(crate) fn training_tasks<'a>(
    configs: &[Config],
    seeds: u64,
    steps: usize,
    device: tch::Device,
    walls: &'a Mutex<BTreeMap<(usize, u64), f64>>,
    run: &dyn Fn(usize, u64) -> (PathBuf, String),
) -> Result<(VecDeque<Task<'a>>, usize)> {
    let mut tasks = VecDeque::new();
    let mut done = 0;
    for seed in 0..seeds {
        for (i, cfg) in configs.iter().enumerate() {
            let (dir, name) = run(i, seed);
            if let Some(f) = finished(&dir, steps)? {
                lock(walls).insert((i, seed), f.wall_s);
                done += 1;
                continue;
            }
            let cfg = cfg.clone();
            tasks.push_back(Task {
                name,
                work: Box::new(move |report| {
                    let wall = run_train(cfg, &dir, seed, device, report)?;
                    lock(walls).insert((i, seed), wall);
                    Ok(())
                }),
            });
        }
    }
    Ok((tasks, done))
}

pub fn cmd_reproduce(a: ReproduceArgs) -> Result<()> {
    let device = parse_device(&a.device)?;
    if a.seeds == 0 || a.jobs == 0 {
        bail!("--seeds and --jobs must be at least 1");
    }
    let Some(table) = &a.table else {
        let name = a.example.as_deref().unwrap_or("switching");
        return crate::example::cmd_example(name, &a, device);
    };
    let name = if table.ends_with(".toml") { table.clone() } else { format!("table{table}") };
    let path = spec_path("tables", &name);
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!("--table {table}: cannot read {} (tables: 1, 2, 3, or a .toml path)", path.display())
    })?;
    let spec: TableSpec = toml::from_str(&text).with_context(|| format!("{}", path.display()))?;
    let preset = pick_preset(&spec.preset, &a.preset, &path)?;
    let stem = path.file_stem().map_or("table".into(), |s| s.to_string_lossy().into_owned());
    let base = read_base(&path, &spec.base)?;
    // Every cell's config, checked before anything runs.
    let configs: Vec<Config> = spec.cell.iter().map(|c| cell_config(&base, c, &preset)).collect::<Result<_>>()?;
    for (cfg, cell) in configs.iter().zip(&spec.cell) {
        train::make_env(cfg).with_context(|| format!("cell {}", cell.name))?;
        train::train_contexts(cfg).with_context(|| format!("cell {}", cell.name))?;
    }
    let mut eval_cfg = configs[0].raw.clone();
    eval_cfg.env.name = spec.eval_env.clone();
    for set in &spec.eval_sets {
        sacmoe_envs::resolve_contexts(&eval_cfg.env, set).with_context(|| format!("eval set {set}"))?;
    }
    let _lock = lock_out(&a.out)?;
    let run_dir = |cell: usize, seed: u64| a.out.join("runs").join(&spec.cell[cell].name).join(format!("seed_{seed}"));
    let eval_file = |cell: usize, seed: u64, set: usize| {
        a.out
            .join("evals")
            .join(&spec.eval_env)
            .join(format!("{}-ep{}", spec.cell[cell].name, preset.eval_episodes))
            .join(format!("seed_{seed}"))
            .join(format!("{}.json", spec.eval_sets[set].replace(':', "_")))
    };

    // Phase 1: trainings not finished yet.
    let walls: Mutex<BTreeMap<(usize, u64), f64>> = Mutex::new(BTreeMap::new());
    let dirs = |cell: usize, seed: u64| (run_dir(cell, seed), format!("train {} seed {seed}", spec.cell[cell].name));
    let (jobs, done) = training_tasks(&configs, a.seeds, preset.steps, device, &walls, &dirs)?;
    eprintln!(
        "reproduce {stem} --preset {} --seeds {}: {} cells x {} seeds, {} trainings to run ({} done), {} steps each",
        a.preset,
        a.seeds,
        spec.cell.len(),
        a.seeds,
        jobs.len(),
        done,
        preset.steps
    );
    run_tasks(jobs, a.jobs)?;
    let walls = walls.into_inner().unwrap_or_default();

    // The checkpoints' CRC of every run, read once (a run's checkpoints are the same for all its
    // evaluation sets, and nothing trains from here on).
    let mut crcs = BTreeMap::new();
    for seed in 0..a.seeds {
        for cell in 0..spec.cell.len() {
            crcs.insert((cell, seed), checkpoints_crc(&run_dir(cell, seed))?);
        }
    }
    let eval_key = |cell: usize, seed: u64, set: usize| {
        EvalKey::new(&crcs[&(cell, seed)], &spec.eval_env, &spec.eval_sets[set], preset.eval_episodes)
    };

    // Phase 2: evaluations not cached yet, or whose cache does not match the run (a damaged
    // or edited file, a retrained run).
    let mut jobs = VecDeque::new();
    for seed in 0..a.seeds {
        for cell in 0..spec.cell.len() {
            for set in 0..spec.eval_sets.len() {
                let file = eval_file(cell, seed, set);
                let run = run_dir(cell, seed);
                let key = eval_key(cell, seed, set);
                match read_cache(&file, &key) {
                    Ok(_) => continue,
                    Err(CacheMiss::Absent) => {}
                    Err(CacheMiss::Invalid(why)) => {
                        eprintln!("reproduce: re-evaluating {}: {why}", file.display());
                    }
                }
                let spec = &spec;
                jobs.push_back(Task {
                    name: format!("eval {} seed {seed} on {}", spec.cell[cell].name, spec.eval_sets[set]),
                    work: Box::new(move |_| eval_one(spec, &run, set, preset.eval_episodes, device, &file, &key)),
                });
            }
        }
    }
    if !jobs.is_empty() {
        eprintln!("reproduce {stem}: {} evaluations of {} episodes", jobs.len(), preset.eval_episodes);
    }
    run_tasks(jobs, a.jobs)?;

    // Phase 3: the table.
    let mut results: Vec<Vec<Cell>> = Vec::new();
    for cell in 0..spec.cell.len() {
        let mut row = Vec::new();
        for set in 0..spec.eval_sets.len() {
            let mut per_seed = Vec::new();
            for seed in 0..a.seeds {
                let file = eval_file(cell, seed, set);
                let v = read_cache(&file, &eval_key(cell, seed, set))
                    .map_err(|m| anyhow::anyhow!("{}: {}", file.display(), m.reason()))?;
                let m = |k: &str| v["metrics"][k]["mean"].as_f64().unwrap_or(f64::NAN);
                let mut values: Vec<f64> = spec.metrics.iter().map(|metric| m(&metric.key)).collect();
                values.push(v["mean_return"].as_f64().unwrap_or(f64::NAN));
                per_seed.push(values);
            }
            row.push(Cell::of(&per_seed));
        }
        results.push(row);
    }
    let cell_walls: Vec<f64> = (0..spec.cell.len())
        .map(|c| {
            let w: Vec<f64> = (0..a.seeds).filter_map(|s| walls.get(&(c, s)).copied()).collect();
            w.iter().sum::<f64>() / w.len().max(1) as f64
        })
        .collect();
    let md = markdown(&spec, &a, &preset, &results, &cell_walls);
    let csv = csv_table(&spec, &a, &results, &cell_walls);
    let (md_path, csv_path) = (a.out.join(format!("{stem}.md")), a.out.join(format!("{stem}.csv")));
    write_atomic(&md_path, md.as_bytes())?;
    write_atomic(&csv_path, csv.as_bytes())?;
    println!("{md}");
    eprintln!("wrote {} and {}", md_path.display(), csv_path.display());
    Ok(())
}

/// One table entry: each of the table's metrics (and the return) over seeds.
#[derive(Debug, Clone)]
struct Cell {
    values: Vec<MeanCi>,
    ret: MeanCi,
}

impl Cell {
    /// `per_seed[s]`: the metrics of seed `s`, then its mean return.
    fn of(per_seed: &[Vec<f64>]) -> Self {
        let n = per_seed.first().map_or(1, Vec::len);
        let col = |i: usize| per_seed.iter().map(|r| r[i]).filter(|v| !v.is_nan()).collect::<Vec<_>>();
        Self { values: (0..n - 1).map(|i| MeanCi::of(&col(i))).collect(), ret: MeanCi::of(&col(n - 1)) }
    }
}

/// Locks a mutex, also when another worker panicked holding it (the data are plain maps).
pub(crate) fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Runs `tasks` on `workers` threads (each with one libtorch thread), in order, with a bar for
/// the whole queue and one per worker on a terminal, a line per finished task otherwise.
/// Stops at the first failure and returns it, named by its task.
pub(crate) fn run_tasks(tasks: VecDeque<Task<'_>>, workers: usize) -> Result<()> {
    let total = tasks.len();
    if total == 0 {
        return Ok(());
    }
    let tty = std::io::stderr().is_terminal();
    let multi = MultiProgress::new();
    if !tty {
        multi.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let overall = multi.add(ProgressBar::new(total as u64));
    overall.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} jobs  eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let queue = Mutex::new(tasks);
    let failure: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let done = Mutex::new(0usize);
    std::thread::scope(|scope| {
        for _ in 0..workers.min(total) {
            scope.spawn(|| {
                sacmoe_agent::device::set_threads(1);
                let bar = multi.add(ProgressBar::new(1));
                bar.set_style(
                    ProgressStyle::with_template("  {msg} [{bar:20}] {pos}/{len}")
                        .unwrap_or_else(|_| ProgressStyle::default_bar())
                        .progress_chars("=> "),
                );
                loop {
                    if lock(&failure).is_some() {
                        break;
                    }
                    if let Some(signal) = sacmoe_core::interrupt::requested() {
                        lock(&failure).get_or_insert(anyhow::Error::new(Interrupted(signal)));
                        break;
                    }
                    let Some(task) = lock(&queue).pop_front() else { break };
                    bar.set_message(task.name.clone());
                    bar.set_length(1);
                    bar.set_position(0);
                    let t = Instant::now();
                    let mut report = |p: Progress| {
                        bar.set_length(p.total as u64);
                        bar.set_position(p.step as u64);
                    };
                    let res = (task.work)(&mut report);
                    let n = {
                        let mut d = lock(&done);
                        *d += 1;
                        *d
                    };
                    match res {
                        Ok(()) => {
                            overall.inc(1);
                            if !tty {
                                eprintln!("  [{n}/{total}] {}: {:.0} s", task.name, t.elapsed().as_secs_f64());
                            }
                        }
                        Err(e) => {
                            lock(&failure).get_or_insert(e.context(task.name));
                        }
                    }
                }
                bar.finish_and_clear();
            });
        }
    });
    overall.finish_and_clear();
    match failure.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner) {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

fn eval_one(
    spec: &TableSpec,
    run: &Path,
    set: usize,
    episodes: usize,
    device: tch::Device,
    file: &Path,
    key: &EvalKey,
) -> Result<()> {
    let res: EvalSummary =
        eval_run(run, Some(&spec.eval_env), Some(&spec.eval_sets[set]), episodes, EVAL_SEED, device)?;
    let mut v = serde_json::to_value(&res)?;
    // The per-episode list stays out of the cache: the summary is what the table needs.
    if let Some(o) = v.as_object_mut() {
        o.remove("per_episode");
    }
    write_cache(file, key, v)
}

/// What an evaluation's result depends on: the run's checkpoints (their CRC-32), the
/// environment, the context set, the episodes and the evaluation seed. A cache entry is used
/// only when its key is this one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct EvalKey {
    checkpoints: String,
    env: String,
    contexts: String,
    episodes: usize,
    seed: u64,
}

impl EvalKey {
    /// The key of an evaluation on `contexts` of a run whose checkpoints have the CRC `checkpoints`
    /// ([`checkpoints_crc`], computed once per run).
    pub(crate) fn new(checkpoints: &str, env: &str, contexts: &str, episodes: usize) -> Self {
        Self { checkpoints: checkpoints.into(), env: env.into(), contexts: contexts.into(), episodes, seed: EVAL_SEED }
    }
}

/// The CRC-32 of every checkpoint of a run (its own, or a SAC-Sw run's members'), in path
/// order; "none" before the run has one.
fn checkpoints_crc(run: &Path) -> Result<String> {
    let mut files = vec![run.join(train::CHECKPOINT_FILE)];
    if let Ok(entries) = std::fs::read_dir(run) {
        let mut members: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path().join(train::CHECKPOINT_FILE)))
            .filter(|p| p.exists())
            .collect();
        members.sort();
        files.extend(members);
    }
    let mut hasher = crc32fast::Hasher::new();
    let mut any = false;
    for f in files.iter().filter(|f| f.exists()) {
        let bytes = std::fs::read(f).with_context(|| format!("reading {}", f.display()))?;
        hasher.update(&bytes);
        any = true;
    }
    Ok(if any { format!("{:08x}", hasher.finalize()) } else { "none".into() })
}

/// Why a cached evaluation is not used.
#[derive(Debug)]
pub(crate) enum CacheMiss {
    Absent,
    Invalid(String),
}

impl CacheMiss {
    fn reason(&self) -> String {
        match self {
            CacheMiss::Absent => "no cached evaluation".into(),
            CacheMiss::Invalid(why) => why.clone(),
        }
    }
}

/// The cache file: `{"key": ..., "crc32": ..., "summary": ...}`, the CRC-32 over the summary's
/// compact JSON, so an edited or truncated file is noticed.
pub(crate) fn write_cache(file: &Path, key: &EvalKey, summary: serde_json::Value) -> Result<()> {
    let crc = crc32fast::hash(serde_json::to_string(&summary)?.as_bytes());
    let entry = serde_json::json!({ "key": key, "crc32": format!("{crc:08x}"), "summary": summary });
    if let Some(dir) = file.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    write_atomic(file, serde_json::to_string_pretty(&entry)?.as_bytes())
        .with_context(|| format!("cannot write {}", file.display()))
}

/// The cached summary in `file` when it is intact and made from `key`'s inputs.
pub(crate) fn read_cache(file: &Path, key: &EvalKey) -> Result<serde_json::Value, CacheMiss> {
    let text = match std::fs::read_to_string(file) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err(CacheMiss::Absent),
        Err(e) => return Err(CacheMiss::Invalid(format!("unreadable ({e})"))),
    };
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| CacheMiss::Invalid(format!("not valid JSON ({e})")))?;
    let stored: EvalKey = serde_json::from_value(v["key"].clone())
        .map_err(|_| CacheMiss::Invalid("no inputs recorded (an older or foreign file)".into()))?;
    if &stored != key {
        return Err(CacheMiss::Invalid("made from other inputs (the run or the evaluation changed)".into()));
    }
    let summary = v["summary"].clone();
    let crc =
        serde_json::to_string(&summary).map(|s| format!("{:08x}", crc32fast::hash(s.as_bytes()))).unwrap_or_default();
    if v["crc32"].as_str() != Some(crc.as_str()) || !summary.is_object() {
        return Err(CacheMiss::Invalid("checksum mismatch (the file was edited or damaged)".into()));
    }
    Ok(summary)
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

/// Locks `out` (creating it) for this process: two `reproduce` commands on one folder would
/// train the same runs twice and race on its caches.
pub(crate) fn lock_out(out: &Path) -> Result<sacmoe_core::runlock::RunLock> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    Ok(sacmoe_core::runlock::RunLock::acquire(out)?)
}

/// `{H}` from `track1-eval:H`, `{L, M}` from `...:LM`, `{0.1, 1.0}` from `walker-eval:0.1,1.0`.
fn set_label(set: &str) -> String {
    match set.rsplit_once(':') {
        Some((_, letters)) if letters.chars().all(|c| "LMH".contains(c)) => {
            format!("{{{}}}", letters.chars().map(String::from).collect::<Vec<_>>().join(", "))
        }
        Some((_, values)) if values.split(',').all(|v| v.trim().parse::<f64>().is_ok()) => {
            format!("{{{}}}", values.split(',').map(str::trim).collect::<Vec<_>>().join(", "))
        }
        _ => set.to_string(),
    }
}

fn fmt(m: MeanCi, digits: usize) -> String {
    if m.mean.is_nan() {
        "-".into()
    } else {
        format!("{:.*}", digits, m.mean)
    }
}

/// The best value of each metric in a column (the largest or the smallest, as the metric says).
fn best(spec: &TableSpec, results: &[Vec<Cell>], set: usize) -> Vec<f64> {
    let col = || results.iter().map(|r| &r[set]);
    (0..spec.metrics.len())
        .map(|k| {
            let values = col().map(|c| c.values[k].mean).filter(|v| !v.is_nan());
            match spec.metrics[k].best {
                Best::Max => values.fold(f64::NEG_INFINITY, f64::max),
                Best::Min => values.fold(f64::INFINITY, f64::min),
            }
        })
        .collect()
}

fn entry(spec: &TableSpec, c: &Cell, best: &[f64]) -> String {
    let bold = |s: String, is: bool| if is { format!("**{s}**") } else { s };
    let means: Vec<String> =
        spec.metrics.iter().zip(&c.values).zip(best).map(|((m, v), &b)| bold(fmt(*v, m.digits), v.mean == b)).collect();
    if c.values.iter().all(|m| m.ci95.is_nan()) {
        return means.join(" / ");
    }
    let ci = |m: &MeanCi, d: usize| if m.ci95.is_nan() { "-".to_string() } else { format!("{:.*}", d, m.ci95) };
    let cis: Vec<String> = spec.metrics.iter().zip(&c.values).map(|(m, v)| ci(v, m.digits)).collect();
    format!("{} <sub>±{}</sub>", means.join(" / "), cis.join(" / "))
}

fn markdown(spec: &TableSpec, a: &ReproduceArgs, preset: &Preset, results: &[Vec<Cell>], walls: &[f64]) -> String {
    let mut s = format!(
        "### {}\n\nPreset `{}`: {} training steps per run, {} evaluation episodes per set (the same contexts for every \
         policy), {} seed(s); mean over seeds, ± the 95% CI over seeds below each entry; the best per column in bold.\n\n",
        spec.title, a.preset, preset.steps, preset.eval_episodes, a.seeds
    );
    let curriculum = |c: &CellSpec| c.curriculum.clone();
    match spec.layout {
        Layout::Rows => {
            s.push_str("| model | curriculum |");
            for set in &spec.eval_sets {
                s.push_str(&format!(" {} |", set_label(set)));
            }
            s.push_str(" train wall time / run |\n|---|---|");
            s.push_str(&"---|".repeat(spec.eval_sets.len() + 1));
            s.push('\n');
            for (i, cell) in spec.cell.iter().enumerate() {
                s.push_str(&format!("| {} | {} |", cell.label, curriculum(cell)));
                for set in 0..spec.eval_sets.len() {
                    s.push_str(&format!(" {} |", entry(spec, &results[i][set], &best(spec, results, set))));
                }
                s.push_str(&format!(" {:.0} s |\n", walls[i]));
            }
        }
        Layout::Columns => {
            s.push_str("| eval surfaces |");
            for cell in &spec.cell {
                s.push_str(&format!(" {} ({}) |", cell.label, curriculum(cell)));
            }
            s.push_str("\n|---|");
            s.push_str(&"---|".repeat(spec.cell.len()));
            s.push('\n');
            for set in 0..spec.eval_sets.len() {
                s.push_str(&format!("| {} |", set_label(&spec.eval_sets[set])));
                for row in results {
                    s.push_str(&format!(" {} |", entry(spec, &row[set], &best(spec, results, set))));
                }
                s.push('\n');
            }
            s.push_str("| train wall time / run |");
            for w in walls {
                s.push_str(&format!(" {w:.0} s |"));
            }
            s.push('\n');
        }
    }
    s
}

fn csv_table(spec: &TableSpec, a: &ReproduceArgs, results: &[Vec<Cell>], walls: &[f64]) -> String {
    let mut s = String::from("cell,model,curriculum,eval_set,seeds,");
    for m in &spec.metrics {
        s.push_str(&format!("{0},{0}_ci95,", m.column));
    }
    s.push_str("return,return_ci95,train_wall_s\n");
    let num = |v: f64| if v.is_nan() { String::new() } else { format!("{v}") };
    for (i, cell) in spec.cell.iter().enumerate() {
        for (j, set) in spec.eval_sets.iter().enumerate() {
            let c = &results[i][j];
            s.push_str(&format!("{},{},{},{},{},", cell.name, cell.label, cell.curriculum, set, a.seeds));
            for v in &c.values {
                s.push_str(&format!("{},{},", num(v.mean), num(v.ci95)));
            }
            s.push_str(&format!("{},{},{}\n", num(c.ret.mean), num(c.ret.ci95), num(walls[i])));
        }
    }
    s
}
