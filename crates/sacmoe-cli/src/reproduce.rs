//! `sacmoe reproduce --table N --preset P --seeds S --out DIR [--jobs J]`: trains every cell
//! of a results table (the matrix lives in `configs/tables/tableN.toml`), evaluates each run
//! on the table's context sets, and writes `tableN.md` (the paper's layout, mean over seeds ±
//! 95% CI, the best per column in bold), `tableN.csv` and `tableN-seeds.csv` (every run's
//! numbers, one row per seed and set). Finished trainings and evaluations
//! are kept (`DIR/runs/<cell>/seed_<s>/`, `DIR/evals/...`), so a killed run continues where it
//! stopped; cells with the same name are shared between tables written to the same `DIR`.
//! With `--slurm` the unfinished runs go to Slurm instead (`runner::slurm`), each task training
//! and evaluating one run; `--status` writes the table once they are all done, and the table
//! so far (`tableN-partial.md`) until then.

use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _, Result};
use serde::{Deserialize, Serialize};

use sacmoe_agent::eval::EvalSummary;
use sacmoe_agent::run_eval::eval_run;
use sacmoe_agent::run_folder;
use sacmoe_agent::train;
use sacmoe_core::config::{Config, RawConfig};
use sacmoe_core::logs::{csv_number as num, csv_text, write_atomic};
use sacmoe_core::stats::MeanCi;

use crate::runner::ReproduceArgs;
use crate::runner::{
    finished, lock_out, pick_preset, read_base, run_files, run_order, run_tasks, run_train, slurm, spec_path,
    task_args, task_unit, train_steps, training_tasks, wall_s, Machine, Mode, Plan, Preset, Run, Task, Todo, Work,
};

/// The evaluation seed: every policy of every cell meets the same contexts and starts.
const EVAL_SEED: u64 = 0;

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
    /// At most this many seeds of `--seeds` (the first ones): for a reference that one seed
    /// shows (Figure 5's dry-floor SAC), so that the cells a claim rests on get the machine.
    #[serde(default)]
    seeds: Option<u64>,
}

impl CellSpec {
    /// The seeds this cell runs when the table runs `seeds`.
    fn seeds(&self, seeds: u64) -> u64 {
        self.seeds.map_or(seeds, |s| s.min(seeds))
    }
}

/// Keeps the cells `preset` runs (all when it names none), in the table's order, and returns
/// its groups of them (indices into what is kept), in the order they run; a name that is not
/// a cell of the table, or one named twice, is an error.
fn preset_cells(cells: &mut Vec<CellSpec>, preset: &Preset, name: &str, path: &Path) -> Result<Vec<Vec<usize>>> {
    let Some(groups) = &preset.cells else { return Ok(vec![(0..cells.len()).collect()]) };
    let mut named = Vec::new();
    for cell in groups.iter().flatten() {
        let Some(i) = cells.iter().position(|c| &c.name == cell) else {
            let all: Vec<&str> = cells.iter().map(|c| c.name.as_str()).collect();
            bail!(
                "{}: preset {name} names cell {cell}, which the table has not (cells: {})",
                path.display(),
                all.join(", ")
            )
        };
        if named.contains(&i) {
            bail!("{}: preset {name} names cell {cell} twice", path.display());
        }
        named.push(i);
    }
    let mut kept = named.clone();
    kept.sort_unstable();
    let at = |cell: &String| kept.iter().position(|&k| &cells[k].name == cell).expect("every named cell is kept");
    let groups = groups.iter().map(|g| g.iter().map(at).collect()).collect();
    *cells = kept.iter().map(|&k| cells[k].clone()).collect();
    Ok(groups)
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

pub fn cmd_reproduce(a: ReproduceArgs) -> Result<()> {
    let (mode, machine) = a.runner.mode()?;
    if a.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    let Some(table) = &a.table else {
        let name = a.example.as_deref().unwrap_or("switching");
        return crate::example::cmd_example(name, &a, &mode, machine);
    };
    let t = Table::load(table, &a)?;
    match mode {
        Mode::Local | Mode::Submit => t.check_settings(Changed::refuse_unless(a.keep_changed_runs), machine.device)?,
        Mode::Status => t.check_settings(Changed::Report, machine.device)?,
        Mode::Task { .. } => {}
    }
    match mode {
        Mode::Local => t.run_local(&a, machine),
        Mode::Submit => slurm::submit(&t.plan(&a)?, &a.runner),
        Mode::Status => {
            let done = slurm::status(&t.plan(&a)?);
            t.write_results(&a, !done)
        }
        Mode::Task { unit, seed } => t.run_task(&unit, seed, machine),
    }
}

/// A table to reproduce: its spec, the preset, every cell's config (checked), and where its
/// runs, evaluations and results go.
struct Table {
    spec: TableSpec,
    preset: Preset,
    path: PathBuf,
    stem: String,
    configs: Vec<Config>,
    /// The runs (cell, seed) in the order they are trained.
    order: Vec<(usize, u64)>,
    out: PathBuf,
    seeds: u64,
}

impl Table {
    fn load(table: &str, a: &ReproduceArgs) -> Result<Self> {
        let name = if table.ends_with(".toml") { table.to_string() } else { format!("table{table}") };
        let path = spec_path("tables", &name);
        let text = match std::fs::read_to_string(&path) {
            Ok(text) => text,
            Err(_) if !table.ends_with(".toml") => {
                bail!("--table {table}: no such table (1, 2, 3, or a table file: configs/tables/*.toml)")
            }
            Err(e) => return Err(e).with_context(|| format!("--table {table}: cannot read {}", path.display())),
        };
        let mut spec: TableSpec = toml::from_str(&text).with_context(|| format!("{}", path.display()))?;
        let preset = pick_preset(&spec.preset, &a.preset, &path)?;
        let groups = preset_cells(&mut spec.cell, &preset, &a.preset, &path)?;
        if let Some(cell) = spec.cell.iter().find(|c| c.seeds == Some(0)) {
            bail!(
                "{}: cell {} has seeds = 0; give it at least 1, or leave the cell out of the preset",
                path.display(),
                cell.name
            );
        }
        let runs = groups.iter().flatten().fold(0u64, |n, &c| n.saturating_add(spec.cell[c].seeds(a.seeds)));
        crate::limits::seeds(a.seeds, runs)?;
        let mut order = run_order(&groups, a.seeds);
        order.retain(|&(cell, seed)| seed < spec.cell[cell].seeds(a.seeds));
        let stem = path.file_stem().map_or("table".into(), |s| s.to_string_lossy().into_owned());
        let base = read_base(&path, &spec.base)?;
        // Every cell's config, checked before anything runs.
        let configs: Vec<Config> = spec.cell.iter().map(|c| cell_config(&base, c, &preset)).collect::<Result<_>>()?;
        for (cfg, cell) in configs.iter().zip(&spec.cell) {
            run_folder::make_env(cfg).with_context(|| format!("cell {}", cell.name))?;
            train::train_contexts(cfg).with_context(|| format!("cell {}", cell.name))?;
        }
        let mut eval_cfg = configs[0].raw.clone();
        eval_cfg.env.name = spec.eval_env.clone();
        for set in &spec.eval_sets {
            sacmoe_envs::resolve_contexts(&eval_cfg.env, set).with_context(|| format!("eval set {set}"))?;
        }
        Ok(Self { spec, preset, path, stem, configs, order, out: a.out.clone(), seeds: a.seeds })
    }

    fn title(&self, a: &ReproduceArgs) -> String {
        format!("{} --preset {} --seeds {}", self.stem, a.preset, a.seeds)
    }

    /// The seeds cell `cell` runs (0..this).
    fn cell_seeds(&self, cell: usize) -> u64 {
        self.spec.cell[cell].seeds(self.seeds)
    }

    fn run_dir(&self, cell: usize, seed: u64) -> PathBuf {
        self.out.join("runs").join(&self.spec.cell[cell].name).join(format!("seed_{seed}"))
    }

    fn eval_file(&self, cell: usize, seed: u64, set: usize) -> PathBuf {
        self.out
            .join("evals")
            .join(&self.spec.eval_env)
            .join(format!("{}-ep{}", self.spec.cell[cell].name, self.preset.eval_episodes))
            .join(format!("seed_{seed}"))
            .join(format!("{}.json", self.spec.eval_sets[set].replace(':', "_")))
    }

    /// The key of run (cell, seed)'s evaluation on `set`, from its checkpoints' digest.
    fn eval_key(&self, digest: &str, set: usize) -> EvalKey {
        EvalKey::new(digest, &self.spec.eval_env, &self.spec.eval_sets[set], self.preset.eval_episodes)
    }

    /// The evaluation sets of a trained run with no usable cached result (none, or one that does
    /// not match the run: a damaged or edited file, a retrained run), saying why when `tell`.
    fn missing_evals(&self, cell: usize, seed: u64, digest: &str, tell: bool) -> Vec<usize> {
        (0..self.spec.eval_sets.len())
            .filter(|&set| {
                let file = self.eval_file(cell, seed, set);
                match read_cache(&file, &self.eval_key(digest, set)) {
                    Ok(_) => false,
                    Err(CacheMiss::Absent) => true,
                    Err(CacheMiss::Invalid(why)) => {
                        if tell {
                            eprintln!("reproduce: re-evaluating {}: {why}", file.display());
                        }
                        true
                    }
                }
            })
            .collect()
    }

    /// The runs in OUT whose settings (their config.toml) differ from what their cell gives
    /// now, each difference named: refused, kept with a warning, or reported ([`Changed`]). A
    /// finished run of another step count is [`finished`]'s error; an unfinished one continues
    /// to the preset's steps. `sac.precision` is compared as it resolves on `device` here
    /// (`auto` and `f32` are the same setting on a CPU without bf16 instructions).
    fn check_settings(&self, then: Changed, device: tch::Device) -> Result<()> {
        let mut changed = Vec::new();
        for &(cell, seed) in &self.order {
            let dir = self.run_dir(cell, seed);
            finished(&dir, self.preset.steps)?;
            let path = dir.join("config.toml");
            let Ok(text) = std::fs::read_to_string(&path) else { continue };
            let theirs = RawConfig::from_toml(&text, &path.display().to_string())
                .with_context(|| format!("{} is damaged: delete the run folder to train it again", path.display()))?;
            let diff = config_diff(&theirs, &self.configs[cell].raw, device);
            if !diff.is_empty() {
                changed.push(format!("{} ({})", dir.display(), diff.join(", ")));
            }
        }
        if changed.is_empty() {
            return Ok(());
        }
        match then {
            Changed::Keep | Changed::Report => {
                let what = if then == Changed::Keep { "keeping" } else { "changed settings:" };
                for c in &changed {
                    eprintln!("reproduce: {what} {c}, made with other settings than its cell now gives");
                }
                if then == Changed::Report {
                    eprintln!("reproduce: a run refuses these (delete them, or pass --keep-changed-runs)");
                }
                return Ok(());
            }
            Changed::Refuse => {}
        }
        bail!(
            "{} run(s) in {} were made with other settings than their cells now give: {}; delete those run folders \
             to train them again, use another --out, or pass --keep-changed-runs to keep them on purpose",
            changed.len(),
            self.out.display(),
            changed.join("; ")
        )
    }

    /// What is left of run (cell, seed).
    fn todo(&self, cell: usize, seed: u64) -> Result<Todo> {
        let dir = self.run_dir(cell, seed);
        if finished(&dir, self.preset.steps)?.is_none() {
            return Ok(Todo::Train);
        }
        let missing = self.missing_evals(cell, seed, &checkpoints_digest(&dir)?, false).len();
        Ok(if missing == 0 { Todo::Nothing } else { Todo::Evaluate(missing) })
    }

    /// Evaluates the trained run (cell, seed), whose checkpoints have the digest `digest`, on `set`
    /// into its cache file.
    fn evaluate(&self, cell: usize, seed: u64, set: usize, digest: &str, device: tch::Device) -> Result<()> {
        let (file, key) = (self.eval_file(cell, seed, set), self.eval_key(digest, set));
        eval_one(&self.spec, &self.run_dir(cell, seed), set, self.preset.eval_episodes, device, &file, &key)
    }

    fn plan(&self, a: &ReproduceArgs) -> Result<Plan> {
        let mut runs = Vec::new();
        for &(cell, seed) in &self.order {
            runs.push(Run {
                unit: self.spec.cell[cell].name.clone(),
                seed,
                dir: self.run_dir(cell, seed),
                train_steps: train_steps(&self.configs[cell]),
                todo: self.todo(cell, seed)?,
                algo: self.configs[cell].algo.name(),
            });
        }
        Ok(Plan {
            title: self.title(a),
            args: task_args("--table", &self.path, &a.preset, a.seeds, &a.out, &a.runner)?,
            out: self.out.clone(),
            runs,
            steps_per_s: self.preset.steps_per_s,
        })
    }

    /// One Slurm task: trains run (cell, seed) if it is not finished, then evaluates it on every
    /// set not cached yet.
    fn run_task(&self, unit: &str, seed: u64, on: Machine) -> Result<()> {
        let cell = task_unit(self.spec.cell.iter().map(|c| c.name.as_str()), unit, seed, self.seeds, &self.path)?;
        if seed >= self.cell_seeds(cell) {
            bail!("--task {unit}/{seed}: cell {unit} runs only seeds 0..{}", self.cell_seeds(cell));
        }
        sacmoe_agent::device::set_threads(on.threads);
        let dir = self.run_dir(cell, seed);
        let cfg = self.configs[cell].clone();
        let work: Work<'_> = Box::new(|report| {
            run_train(cfg, &dir, seed, &on, report)?;
            self.evaluate_missing(cell, seed, on.device)
        });
        slurm::run_task(&self.run_dir(cell, seed), work)
    }

    /// Evaluates the trained run (cell, seed) on every set whose result is not cached yet.
    fn evaluate_missing(&self, cell: usize, seed: u64, device: tch::Device) -> Result<()> {
        let digest = checkpoints_digest(&self.run_dir(cell, seed))?;
        for set in self.missing_evals(cell, seed, &digest, true) {
            self.evaluate(cell, seed, set, &digest, device)
                .with_context(|| format!("evaluating on {}", self.spec.eval_sets[set]))?;
        }
        Ok(())
    }

    /// Trains and evaluates what is unfinished on this machine, then writes the table.
    fn run_local(&self, a: &ReproduceArgs, on: Machine) -> Result<()> {
        let _lock = lock_out(&a.out)?;
        // Phase 1: trainings not finished yet, each evaluated as soon as it is (so that
        // `--status` can show the finished runs' table while the rest train).
        let dirs = |cell: usize, seed: u64| {
            (self.run_dir(cell, seed), format!("train {} seed {seed}", self.spec.cell[cell].name))
        };
        let then = |cell: usize, seed: u64| self.evaluate_missing(cell, seed, on.device);
        let (jobs, done) = training_tasks(&self.configs, &self.order, self.preset.steps, on, &dirs, Some(&then))?;
        // The cells that run fewer seeds than the table, beside the count.
        let fewer: Vec<String> = (0..self.spec.cell.len())
            .filter(|&cell| self.cell_seeds(cell) < a.seeds)
            .map(|cell| format!("{}: {}", self.spec.cell[cell].name, self.cell_seeds(cell)))
            .collect();
        let fewer = if fewer.is_empty() { String::new() } else { format!(" ({})", fewer.join(", ")) };
        eprintln!(
            "reproduce {}: {} cells x {} seeds{fewer}, {} trainings to run ({} done), {} steps each",
            self.title(a),
            self.spec.cell.len(),
            a.seeds,
            jobs.len(),
            done,
            self.preset.steps
        );
        run_tasks(jobs, a.runner.jobs, on.threads)?;

        // Phase 2: evaluations not cached yet (runs trained before, elsewhere or by an older
        // version), or whose cache does not match the run. The checkpoints' digest of every run is
        // read once (nothing trains from here on).
        let mut jobs = VecDeque::new();
        for seed in 0..a.seeds {
            for cell in (0..self.spec.cell.len()).filter(|&cell| seed < self.cell_seeds(cell)) {
                let digest = checkpoints_digest(&self.run_dir(cell, seed))?;
                for set in self.missing_evals(cell, seed, &digest, true) {
                    let digest = digest.clone();
                    jobs.push_back(Task {
                        name: format!("eval {} seed {seed} on {}", self.spec.cell[cell].name, self.spec.eval_sets[set]),
                        work: Box::new(move |_| self.evaluate(cell, seed, set, &digest, on.device)),
                    });
                }
            }
        }
        if !jobs.is_empty() {
            eprintln!("reproduce {}: {} evaluations of {} episodes", self.stem, jobs.len(), self.preset.eval_episodes);
        }
        run_tasks(jobs, a.runner.jobs, on.threads)?;
        self.write_results(a, false)
    }

    /// Phase 3: the table from the cached evaluations (every one must be there) and the
    /// trainings' wall times, as `OUT/<table>.md`, `.csv` and `-seeds.csv` (per run). With
    /// `partial`, the table so far instead (`OUT/<table>-partial.md`, ...): each cell over the
    /// seeds that are trained and evaluated, cells with none left out.
    fn write_results(&self, a: &ReproduceArgs, partial: bool) -> Result<()> {
        let (mut rows, mut runs) = (Vec::new(), Vec::new());
        let mut machines = BTreeMap::<Option<String>, usize>::new();
        for cell in 0..self.spec.cell.len() {
            // The cell's runs that count, each with the values of each set.
            let first = runs.len();
            for seed in 0..self.cell_seeds(cell) {
                let dir = self.run_dir(cell, seed);
                let wall = wall_s(&dir, self.preset.steps)?;
                if partial && wall.is_none() {
                    continue;
                }
                let digest = checkpoints_digest(&dir)?;
                let mut sets = Vec::new();
                for set in 0..self.spec.eval_sets.len() {
                    let file = self.eval_file(cell, seed, set);
                    match read_cache(&file, &self.eval_key(&digest, set)) {
                        Ok(v) => {
                            let m = |k: &str| v["metrics"][k]["mean"].as_f64().unwrap_or(f64::NAN);
                            let mut values: Vec<f64> = self.spec.metrics.iter().map(|metric| m(&metric.key)).collect();
                            values.push(v["mean_return"].as_f64().unwrap_or(f64::NAN));
                            sets.push(values);
                        }
                        Err(_) if partial => break,
                        Err(miss) => bail!("{}: {}", file.display(), miss.reason()),
                    }
                }
                if sets.len() == self.spec.eval_sets.len() {
                    runs.push(SeedRow { cell, seed, sets, wall });
                    *machines.entry(run_folder::provenance(&dir)).or_default() += 1;
                }
            }
            let of_cell: &[SeedRow] = &runs[first..];
            if of_cell.is_empty() && partial {
                continue;
            }
            let sets = (0..self.spec.eval_sets.len())
                .map(|set| Cell::of(&of_cell.iter().map(|r| r.sets[set].clone()).collect::<Vec<_>>()))
                .collect();
            let walls: Vec<f64> = of_cell.iter().filter_map(|r| r.wall).collect();
            let wall = walls.iter().sum::<f64>() / walls.len().max(1) as f64;
            rows.push(Row { cell, sets, wall, seeds: of_cell.len() as u64 });
        }
        let stem = if partial { format!("{}-partial", self.stem) } else { self.stem.clone() };
        let (md_path, csv_path) = (a.out.join(format!("{stem}.md")), a.out.join(format!("{stem}.csv")));
        let seeds_path = a.out.join(format!("{stem}-seeds.csv"));
        if rows.is_empty() {
            eprintln!("no cell has a trained and evaluated run yet: {} not written", md_path.display());
            return Ok(());
        }
        let md = markdown(&self.spec, a, &self.preset, &rows, partial) + &trained_on(&machines);
        let csv = csv_table(&self.spec, &rows);
        write_atomic(&md_path, md.as_bytes())?;
        write_atomic(&csv_path, csv.as_bytes())?;
        write_atomic(&seeds_path, seeds_csv(&self.spec, &runs).as_bytes())?;
        println!("{md}");
        eprintln!("wrote {}, {} and {}", md_path.display(), csv_path.display(), seeds_path.display());
        Ok(())
    }
}

/// One cell's row of a table: an entry per evaluation set over `seeds` seeds, and the mean
/// training wall time of a run.
struct Row {
    cell: usize,
    sets: Vec<Cell>,
    wall: f64,
    seeds: u64,
}

/// One run of a table: its cell and seed, per evaluation set its metrics (then its mean
/// return), and its training wall time (None where its finished marker is missing).
struct SeedRow {
    cell: usize,
    seed: u64,
    sets: Vec<Vec<f64>>,
    wall: Option<f64>,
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

/// What to do with runs made with other settings than their cell gives now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Changed {
    Refuse,
    Keep,
    Report,
}

impl Changed {
    fn refuse_unless(keep: bool) -> Self {
        if keep {
            Changed::Keep
        } else {
            Changed::Refuse
        }
    }
}

/// The keys whose values differ between two configs, as `key: theirs -> ours`, apart from
/// `train.steps`; the number formats compared as they resolve on `device`.
fn config_diff(theirs: &RawConfig, ours: &RawConfig, device: tch::Device) -> Vec<String> {
    fn walk(prefix: &str, a: &toml::Value, b: &toml::Value, out: &mut Vec<String>) {
        match (a, b) {
            (toml::Value::Table(x), toml::Value::Table(y)) => {
                let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
                for k in keys {
                    let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                    match (x.get(k), y.get(k)) {
                        (Some(p), Some(q)) => walk(&key, p, q, out),
                        (p, q) => out.push(format!("{key}: {} -> {}", show(p), show(q))),
                    }
                }
            }
            _ if a != b => out.push(format!("{prefix}: {a} -> {b}")),
            _ => {}
        }
    }
    fn show(v: Option<&toml::Value>) -> String {
        v.map_or("(unset)".into(), |v| v.to_string())
    }
    let value = |c: &RawConfig| {
        let mut c = c.clone();
        c.sac.precision = sacmoe_agent::device::resolve_precision(c.sac.precision, device);
        toml::Value::try_from(&c).unwrap_or(toml::Value::Table(Default::default()))
    };
    let mut out = Vec::new();
    walk("", &value(theirs), &value(ours), &mut out);
    out.retain(|d| !d.starts_with("train.steps:"));
    out
}

/// What an evaluation's result depends on: the run's checkpoints (their SHA-256), the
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
    /// The key of an evaluation on `contexts` of a run whose checkpoints have the digest `checkpoints`
    /// ([`checkpoints_digest`], computed once per run).
    pub(crate) fn new(checkpoints: &str, env: &str, contexts: &str, episodes: usize) -> Self {
        Self { checkpoints: checkpoints.into(), env: env.into(), contexts: contexts.into(), episodes, seed: EVAL_SEED }
    }
}

/// The SHA-256 of every checkpoint of a run (its own, or a SAC-Sw run's members'), in path
/// order, each file's length before its bytes; "none" before the run has one. (Not a CRC-32 of
/// the files: a checkpoint ends in the CRC-32 of what precedes it, and the CRC-32 of any such
/// file is the same constant, so it told no two runs apart.)
fn checkpoints_digest(run: &Path) -> Result<String> {
    use sha2::Digest as _;
    let mut hasher = sha2::Sha256::new();
    let mut any = false;
    for f in &run_files(run, run_folder::CHECKPOINT_FILE) {
        let bytes = std::fs::read(f).with_context(|| format!("reading {}", f.display()))?;
        hasher.update((bytes.len() as u64).to_le_bytes());
        hasher.update(&bytes);
        any = true;
    }
    Ok(if any { format!("sha256:{:x}", hasher.finalize()) } else { "none".into() })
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
fn best(spec: &TableSpec, rows: &[Row], set: usize) -> Vec<f64> {
    let col = || rows.iter().map(|r| &r.sets[set]);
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

/// The line under a table that says where its runs were trained (`machines`: each
/// [`run_folder::provenance`] and how many runs have it, None for runs that do not record it),
/// and that runs of different machine types are not bit-identical.
fn trained_on(machines: &BTreeMap<Option<String>, usize>) -> String {
    let runs = |n: usize| if n == 1 { "1 run".to_string() } else { format!("{n} runs") };
    let name = |m: &Option<String>| m.clone().unwrap_or_else(|| "a way not recorded (older runs)".into());
    match machines.len() {
        1 => format!("\nTrained in {}.\n", machines.keys().next().map(name).unwrap_or_default()),
        n => {
            let list: Vec<String> = machines.iter().map(|(m, &k)| format!("{} ({})", name(m), runs(k))).collect();
            format!("\nTrained in {n} ways, whose runs are not bit-identical to each other: {}.\n", list.join("; "))
        }
    }
}

/// The table in Markdown; `partial`: the table so far.
fn markdown(spec: &TableSpec, a: &ReproduceArgs, preset: &Preset, rows: &[Row], partial: bool) -> String {
    let mut s = format!(
        "### {}\n\nPreset `{}`: {} training steps per run, {} evaluation episodes per set (the same contexts for every \
         policy), {} seed(s); mean over seeds, ± the 95% CI over seeds below each entry; the best per column in bold.\n\n",
        spec.title, a.preset, preset.steps, preset.eval_episodes, a.seeds
    );
    if partial {
        let done = rows.iter().map(|r| r.seeds).sum::<u64>();
        let runs = spec.cell.iter().map(|c| c.seeds(a.seeds)).sum::<u64>();
        s.push_str(&format!(
            "**Partial**: {done} of {runs} runs trained and evaluated; each cell over the seeds it has so far, cells \
             with none left out.\n\n"
        ));
    }
    // Beside a cell's name, its seed count where the table is partial or the cell runs fewer
    // seeds than the table.
    let seeds = |r: &Row, open: &str, close: &str| {
        let of = spec.cell[r.cell].seeds(a.seeds);
        let plural = if of == 1 { "" } else { "s" };
        if partial {
            format!("{open}{} of {of} seed{plural}{close}", r.seeds)
        } else if of < a.seeds {
            format!("{open}{of} seed{plural}{close}")
        } else {
            String::new()
        }
    };
    let best: Vec<Vec<f64>> = (0..spec.eval_sets.len()).map(|set| best(spec, rows, set)).collect();
    match spec.layout {
        Layout::Rows => {
            s.push_str("| model | curriculum |");
            for set in &spec.eval_sets {
                s.push_str(&format!(" {} |", set_label(set)));
            }
            s.push_str(" train wall time / run |\n|---|---|");
            s.push_str(&"---|".repeat(spec.eval_sets.len() + 1));
            s.push('\n');
            for r in rows {
                let c = &spec.cell[r.cell];
                s.push_str(&format!("| {}{} | {} |", c.label, seeds(r, " (", ")"), c.curriculum));
                for (set, b) in r.sets.iter().zip(&best) {
                    s.push_str(&format!(" {} |", entry(spec, set, b)));
                }
                s.push_str(&format!(" {:.0} s |\n", r.wall));
            }
        }
        Layout::Columns => {
            s.push_str("| eval surfaces |");
            for r in rows {
                let c = &spec.cell[r.cell];
                s.push_str(&format!(" {} ({}{}) |", c.label, c.curriculum, seeds(r, ", ", "")));
            }
            s.push_str("\n|---|");
            s.push_str(&"---|".repeat(rows.len()));
            s.push('\n');
            for (set, (name, b)) in spec.eval_sets.iter().zip(&best).enumerate() {
                s.push_str(&format!("| {} |", set_label(name)));
                for r in rows {
                    s.push_str(&format!(" {} |", entry(spec, &r.sets[set], b)));
                }
                s.push('\n');
            }
            s.push_str("| train wall time / run |");
            for r in rows {
                s.push_str(&format!(" {:.0} s |", r.wall));
            }
            s.push('\n');
        }
    }
    s
}

/// `tableN-seeds.csv`: the numbers the table's means are taken over, one row per run and
/// evaluation set. The cells' runs share their seed's streams (warm-up, resets, training
/// contexts), so two cells compare seed by seed (`experiments/paired.py`).
fn seeds_csv(spec: &TableSpec, runs: &[SeedRow]) -> String {
    let mut head: Vec<String> = ["cell", "model", "curriculum", "seed", "eval_set"].map(String::from).into();
    head.extend(spec.metrics.iter().map(|m| m.column.clone()));
    head.extend(["return", "train_wall_s"].map(String::from));
    let mut records = Vec::new();
    for r in runs {
        let cell = &spec.cell[r.cell];
        for (values, set) in r.sets.iter().zip(&spec.eval_sets) {
            let mut rec = vec![cell.name.clone(), cell.label.clone(), cell.curriculum.clone(), r.seed.to_string()];
            rec.push(set.clone());
            rec.extend(values.iter().map(|v| num(*v)));
            rec.push(r.wall.map_or(String::new(), num));
            records.push(rec);
        }
    }
    csv_text(&head, &records)
}

fn csv_table(spec: &TableSpec, rows: &[Row]) -> String {
    let mut head: Vec<String> = ["cell", "model", "curriculum", "eval_set", "seeds"].map(String::from).into();
    for m in &spec.metrics {
        head.extend([m.column.clone(), format!("{}_ci95", m.column)]);
    }
    head.extend(["return", "return_ci95", "train_wall_s"].map(String::from));
    let mut records = Vec::new();
    for r in rows {
        let cell = &spec.cell[r.cell];
        for (c, set) in r.sets.iter().zip(&spec.eval_sets) {
            let mut rec = vec![cell.name.clone(), cell.label.clone(), cell.curriculum.clone(), set.clone()];
            rec.push(r.seeds.to_string());
            for v in c.values.iter().chain([&c.ret]) {
                rec.extend([num(v.mean), num(v.ci95)]);
            }
            rec.push(num(r.wall));
            records.push(rec);
        }
    }
    csv_text(&head, &records)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sacmoe_core::config::Precision;

    /// A run made with `f32` is a run of a cell that now says `auto` exactly where `auto`
    /// resolves to f32: on a CPU without bf16 instructions, or a GPU.
    #[test]
    fn number_formats_are_compared_as_they_resolve_here() {
        let with = |p: Precision| {
            let mut c = RawConfig::default();
            c.sac.precision = p;
            c
        };
        let (auto, f32, bf16) = (with(Precision::Auto), with(Precision::F32), with(Precision::Bf16));
        let here = sacmoe_agent::device::cpu_has_bf16();
        assert_eq!(config_diff(&f32, &auto, tch::Device::Cpu).is_empty(), !here);
        assert_eq!(config_diff(&bf16, &auto, tch::Device::Cpu).is_empty(), here);
        assert!(config_diff(&f32, &auto, tch::Device::Cuda(0)).is_empty());
        assert_eq!(config_diff(&f32, &bf16, tch::Device::Cpu), vec!["sac.precision: \"f32\" -> \"bf16\"".to_string()]);
    }
}
