//! `sacmoe analyze --run DIR --contexts SET --out FIGDIR`: the router analysis of a SAC-MoE
//! racetrack run (SPEC §7, P3). Rolls the policy out over the context set (deterministic
//! actions, the evaluation episodes every policy meets) and writes, with the numbers behind
//! each figure as CSV: (a) the fraction of token activations per expert for each friction
//! value under the car (`expert_activation.png/.csv`, fractions sum to 1 per friction), (c)
//! per-step traces of friction, lateral offset and speed (`traces.csv`), (d) the first
//! episode's trajectory coloured by the dominant expert (`trajectory_experts.png`).

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::{bail, Context as _, Result};
use plotters::prelude::*;

use sacmoe_agent::device::set_threads;
use sacmoe_agent::train::{eval_seed_base, load_agent};
use sacmoe_core::Env;
use sacmoe_envs::racetrack::driver::run_episode;
use sacmoe_envs::racetrack::Racetrack;

use crate::render::{draw_error, init_fonts, series_legend, track_png, Trace};

#[derive(clap::Args)]
pub struct AnalyzeArgs {
    /// A SAC-MoE run folder.
    #[arg(long)]
    run: PathBuf,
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
}

/// One step of a rollout: the observation acted on, the friction under the car, its lateral
/// offset and speed, its position.
struct Visit {
    episode: usize,
    step: usize,
    obs: Vec<f32>,
    mu: f64,
    lateral: f64,
    speed: f64,
    pos: [f64; 2],
}

/// Friction rounded to a 0.05 grid (the evaluation sets draw continuous values).
fn friction_bin(mu: f64) -> i64 {
    (mu * 20.0).round() as i64
}

pub fn cmd_analyze(a: AnalyzeArgs) -> Result<()> {
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    set_threads(1);
    let (cfg, sac, _) = load_agent(&a.run, tch::Device::Cpu)?;
    if !cfg.algo.is_moe() {
        bail!("{} is a {} run; analyze needs a SAC-MoE run (its router)", a.run.display(), cfg.algo.name());
    }
    let env_name = a.env.clone().unwrap_or_else(|| cfg.env.name.clone());
    let mut env = crate::race::racetrack(&env_name, &cfg.env.racetrack, a.contexts.as_deref())?;
    let set = env.contexts().clone();
    let space = env.action_space().clone();
    let base = eval_seed_base(a.seed);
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
                    lateral: l,
                    speed: st.car.speed(),
                    pos: [st.car.x, st.car.y],
                });
            }
            step += 1;
            let u = space.unscale(&sac.act(obs, None));
            [u[0], u[1]]
        };
        run_episode(&mut env, base.wrapping_add(ep as u64), Some(ctx), &mut act)?;
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;

    // Routing of every visited observation, in chunks.
    let dim = env.observation_space().dim();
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
    sacmoe_core::logs::write_atomic(&a.out.join("expert_activation.csv"), csv.as_bytes())?;
    activation_png(&a.out.join("expert_activation.png"), &bars, experts, set.name())?;

    // (c) traces.
    let mut tr = String::from("episode,step,friction,lateral_offset_m,speed_mps,dominant_expert\n");
    for (v, d) in visits.iter().zip(&dominant) {
        tr.push_str(&format!("{},{},{},{},{},{d}\n", v.episode, v.step, v.mu, v.lateral, v.speed));
    }
    sacmoe_core::logs::write_atomic(&a.out.join("traces.csv"), tr.as_bytes())?;

    // (d) the first episode coloured by the dominant expert: one trace per expert.
    let ctx = first_ctx.context("no episode ran")?;
    let paths: Vec<Vec<[f64; 2]>> = (0..experts)
        .map(|e| visits.iter().zip(&dominant).filter(|(v, d)| v.episode == 0 && **d == e).map(|(v, _)| v.pos).collect())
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
        &a.out.join("trajectory_experts.png"),
        env.track(),
        &ctx.segments,
        &format!("{} · {} · episode 0 by dominant expert", env_name, set.name()),
        &traces,
    )?;
    println!(
        "analyzed {} steps of {} episodes on {}: {} friction values; wrote expert_activation.png/.csv, traces.csv, \
         trajectory_experts.png in {}",
        visits.len(),
        a.episodes,
        set.name(),
        counts.len(),
        a.out.display()
    );
    Ok(())
}

fn expert_color(e: usize) -> RGBColor {
    let c = Palette99::pick(e).to_rgba();
    RGBColor(c.0, c.1, c.2)
}

fn activation_png(out: &std::path::Path, bars: &[(f64, Vec<f64>)], experts: usize, set: &str) -> Result<()> {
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
        .x_label_formatter(&|x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 {
                labels.get(i as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .x_desc("friction under the car")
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
