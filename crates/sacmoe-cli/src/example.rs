//! `sacmoe reproduce --example switching`: the paper's Example 2 (design §6.3). Trains pi_1 and
//! pi_2 on the single-mode workspaces of the perturbed bicycle and pi_opt in the mixed one
//! (`configs/examples/switching.toml`), composes pi_sw from pi_1 and pi_2 with the oracle mode
//! (the component trained on the mode closest to the one under the vehicle), evaluates all
//! four in the mixed workspace over the same runs, and writes the paper's Figure 3 (a)-(c):
//! `returns.png` (box plot), `trajectories.png`, `switching_trace.png`, with the numbers
//! behind them (`returns.csv`, `trajectories.csv`, `switching_trace.csv`, `switching.md`).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use anyhow::{bail, Context as _, Result};
use plotters::prelude::*;
use serde::Deserialize;

use sacmoe_agent::eval::eval_seed_base;
use sacmoe_agent::eval::evaluate_episodes;
use sacmoe_agent::run_folder;
use sacmoe_agent::sac::Sac;
use sacmoe_agent::switching::closest_mode;
use sacmoe_core::config::Config;
use sacmoe_core::logs::write_atomic;
use sacmoe_core::stats::MeanCi;
use sacmoe_core::Info;
use sacmoe_envs::bicycle::{GOAL, GOAL_RADIUS, MODE2_BAND, SIZE};

use crate::render::{draw_error, init_fonts, series_legend};
use crate::runner::ReproduceArgs;
use crate::runner::{
    finished, lock_out, pick_preset, read_base, run_order, run_tasks, run_train, slurm, spec_path, task_args,
    task_unit, train_steps, training_tasks, wall_s, Machine, Mode, Plan, Preset, Run, Todo,
};

/// The evaluation seed: every policy meets the same starts.
const EVAL_SEED: u64 = 0;
/// Trajectories per policy in `trajectories.png`.
const SHOWN: usize = 6;
const SW: &str = "pi_sw";

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ExampleSpec {
    title: String,
    base: String,
    eval_env: String,
    policy: Vec<PolicySpec>,
    preset: BTreeMap<String, Preset>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct PolicySpec {
    name: String,
    env: String,
    /// The mode this policy is pi_sw's component for (none: not a component).
    #[serde(default)]
    mode: Option<f64>,
}

/// One evaluated policy: every run's return, length and whether it reached the goal, and the
/// path (with pi_sw's component at every step) of each run.
struct Evaluated {
    returns: Vec<f64>,
    lengths: Vec<usize>,
    reached: Vec<bool>,
    paths: Vec<Vec<([f64; 2], usize)>>,
}

pub fn cmd_example(name: &str, a: &ReproduceArgs, mode: &Mode, on: Machine) -> Result<()> {
    let path = spec_path("examples", name);
    let text = match std::fs::read_to_string(&path) {
        Ok(text) => text,
        Err(_) if !name.ends_with(".toml") => {
            bail!("--example {name}: no such example (switching, or an example file: configs/examples/*.toml)")
        }
        Err(e) => return Err(e).with_context(|| format!("--example {name}: cannot read {}", path.display())),
    };
    let spec: ExampleSpec = toml::from_str(&text).with_context(|| format!("{}", path.display()))?;
    let preset = pick_preset(&spec.preset, &a.preset, &path)?;
    if preset.cells.is_some() {
        bail!(
            "{}: preset {} has `cells`, which only tables have (an example runs all its policies)",
            path.display(),
            a.preset
        );
    }
    let components: Vec<(usize, f64)> =
        spec.policy.iter().enumerate().filter_map(|(i, p)| p.mode.map(|m| (i, m))).collect();
    if components.len() < 2 {
        bail!("{}: pi_sw needs at least two policies with a `mode`", path.display());
    }
    crate::limits::seeds(a.seeds, a.seeds.saturating_mul(spec.policy.len() as u64))?;
    let base = read_base(&path, &spec.base)?;
    let configs: Vec<Config> = spec
        .policy
        .iter()
        .map(|p| {
            let mut sets = vec![
                "algo=\"sac\"".to_string(),
                format!("env.name={:?}", p.env),
                format!("train.steps={}", preset.steps),
            ];
            sets.extend(preset.set.iter().cloned());
            let cfg = base.with_overrides(&sets).with_context(|| format!("policy {}", p.name))?.validate()?;
            run_folder::make_env(&cfg).with_context(|| format!("policy {}", p.name))?;
            Ok(cfg)
        })
        .collect::<Result<_>>()?;
    let mut eval_cfg = configs[0].raw.clone();
    eval_cfg.env.name = spec.eval_env.clone();
    run_folder::make_env(&eval_cfg).with_context(|| format!("eval_env {}", spec.eval_env))?;
    let run_dir = |p: usize, seed: u64| a.out.join("runs").join(&spec.policy[p].name).join(format!("seed_{seed}"));
    let title = format!("--example {name} --preset {} --seeds {}", a.preset, a.seeds);
    let plan = || -> Result<Plan> {
        let mut runs = Vec::new();
        for seed in 0..a.seeds {
            for (p, cfg) in configs.iter().enumerate() {
                let dir = run_dir(p, seed);
                let todo = if finished(&dir, preset.steps)?.is_some() { Todo::Nothing } else { Todo::Train };
                let (unit, train_steps, algo) = (spec.policy[p].name.clone(), train_steps(cfg), cfg.algo.name());
                runs.push(Run { unit, seed, dir, train_steps, todo, algo });
            }
        }
        Ok(Plan {
            title: title.clone(),
            args: task_args("--example", &path, &a.preset, a.seeds, &a.out, &a.runner)?,
            out: a.out.clone(),
            runs,
            steps_per_s: preset.steps_per_s,
        })
    };
    match mode {
        Mode::Submit => return slurm::submit(&plan()?, &a.runner),
        Mode::Status => {
            if !slurm::status(&plan()?) {
                return Ok(());
            }
        }
        Mode::Task { unit, seed } => {
            let p = task_unit(spec.policy.iter().map(|q| q.name.as_str()), unit, *seed, a.seeds, &path)?;
            sacmoe_agent::device::set_threads(on.threads);
            let (dir, cfg, seed) = (run_dir(p, *seed), configs[p].clone(), *seed);
            return slurm::run_task(&run_dir(p, seed), Box::new(move |report| run_train(cfg, &dir, seed, &on, report)));
        }
        Mode::Local => {}
    }
    let _lock = lock_out(&a.out)?;

    // Trainings not finished yet (none after --status said all are done).
    let dirs = |p: usize, seed: u64| (run_dir(p, seed), format!("train {} seed {seed}", spec.policy[p].name));
    let (tasks, _) =
        training_tasks(&configs, &run_order(&[(0..configs.len()).collect()], a.seeds), preset.steps, on, &dirs, None)?;
    eprintln!(
        "reproduce {title}: {} policies x {} seeds, {} trainings to run, {} steps each",
        spec.policy.len(),
        a.seeds,
        tasks.len(),
        preset.steps
    );
    run_tasks(tasks, a.runner.jobs, on.threads)?;
    let mut walls = BTreeMap::new();
    for seed in 0..a.seeds {
        for p in 0..configs.len() {
            if let Some(w) = wall_s(&run_dir(p, seed), preset.steps)? {
                walls.insert((p, seed), w);
            }
        }
    }
    let device = on.device;

    // Every policy and pi_sw in the mixed workspace, the same starts for all.
    let mut names: Vec<String> = spec.policy.iter().map(|p| p.name.clone()).collect();
    names.push(SW.into());
    let mut results: Vec<Vec<Evaluated>> = Vec::new(); // [seed][policy]
    for seed in 0..a.seeds {
        let agents: Vec<Sac> = (0..spec.policy.len())
            .map(|p| run_folder::load_agent(&run_dir(p, seed), device).map(|(_, sac, _)| sac))
            .collect::<Result<_, _>>()?;
        results.push(evaluate_in_workspace(&agents, &eval_cfg, &components, preset.eval_episodes)?);
    }

    let md = write_outputs(&a.out, &spec, &names, &results, &walls, &preset, a.seeds, &components)?;
    println!("{md}");
    eprintln!(
        "wrote {} (switching.md, returns.csv/png, trajectories.csv/png, switching_trace.csv/png)",
        a.out.display()
    );
    Ok(())
}

/// Every policy of `agents`, then pi_sw over `components` ((policy, mode) pairs: the policy
/// trained on the mode nearest the oracle's), in the mixed workspace of `eval_cfg`: the same
/// `episodes` starts for all, each episode's returns, lengths, goals and paths.
fn evaluate_in_workspace(
    agents: &[Sac],
    eval_cfg: &sacmoe_core::config::RawConfig,
    components: &[(usize, f64)],
    episodes: usize,
) -> Result<Vec<Evaluated>> {
    let mut row = Vec::new();
    for p in 0..=agents.len() {
        let mut env = run_folder::make_env(eval_cfg)?;
        let mut steps: Vec<([f64; 2], usize)> = Vec::new();
        let mut policy = |obs: &[f32], info: &Info| {
            let pos = [f64::from(obs[0]) * SIZE, f64::from(obs[1]) * SIZE];
            let (agent, component) = if p < agents.len() {
                (p, 0)
            } else {
                let c = closest_mode(components.iter().map(|c| c.1), info.mode.unwrap_or(f64::NAN));
                (components[c].0, c)
            };
            steps.push((pos, component));
            agents[agent].act(obs, None)
        };
        let eps = evaluate_episodes(&mut *env, &mut policy, episodes, eval_seed_base(EVAL_SEED), None)?;
        let mut paths = Vec::new();
        let mut at = 0;
        for e in &eps {
            paths.push(steps[at..at + e.len].to_vec());
            at += e.len;
        }
        row.push(Evaluated {
            returns: eps.iter().map(|e| e.ret).collect(),
            lengths: eps.iter().map(|e| e.len).collect(),
            reached: eps.iter().map(|e| e.metrics.iter().any(|(k, v)| k == "reached" && *v > 0.5)).collect(),
            paths,
        });
    }
    Ok(row)
}

/// The example's files in `out`: returns.csv / .png, switching.md (returned), the
/// trajectories of pi_sw and pi_opt, and pi_sw's worst run of seed 0 with its switches.
#[allow(clippy::too_many_arguments)]
fn write_outputs(
    out: &Path,
    spec: &ExampleSpec,
    names: &[String],
    results: &[Vec<Evaluated>],
    walls: &BTreeMap<(usize, u64), f64>,
    preset: &Preset,
    seeds: u64,
    components: &[(usize, f64)],
) -> Result<String> {
    write_returns_csv(&out.join("returns.csv"), names, results)?;
    let md = summary(&spec.title, names, &spec.policy, results, walls, preset, seeds);
    write_atomic(&out.join("switching.md"), md.as_bytes())?;
    box_plot(&out.join("returns.png"), names, results)?;
    let sw = names.len() - 1;
    let opt = spec.policy.iter().position(|p| p.mode.is_none()).unwrap_or(0);
    trajectories(&out.join("trajectories.png"), &out.join("trajectories.csv"), names, &results[0], &[sw, opt])?;
    let worst = (0..results[0][sw].returns.len())
        .min_by(|&i, &j| results[0][sw].returns[i].total_cmp(&results[0][sw].returns[j]))
        .unwrap_or(0);
    let labels: Vec<String> = components.iter().map(|&(i, m)| format!("{} (mode {m})", spec.policy[i].name)).collect();
    switching_trace(
        &out.join("switching_trace.png"),
        &out.join("switching_trace.csv"),
        &results[0][sw].paths[worst],
        &labels,
        worst,
        results[0][sw].returns[worst],
    )?;
    Ok(md)
}

fn all_returns(results: &[Vec<Evaluated>], p: usize) -> Vec<f64> {
    results.iter().flat_map(|row| row[p].returns.iter().copied()).collect()
}

fn write_returns_csv(path: &Path, names: &[String], results: &[Vec<Evaluated>]) -> Result<()> {
    let mut s = String::from("policy,seed,run,return,length,reached\n");
    for (seed, row) in results.iter().enumerate() {
        for (p, e) in row.iter().enumerate() {
            for i in 0..e.returns.len() {
                let _ =
                    writeln!(s, "{},{seed},{i},{},{},{}", names[p], e.returns[i], e.lengths[i], u8::from(e.reached[i]));
            }
        }
    }
    write_atomic(path, s.as_bytes()).with_context(|| format!("writing {}", path.display()))
}

fn summary(
    title: &str,
    names: &[String],
    policies: &[PolicySpec],
    results: &[Vec<Evaluated>],
    walls: &BTreeMap<(usize, u64), f64>,
    preset: &Preset,
    seeds: u64,
) -> String {
    let runs = results.first().map_or(0, |r| r[0].returns.len());
    let mut s = format!(
        "### {title}\n\n{} training steps per policy, {seeds} seed(s), {runs} runs per seed in the mixed workspace (the \
         same starts for every policy). Return: mean over all runs ± 95% CI over the seeds' means; median over all runs.\n\n\
         | policy | trained in | return | median | per-seed means | goal reached | steps | train wall time |\n\
         |---|---|---|---|---|---|---|---|\n",
        preset.steps
    );
    for (p, name) in names.iter().enumerate() {
        let seed_means: Vec<f64> =
            results.iter().map(|row| row[p].returns.iter().sum::<f64>() / row[p].returns.len().max(1) as f64).collect();
        let m = MeanCi::of(&seed_means);
        let all = all_returns(results, p);
        let reached =
            results.iter().flat_map(|r| r[p].reached.iter()).filter(|&&b| b).count() as f64 / all.len().max(1) as f64;
        let steps = results.iter().flat_map(|r| r[p].lengths.iter()).sum::<usize>() as f64 / all.len().max(1) as f64;
        let trained = policies.get(p).map_or_else(
            || {
                let parts: Vec<&str> = policies.iter().filter(|q| q.mode.is_some()).map(|q| q.name.as_str()).collect();
                format!("({}, by the oracle mode)", parts.join(" / "))
            },
            |q| q.env.clone(),
        );
        let wall: Vec<f64> = (0..seeds).filter_map(|s| walls.get(&(p, s)).copied()).collect();
        let wall =
            if wall.is_empty() { "-".into() } else { format!("{:.0} s", wall.iter().sum::<f64>() / wall.len() as f64) };
        let ci = if m.ci95.is_nan() { String::new() } else { format!(" ± {:.2}", m.ci95) };
        let per_seed = seed_means.iter().map(|v| format!("{v:.2}")).collect::<Vec<_>>().join(", ");
        let _ = writeln!(
            s,
            "| {name} | {trained} | {:.2}{ci} | {:.2} | {per_seed} | {:.0}% | {steps:.0} | {wall} |",
            m.mean,
            BoxStats::of(&all).median,
            100.0 * reached
        );
    }
    let mean = |p: usize| {
        let v = all_returns(results, p);
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    let (sw, first) = (names.len() - 1, policies.iter().position(|q| q.mode.is_some()).unwrap_or(0));
    let verdict = if mean(sw) < mean(first) { "holds" } else { "does not hold" };
    let _ = writeln!(
        s,
        "\nThe paper's claim \"pi_sw scores below {}\" {verdict} here: {:.2} vs {:.2} (mean over all runs).",
        names[first],
        mean(sw),
        mean(first)
    );
    s
}

/// pi_1 blue, pi_2 orange, pi_opt purple, pi_sw black: none of them the workspace's red or green.
fn policy_color(p: usize) -> RGBColor {
    [RGBColor(31, 119, 180), RGBColor(230, 120, 0), RGBColor(130, 60, 180), RGBColor(20, 20, 20)][p % 4]
}

/// Tukey's box: quartiles (linear interpolation, as numpy's default), whiskers at the most
/// extreme values within 1.5 IQR of the box, the points beyond them, and the mean.
struct BoxStats {
    q1: f64,
    median: f64,
    q3: f64,
    whiskers: (f64, f64),
    outliers: Vec<f64>,
    mean: f64,
}

impl BoxStats {
    fn of(values: &[f64]) -> Self {
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        if v.is_empty() {
            let nan = f64::NAN;
            return Self { q1: nan, median: nan, q3: nan, whiskers: (nan, nan), outliers: Vec::new(), mean: nan };
        }
        let q = |p: f64| {
            let x = p * (v.len() - 1) as f64;
            let (i, f) = (x.floor() as usize, x - x.floor());
            v[i] + f * (v[(i + 1).min(v.len() - 1)] - v[i])
        };
        let (q1, median, q3) = (q(0.25), q(0.5), q(0.75));
        let (lo, hi) = (q1 - 1.5 * (q3 - q1), q3 + 1.5 * (q3 - q1));
        let inside: Vec<f64> = v.iter().copied().filter(|x| (lo..=hi).contains(x)).collect();
        Self {
            q1,
            median,
            q3,
            whiskers: (inside.first().copied().unwrap_or(q1), inside.last().copied().unwrap_or(q3)),
            outliers: v.iter().copied().filter(|x| !(lo..=hi).contains(x)).collect(),
            mean: v.iter().sum::<f64>() / v.len() as f64,
        }
    }
}

fn box_plot(out: &Path, names: &[String], results: &[Vec<Evaluated>]) -> Result<()> {
    init_fonts();
    let data: Vec<Vec<f64>> = (0..names.len()).map(|p| all_returns(results, p)).collect();
    let (lo, hi) = data.iter().flatten().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        bail!("no returns to plot");
    }
    let pad = ((hi - lo) * 0.08).max(0.1);
    let err = draw_error(out);
    let root = BitMapBackend::new(out, (760, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let n = names.len() as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("Returns in the mixed workspace ({} runs each)", data[0].len()), ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5..n - 0.5, (lo - pad)..(hi + pad))
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(names.len())
        .x_label_formatter(&|x| crate::render::index_label(names, *x))
        .y_desc("episode return")
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(err)?;
    for (p, d) in data.iter().enumerate() {
        let b = BoxStats::of(d);
        let (x, w) = (p as f64, 0.3);
        let style = policy_color(p).stroke_width(2);
        let line = |pts: Vec<(f64, f64)>| PathElement::new(pts, style);
        chart
            .draw_series([
                line(vec![(x - w, b.q1), (x + w, b.q1), (x + w, b.q3), (x - w, b.q3), (x - w, b.q1)]),
                line(vec![(x - w, b.median), (x + w, b.median)]),
                line(vec![(x, b.q3), (x, b.whiskers.1)]),
                line(vec![(x, b.q1), (x, b.whiskers.0)]),
                line(vec![(x - w / 2.0, b.whiskers.1), (x + w / 2.0, b.whiskers.1)]),
                line(vec![(x - w / 2.0, b.whiskers.0), (x + w / 2.0, b.whiskers.0)]),
            ])
            .map_err(err)?;
        chart.draw_series(b.outliers.iter().map(|&y| Circle::new((x, y), 2, policy_color(p).mix(0.5)))).map_err(err)?;
        chart.draw_series(std::iter::once(Cross::new((x, b.mean), 6, BLACK.stroke_width(2)))).map_err(err)?;
    }
    chart
        .draw_series(std::iter::once(Text::new(
            "box: quartiles and median; whiskers: 1.5 IQR; x: mean",
            (-0.45, lo - pad * 0.4),
            ("sans-serif", 13),
        )))
        .map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}

/// Draws the workspace: mode 1 (mu = 0) red, mode 2 (mu = 6) green, the goal.
fn workspace_chart<'a, DB: DrawingBackend + 'a>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    caption: &str,
) -> Result<crate::render::Chart<'a, DB>>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("drawing failed: {e}");
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(40)
        .build_cartesian_2d(0.0..SIZE, 0.0..SIZE)
        .map_err(e)?;
    chart.configure_mesh().x_desc("x (m)").y_desc("y (m)").label_style(("sans-serif", 13)).draw().map_err(e)?;
    let mode1 = RGBColor(248, 215, 215);
    let mode2 = RGBColor(210, 240, 210);
    chart
        .draw_series([
            Rectangle::new([(0.0, 0.0), (MODE2_BAND.0, SIZE)], mode1.filled()),
            Rectangle::new([(MODE2_BAND.0, 0.0), (MODE2_BAND.1, SIZE)], mode2.filled()),
            Rectangle::new([(MODE2_BAND.1, 0.0), (SIZE, SIZE)], mode1.filled()),
        ])
        .map_err(e)?;
    let circle: Vec<(f64, f64)> = (0..=48)
        .map(|k| {
            let t = k as f64 / 48.0 * std::f64::consts::TAU;
            (GOAL[0] + GOAL_RADIUS * t.cos(), GOAL[1] + GOAL_RADIUS * t.sin())
        })
        .collect();
    chart.draw_series(std::iter::once(PathElement::new(circle, BLACK.stroke_width(2)))).map_err(e)?;
    chart
        .draw_series(std::iter::once(Text::new("goal", (GOAL[0] - 0.35, GOAL[1] + 0.8), ("sans-serif", 14))))
        .map_err(e)?;
    for (x, label) in [(1.2, "mode 1 (mu = 0)"), (MODE2_BAND.0 + 0.2, "mode 2 (mu = 6)")] {
        chart.draw_series(std::iter::once(Text::new(label, (x, SIZE - 0.3), ("sans-serif", 13)))).map_err(e)?;
    }
    Ok(chart)
}

fn trajectories(out: &Path, csv: &Path, names: &[String], row: &[Evaluated], shown: &[usize]) -> Result<()> {
    init_fonts();
    let mut s = String::from("policy,run,step,x,y,component\n");
    let err = draw_error(out);
    let root = BitMapBackend::new(out, (640, 660)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let mut chart = workspace_chart(&root, "Trajectories in the mixed workspace (seed 0)")?;
    for &p in shown {
        let color = policy_color(p);
        for (run, path) in row[p].paths.iter().take(SHOWN).enumerate() {
            for (step, (q, c)) in path.iter().enumerate() {
                let _ = writeln!(s, "{},{run},{step},{},{},{c}", names[p], q[0], q[1]);
            }
            let line =
                PathElement::new(path.iter().map(|(q, _)| (q[0], q[1])).collect::<Vec<_>>(), color.stroke_width(2));
            let drawn = chart.draw_series(std::iter::once(line)).map_err(err)?;
            if run == 0 {
                drawn
                    .label(names[p].clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
            }
        }
    }
    series_legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    root.present().map_err(err)?;
    write_atomic(csv, s.as_bytes()).with_context(|| format!("writing {}", csv.display()))
}

fn switching_trace(
    out: &Path,
    csv: &Path,
    path: &[([f64; 2], usize)],
    labels: &[String],
    run: usize,
    ret: f64,
) -> Result<()> {
    init_fonts();
    let mut s = String::from("step,x,y,component\n");
    for (t, (q, c)) in path.iter().enumerate() {
        let _ = writeln!(s, "{t},{},{},{}", q[0], q[1], labels[*c]);
    }
    write_atomic(csv, s.as_bytes()).with_context(|| format!("writing {}", csv.display()))?;
    let err = draw_error(out);
    let root = BitMapBackend::new(out, (1100, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (left, right) = root.split_horizontally(560);
    let mut chart = workspace_chart(&left, &format!("pi_sw, its worst run (run {run}, return {ret:.2})"))?;
    let switches = path.windows(2).filter(|w| w[0].1 != w[1].1).count();
    for (c, label) in labels.iter().enumerate() {
        let color = policy_color(c);
        chart
            .draw_series(path.iter().filter(|p| p.1 == c).map(|(q, _)| Circle::new((q[0], q[1]), 3, color.filled())))
            .map_err(err)?
            .label(label.clone())
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, color.filled()));
    }
    series_legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    let n = path.len().max(2) as f64;
    let mut trace = ChartBuilder::on(&right)
        .caption(format!("Component used along the run ({switches} switches)"), ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(120)
        .build_cartesian_2d(0.0..n, -0.5..(labels.len() as f64 - 0.5))
        .map_err(err)?;
    trace
        .configure_mesh()
        .x_desc("step (0.1 s)")
        .y_labels(labels.len())
        .y_label_formatter(&|v| crate::render::index_label(labels, *v))
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(err)?;
    let steps: Vec<(f64, f64)> =
        path.iter().enumerate().flat_map(|(t, (_, c))| [(t as f64, *c as f64), (t as f64 + 1.0, *c as f64)]).collect();
    trace.draw_series(std::iter::once(PathElement::new(steps, BLACK.stroke_width(2)))).map_err(err)?;
    root.present().map_err(err)?;
    Ok(())
}
