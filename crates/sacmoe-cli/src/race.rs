//! The racetrack commands: `drive` (the reference driver over a context set), `render` (a PNG
//! of the track, its friction and a driven trajectory; a GIF of the episode) and `bench-env`
//! (environment steps per second, with highway-env's in the same run under `--peers`).

use crate::shared::{run_label, RenderArgs};
use std::process::Command;
use std::time::Instant;

use anyhow::{bail, Context as _, Result};
use rand::{Rng, SeedableRng};
use serde::Serialize;
use serde_json::{json, Value};

use sacmoe_agent::device::set_threads;
use sacmoe_agent::eval::eval_seed_base;
use sacmoe_agent::eval::{EpisodeOutcome, EvalSummary};
use sacmoe_core::config::{EnvConfig, RacetrackObservation, RacetrackOptions};
use sacmoe_core::stats::MeanCi;
use sacmoe_core::Env;
use sacmoe_envs::racetrack::driver::{drive_episode, run_episode, Driver, Plan};
use sacmoe_envs::racetrack::{Racetrack, TrackId};

use crate::bench::{ensure_python_packages, peak_rss_mib, python};
use crate::render::{episode_gif, track_png, Trace};

const HIGHWAY_PIN: &[&str] = &["highway-env==1.12.1", "gymnasium==1.2.2"];
/// What scripts/env.sh installs for MuJoCo (the same pins).
const WALKER_PIN: &[&str] = &["mujoco==3.17.0", "gymnasium[mujoco]==1.2.2"];

fn track_id(env: &str) -> Result<TrackId> {
    sacmoe_envs::racetrack_id(env)
        .with_context(|| format!("--env {env:?} is not a racetrack; use racetrack-track1 or racetrack-track2"))
}

/// The racetrack `env` with `opts`, its context set replaced by `contexts` when given.
pub(crate) fn racetrack(env: &str, opts: &RacetrackOptions, contexts: Option<&str>) -> Result<Racetrack> {
    let mut opts = opts.clone();
    if let Some(c) = contexts {
        opts.contexts = c.to_string();
    }
    let key = if contexts.is_some() { "--contexts" } else { "env.racetrack.contexts" };
    Racetrack::new(track_id(env)?, &opts).with_context(|| key.to_string())
}

/// A result is never printed as NaN: a non-finite return means the simulation left its valid
/// range, which is an error.
fn finite_episode(episode: usize, ret: f64) -> Result<()> {
    if !ret.is_finite() {
        bail!("episode {episode}: the simulation produced a non-finite return ({ret}); frictions must lie in (0, 2]");
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct DriveArgs {
    /// racetrack-track1, racetrack-track2 or walker2d (needs MuJoCo).
    #[arg(long, default_value = "racetrack-track1")]
    env: String,
    /// Context set: track1-train, track1-eval:L|M|H|LM|LH|MH|LMH, track2-eval:..., uniform:MU,
    /// or a layout file (.toml). Default: the track's own set.
    #[arg(long = "contexts", visible_alias = "context")]
    context: Option<String>,
    /// The friction the driver plans its speeds for.
    #[arg(long, default_value_t = 1.0)]
    assumed_mu: f64,
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    /// Evaluation seed: episode i meets the same context and start for every policy.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON object (summary and episodes) instead of a table.
    #[arg(long)]
    json: bool,
    /// What the driver knows of the friction: `fixed` (--assumed-mu everywhere), `oracle` (the
    /// true friction everywhere: it reads the context), `sensing` (the friction under the car,
    /// trusted for --horizon metres, --worst-mu beyond: the best a policy that feels its grip
    /// but cannot see ahead could do).
    #[arg(long, value_enum, default_value_t = PlanArg::Fixed)]
    plan: PlanArg,
    /// The sensing plan's friction beyond its horizon.
    #[arg(long, default_value_t = 0.25)]
    worst_mu: f64,
    /// The sensing plan's horizon (m).
    #[arg(long, default_value_t = 10.0)]
    horizon: f64,
    /// Also report the mean discounted return from the start with this discount (SAC's gamma
    /// is 0.99): how the learner's objective ranks the plan.
    #[arg(long)]
    gamma: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum PlanArg {
    Fixed,
    Oracle,
    Sensing,
}

/// What `drive` and `eval` report for a context set.
#[derive(Debug, Clone, Serialize)]
pub struct RaceSummary {
    pub episodes: usize,
    pub laps: MeanCi,
    pub progress_laps: MeanCi,
    /// Mean lap time of the episodes that completed a lap (their own mean lap time each).
    pub lap_time: MeanCi,
    pub crash_rate: MeanCi,
    pub ret: MeanCi,
}

impl RaceSummary {
    /// The racetrack's metrics of an evaluation summary.
    pub fn of(res: &EvalSummary) -> Self {
        Self {
            episodes: res.episodes,
            laps: res.metric("laps"),
            progress_laps: res.metric("progress_laps"),
            lap_time: res.metric("lap_time"),
            crash_rate: res.metric("crashed"),
            ret: res.ret,
        }
    }

    pub fn line(&self) -> String {
        format!(
            "laps {:.2} | lap time {:.1} s | crash rate {:.2} | progress {:.2} laps | return {:.1}",
            self.laps, self.lap_time, self.crash_rate, self.progress_laps, self.ret
        )
    }
}

pub fn cmd_drive(a: DriveArgs) -> Result<()> {
    crate::limits::episodes("--episodes", a.episodes)?;
    if let Err(m) = sacmoe_envs::contexts::check_friction(a.assumed_mu) {
        bail!("--assumed-mu: {m}");
    }
    let mut env = racetrack(&a.env, &RacetrackOptions::default(), a.context.as_deref())?;
    let set = env.contexts().clone();
    let mut driver = match a.plan {
        PlanArg::Fixed => Driver::new(&env, a.assumed_mu),
        PlanArg::Oracle => Driver::with_plan(&env, Plan::Oracle),
        PlanArg::Sensing => {
            if let Err(m) = sacmoe_envs::contexts::check_friction(a.worst_mu) {
                bail!("--worst-mu: {m}");
            }
            if !(a.horizon >= 0.0 && a.horizon.is_finite()) {
                bail!("--horizon {} must be a distance in m >= 0", a.horizon);
            }
            Driver::with_plan(&env, Plan::Sensing { worst: a.worst_mu, horizon_m: a.horizon })
        }
    };
    let who = match a.plan {
        PlanArg::Fixed => format!("reference driver assuming mu {}", short(a.assumed_mu)),
        PlanArg::Oracle => "reference driver knowing the friction everywhere (oracle)".to_string(),
        PlanArg::Sensing => {
            format!(
                "reference driver feeling its friction, {} m ahead, assuming mu {} beyond",
                short(a.horizon),
                short(a.worst_mu)
            )
        }
    };
    // The evaluation episodes of `eval`: the same contexts and starts for every policy.
    let base = eval_seed_base(a.seed);
    let (mut eps, mut outcomes) = (Vec::new(), Vec::new());
    for i in 0..a.episodes {
        sacmoe_agent::eval::stop_between_episodes(i, a.episodes)?;
        let ep = drive_episode(&mut env, &mut driver, base.wrapping_add(i as u64), Some(set.episode_context(base, i)))?;
        finite_episode(i, ep.ret)?;
        outcomes.push(EpisodeOutcome {
            context_id: Some(ep.context_id),
            ret: ep.ret,
            len: ep.steps,
            metrics: env.episode_metrics(),
        });
        eps.push(ep);
    }
    let summary = RaceSummary::of(&EvalSummary::new(Some(set.name().to_string()), outcomes));
    if let Some(g) = a.gamma {
        if !(0.0..=1.0).contains(&g) {
            bail!("--gamma {g} must be in [0, 1]");
        }
    }
    let discounted = a.gamma.map(|g| MeanCi::of(&eps.iter().map(|e| e.discounted_return(g)).collect::<Vec<_>>()));
    if a.json {
        let out = json!({
            "env": a.env, "contexts": set.name(), "assumed_mu": a.assumed_mu, "plan": format!("{:?}", a.plan).to_lowercase(), "seed": a.seed,
            "summary": summary, "discounted_return": discounted, "gamma": a.gamma, "episodes": eps,
        });
        println!("{out}");
    } else {
        println!(
            "{} on {}, {who}, {} episodes:\n  {}{}",
            a.env,
            set.name(),
            a.episodes,
            summary.line(),
            discounted
                .map(|d| format!(
                    " | discounted return (gamma {}) {:.1} ± {:.1}",
                    a.gamma.unwrap_or(0.0),
                    d.mean,
                    d.ci95
                ))
                .unwrap_or_default()
        );
    }
    Ok(())
}

type Actor = Box<dyn FnMut(&Racetrack, &[f32]) -> [f32; 2]>;

pub fn cmd_render(a: RenderArgs) -> Result<()> {
    if a.env.starts_with("walker2d") {
        #[cfg(feature = "mujoco")]
        return crate::walker_traces::render_walker(&a);
        #[cfg(not(feature = "mujoco"))]
        return Err(sacmoe_envs::MakeError::NeedsMujoco { name: a.env.clone() }.into());
    }
    let mut drivers = a.assumed_mu.clone();
    if drivers.is_empty() && a.policy.is_empty() {
        drivers.push(1.0);
    }
    if let Some(m) = drivers.iter().find_map(|&mu| sacmoe_envs::contexts::check_friction(mu).err()) {
        bail!("--assumed-mu: {m}");
    }
    // Each policy drives its own copy of the environment, with its observation options; the
    // drivers drive one with the default options. All draw the same episode's context.
    set_threads(1);
    let mut actors: Vec<(Racetrack, Actor, String)> = Vec::new();
    for run in &a.policy {
        let (cfg, mut policy, dims) = sacmoe_agent::run_eval::load_policy(run, tch::Device::Cpu)?;
        let env = racetrack(&a.env, &cfg.env.racetrack, a.context.as_deref())?;
        sacmoe_agent::run_folder::check_policy_fits(run, &cfg.env.name, dims, &a.env, &env)?;
        let space = env.action_space().clone();
        // The info a policy may read: the friction under the car (SAC-Sw's oracle switch).
        let act = move |e: &Racetrack, obs: &[f32]| {
            let mode = e.state().map(|st| sacmoe_envs::contexts::mode_at(&st.context.segments, st.s));
            let u = space.unscale(&policy(obs, &sacmoe_core::env::Info { mode, ..Default::default() }));
            [u[0], u[1]]
        };
        actors.push((env, Box::new(act), format!("{} ({})", cfg.algo.name(), run_label(run))));
    }
    for mu in drivers {
        let env = racetrack(&a.env, &RacetrackOptions::default(), a.context.as_deref())?;
        let mut driver = Driver::new(&env, mu);
        let act = move |e: &Racetrack, _: &[f32]| driver.act(e);
        actors.push((env, Box::new(act), format!("driver assuming mu {}", short(mu))));
    }
    let set = actors[0].0.contexts().clone();
    let base = eval_seed_base(a.seed);
    let ctx = set.episode_context(base, a.episode);
    let mut episodes = Vec::new();
    for (env, act, who) in &mut actors {
        let ep = run_episode(env, base.wrapping_add(a.episode as u64), Some(ctx.clone()), &mut **act)?;
        finite_episode(a.episode, ep.ret)?;
        let summary = format!(
            "{} lap{}{}, {}",
            ep.laps,
            if ep.laps == 1 { "" } else { "s" },
            ep.lap_times.first().map(|t| format!(" ({t:.1} s)")).unwrap_or_default(),
            if ep.crashed { "crashed" } else { "no crash" }
        );
        println!("{who}: {summary}");
        episodes.push((ep, format!("{who}: {summary}")));
    }
    let palette = [
        plotters::style::RGBColor(200, 20, 20),
        plotters::style::RGBColor(0, 150, 60),
        plotters::style::RGBColor(140, 30, 170),
        plotters::style::RGBColor(20, 20, 20),
    ];
    let traces: Vec<Trace<'_>> = episodes
        .iter()
        .enumerate()
        .map(|(i, (ep, label))| Trace {
            path: &ep.path,
            color: palette[i % palette.len()],
            label: label.clone(),
            crashed: ep.crashed,
            dots: false,
        })
        .collect();
    let title = format!("{} · {} · episode {}", a.env, set.name(), a.episode);
    let env = &actors[0].0;
    track_png(&a.out, env.track(), &ctx.segments, &title, &traces)?;
    println!("wrote {}", a.out.display());
    if let (Some(gif), Some((ep, label))) = (&a.gif, episodes.first()) {
        episode_gif(gif, env.track(), &ctx.segments, &format!("{} · {label}", set.name()), &ep.path, &ep.yaw, 100)?;
        println!("wrote {} ({} frames)", gif.display(), ep.path.len());
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct BenchEnvArgs {
    /// racetrack-track1, racetrack-track2 or walker2d (needs MuJoCo).
    #[arg(long, default_value = "racetrack-track1")]
    env: String,
    /// Environment steps per measurement (walker2d: a tenth of it).
    #[arg(long, default_value_t = 200_000)]
    steps: usize,
    /// One observation mode (grid-state, grid, state); default: all three.
    #[arg(long)]
    observation: Option<String>,
    /// Also time the Python reference in this run: highway-env's racetrack-v0 (installed into
    /// the project's venv), or Gymnasium's Walker2d-v5 for walker2d.
    #[arg(long)]
    peers: bool,
    #[arg(long)]
    json: bool,
}

fn parse_observation(s: &str) -> Result<RacetrackObservation> {
    Ok(match s {
        "grid-state" => RacetrackObservation::GridState,
        "grid" => RacetrackObservation::Grid,
        "state" => RacetrackObservation::State,
        _ => bail!("--observation {s:?}: use grid-state, grid or state"),
    })
}

/// Steps per second through the standard wrappers, uniform random actions, resets included.
/// `observation` is the racetrack's mode (None for other environments).
fn time_env(name: &str, observation: Option<RacetrackObservation>, steps: usize) -> Result<Value> {
    let mut cfg = EnvConfig { name: name.into(), ..Default::default() };
    if let Some(observation) = observation {
        cfg.racetrack = RacetrackOptions { observation, ..Default::default() };
    }
    let mut env = sacmoe_envs::make_env(&cfg)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    env.reset(Some(0), &Default::default())?;
    let (low, high) = (env.action_space().low().to_vec(), env.action_space().high().to_vec());
    let mut a = vec![0.0f32; low.len()];
    let (mut episodes, mut checksum) = (0usize, 0.0f64);
    let t = Instant::now();
    for _ in 0..steps {
        for (i, a) in a.iter_mut().enumerate() {
            *a = rng.random_range(low[i]..high[i]);
        }
        let step = env.step(&a)?;
        checksum += step.reward;
        if step.done() {
            episodes += 1;
            env.reset(None, &Default::default())?;
        }
    }
    let secs = t.elapsed().as_secs_f64();
    let mode = match observation {
        Some(RacetrackObservation::GridState) => "grid-state",
        Some(RacetrackObservation::Grid) => "grid",
        Some(RacetrackObservation::State) => "state",
        None => "default",
    };
    Ok(json!({
        "observation": mode, "obs_dim": env.observation_space().dim(), "steps": steps,
        "episodes": episodes, "steps_per_s": steps as f64 / secs, "checksum": checksum,
    }))
}

/// Runs the Python peers' benchmark (experiments/env_bench.py) on `env` and returns its JSON line.
fn python_bench(modules: &str, pins: &[&str], env: &str, steps: usize) -> Result<Value> {
    let py = python()?;
    ensure_python_packages(&py, modules, pins)?;
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../experiments/env_bench.py");
    let out = Command::new(&py).arg(path).args(["--env", env, "--steps", &steps.to_string()]).output()?;
    if !out.status.success() {
        bail!("experiments/env_bench.py --env {env} failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    Ok(serde_json::from_str(text.lines().last().unwrap_or("{}"))?)
}

pub fn cmd_bench_env(a: BenchEnvArgs) -> Result<()> {
    let walker = a.env == "walker2d";
    if !walker {
        track_id(&a.env).context("bench-env times the racetracks and walker2d")?;
    }
    let modes = match (&a.observation, walker) {
        (_, true) => vec![None],
        (Some(m), false) => vec![Some(parse_observation(m)?)],
        (None, false) => {
            [RacetrackObservation::GridState, RacetrackObservation::Grid, RacetrackObservation::State].map(Some).into()
        }
    };
    let steps = if walker { a.steps / 10 } else { a.steps }.max(1);
    // Three rounds, the modes alternating (the VM drifts), the median round per mode.
    for &m in &modes {
        time_env(&a.env, m, steps / 20 + 1)?;
    }
    let mut rounds: Vec<Vec<Value>> = vec![Vec::new(); modes.len()];
    for _ in 0..3 {
        for (i, &m) in modes.iter().enumerate() {
            rounds[i].push(time_env(&a.env, m, steps)?);
        }
    }
    let mut ours = Vec::new();
    for mut r in rounds {
        r.sort_by(|x, y| x["steps_per_s"].as_f64().unwrap_or(0.0).total_cmp(&y["steps_per_s"].as_f64().unwrap_or(0.0)));
        let (lo, hi) = (r[0]["steps_per_s"].clone(), r[2]["steps_per_s"].clone());
        let mut med = r[1].clone();
        med["steps_per_s_min"] = lo;
        med["steps_per_s_max"] = hi;
        if !a.json {
            println!(
                "{} {:>10} (obs {:>3}): {:>9.0} steps/s (median of 3 rounds; {:.0} to {:.0})",
                a.env,
                med["observation"].as_str().unwrap_or(""),
                med["obs_dim"],
                med["steps_per_s"].as_f64().unwrap_or(0.0),
                med["steps_per_s_min"].as_f64().unwrap_or(0.0),
                med["steps_per_s_max"].as_f64().unwrap_or(0.0),
            );
        }
        ours.push(med);
    }
    let peer = match (a.peers, walker) {
        (false, _) => None,
        (true, false) => Some(python_bench("highway_env, gymnasium", HIGHWAY_PIN, "racetrack", 300)?),
        // scripts/env.sh installs the pinned mujoco and gymnasium into the venv.
        (true, true) => Some(python_bench("mujoco, gymnasium, imageio", WALKER_PIN, "walker2d", 20_000)?),
    };
    let peer_name = if walker { "Gymnasium Walker2d-v5" } else { "highway-env racetrack-v0" };
    if let (false, Some(p)) = (a.json, &peer) {
        let theirs = p["steps_per_s"].as_f64().unwrap_or(f64::NAN);
        let ratios: Vec<String> = ours
            .iter()
            .map(|r| {
                let x = r["steps_per_s"].as_f64().unwrap_or(0.0) / theirs;
                format!("{} {x:.0}x", r["observation"].as_str().unwrap_or(""))
            })
            .collect();
        println!(
            "{peer_name} ({}): {theirs:.1} steps/s (ours: {})",
            p["version"].as_str().unwrap_or("?"),
            ratios.join(", ")
        );
    }
    if let (false, Some(mib)) = (a.json, peak_rss_mib()) {
        println!("peak memory (this process): {mib:.0} MiB");
    }
    if a.json {
        let key = if walker { "gymnasium" } else { "highway_env" };
        println!("{}", json!({ "env": a.env, "ours": ours, key: peer, "peak_rss_mib": peak_rss_mib() }));
    }
    Ok(())
}

/// A number for a label: as given where it is of an everyday size, else in scientific form
/// (`1e-300`, not three hundred digits).
fn short(x: f64) -> String {
    if x == 0.0 || (1e-4..1e6).contains(&x.abs()) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}
