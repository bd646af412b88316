//! `sacmoe`: train, evaluate and check environments from the command line. A thin layer over
//! the library crates; every error is printed as its chain and exits with code 2.

mod analyze;
mod bench;
#[cfg(test)]
mod docs_tests;
mod example;
mod limits;
mod plot;
mod probe;
mod race;
mod reproduce;
mod runner;
mod serve;
mod shared;
#[cfg(feature = "mujoco")]
mod walker_traces;

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use sacmoe_render as render;

use sacmoe_agent::device::{parse_device, set_threads};
use sacmoe_agent::run_eval::eval_run;
use sacmoe_agent::run_folder;
use sacmoe_agent::switching;
use sacmoe_agent::train::{self, Progress, RunOptions};
use sacmoe_core::check::{all_passed, check_env, Outcome};
use sacmoe_core::config::Algo;
use sacmoe_core::ResetOptions;
use shared::{command_line, error_message, load_config};

#[derive(Parser)]
#[command(name = "sacmoe", version, about = "SAC and SAC-MoE for hybrid dynamical systems with latent modes")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The quick start (a few minutes): SAC-MoE on Track 1 with curriculum C over the training
    /// contexts, evaluated on unseen contexts (track1-eval:LMH), and a picture of a lap.
    Demo {
        #[arg(long, default_value_t = 6000)]
        steps: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Run folder (default: the first free runs/demo-N).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Evaluation episodes on the unseen contexts.
        #[arg(long, default_value_t = 20)]
        episodes: usize,
    },
    /// Train an agent; writes a run folder (config, logs, checkpoint).
    Train(TrainArgs),
    /// Evaluate a trained run with deterministic actions.
    Eval(EvalArgs),
    /// Check that an environment keeps the API's promises (spaces, seeding, reward terms, limits).
    CheckEnv {
        /// Environment name (pendulum, identity, racetrack-track1, racetrack-track2, bicycle, bicycle-mode1, bicycle-mode2, walker2d with MuJoCo).
        #[arg(long)]
        env: String,
    },
    /// Benchmark training speed (and, with --peers, stable-baselines3's in the same run).
    Bench(bench::BenchArgs),
    /// Drive the racetrack with the reference driver (pure pursuit, speeds planned for an
    /// assumed friction) over a context set; laps, lap time, crash rate with 95% CIs.
    Drive(race::DriveArgs),
    /// Draw a racetrack, its friction regions and one episode's trajectory (PNG, and a GIF
    /// with --gif), driven by the reference driver or trained policies; or, with --env
    /// walker2d, policies' torso-angle traces over an episode.
    Render(shared::RenderArgs),
    /// Environment steps per second of the racetrack in each observation mode, or of walker2d
    /// (and, with --peers, highway-env's racetrack-v0 or Gymnasium's Walker2d-v5 in the same run).
    BenchEnv(race::BenchEnvArgs),
    /// Train and evaluate every cell of one of the paper's tables (configs/tables/) and write
    /// it as Markdown and CSV (and every run's numbers, tableN-seeds.csv), or run one of its
    /// examples (--example switching: Figure 3),
    /// here or as a Slurm job array (--slurm, then --status); rerun the same command to
    /// continue after an interruption.
    Reproduce(runner::ReproduceArgs),
    /// Learning curves of runs (mean and 95% CI over seed_* folders) from progress.csv or
    /// eval.csv, as PNG and CSV.
    Plot(plot::PlotArgs),
    /// Router analysis of a SAC-MoE run (racetrack or Walker2d): expert activations per
    /// friction counted four ways beside the untrained network's, probes of the friction,
    /// traces, on the racetrack the trajectory coloured by the dominant expert (PNG and CSV).
    Analyze(analyze::AnalyzeArgs),
    /// Serve one environment over a JSON line protocol on stdin/stdout (the bridge that
    /// experiments/sacmoe_bridge.py wraps as a Gymnasium environment for stable-baselines3).
    ServeEnv(serve::ServeEnvArgs),
}

#[derive(clap::Args)]
struct TrainArgs {
    /// Environment name (pendulum, racetrack-track1, bicycle, ...: see check-env --help); overrides env.name of the config.
    #[arg(long)]
    env: Option<String>,
    /// Algorithm (sac, sac-moe, sac-uptrue, sac-sm, sac-sw); overrides algo of the config.
    #[arg(long)]
    algo: Option<String>,
    /// TOML config file; every key is optional (see configs/).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override a config key, e.g. --set sac.gamma=0.98 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Total environment steps (train.steps).
    #[arg(long)]
    steps: Option<usize>,
    /// Run seed: every random stream is derived from it (default 0; a resumed run keeps its own).
    #[arg(long, conflicts_with = "resume")]
    seed: Option<u64>,
    /// Run folder to create.
    #[arg(long, required_unless_present = "resume")]
    out: Option<PathBuf>,
    /// Number format of the update's matrix products: auto (the default: bf16 on a CPU with
    /// AMX-BF16 or AVX512-BF16, f32 elsewhere), f32, or bf16 (f32 accumulation; needs such a
    /// CPU, or a GPU); sets sac.precision. Actions are taken in f32 either way.
    #[arg(long, value_parser = ["auto", "f32", "bf16"])]
    precision: Option<String>,
    /// Continue the run in this folder from its checkpoint (to --steps, or its configured total).
    #[arg(long, conflicts_with_all = ["env", "algo", "config", "sets", "out", "precision"])]
    resume: Option<PathBuf>,
    /// cpu, cuda or cuda:N.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// libtorch threads (results are bit-identical for a given count).
    #[arg(long, default_value_t = 1)]
    threads: usize,
}

#[derive(clap::Args)]
struct EvalArgs {
    /// Run folder written by `sacmoe train`.
    #[arg(long)]
    run: PathBuf,
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Evaluate on this context set (track1-eval:LM, track2-eval:LMH, track1-train, uniform:0.3,
    /// a layout .toml); episode i meets the same context for every policy.
    #[arg(long)]
    contexts: Option<String>,
    /// Evaluate on this environment instead of the run's (e.g. racetrack-track2 for a policy
    /// trained on Track 1).
    #[arg(long)]
    env: Option<String>,
    /// Print one JSON object: mean_return, std_return, mean_length, then return, length and
    /// every metric (laps, lap_time, crashed, ...) as {mean, ci95, n}, and per_episode.
    #[arg(long)]
    json: bool,
    /// Evaluation seed (episode i starts from a seed derived from it, the same for every policy).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value = "cpu")]
    device: String,
}

/// Keeps freed memory in the process for reuse instead of handing it back to the OS: a gradient
/// step frees and reallocates hundreds of activation buffers, and glibc's defaults return
/// large ones (mmap, heap trimming), so every step page-faults them in again. About 3% of a
/// SAC-MoE update at the default sizes; numerics unchanged. The cost is that the resident size
/// stays at its peak.
fn keep_freed_memory() {
    // SAFETY: mallopt only sets allocator parameters; called first thing in main, before any
    // thread exists.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 256 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TOP_PAD, 64 << 20);
    }
}

fn main() -> ExitCode {
    // Die quietly on a closed pipe (`sacmoe drive | head`) as Unix tools do, instead of
    // panicking inside println!.
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    #[cfg(unix)]
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    keep_freed_memory();
    let cli = Cli::parse();
    let reproducing = matches!(cli.command, Command::Reproduce(_));
    if let Err(e) = sacmoe_core::interrupt::install() {
        eprintln!("sacmoe: warning: cannot install the signal handlers ({e}); Ctrl-C will stop without a checkpoint");
    }
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            let message = error_message(&e);
            if let Some(runner::Stop { signal, dir, .. }) = runner::stop_of(&e) {
                // An evaluation alone (eval, drive, analyze) has nothing to continue.
                let hint = match dir {
                    Some(dir) if !reproducing => format!("; continue with `sacmoe train --resume {dir}`"),
                    None if !reproducing => String::new(),
                    _ => "; rerun the same command to continue".to_string(),
                };
                eprintln!("sacmoe: {message}{hint}");
                return ExitCode::from((128 + signal).clamp(0, 255) as u8);
            }
            eprintln!("sacmoe: error: {message}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Demo { steps, seed, out, episodes } => cmd_demo(steps, seed, out, episodes),
        Command::Train(args) => cmd_train(args),
        Command::Eval(args) => cmd_eval(args),
        Command::CheckEnv { env } => cmd_check_env(&env),
        Command::Bench(args) => bench::run(args),
        Command::Drive(args) => race::cmd_drive(args).map(|()| ExitCode::SUCCESS),
        Command::Render(args) => race::cmd_render(args).map(|()| ExitCode::SUCCESS),
        Command::BenchEnv(args) => race::cmd_bench_env(args).map(|()| ExitCode::SUCCESS),
        Command::Reproduce(args) => reproduce::cmd_reproduce(args).map(|()| ExitCode::SUCCESS),
        Command::Plot(args) => plot::cmd_plot(args).map(|()| ExitCode::SUCCESS),
        Command::Analyze(args) => analyze::cmd_analyze(args).map(|()| ExitCode::SUCCESS),
        Command::ServeEnv(args) => serve::cmd_serve_env(args).map(|()| ExitCode::SUCCESS),
    }
}

fn progress_bar(total: usize) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} steps  {msg}  eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar
}

fn cmd_train(args: TrainArgs) -> Result<ExitCode> {
    let device = parse_device(&args.device)?;
    limits::parallel("--threads", args.threads)?;
    let bar_cell: BarCell = std::cell::RefCell::new(None);
    let result = train_with_bar(args, device, &bar_cell);
    if let Some((bar, _, _)) = bar_cell.borrow_mut().take() {
        bar.finish_and_clear();
    }
    for summary in &result? {
        let ev = summary.final_eval.as_ref();
        eprintln!(
            "trained {} steps ({} episodes) in {:.1} s ({:.0} steps/s); final evaluation: mean return {}",
            summary.steps,
            summary.episodes,
            summary.elapsed_s,
            summary.steps as f64 / summary.elapsed_s.max(1e-9),
            ev.map(|e| format!("{:.2} +- {:.2}", e.mean_return, e.std_return)).unwrap_or_else(|| "n/a".into())
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// The progress bar of `train`, created at the first report (it knows the total then).
type BarCell = std::cell::RefCell<Option<(ProgressBar, std::time::Instant, usize)>>;

fn train_with_bar(args: TrainArgs, device: tch::Device, bar_cell: &BarCell) -> Result<Vec<train::TrainSummary>> {
    let mut on_progress = |p: Progress| {
        let mut cell = bar_cell.borrow_mut();
        let (bar, start, first) =
            cell.get_or_insert_with(|| (progress_bar(p.total), std::time::Instant::now(), p.step));
        bar.set_position(p.step as u64);
        let rate = (p.step - *first) as f64 / start.elapsed().as_secs_f64().max(1e-9);
        let ret = p.recent_return.map(|r| format!("  ep_rew_mean {r:.1}")).unwrap_or_default();
        bar.set_message(format!("{rate:.0} steps/s{ret}"));
    };
    // SAC-Sw trains one SAC per single-mode context into member folders.
    let mut sw_progress = |i: usize, n: usize, p: Progress| {
        on_progress(Progress {
            step: i * p.total + p.step,
            total: n * p.total,
            recent_return: p.recent_return,
            episodes: p.episodes,
        })
    };
    if let Some(run) = args.resume {
        let opts =
            RunOptions { out: run.clone(), seed: 0, device, threads: args.threads, command_line: command_line() };
        let resumed = if switching::sw_config(&run).is_some() {
            switching::resume_sw(opts, args.steps, &mut sw_progress)
        } else {
            if run_folder::restartable(&run) && sacmoe_core::runlock::RunLock::holder(&run).is_none() {
                eprintln!(
                    "sacmoe: {} was stopped before its first checkpoint: restarting it from step 0 with its own config and seed",
                    run.display()
                );
            }
            train::resume(opts, args.steps, &mut on_progress).map(|s| vec![s])
        };
        return resumed.with_context(|| format!("resuming {}", run.display()));
    }
    let out = args.out.clone().context("--out is required")?;
    let cfg = build_config(&args)?;
    for warning in cfg.unused_keys() {
        eprintln!("sacmoe: warning: {warning}");
    }
    let seed = args.seed.unwrap_or(0);
    let opts = RunOptions { out, seed, device, threads: args.threads, command_line: command_line() };
    // Both check the config before they create the run folder.
    Ok(if cfg.algo == Algo::SacSw {
        switching::train_sw(cfg, opts, &mut sw_progress)?
    } else {
        vec![train::train(cfg, opts, &mut on_progress)?]
    })
}

/// The config of a `train` command line: the file (or the defaults), then --env, --algo,
/// --steps and every --set, validated.
fn build_config(args: &TrainArgs) -> Result<sacmoe_core::config::Config> {
    let mut sets = Vec::new();
    if let Some(env) = &args.env {
        sets.push(format!("env.name={env:?}"));
    }
    if let Some(algo) = &args.algo {
        sets.push(format!("algo={algo:?}"));
    }
    if let Some(steps) = args.steps {
        sets.push(format!("train.steps={steps}"));
    }
    if let Some(precision) = &args.precision {
        sets.push(format!("sac.precision={precision:?}"));
    }
    sets.extend(args.sets.iter().cloned());
    load_config(args.config.as_deref(), &sets)
}

fn cmd_demo(steps: usize, seed: u64, out: Option<PathBuf>, episodes: usize) -> Result<ExitCode> {
    limits::episodes("--episodes", episodes)?;
    let out = out.unwrap_or_else(|| {
        (1..)
            .map(|k| PathBuf::from(format!("runs/demo-{k}")))
            .find(|p| !p.exists())
            .unwrap_or_else(|| "runs/demo".into())
    });
    let unseen = "track1-eval:LMH";
    eprintln!(
        "demo: training SAC-MoE on racetrack-track1 for {steps} steps (curriculum C over the 9 training contexts, \
         state observation) into {}",
        out.display()
    );
    cmd_train(TrainArgs {
        env: Some("racetrack-track1".into()),
        algo: Some("sac-moe".into()),
        config: None,
        sets: vec![
            "env.racetrack.observation=\"state\"".into(),
            "train.curriculum=\"C\"".into(),
            "train.eval_every=0".into(),
        ],
        steps: Some(steps),
        seed: Some(seed),
        out: Some(out.clone()),
        precision: None,
        resume: None,
        device: "cpu".into(),
        threads: 1,
    })?;
    eprintln!("demo: evaluating {episodes} episodes on unseen contexts ({unseen}) with deterministic actions");
    cmd_eval(EvalArgs {
        run: out.clone(),
        episodes,
        contexts: Some(unseen.into()),
        env: None,
        json: false,
        seed: 0,
        device: "cpu".into(),
    })?;
    let png = out.join("track1-eval-LMH.png");
    race::cmd_render(shared::RenderArgs {
        env: "racetrack-track1".into(),
        context: Some(unseen.into()),
        policy: vec![out.clone()],
        assumed_mu: vec![],
        seed: 0,
        episode: 0,
        out: png.clone(),
        gif: None,
    })?;
    eprintln!(
        "demo: trajectory of evaluation episode 0 in {}; logs in {1}/progress.csv, monitor.csv, eval.csv; \
         continue with `./sacmoe train --resume {1} --steps 30000`",
        png.display(),
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn cmd_eval(args: EvalArgs) -> Result<ExitCode> {
    let device = parse_device(&args.device)?;
    limits::episodes("--episodes", args.episodes)?;
    set_threads(1);
    let res = eval_run(&args.run, args.env.as_deref(), args.contexts.as_deref(), args.episodes, args.seed, device)?;
    if args.json {
        println!("{}", serde_json::to_string(&res)?);
    } else {
        let on = res.contexts.as_ref().map(|c| format!(" on {c}")).unwrap_or_default();
        println!(
            "{}: {} episodes{on}, mean return {:.2} +- {:.2}, mean length {:.1}",
            args.run.display(),
            args.episodes,
            res.mean_return,
            res.std_return,
            res.mean_length
        );
        if res.metrics.contains_key("laps") {
            println!("  {}   (mean ± 95% CI)", race::RaceSummary::of(&res).line());
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn cmd_check_env(name: &str) -> Result<ExitCode> {
    sacmoe_envs::make(name, None)?;
    let make = || sacmoe_envs::make(name, None).expect("checked above");
    let checks = check_env(&make, &ResetOptions::default());
    for c in &checks {
        match &c.outcome {
            Outcome::Pass => println!("pass  {}", c.name),
            Outcome::Skip(why) => println!("skip  {} ({why})", c.name),
            Outcome::Fail(why) => println!("FAIL  {}: {why}", c.name),
        }
    }
    let ok = all_passed(&checks);
    println!("{name}: {}", if ok { "all checks passed" } else { "some checks failed" });
    Ok(if ok { ExitCode::SUCCESS } else { ExitCode::from(1) })
}
