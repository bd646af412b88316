//! `sacmoe render --env walker2d --policy RUN [--policy RUN ...]`: the paper's Figure 5, the
//! torso angle of each policy over one evaluation episode (the same context and start for
//! all, as `eval` meets them), one panel per policy, the floor's friction under the torso as a
//! band beneath the trace and each change of friction (a mode switch) marked; the numbers
//! behind it in a CSV beside the PNG.

use anyhow::{bail, Context as _, Result};
use plotters::prelude::*;

use sacmoe_agent::eval::eval_seed_base;
use sacmoe_agent::eval::evaluate_episode;
use sacmoe_agent::run_eval::load_policy;
use sacmoe_agent::run_folder::{check_policy_fits, make_env};
use sacmoe_core::env::Info;

use crate::render::{draw_error, friction_color, init_fonts};
use crate::shared::{run_label, RenderArgs};

/// Walker2d-v5's observation: `qpos[1..]` then `qvel`, so the torso angle `qpos[2]` is entry 1
/// and the forward velocity `qvel[0]` entry 8 (SAC-UPTrue appends the friction after them).
const TORSO_ANGLE: usize = 1;
const FORWARD_VELOCITY: usize = 8;

/// One policy's episode: per step the friction under the torso, the torso angle and the
/// forward velocity; and what the episode came to.
struct Traced {
    label: String,
    steps: Vec<[f64; 3]>,
    distance: f64,
    fell: bool,
}

pub fn render_walker(a: &RenderArgs) -> Result<()> {
    if a.policy.is_empty() {
        bail!("--env walker2d draws trained policies: give --policy RUN (repeat it to compare several)");
    }
    if !a.assumed_mu.is_empty() || a.gif.is_some() {
        bail!("--assumed-mu and --gif are for the racetrack; for walker2d give --policy RUN");
    }
    sacmoe_agent::device::set_threads(1);
    let base = eval_seed_base(a.seed);
    let mut traced = Vec::new();
    let mut set_name = String::new();
    for run in &a.policy {
        let (mut cfg, mut policy, dims) = load_policy(run, tch::Device::Cpu)?;
        let trained_on = cfg.env.name.clone();
        cfg.raw.env.name = a.env.clone();
        let set = a
            .context
            .as_deref()
            .map(|spec| sacmoe_envs::resolve_contexts(&cfg.env, spec))
            .transpose()
            .with_context(|| format!("--contexts for {}", run.display()))?;
        let mut env = make_env(&cfg)?;
        check_policy_fits(run, &trained_on, dims, &a.env, &*env)?;
        if set_name.is_empty() {
            set_name = set.as_ref().map_or_else(|| cfg.env.walker2d.contexts.clone(), |s| s.name().to_string());
        }
        let mut steps = Vec::new();
        let mut observe = |obs: &[f32], info: &Info| {
            steps.push([info.mode.unwrap_or(f64::NAN), f64::from(obs[TORSO_ANGLE]), f64::from(obs[FORWARD_VELOCITY])]);
            policy(obs, info)
        };
        let ep = evaluate_episode(&mut *env, &mut observe, a.episode, base, set.as_ref())?;
        let metric = |k: &str| ep.metrics.iter().find(|(name, _)| name == k).map_or(f64::NAN, |(_, v)| *v);
        let limit = env.max_episode_steps().unwrap_or(usize::MAX);
        let name = run_label(run);
        traced.push(Traced {
            label: format!("{} ({name})", cfg.algo.name()),
            steps,
            distance: metric("distance"),
            fell: ep.len < limit,
        });
    }
    for t in &traced {
        let end = if t.fell { format!("fell after {} steps", t.steps.len()) } else { "did not fall".into() };
        println!("{}: {:.1} m, {end}", t.label, t.distance);
    }
    let records: Vec<Vec<String>> = traced
        .iter()
        .flat_map(|t| {
            let row = |(k, [mu, angle, v]): (usize, &[f64; 3])| {
                vec![t.label.clone(), k.to_string(), mu.to_string(), angle.to_string(), v.to_string()]
            };
            t.steps.iter().enumerate().map(row)
        })
        .collect();
    let head = ["policy", "step", "friction", "torso_angle_rad", "forward_velocity_mps"];
    let csv = sacmoe_core::logs::csv_text(&head, &records);
    let csv_path = a.out.with_extension("csv");
    sacmoe_core::logs::write_atomic(&csv_path, csv.as_bytes())?;
    traces_png(&a.out, &traced, &format!("walker2d · {set_name} · episode {}", a.episode))?;
    println!("wrote {} and {}", a.out.display(), csv_path.display());
    Ok(())
}

fn traces_png(out: &std::path::Path, traced: &[Traced], title: &str) -> Result<()> {
    init_fonts();
    let err = draw_error(out);
    let root = BitMapBackend::new(out, (1000, 260 * traced.len() as u32 + 40)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(title, ("sans-serif", 20)).map_err(err)?;
    let longest = traced.iter().map(|t| t.steps.len()).max().unwrap_or(1).max(1) as f64;
    let (lo, hi) = traced
        .iter()
        .flat_map(|t| t.steps.iter().map(|s| s[1]))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
    if !lo.is_finite() {
        bail!("no steps to trace");
    }
    let pad = ((hi - lo) * 0.08).max(0.05);
    let band = 0.12 * (hi - lo + 2.0 * pad);
    let (y0, y1) = (lo - pad - band, hi + pad);
    for (panel, t) in root.split_evenly((traced.len(), 1)).iter().zip(traced) {
        let end = if t.fell { "fell" } else { "did not fall" };
        let mut chart = ChartBuilder::on(panel)
            .caption(format!("{}: {:.1} m, {end}", t.label, t.distance), ("sans-serif", 15))
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..longest, y0..y1)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("step")
            .x_label_formatter(&|x| format!("{x:.0}"))
            .y_desc("torso angle (rad)")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(err)?;
        // The friction under the torso, as a coloured band under the trace.
        chart
            .draw_series(t.steps.iter().enumerate().map(|(k, s)| {
                let color = friction_color(s[0]);
                Rectangle::new([(k as f64, y0), (k as f64 + 1.0, y0 + band)], color.filled())
            }))
            .map_err(err)?;
        // Each mode switch: a dashed vertical line.
        let switches: Vec<usize> = (1..t.steps.len()).filter(|&k| t.steps[k][0] != t.steps[k - 1][0]).collect();
        for k in switches {
            let x = k as f64;
            chart
                .draw_series(DashedLineSeries::new(vec![(x, y0), (x, y1)], 4, 4, BLACK.mix(0.5).stroke_width(1)))
                .map_err(err)?;
        }
        let pts: Vec<(f64, f64)> = t.steps.iter().enumerate().map(|(k, s)| (k as f64, s[1])).collect();
        chart.draw_series(LineSeries::new(pts, RGBColor(200, 20, 20).stroke_width(2))).map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}
