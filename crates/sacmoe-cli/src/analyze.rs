//! `sacmoe analyze --run DIR --contexts SET --out FIGDIR`: the router analysis of a SAC-MoE
//! racetrack or Walker2d run (design §7, P3). Rolls the policy out over the context set (deterministic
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

use crate::probe::ProbeScore;
use sacmoe_agent::device::set_threads;
use sacmoe_agent::eval::eval_seed_base;
use sacmoe_agent::run_folder::load_agent;
use sacmoe_agent::specialisation::{mode_dependence, state_mixes, token_mixes, within_groups, Count, ModeTable};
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
    /// Context set to roll out over (see `drive --help`); default: the run's own. Repeat to
    /// pool several (--episodes each): Walker2d's single surfaces, `walker-eval:0.01`,
    /// `walker-eval:1.0`, ... are compared as the paper's figure compares them.
    #[arg(long)]
    contexts: Vec<String>,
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

/// One step of a rollout: the observation acted on and the action taken, the friction under
/// the car (the torso), the stretch of the lap it is on (the context's region; 0 on
/// Walker2d), the two traced signals, the car's position.
pub(crate) struct Visit {
    pub(crate) episode: usize,
    step: usize,
    pub(crate) obs: Vec<f32>,
    pub(crate) act: Vec<f32>,
    pub(crate) mu: f64,
    stretch: i64,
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
    contexts: &[String],
    episodes: usize,
    base: u64,
) -> Result<(Vec<Visit>, String)> {
    use sacmoe_core::ResetOptions;
    let mut visits = Vec::new();
    let mut names = Vec::new();
    let own = [cfg.env.walker2d.contexts.clone()];
    let sets = if contexts.is_empty() { &own[..] } else { contexts };
    for (k, name) in sets.iter().enumerate() {
        let mut opts = cfg.env.walker2d.clone();
        opts.contexts = name.clone();
        let mut env = sacmoe_envs::walker2d::Walker2d::new(&opts)?;
        sacmoe_agent::run_folder::check_policy_fits(run, &cfg.env.name, (sac.obs_dim, sac.act_dim), "walker2d", &env)?;
        let set = env.contexts().clone();
        names.push(set.name().to_string());
        let space = env.action_space().clone();
        let limit = env.max_episode_steps().unwrap_or(usize::MAX);
        if k == 0 {
            // Every set's episodes, before the first is rolled out (the sets share the limit).
            check_states(episodes * sets.len(), limit, cfg, sac)?;
        }
        for ep in 0..episodes {
            sacmoe_agent::eval::stop_between_episodes(k * episodes + ep, episodes * sets.len())?;
            let ctx = set.episode_context(base, ep);
            let (mut obs, _) = env.reset(Some(base.wrapping_add(ep as u64)), &ResetOptions { context: Some(ctx) })?;
            for step in 0..limit {
                let (q, v) = (env.qpos(), env.qvel());
                let act = sac.act(&obs, None);
                visits.push(Visit {
                    episode: k * episodes + ep,
                    step,
                    obs: obs.clone(),
                    act: act.clone(),
                    mu: env.friction_at(q[0]),
                    stretch: 0,
                    signals: [q[2], v[0]],
                    pos: [q[0], q[1]],
                });
                let s = env.step(&space.unscale(&act))?;
                if s.terminated {
                    break;
                }
                obs = s.obs;
            }
        }
    }
    Ok((visits, names.join(" + ")))
}

/// The friction a visit is counted under, in hundredths: on the racetrack the surface type's
/// range it falls in (the evaluation sets draw each region's value from L 0.25-0.35, M
/// 0.45-0.60, H 0.80-1.00; the key is the range's lower end), elsewhere the value on a 0.01
/// grid (Walker2d's surfaces 0.01 and 0.05 stay apart).
fn friction_key(mu: f64, racetrack: bool) -> i64 {
    let range = surface_range(racetrack, |(lo, hi)| mu >= lo - 1e-9 && mu <= hi + 1e-9);
    (range.map_or(mu, |(lo, _)| lo) * 100.0).round() as i64
}

/// A friction key's label: the surface type's range on the racetrack, else the value.
fn friction_label(key: i64, racetrack: bool) -> String {
    let mu = key as f64 / 100.0;
    surface_range(racetrack, |(lo, _)| (lo - mu).abs() < 1e-9).map_or(format!("{mu}"), |(lo, hi)| format!("{lo}-{hi}"))
}

/// On the racetrack, the first surface type's friction range that `pick` accepts.
fn surface_range(racetrack: bool, pick: impl Fn((f64, f64)) -> bool) -> Option<(f64, f64)> {
    use sacmoe_envs::contexts::Surface;
    let ranges = [Surface::Low, Surface::Medium, Surface::High].map(Surface::range);
    ranges.into_iter().filter(|_| racetrack).find(|&r| pick(r))
}

/// The racetrack rollouts (deterministic actions on the evaluation contexts of each set, pooled),
/// the sets' names, and the environment with the first episode's context (for the trajectory
/// figure).
fn racetrack_rollouts(
    a: &AnalyzeArgs,
    run: &Path,
    cfg: &sacmoe_core::config::Config,
    sac: &sacmoe_agent::sac::Sac,
    env_name: &str,
    base: u64,
) -> Result<(Vec<Visit>, String, (Racetrack, sacmoe_core::env::Context))> {
    let mut visits: Vec<Visit> = Vec::new();
    let mut first = None;
    let mut names = Vec::new();
    let own = [None];
    let sets: Vec<Option<&str>> =
        if a.contexts.is_empty() { own.to_vec() } else { a.contexts.iter().map(|c| Some(c.as_str())).collect() };
    for (k, contexts) in sets.into_iter().enumerate() {
        let mut env = crate::race::racetrack(env_name, &cfg.env.racetrack, contexts)?;
        sacmoe_agent::run_folder::check_policy_fits(run, &cfg.env.name, (sac.obs_dim, sac.act_dim), env_name, &env)?;
        let set = env.contexts().clone();
        names.push(set.name().to_string());
        let space = env.action_space().clone();
        let mut first_ctx = None;
        if k == 0 {
            let limit = env.max_episode_steps().unwrap_or(usize::MAX);
            check_states(a.episodes * a.contexts.len().max(1), limit, cfg, sac)?;
        }
        for ep in 0..a.episodes {
            sacmoe_agent::eval::stop_between_episodes(k * a.episodes + ep, a.episodes * a.contexts.len().max(1))?;
            let ctx = set.episode_context(base, ep);
            first_ctx.get_or_insert_with(|| ctx.clone());
            let mut step = 0;
            let mut act = |e: &Racetrack, obs: &[f32]| {
                let act = sac.act(obs, None);
                if let Some(st) = e.state() {
                    let (_, l) = e.track().lanes[0].local([st.car.x, st.car.y]);
                    let segments = &st.context.segments;
                    let stretch = segments.iter().position(|g| sacmoe_envs::contexts::segment_contains(g, st.s));
                    visits.push(Visit {
                        episode: k * a.episodes + ep,
                        step,
                        obs: obs.to_vec(),
                        act: act.clone(),
                        mu: sacmoe_envs::contexts::mode_at(segments, st.s),
                        stretch: stretch.map_or(-1, |i| i as i64),
                        signals: [l, st.car.speed()],
                        pos: [st.car.x, st.car.y],
                    });
                }
                step += 1;
                let u = space.unscale(&act);
                [u[0], u[1]]
            };
            run_episode(&mut env, base.wrapping_add(ep as u64), Some(ctx), &mut act)?;
        }
        if first.is_none() {
            first = Some((env, first_ctx.context("no episode ran")?));
        }
    }
    Ok((visits, names.join(" + "), first.context("no context set")?))
}

/// Refuses rollouts whose states would not fit in memory: `episodes` of up to `limit` steps,
/// each state kept with its routing by the trained and the initial network (tokens, logits and
/// values; on the high side).
fn check_states(
    episodes: usize,
    limit: usize,
    cfg: &sacmoe_core::config::Config,
    sac: &sacmoe_agent::sac::Sac,
) -> Result<()> {
    let m = &cfg.raw.moe;
    let routing = (m.tokens * (m.token_dim + 2 * m.experts + 2)) as f64 * 4.0;
    let state = 256.0 + 4.0 * (sac.obs_dim + sac.act_dim) as f64 + 2.0 * routing;
    let states = episodes as f64 * limit.min(1 << 20) as f64;
    sacmoe_agent::memory::check_count(
        "--episodes",
        episodes,
        states * state,
        &format!("the states of {episodes} episodes of up to {limit} steps"),
    )
    .map_err(anyhow::Error::msg)
}

pub fn cmd_analyze(a: AnalyzeArgs) -> Result<()> {
    crate::limits::episodes("--episodes", a.episodes)?;
    set_threads(1);
    // One run: its figures in OUT; several: each in OUT/<run>/.
    let single = a.run.len() == 1;
    let (mut rows, mut probe_rows) = (Vec::new(), Vec::new());
    for (run, name) in a.run.iter().zip(run_names(&a.run)) {
        let out = if single { a.out.clone() } else { a.out.join(name) };
        let (s, p) = analyze_run(&a, run, &out).with_context(|| format!("--run {}", run.display()))?;
        rows.push((run.display().to_string(), s));
        probe_rows.push((run.display().to_string(), p));
    }
    let csv = specialisation_csv(&rows, !single);
    sacmoe_core::logs::write_atomic(&a.out.join("specialisation.csv"), csv.as_bytes())?;
    sacmoe_core::logs::write_atomic(&a.out.join("probes.csv"), probes_csv(&probe_rows, !single).as_bytes())?;
    if single {
        return Ok(());
    }
    println!("router specialisation over {} runs (mean ± 95% CI):", rows.len());
    for (router, count) in Router::ALL.into_iter().flat_map(|r| Count::ALL.map(|c| (r, c))) {
        let of = |f: fn(&Specialisation) -> f64| {
            let pick = |s: &&Specialisation| s.count == count && s.router == router;
            MeanCi::of(&rows.iter().flat_map(|r| r.1.iter().filter(pick).map(f)).collect::<Vec<_>>())
        };
        println!(
            "  {:<7} {:<10} JS(lowest, highest friction) {:.3} bits, I(expert; friction) {:.3}, I(expert; token) {:.3}, \
             I(expert; friction | stretch) {:.3}",
            router.name(),
            count.name(),
            of(|s| s.js_low_high_bits),
            of(|s| s.mi_friction_bits),
            of(|s| s.mi_token_bits),
            of(|s| s.mi_given_stretch_bits),
        );
    }
    println!("wrote {}", a.out.join("specialisation.csv").display());
    Ok(())
}

/// How far a run's expert use under one [`Count`] is from the same mix at every friction: the
/// Jensen-Shannon divergence between the mixes at the lowest and the highest friction visited,
/// the mutual information between the friction (its key, [`friction_key`]) and the expert, and
/// beside them the mutual information between the token's index and the expert (NaN for a
/// per-state count) and, on the racetrack, the friction's within the stretches of the lap
/// ([`within_groups`]: what place and speed explain cannot show there). Bits; 0 is no
/// specialisation.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Specialisation {
    count: Count,
    router: Router,
    lowest: f64,
    highest: f64,
    js_low_high_bits: f64,
    mi_friction_bits: f64,
    mi_token_bits: f64,
    mi_given_stretch_bits: f64,
    js_within_stretch_bits: f64,
    states: usize,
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

/// One row per run and count, then, with `over`, each count's mean and 95% CI's half width
/// over the runs.
fn specialisation_csv(rows: &[(String, Vec<Specialisation>)], over: bool) -> String {
    let head = [
        "run",
        "router",
        "count",
        "lowest_friction",
        "highest_friction",
        "js_low_high_bits",
        "mi_friction_bits",
        "mi_token_bits",
        "mi_friction_given_stretch_bits",
        "js_within_stretch_bits",
        "states",
    ];
    let values = |s: &Specialisation| {
        [s.js_low_high_bits, s.mi_friction_bits, s.mi_token_bits, s.mi_given_stretch_bits, s.js_within_stretch_bits]
    };
    let mut records: Vec<Vec<String>> = Vec::new();
    for (run, specs) in rows {
        for s in specs {
            let mut r = vec![run.clone(), s.router.name().into(), s.count.name().into()];
            r.extend([s.lowest.to_string(), s.highest.to_string()]);
            r.extend(values(s).map(|x| x.to_string()));
            r.push(s.states.to_string());
            records.push(r);
        }
    }
    if over {
        for (router, count) in Router::ALL.into_iter().flat_map(|r| Count::ALL.map(|c| (r, c))) {
            let pick = |s: &&Specialisation| s.count == count && s.router == router;
            let all: Vec<Vec<f64>> =
                rows.iter().flat_map(|r| r.1.iter().filter(pick).map(|s| values(s).to_vec())).collect();
            let key = [router.name(), count.name(), "", ""];
            records.extend(mean_ci_records(&key, &all, 1));
        }
    }
    sacmoe_core::logs::csv_text(&head, &records)
}

/// The router analysis of one run, its figures and CSV files into `out`: one
/// [`Specialisation`] per [`Count`].
fn analyze_run(a: &AnalyzeArgs, run: &Path, out: &Path) -> Result<(Vec<Specialisation>, RunProbes)> {
    let (cfg, sac, seed) = load_agent(run, tch::Device::Cpu)?;
    if !cfg.algo.is_moe() {
        bail!("{} is a {} run; analyze needs a SAC-MoE run (its router)", run.display(), cfg.algo.name());
    }
    let env_name = a.env.clone().unwrap_or_else(|| cfg.env.name.clone());
    let base = eval_seed_base(a.seed);
    let walker = env_name.starts_with("walker2d");
    #[cfg(feature = "mujoco")]
    let (visits, set, signals, racetrack) = if walker {
        let (visits, set) = walker_rollouts(run, &cfg, &sac, &a.contexts, a.episodes, base)?;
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
    let on_track = racetrack.is_some();

    // The routing of every visited state, counted every way, by the trained router and by the
    // same network at its initialisation (what the states alone make of any count).
    let experts = sac.actor.experts();
    let trained = route_visits(&sac, &visits)?;
    let fresh = sacmoe_agent::run_folder::initial_agent(&cfg, seed, (sac.obs_dim, sac.act_dim), tch::Device::Cpu);
    let initial = route_visits(&fresh, &visits)?;
    let dominant: Vec<usize> =
        trained.mixes[&Count::StateTop1].iter().map(|m| m.iter().position(|&x| x == 1.0).unwrap_or(0)).collect();
    let (mut specs, panels, csv) = specialisations(&visits, &trained, on_track, experts, Router::Trained)?;
    specs.extend(specialisations(&visits, &initial, on_track, experts, Router::Initial)?.0);
    // The trained network with untrained routers: the run's seed's initial router, then
    // others drawn from seeds of a named stream.
    let mut draw_seeds = sacmoe_core::seed::stream(seed, "analyze-untrained-routers");
    let mut draws = Vec::with_capacity(UNTRAINED_ROUTERS);
    // A second copy of the trained agent, whose router each draw overwrites.
    let (_, swapped, _) = load_agent(run, tch::Device::Cpu)?;
    for i in 0..UNTRAINED_ROUTERS {
        let other = (i > 0).then(|| {
            let s = rand::Rng::random::<u64>(&mut draw_seeds);
            sacmoe_agent::run_folder::initial_agent(&cfg, s, (sac.obs_dim, sac.act_dim), tch::Device::Cpu)
        });
        copy_router(other.as_ref().unwrap_or(&fresh), &swapped)?;
        let routed = route_visits(&swapped, &visits)?;
        draws.push(specialisations(&visits, &routed, on_track, experts, Router::Untrained)?.0);
    }
    specs.extend(mean_specialisations(&draws, Router::Untrained));
    sacmoe_core::logs::write_atomic(&out.join("expert_activation.csv"), csv.as_bytes())?;
    let mut tokens = String::from("count,token,expert,fraction\n");
    for (count, rows) in &trained.by_token {
        for (t, row) in rows.iter().enumerate() {
            let total: f64 = row.iter().sum();
            for (e, n) in row.iter().enumerate() {
                tokens.push_str(&format!("{},{t},{e},{}\n", count.name(), n / total));
            }
        }
    }
    sacmoe_core::logs::write_atomic(&out.join("expert_by_token.csv"), tokens.as_bytes())?;
    let tokens_of = trained.tokens;
    activation_png(&out.join("expert_activation.png"), &panels, experts, &set, signals.axes[0])?;

    // Probes: the friction class from the observation, the tokens, a short history.
    let probes = run_probes(&visits, tokens_of, on_track)?;

    // (c) traces.
    let mut tr = format!("episode,step,friction,{},{},dominant_expert\n", signals.columns[0], signals.columns[1]);
    for (v, d) in visits.iter().zip(&dominant) {
        tr.push_str(&format!("{},{},{},{},{},{d}\n", v.episode, v.step, v.mu, v.signals[0], v.signals[1]));
    }
    sacmoe_core::logs::write_atomic(&out.join("traces.csv"), tr.as_bytes())?;
    traces_png(&out.join("traces.png"), &visits, &signals, a.trace_episodes, &set)?;

    // (b) t-SNE of the visited observations.
    write_tsne(out, &visits, &dominant, a, experts, &set)?;

    // (d) on the racetrack, the first episode coloured by the dominant expert: one trace per expert.
    if let Some((env, ctx)) = racetrack {
        write_trajectory(
            out,
            &env,
            &ctx,
            &visits,
            &dominant,
            experts,
            &format!("{} · {} · episode 0 by dominant expert", env_name, set),
        )?;
    }
    let top = specs.iter().find(|s| s.count == Count::StateTop1 && s.router == Router::Trained).expect("every count");
    println!(
        "analyzed {} steps of {} episodes per set on {}: by each state's top-1 expert JS(mu {}, mu {}) {:.3} bits, \
         I(expert; friction) {:.3} bits (every count in specialisation.csv); wrote expert_activation.png/.csv, \
         expert_by_token.csv, tsne.png/.csv, traces.png/.csv{} in {}",
        visits.len(),
        a.episodes,
        set,
        top.lowest,
        top.highest,
        top.js_low_high_bits,
        top.mi_friction_bits,
        if walker { "" } else { ", trajectory_experts.png" },
        out.display()
    );
    for (name, p) in &probes {
        println!(
            "probe of the friction class from the {name} ({} features): held-out accuracy {:.3} (commonest class \
             {:.3}), balanced {:.3} (chance {:.3})",
            p.dim, p.accuracy, p.majority, p.balanced_accuracy, p.chance
        );
    }
    Ok((specs, probes))
}

/// The `mean` and `ci95` rows of a summary CSV over runs: `key` after the row's name, then each
/// column's mean (95% CI half width) over `runs` (a row of values per run), then `pad` empty
/// cells.
fn mean_ci_records(key: &[&str], runs: &[Vec<f64>], pad: usize) -> [Vec<String>; 2] {
    let columns = runs.first().map_or(0, Vec::len);
    let stats: Vec<MeanCi> = (0..columns).map(|c| MeanCi::of(&runs.iter().map(|v| v[c]).collect::<Vec<_>>())).collect();
    [("mean", false), ("ci95", true)].map(|(name, ci)| {
        let mut r: Vec<String> = std::iter::once(name).chain(key.iter().copied()).map(String::from).collect();
        r.extend(stats.iter().map(|m| if ci { m.ci95 } else { m.mean }.to_string()));
        r.extend(std::iter::repeat_n(String::new(), pad));
        r
    })
}

/// A run's probe scores, by feature set.
type RunProbes = Vec<(&'static str, ProbeScore)>;

/// Steps of observations and actions before the current observation in the history probe.
const PROBE_HISTORY: usize = 4;
/// Training states of a probe at most (evenly spaced over the training episodes).
const PROBE_MAX_TRAIN: usize = 20_000;

/// The probes' scores, one row per run and feature set, with each feature set's mean and 95%
/// CI over runs when `over`.
fn probes_csv(rows: &[(String, RunProbes)], over: bool) -> String {
    let head = [
        "run",
        "features",
        "dim",
        "train_states",
        "test_states",
        "classes",
        "accuracy",
        "majority_share",
        "balanced_accuracy",
        "chance",
    ];
    let mut records: Vec<Vec<String>> = Vec::new();
    for (run, probes) in rows {
        for (name, p) in probes {
            let mut r = vec![run.clone(), name.to_string()];
            r.extend([p.dim, p.train, p.test, p.classes].map(|n| n.to_string()));
            r.extend([p.accuracy, p.majority, p.balanced_accuracy, p.chance].map(|x| x.to_string()));
            records.push(r);
        }
    }
    if over {
        let names: Vec<&str> = rows.first().map(|r| r.1.iter().map(|p| p.0).collect()).unwrap_or_default();
        for name in names {
            let all: Vec<Vec<f64>> = rows
                .iter()
                .flat_map(|r| r.1.iter().filter(|p| p.0 == name))
                .map(|(_, p)| vec![p.accuracy, p.majority, p.balanced_accuracy, p.chance])
                .collect();
            records.extend(mean_ci_records(&[name, "", "", "", ""], &all, 0));
        }
    }
    sacmoe_core::logs::csv_text(&head, &records)
}

/// Which router a [`Specialisation`] counts: the run's; the same network as the run's seed
/// initialised it (the baseline: what routing by the states alone shows); or the trained
/// network with an untrained router, its tokens routed by [`UNTRAINED_ROUTERS`] routers as
/// initialised (the run's seed's and others), the mean of their counts (the baseline of what
/// the router learned: what any router makes of the trained tokens).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Router {
    Trained,
    Initial,
    Untrained,
}

impl Router {
    const ALL: [Router; 3] = [Router::Trained, Router::Initial, Router::Untrained];

    fn name(self) -> &'static str {
        match self {
            Router::Trained => "trained",
            Router::Initial => "initial",
            Router::Untrained => "untrained_router",
        }
    }
}

/// How many untrained routers [`Router::Untrained`] averages over.
const UNTRAINED_ROUTERS: usize = 5;

/// Overwrites the router of agent `to` with the router of `from` (an agent as some seed
/// initialised it), leaving its other parameters as they are.
fn copy_router(from: &sacmoe_agent::sac::Sac, to: &sacmoe_agent::sac::Sac) -> Result<()> {
    for name in ["router.weight", "router.bias"] {
        let values = from.actor.params().by_name(name).with_context(|| format!("the actor has no {name}"))?;
        to.actor.params().set(name, values).map_err(anyhow::Error::msg)?;
    }
    Ok(())
}

/// The mean of several routers' [`Specialisation`]s of the same states (one per count each).
fn mean_specialisations(draws: &[Vec<Specialisation>], router: Router) -> Vec<Specialisation> {
    let n = draws.len() as f64;
    let mean = |i: usize, f: fn(&Specialisation) -> f64| draws.iter().map(|d| f(&d[i])).sum::<f64>() / n;
    (0..draws[0].len())
        .map(|i| Specialisation {
            router,
            js_low_high_bits: mean(i, |s| s.js_low_high_bits),
            mi_friction_bits: mean(i, |s| s.mi_friction_bits),
            mi_token_bits: mean(i, |s| s.mi_token_bits),
            mi_given_stretch_bits: mean(i, |s| s.mi_given_stretch_bits),
            js_within_stretch_bits: mean(i, |s| s.js_within_stretch_bits),
            ..draws[0][i]
        })
        .collect()
}

/// A policy's routing of the visited states: each state's mix under every count, the per-token
/// counts summed by token index, and the encoder's tokens of each state.
struct Routed {
    mixes: BTreeMap<Count, Vec<Vec<f64>>>,
    by_token: BTreeMap<Count, Vec<Vec<f64>>>,
    tokens: Vec<Vec<f32>>,
}

fn route_visits(sac: &sacmoe_agent::sac::Sac, visits: &[Visit]) -> Result<Routed> {
    let experts = sac.actor.experts();
    let mut r = Routed { mixes: BTreeMap::new(), by_token: BTreeMap::new(), tokens: Vec::with_capacity(visits.len()) };
    for chunk in visits.chunks(512) {
        let flat: Vec<f32> = chunk.iter().flat_map(|v| v.obs.iter().copied()).collect();
        let routing = sac.routing(&flat).context("the run's actor has no router")?;
        let per_state = routing.token_values.len() / chunk.len();
        r.tokens.extend(routing.token_values.chunks(per_state).map(<[f32]>::to_vec));
        for count in Count::ALL {
            r.mixes.entry(count).or_default().extend(state_mixes(&routing, count));
            if let Some(t) = token_mixes(&routing, count) {
                let sum = r.by_token.entry(count).or_insert_with(|| vec![vec![0.0; experts]; routing.tokens]);
                for (row, add) in sum.iter_mut().zip(t) {
                    row.iter_mut().zip(add).for_each(|(x, y)| *x += y);
                }
            }
        }
    }
    Ok(r)
}

/// Bars of one count: a friction's label and its mix.
type Panel = (Count, Vec<(String, Vec<f64>)>);

/// Every count's [`Specialisation`] of a routing, the figure's panels and expert_activation.csv.
fn specialisations(
    visits: &[Visit],
    routed: &Routed,
    on_track: bool,
    experts: usize,
    router: Router,
) -> Result<(Vec<Specialisation>, Vec<Panel>, String)> {
    let mut csv = String::from("count,friction,expert,fraction,states,js_vs_highest_bits\n");
    let mut panels = Vec::new();
    let mut specs = Vec::new();
    for count in Count::ALL {
        let mut table = ModeTable::new();
        let mut groups: BTreeMap<i64, ModeTable> = BTreeMap::new();
        for (v, m) in visits.iter().zip(&routed.mixes[&count]) {
            let key = friction_key(v.mu, on_track);
            let add = |row: &mut Vec<f64>| row.iter_mut().zip(m).for_each(|(x, y)| *x += y);
            add(table.entry(key).or_insert_with(|| vec![0.0; experts]));
            add(groups.entry(v.stretch).or_default().entry(key).or_insert_with(|| vec![0.0; experts]));
        }
        let dep = mode_dependence(&table).context("no friction was visited")?;
        let highest = &table[&dep.highest];
        let mut bars = Vec::new();
        for (key, row) in &table {
            let total: f64 = row.iter().sum();
            let js = js_divergence_bits(row, highest);
            let label = friction_label(*key, on_track);
            for (e, n) in row.iter().enumerate() {
                csv.push_str(&format!("{},{label},{e},{},{total},{js}\n", count.name(), n / total));
            }
            bars.push((label, row.iter().map(|n| n / total).collect()));
        }
        panels.push((count, bars));
        let (mi_given, js_within) = if on_track { within_groups(&groups) } else { (f64::NAN, f64::NAN) };
        specs.push(Specialisation {
            count,
            router,
            lowest: dep.lowest as f64 / 100.0,
            highest: dep.highest as f64 / 100.0,
            js_low_high_bits: dep.js_low_high_bits,
            mi_friction_bits: dep.mutual_information_bits,
            mi_token_bits: routed.by_token.get(&count).map_or(f64::NAN, |t| mutual_information_bits(t)),
            mi_given_stretch_bits: mi_given,
            js_within_stretch_bits: js_within,
            states: visits.len(),
        });
    }
    Ok((specs, panels, csv))
}

fn expert_color(e: usize) -> RGBColor {
    let c = Palette99::pick(e).to_rgba();
    RGBColor(c.0, c.1, c.2)
}

/// The expert mixes per friction, one panel per count; `friction` names the axis (where it
/// is measured).
fn activation_png(out: &std::path::Path, panels: &[Panel], experts: usize, set: &str, friction: &str) -> Result<()> {
    init_fonts();
    let root = BitMapBackend::new(out, (1400, 900)).into_drawing_area();
    let err = draw_error(out);
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(&format!("Expert mix by friction ({set})"), ("sans-serif", 22)).map_err(err)?;
    for (area, (count, bars)) in root.split_evenly((2, 2)).iter().zip(panels) {
        let n = bars.len().max(1) as f64;
        let (corner, top) = legend_room(bars);
        let mut chart = ChartBuilder::on(area)
            .caption(count.describe(), ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(-0.5..n - 0.5, 0.0..top)
            .map_err(err)?;
        let labels: Vec<String> = bars.iter().map(|b| b.0.clone()).collect();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(bars.len().max(1))
            .x_label_formatter(&|x| crate::render::index_label(&labels, *x))
            .x_desc(friction)
            .y_desc("fraction")
            .label_style(("sans-serif", 13))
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
        series_legend(&mut chart, corner)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// The share of a panel's height below its top that the legend of four experts covers (85 of
/// the ~365 pixels of a panel's plot area in `activation_png`), with a margin.
const LEGEND_BAND: f64 = 0.28;

/// Where a panel of bar groups leaves room for its legend, and its y axis's top: the upper
/// corner over the lower of the two end groups, the axis extended above 1 where both end
/// groups reach into the legend's band (the dry floor's expert at 96% hid behind the legend).
fn legend_room(bars: &[(String, Vec<f64>)]) -> (SeriesLabelPosition, f64) {
    let peak = |b: Option<&(String, Vec<f64>)>| b.map_or(0.0, |(_, fr)| fr.iter().copied().fold(0.0, f64::max));
    let (left, right) = (peak(bars.first()), peak(bars.last()));
    let corner = if left < right { SeriesLabelPosition::UpperLeft } else { SeriesLabelPosition::UpperRight };
    let top = if left.min(right) > 1.0 - LEGEND_BAND { 1.0 / (1.0 - LEGEND_BAND) } else { 1.0 };
    (corner, top)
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

/// Held-out linear probes of the friction class from the observation, the tokens and the
/// observation with a short history (skipped, with a note, without 4 episodes and 2 classes).
fn run_probes(visits: &[Visit], tokens_of: Vec<Vec<f32>>, on_track: bool) -> Result<RunProbes> {
    let class: Vec<i64> = visits.iter().map(|v| friction_key(v.mu, on_track)).collect();
    let episode: Vec<usize> = visits.iter().map(|v| v.episode).collect();
    let history: Vec<Vec<f32>> = (0..visits.len())
        .map(|i| {
            let mut row = visits[i].obs.clone();
            for back in 1..=PROBE_HISTORY {
                let past = i.checked_sub(back).map(|j| &visits[j]).filter(|p| p.episode == visits[i].episode);
                let (dim_o, dim_a) = (visits[i].obs.len(), visits[i].act.len());
                match past {
                    Some(p) => row.extend(p.obs.iter().chain(&p.act).copied().chain([1.0])),
                    None => row.extend(std::iter::repeat_n(0.0, dim_o + dim_a + 1)),
                }
            }
            row
        })
        .collect();
    let features = [
        ("observation", visits.iter().map(|v| v.obs.clone()).collect::<Vec<_>>()),
        ("tokens", tokens_of),
        ("history", history),
    ];
    let mut probes = Vec::new();
    let classes: std::collections::BTreeSet<i64> = class.iter().copied().collect();
    if visits.last().is_some_and(|v| v.episode >= 3) && classes.len() >= 2 {
        for (name, rows) in features {
            let data = crate::probe::ProbeData { rows, class: class.clone(), episode: episode.clone() };
            probes.push((name, crate::probe::probe(&data, PROBE_MAX_TRAIN)?));
        }
    } else {
        println!("no probes: they need 4 episodes or more (one in four is held out) and two friction classes");
    }
    Ok(probes)
}

/// The t-SNE of (up to `a.tsne_points` of) the visited observations, as tsne.csv and tsne.png.
fn write_tsne(
    out: &Path,
    visits: &[Visit],
    dominant: &[usize],
    a: &AnalyzeArgs,
    experts: usize,
    set: &str,
) -> Result<()> {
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
    tsne_png(&out.join("tsne.png"), &points, experts, set)?;
    Ok(())
}

/// The first racetrack episode coloured by each state's dominant expert (one trace per expert).
fn write_trajectory(
    out: &Path,
    env: &Racetrack,
    ctx: &sacmoe_core::env::Context,
    visits: &[Visit],
    dominant: &[usize],
    experts: usize,
    title: &str,
) -> Result<()> {
    let paths: Vec<Vec<[f64; 2]>> = (0..experts)
        .map(|e| visits.iter().zip(dominant).filter(|(v, d)| v.episode == 0 && **d == e).map(|(v, _)| v.pos).collect())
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
    track_png(&out.join("trajectory_experts.png"), env.track(), &ctx.segments, title, &traces)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bars(groups: &[[f64; 4]]) -> Vec<(String, Vec<f64>)> {
        groups.iter().enumerate().map(|(i, g)| (i.to_string(), g.to_vec())).collect()
    }

    #[test]
    fn the_legend_goes_where_the_bars_leave_room() {
        // The paper's shape: spread on ice (left), one expert at 96% on the dry floor (right).
        let (corner, top) = legend_room(&bars(&[[0.2, 0.35, 0.36, 0.05], [0.01, 0.96, 0.02, 0.01]]));
        assert!(matches!(corner, SeriesLabelPosition::UpperLeft));
        assert_eq!(top, 1.0);
        let (corner, top) = legend_room(&bars(&[[0.9, 0.1, 0.0, 0.0], [0.3, 0.3, 0.2, 0.2]]));
        assert!(matches!(corner, SeriesLabelPosition::UpperRight));
        assert_eq!(top, 1.0);
        // Both ends tall: the axis grows so that the legend sits above every bar.
        let (_, top) = legend_room(&bars(&[[0.8, 0.1, 0.1, 0.0], [0.0, 0.95, 0.05, 0.0]]));
        assert!(top * (1.0 - LEGEND_BAND) >= 0.95, "top {top}");
        assert_eq!(legend_room(&[]).1, 1.0);
    }
}
