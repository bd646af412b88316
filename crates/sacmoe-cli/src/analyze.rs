//! `sacmoe analyze --run DIR --contexts SET --out FIGDIR`: the router analysis of a SAC-MoE
//! racetrack or Walker2d run (SPEC §7, P3). Rolls the policy out over the context set (deterministic
//! actions, the evaluation episodes every policy meets) and writes, with the numbers behind
//! each figure as CSV: (a) the fraction of token activations per expert for each friction
//! value under the car (`expert_activation.png/.csv`, fractions sum to 1 per friction), (b) a
//! t-SNE of the visited observations coloured by friction and by dominant expert
//! (`tsne.png/.csv`), (c) per-step traces of friction and two signals (racetrack: lateral
//! offset and speed; Walker2d: torso angle and forward velocity) (`traces.png/.csv`), (d) on
//! the racetrack, the first episode's trajectory coloured by the dominant expert
//! (`trajectory_experts.png`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _, Result};
use plotters::prelude::*;

use sacmoe_agent::device::set_threads;
use sacmoe_agent::train::{eval_seed_base, load_agent};
use sacmoe_core::stats::{js_divergence_bits, mutual_information_bits, MeanCi};
use sacmoe_core::Env;
use sacmoe_envs::racetrack::driver::run_episode;
use sacmoe_envs::racetrack::Racetrack;

use crate::render::{draw_error, init_fonts, series_legend, track_png, Trace};

#[derive(clap::Args)]
pub struct AnalyzeArgs {
    /// A SAC-MoE run folder; repeat for several (the seeds of a cell): each gets its figures in
    /// OUT/<run>/, and OUT/specialisation.csv has every run's numbers and their mean ± 95% CI.
    #[arg(long, required = true)]
    run: Vec<PathBuf>,
    /// Context set to roll out over (see `drive --help`); default: the run's own.
    #[arg(long)]
    contexts: Option<String>,
    /// Environment (default: the run's).
    #[arg(long)]
    env: Option<String>,
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// Evaluation seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Folder for the figures and CSV files.
    #[arg(long)]
    out: PathBuf,
    /// Visited states embedded by the t-SNE (evenly spaced over the rollouts; exact t-SNE,
    /// quadratic in this number).
    #[arg(long, default_value_t = 800)]
    tsne_points: usize,
    /// Episodes drawn in traces.png (traces.csv has them all).
    #[arg(long, default_value_t = 4)]
    trace_episodes: usize,
}

/// One step of a rollout: the observation acted on, the friction under the car (the torso),
/// the two traced signals, the car's position.
struct Visit {
    episode: usize,
    step: usize,
    obs: Vec<f32>,
    mu: f64,
    signals: [f64; 2],
    pos: [f64; 2],
}

/// The traced signals: plot axis titles and CSV column names.
struct Signals {
    axes: [&'static str; 3],
    columns: [&'static str; 2],
}

const RACETRACK_SIGNALS: Signals = Signals {
    axes: ["friction under the car", "lateral offset (m)", "speed (m/s)"],
    columns: ["lateral_offset_m", "speed_mps"],
};
#[cfg(feature = "mujoco")]
const WALKER_SIGNALS: Signals = Signals {
    axes: ["friction under the torso", "torso angle (rad)", "forward velocity (m/s)"],
    columns: ["torso_angle_rad", "forward_velocity_mps"],
};

/// The Walker2d rollouts: deterministic actions on the evaluation contexts of `contexts` (the
/// run's own set when `None`), each episode to its end.
#[cfg(feature = "mujoco")]
fn walker_rollouts(
    run: &std::path::Path,
    cfg: &sacmoe_core::config::Config,
    sac: &sacmoe_agent::sac::Sac,
    contexts: Option<&str>,
    episodes: usize,
    base: u64,
) -> Result<(Vec<Visit>, sacmoe_envs::contexts::ContextSet)> {
    use sacmoe_core::ResetOptions;
    let mut opts = cfg.env.walker2d.clone();
    if let Some(c) = contexts {
        opts.contexts = c.to_string();
    }
    let mut env = sacmoe_envs::walker2d::Walker2d::new(&opts)?;
    sacmoe_agent::train::check_policy_fits(run, &cfg.env.name, (sac.obs_dim, sac.act_dim), "walker2d", &env)?;
    let set = env.contexts().clone();
    let space = env.action_space().clone();
    let limit = env.max_episode_steps().unwrap_or(usize::MAX);
    let mut visits = Vec::new();
    for ep in 0..episodes {
        let ctx = set.episode_context(base, ep);
        let (mut obs, _) = env.reset(Some(base.wrapping_add(ep as u64)), &ResetOptions { context: Some(ctx) })?;
        for step in 0..limit {
            let (q, v) = (env.qpos(), env.qvel());
            visits.push(Visit {
                episode: ep,
                step,
                obs: obs.clone(),
                mu: env.friction_at(q[0]),
                signals: [q[2], v[0]],
                pos: [q[0], q[1]],
            });
            let s = env.step(&space.unscale(&sac.act(&obs, None)))?;
            if s.terminated {
                break;
            }
            obs = s.obs;
        }
    }
    Ok((visits, set))
}

/// Friction rounded to a 0.05 grid (the evaluation sets draw continuous values).
fn friction_bin(mu: f64) -> i64 {
    (mu * 20.0).round() as i64
}

/// The racetrack rollouts (deterministic actions on the evaluation contexts), the set, and the
/// environment with the first episode's context (for the trajectory figure).
fn racetrack_rollouts(
    a: &AnalyzeArgs,
    run: &Path,
    cfg: &sacmoe_core::config::Config,
    sac: &sacmoe_agent::sac::Sac,
    env_name: &str,
    base: u64,
) -> Result<(Vec<Visit>, sacmoe_envs::contexts::ContextSet, (Racetrack, sacmoe_core::env::Context))> {
    let mut env = crate::race::racetrack(env_name, &cfg.env.racetrack, a.contexts.as_deref())?;
    sacmoe_agent::train::check_policy_fits(run, &cfg.env.name, (sac.obs_dim, sac.act_dim), env_name, &env)?;
    let set = env.contexts().clone();
    let space = env.action_space().clone();
    let mut visits: Vec<Visit> = Vec::new();
    let mut first_ctx = None;
    for ep in 0..a.episodes {
        let ctx = set.episode_context(base, ep);
        first_ctx.get_or_insert_with(|| ctx.clone());
        let mut step = 0;
        let mut act = |e: &Racetrack, obs: &[f32]| {
            if let Some(st) = e.state() {
                let (_, l) = e.track().lanes[0].local([st.car.x, st.car.y]);
                visits.push(Visit {
                    episode: ep,
                    step,
                    obs: obs.to_vec(),
                    mu: sacmoe_envs::contexts::mode_at(&st.context.segments, st.s),
                    signals: [l, st.car.speed()],
                    pos: [st.car.x, st.car.y],
                });
            }
            step += 1;
            let u = space.unscale(&sac.act(obs, None));
            [u[0], u[1]]
        };
        run_episode(&mut env, base.wrapping_add(ep as u64), Some(ctx), &mut act)?;
    }
    let ctx = first_ctx.context("no episode ran")?;
    Ok((visits, set, (env, ctx)))
}

pub fn cmd_analyze(a: AnalyzeArgs) -> Result<()> {
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    set_threads(1);
    // One run: its figures in OUT; several: each in OUT/<run>/.
    let single = a.run.len() == 1;
    let mut rows = Vec::new();
    for (run, name) in a.run.iter().zip(run_names(&a.run)) {
        let out = if single { a.out.clone() } else { a.out.join(name) };
        let s = analyze_run(&a, run, &out).with_context(|| format!("--run {}", run.display()))?;
        rows.push((run.display().to_string(), s));
    }
    let (js, mi) = (
        MeanCi::of(&rows.iter().map(|r| r.1.js_low_high_bits).collect::<Vec<_>>()),
        MeanCi::of(&rows.iter().map(|r| r.1.mutual_information_bits).collect::<Vec<_>>()),
    );
    let csv = specialisation_csv(&rows, (!single).then_some((js, mi)));
    sacmoe_core::logs::write_atomic(&a.out.join("specialisation.csv"), csv.as_bytes())?;
    if single {
        return Ok(());
    }
    println!(
        "router specialisation over {} runs (mean ± 95% CI): JS(lowest, highest friction) {js:.3} bits, \
         I(friction; expert) {mi:.3} bits; wrote {}",
        rows.len(),
        a.out.join("specialisation.csv").display()
    );
    Ok(())
}

/// How far a run's expert use is from the same mix at every friction: the Jensen-Shannon
/// divergence between the expert mixes at the lowest and the highest friction visited, and
/// the mutual information between the friction (its 0.05 bin) and the chosen expert, both in
/// bits (0: no specialisation; JS 1 and I = log2(experts) at most).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Specialisation {
    lowest: f64,
    highest: f64,
    js_low_high_bits: f64,
    mutual_information_bits: f64,
    steps: usize,
}

/// The folder names of several runs under OUT: the run folder's name, with its parent's when
/// names repeat (`sac-moe-C-seed_0`), and a number when they still do.
fn run_names(runs: &[PathBuf]) -> Vec<String> {
    let last = |p: &Path, n: usize| -> String {
        let parts: Vec<String> = p.components().map(|c| c.as_os_str().to_string_lossy().into_owned()).collect();
        parts[parts.len().saturating_sub(n)..].join("-")
    };
    for n in 1..=2 {
        let names: Vec<String> = runs.iter().map(|r| last(r, n)).collect();
        if names.iter().collect::<std::collections::BTreeSet<_>>().len() == names.len() {
            return names;
        }
    }
    runs.iter().enumerate().map(|(i, r)| format!("{i}-{}", last(r, 1))).collect()
}

/// One row per run, then, given `over` (JS and MI over the runs), their mean and 95% CI's
/// half width.
fn specialisation_csv(rows: &[(String, Specialisation)], over: Option<(MeanCi, MeanCi)>) -> String {
    let head = ["run", "lowest_friction", "highest_friction", "js_low_high_bits", "mutual_information_bits", "steps"];
    let mut records: Vec<Vec<String>> = rows
        .iter()
        .map(|(run, s)| {
            let v = [s.lowest, s.highest, s.js_low_high_bits, s.mutual_information_bits];
            [run.clone()].into_iter().chain(v.map(|x| x.to_string())).chain([s.steps.to_string()]).collect()
        })
        .collect();
    if let Some((js, mi)) = over {
        for (name, a, b) in [("mean", js.mean, mi.mean), ("ci95", js.ci95, mi.ci95)] {
            records.push(vec![name.into(), String::new(), String::new(), a.to_string(), b.to_string(), String::new()]);
        }
    }
    sacmoe_core::logs::csv_text(&head, &records)
}

/// The router analysis of one run, its figures and CSV files into `out`.
fn analyze_run(a: &AnalyzeArgs, run: &Path, out: &Path) -> Result<Specialisation> {
    let (cfg, sac, _) = load_agent(run, tch::Device::Cpu)?;
    if !cfg.algo.is_moe() {
        bail!("{} is a {} run; analyze needs a SAC-MoE run (its router)", run.display(), cfg.algo.name());
    }
    let env_name = a.env.clone().unwrap_or_else(|| cfg.env.name.clone());
    let base = eval_seed_base(a.seed);
    let walker = env_name.starts_with("walker2d");
    #[cfg(feature = "mujoco")]
    let (visits, set, signals, racetrack) = if walker {
        let (visits, set) = walker_rollouts(run, &cfg, &sac, a.contexts.as_deref(), a.episodes, base)?;
        (visits, set, WALKER_SIGNALS, None)
    } else {
        let (visits, set, rt) = racetrack_rollouts(a, run, &cfg, &sac, &env_name, base)?;
        (visits, set, RACETRACK_SIGNALS, Some(rt))
    };
    #[cfg(not(feature = "mujoco"))]
    let (visits, set, signals, racetrack) = {
        if walker {
            return Err(sacmoe_envs::MakeError::NeedsMujoco { name: env_name }.into());
        }
        let (visits, set, rt) = racetrack_rollouts(a, run, &cfg, &sac, &env_name, base)?;
        (visits, set, RACETRACK_SIGNALS, Some(rt))
    };
    if visits.is_empty() {
        bail!("no steps were rolled out");
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;

    // Routing of every visited observation, in chunks.
    let dim = visits[0].obs.len();
    let mut chosen: Vec<Vec<usize>> = Vec::with_capacity(visits.len());
    let mut dominant: Vec<usize> = Vec::with_capacity(visits.len());
    let mut experts = 0;
    for chunk in visits.chunks(512) {
        let flat: Vec<f32> = chunk.iter().flat_map(|v| v.obs.iter().copied()).collect();
        let r = sac.routing(&flat).context("the run's actor has no router")?;
        experts = sac.actor.experts();
        let per = r.tokens * r.top_k;
        for b in 0..r.batch {
            let e = &r.experts[b * per..(b + 1) * per];
            let w = &r.weights[b * per..(b + 1) * per];
            let mut mass = vec![0.0f32; experts];
            for (&x, &m) in e.iter().zip(w) {
                mass[x] += m;
            }
            dominant.push(mass.iter().enumerate().max_by(|p, q| p.1.total_cmp(q.1)).map_or(0, |p| p.0));
            chosen.push(e.to_vec());
        }
        debug_assert_eq!(flat.len(), chunk.len() * dim);
    }

    // (a) activation fractions per friction bin.
    let mut counts: BTreeMap<i64, Vec<usize>> = BTreeMap::new();
    for (v, c) in visits.iter().zip(&chosen) {
        let row = counts.entry(friction_bin(v.mu)).or_insert_with(|| vec![0; experts]);
        for &e in c {
            row[e] += 1;
        }
    }
    let mut csv = String::from("friction,expert,fraction,activations\n");
    let mut bars: Vec<(f64, Vec<f64>)> = Vec::new();
    for (bin, row) in &counts {
        let total: usize = row.iter().sum();
        let fr: Vec<f64> = row.iter().map(|&n| n as f64 / total.max(1) as f64).collect();
        for (e, f) in fr.iter().enumerate() {
            csv.push_str(&format!("{:.2},{e},{f},{}\n", *bin as f64 / 20.0, row[e]));
        }
        bars.push((*bin as f64 / 20.0, fr));
    }
    sacmoe_core::logs::write_atomic(&out.join("expert_activation.csv"), csv.as_bytes())?;
    // Rows in friction order: the first is the lowest friction's mix, the last the highest's.
    let table: Vec<Vec<f64>> = counts.values().map(|row| row.iter().map(|&n| n as f64).collect()).collect();
    let (Some(&lo), Some(&hi)) = (counts.keys().next(), counts.keys().next_back()) else {
        bail!("no friction was visited")
    };
    let spec = Specialisation {
        lowest: lo as f64 / 20.0,
        highest: hi as f64 / 20.0,
        js_low_high_bits: js_divergence_bits(&table[0], &table[table.len() - 1]),
        mutual_information_bits: mutual_information_bits(&table),
        steps: visits.len(),
    };
    activation_png(&out.join("expert_activation.png"), &bars, experts, set.name(), signals.axes[0])?;

    // (c) traces.
    let mut tr = format!("episode,step,friction,{},{},dominant_expert\n", signals.columns[0], signals.columns[1]);
    for (v, d) in visits.iter().zip(&dominant) {
        tr.push_str(&format!("{},{},{},{},{},{d}\n", v.episode, v.step, v.mu, v.signals[0], v.signals[1]));
    }
    sacmoe_core::logs::write_atomic(&out.join("traces.csv"), tr.as_bytes())?;
    traces_png(&out.join("traces.png"), &visits, &signals, a.trace_episodes, set.name())?;

    // (b) t-SNE of the visited observations.
    let picked: Vec<usize> = spread(visits.len(), a.tsne_points);
    let obs: Vec<&[f32]> = picked.iter().map(|&i| visits[i].obs.as_slice()).collect();
    let embedding = tsne(&obs, a.seed)?;
    let mut ts = String::from("episode,step,friction,dominant_expert,tsne_x,tsne_y\n");
    let mut points = Vec::new();
    for (k, &i) in picked.iter().enumerate() {
        let (v, [x, y]) = (&visits[i], embedding[k]);
        ts.push_str(&format!("{},{},{},{},{x},{y}\n", v.episode, v.step, v.mu, dominant[i]));
        points.push((x, y, v.mu, dominant[i]));
    }
    sacmoe_core::logs::write_atomic(&out.join("tsne.csv"), ts.as_bytes())?;
    tsne_png(&out.join("tsne.png"), &points, experts, set.name())?;

    // (d) on the racetrack, the first episode coloured by the dominant expert: one trace per expert.
    if let Some((env, ctx)) = racetrack {
        let paths: Vec<Vec<[f64; 2]>> = (0..experts)
            .map(|e| {
                visits.iter().zip(&dominant).filter(|(v, d)| v.episode == 0 && **d == e).map(|(v, _)| v.pos).collect()
            })
            .collect();
        let traces: Vec<Trace<'_>> = paths
            .iter()
            .enumerate()
            .filter(|(_, p)| !p.is_empty())
            .map(|(e, p)| Trace {
                path: p,
                color: expert_color(e),
                label: format!("expert {e} dominant"),
                crashed: false,
                dots: true,
            })
            .collect();
        track_png(
            &out.join("trajectory_experts.png"),
            env.track(),
            &ctx.segments,
            &format!("{} · {} · episode 0 by dominant expert", env_name, set.name()),
            &traces,
        )?;
    }
    println!(
        "analyzed {} steps of {} episodes on {}: {} friction values, JS(mu {}, mu {}) {:.3} bits, I(friction; expert) \
         {:.3} bits; wrote expert_activation.png/.csv, tsne.png/.csv, traces.png/.csv{} in {}",
        visits.len(),
        a.episodes,
        set.name(),
        counts.len(),
        spec.lowest,
        spec.highest,
        spec.js_low_high_bits,
        spec.mutual_information_bits,
        if walker { "" } else { ", trajectory_experts.png" },
        out.display()
    );
    Ok(spec)
}

fn expert_color(e: usize) -> RGBColor {
    let c = Palette99::pick(e).to_rgba();
    RGBColor(c.0, c.1, c.2)
}

/// The expert fractions per friction value; `friction` names the axis (where it is measured).
fn activation_png(
    out: &std::path::Path,
    bars: &[(f64, Vec<f64>)],
    experts: usize,
    set: &str,
    friction: &str,
) -> Result<()> {
    init_fonts();
    let root = BitMapBackend::new(out, (900, 520)).into_drawing_area();
    let err = draw_error(out);
    root.fill(&WHITE).map_err(err)?;
    let n = bars.len().max(1) as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("Token activations per expert by friction ({set})"), ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(-0.5..n - 0.5, 0.0..1.0)
        .map_err(err)?;
    let labels: Vec<String> = bars.iter().map(|b| format!("{:.2}", b.0)).collect();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(bars.len().max(1))
        .x_label_formatter(&|x| crate::render::index_label(&labels, *x))
        .x_desc(friction)
        .y_desc("fraction of token activations")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    let width = 0.8 / experts.max(1) as f64;
    for e in 0..experts {
        let color = expert_color(e);
        chart
            .draw_series(bars.iter().enumerate().map(|(i, (_, fr))| {
                let x0 = i as f64 - 0.4 + e as f64 * width;
                Rectangle::new([(x0, 0.0), (x0 + width * 0.9, fr[e])], color.filled())
            }))
            .map_err(err)?
            .label(format!("expert {e}"))
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], color.filled()));
    }
    series_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present().map_err(err)?;
    Ok(())
}

/// `want` indices evenly spread over `0..n` (all of them when `n <= want`).
fn spread(n: usize, want: usize) -> Vec<usize> {
    if n <= want {
        return (0..n).collect();
    }
    (0..want).map(|k| k * n / want).collect()
}

/// A 2-D exact t-SNE (bhtsne) of `obs`, each dimension standardised first; seeded from
/// `seed` (a small Gaussian start, as scikit-learn's) and run on one thread, so the same run
/// and seed give the same picture.
fn tsne(obs: &[&[f32]], seed: u64) -> Result<Vec<[f64; 2]>> {
    use rand::Rng as _;
    let n = obs.len();
    if n < 8 {
        bail!("only {n} visited states: too few for a t-SNE (run more --episodes)");
    }
    let dim = obs[0].len();
    let mut mean = vec![0.0f64; dim];
    let mut var = vec![0.0f64; dim];
    for o in obs {
        for (j, &v) in o.iter().enumerate() {
            mean[j] += f64::from(v) / n as f64;
        }
    }
    for o in obs {
        for (j, &v) in o.iter().enumerate() {
            var[j] += (f64::from(v) - mean[j]).powi(2) / n as f64;
        }
    }
    let scaled: Vec<Vec<f64>> = obs
        .iter()
        .map(|o| o.iter().enumerate().map(|(j, &v)| (f64::from(v) - mean[j]) / var[j].sqrt().max(1e-8)).collect())
        .collect();
    let rows: Vec<&[f64]> = scaled.iter().map(|r| r.as_slice()).collect();
    let mut rng = sacmoe_core::seed::stream(seed, "tsne");
    // Box-Muller normals with std 1e-4 as the start.
    let init: Vec<f64> = (0..2 * n)
        .map(|_| {
            let (u, v): (f64, f64) = (rng.random_range(f64::EPSILON..1.0), rng.random());
            1e-4 * (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        })
        .collect();
    let perplexity = 30.0f64.min(((n - 1) / 3) as f64).max(1.0);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().context("starting the t-SNE thread")?;
    let flat = pool.install(|| {
        bhtsne::tSNE::<f64, &[f64], 2>::new(&rows)
            .perplexity(perplexity)
            .epochs(1000)
            .initial_embedding(init)
            .exact(|a, b| a.iter().zip(b.iter()).map(|(x, y)| (x - y).powi(2)).sum())
            .embedding()
    });
    Ok(flat.chunks(2).map(|c| [c[0], c[1]]).collect())
}

fn tsne_png(out: &std::path::Path, points: &[(f64, f64, f64, usize)], experts: usize, set: &str) -> Result<()> {
    init_fonts();
    let err = draw_error(out);
    let root = BitMapBackend::new(out, (1200, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let (x0, x1, y0, y1) =
        points.iter().fold((f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY), |(a, b, c, d), p| {
            (a.min(p.0), b.max(p.0), c.min(p.1), d.max(p.1))
        });
    let (px, py) = (((x1 - x0) * 0.05).max(1e-6), ((y1 - y0) * 0.05).max(1e-6));
    let (left, right) = root.split_horizontally(600);
    for (panel, by_expert) in [(&left, false), (&right, true)] {
        let caption = if by_expert {
            "t-SNE of visited states, by dominant expert"
        } else {
            "t-SNE of visited states, by friction"
        };
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("{caption} ({set})"), ("sans-serif", 16))
            .margin(10)
            .build_cartesian_2d((x0 - px)..(x1 + px), (y0 - py)..(y1 + py))
            .map_err(err)?;
        chart.configure_mesh().disable_mesh().disable_axes().draw().map_err(err)?;
        if by_expert {
            for e in 0..experts {
                let color = expert_color(e);
                chart
                    .draw_series(points.iter().filter(|p| p.3 == e).map(|p| Circle::new((p.0, p.1), 3, color.filled())))
                    .map_err(err)?
                    .label(format!("expert {e}"))
                    .legend(move |(x, y)| Circle::new((x + 6, y), 4, color.filled()));
            }
        } else {
            chart
                .draw_series(
                    points.iter().map(|p| Circle::new((p.0, p.1), 3, crate::render::friction_color(p.2).filled())),
                )
                .map_err(err)?;
            for (mu, label) in [(0.3, "low (0.25-0.35)"), (0.52, "medium (0.45-0.60)"), (0.9, "high (0.80-1.00)")] {
                let color = crate::render::friction_color(mu);
                chart
                    .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())
                    .map_err(err)?
                    .label(format!("friction {label}"))
                    .legend(move |(x, y)| Circle::new((x + 6, y), 4, color.filled()));
            }
        }
        series_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// One quantity of a visit, for the trace panels.
type VisitValue = fn(&Visit) -> f64;

/// Friction and the two signals over the steps of the first `episodes` episodes (one
/// colour per episode, so per context).
fn traces_png(out: &std::path::Path, visits: &[Visit], signals: &Signals, episodes: usize, set: &str) -> Result<()> {
    init_fonts();
    let err = draw_error(out);
    let root = BitMapBackend::new(out, (900, 820)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(&format!("Per-context traces ({set})"), ("sans-serif", 20)).map_err(err)?;
    let shown: Vec<&Visit> = visits.iter().filter(|v| v.episode < episodes).collect();
    let steps = shown.iter().map(|v| v.step).max().unwrap_or(1).max(1) as f64;
    let panels = root.split_evenly((3, 1));
    let quantities: [(&str, VisitValue); 3] =
        [(signals.axes[0], |v| v.mu), (signals.axes[1], |v| v.signals[0]), (signals.axes[2], |v| v.signals[1])];
    for (panel, (name, f)) in panels.iter().zip(quantities) {
        let (lo, hi) =
            shown.iter().map(|v| f(v)).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
        if !lo.is_finite() {
            bail!("no steps to trace");
        }
        let pad = ((hi - lo) * 0.08).max(0.05);
        let mut chart = ChartBuilder::on(panel)
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..steps, (lo - pad)..(hi + pad))
            .map_err(err)?;
        chart.configure_mesh().x_desc("step").y_desc(name).label_style(("sans-serif", 13)).draw().map_err(err)?;
        for ep in 0..episodes {
            let color = expert_color(ep + 5);
            let pts: Vec<(f64, f64)> =
                shown.iter().filter(|v| v.episode == ep).map(|v| (v.step as f64, f(v))).collect();
            if pts.is_empty() {
                continue;
            }
            chart
                .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                .map_err(err)?
                .label(format!("episode {ep}"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
        }
        series_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    }
    root.present().map_err(err)?;
    Ok(())
}
