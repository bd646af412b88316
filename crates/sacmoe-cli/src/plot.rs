//! `sacmoe plot RUN...`: learning curves. Each argument is a run folder, or a folder of
//! `seed_*` run folders (one curve: the mean over seeds with its 95% confidence band). The
//! metric is a column of `progress.csv` (default `rollout/ep_rew_mean`) or, with `--eval`, of
//! `eval.csv` (default `eval/mean_reward`); the numbers behind the picture go to a CSV beside it.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context as _, Result};
use plotters::prelude::*;

use sacmoe_core::logs::read_csv;
use sacmoe_core::stats::MeanCi;

use crate::render::{draw_error, init_fonts, series_legend};

#[derive(clap::Args)]
pub struct PlotArgs {
    /// Run folders, or folders of seed_* run folders (one curve each).
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Column to plot (default: rollout/ep_rew_mean, or eval/mean_reward with --eval).
    #[arg(long)]
    metric: Option<String>,
    /// Plot eval.csv instead of progress.csv.
    #[arg(long)]
    eval: bool,
    /// PNG to write (the CSV of the curves goes beside it).
    #[arg(long, default_value = "curves.png")]
    out: PathBuf,
}

/// One curve: x values and, at each, the mean and CI over the seeds that logged it.
pub struct Curve {
    pub label: String,
    pub seeds: usize,
    pub points: Vec<(f64, MeanCi)>,
}

fn seed_dirs(path: &Path) -> Result<Vec<PathBuf>> {
    if path.join("progress.csv").exists() {
        return Ok(vec![path.to_path_buf()]);
    }
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(path)
        .with_context(|| format!("{} is neither a run folder nor a folder of seed_* runs", path.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("progress.csv").exists())
        .collect();
    dirs.sort();
    if dirs.is_empty() {
        bail!("{} holds no run folders (no progress.csv in it or its subfolders)", path.display());
    }
    Ok(dirs)
}

/// Reads the curve of `metric` against `time/total_timesteps` over the runs under `path`.
pub fn read_curve(path: &Path, file: &str, metric: &str) -> Result<Curve> {
    let dirs = seed_dirs(path)?;
    let mut series: Vec<Vec<(f64, f64)>> = Vec::new();
    for d in &dirs {
        let f = d.join(file);
        let (cols, rows) = read_csv(&f).with_context(|| format!("reading {}", f.display()))?;
        let find = |name: &str| {
            cols.iter()
                .position(|c| c == name)
                .with_context(|| format!("{} has no column {name:?}; it has: {}", f.display(), cols.join(", ")))
        };
        let (xi, yi) = (find("time/total_timesteps")?, find(metric)?);
        series.push(rows.iter().filter_map(|r| Some((r.get(xi).copied()??, r.get(yi).copied()??))).collect());
    }
    let mut xs: Vec<f64> = series.iter().flatten().map(|p| p.0).collect();
    xs.sort_by(f64::total_cmp);
    xs.dedup();
    let points = xs
        .into_iter()
        .map(|x| {
            let ys: Vec<f64> = series.iter().filter_map(|s| s.iter().find(|p| p.0 == x).map(|p| p.1)).collect();
            (x, MeanCi::of(&ys))
        })
        .collect();
    let label = path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned());
    Ok(Curve { label, seeds: dirs.len(), points })
}

pub fn cmd_plot(a: PlotArgs) -> Result<()> {
    let (file, default) =
        if a.eval { ("eval.csv", "eval/mean_reward") } else { ("progress.csv", "rollout/ep_rew_mean") };
    let metric = a.metric.clone().unwrap_or_else(|| default.to_string());
    let curves: Vec<Curve> = a.runs.iter().map(|r| read_curve(r, file, &metric)).collect::<Result<_>>()?;
    draw(&a.out, &curves, &metric)?;
    let csv_path = a.out.with_extension("csv");
    let mut records = Vec::new();
    for c in &curves {
        for (x, m) in &c.points {
            records.push(vec![
                c.label.clone(),
                c.seeds.to_string(),
                x.to_string(),
                m.mean.to_string(),
                sacmoe_core::logs::csv_number(m.ci95),
                m.n.to_string(),
            ]);
        }
    }
    let csv = sacmoe_core::logs::csv_text(&["curve", "seeds", "step", "mean", "ci95", "n"], &records);
    sacmoe_core::logs::write_atomic(&csv_path, csv.as_bytes())?;
    println!("wrote {} and {}", a.out.display(), csv_path.display());
    Ok(())
}

pub fn draw(out: &Path, curves: &[Curve], metric: &str) -> Result<()> {
    init_fonts();
    let pts = || curves.iter().flat_map(|c| c.points.iter());
    let (x0, x1) = pts().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (y0, y1) = pts().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
        let ci = if p.1.ci95.is_nan() { 0.0 } else { p.1.ci95 };
        (a.min(p.1.mean - ci), b.max(p.1.mean + ci))
    });
    if !(x0.is_finite() && y0.is_finite()) {
        bail!("no values of {metric} to plot");
    }
    let pad = ((y1 - y0) * 0.05).max(1e-6);
    let root = BitMapBackend::new(out, (900, 560)).into_drawing_area();
    let err = draw_error(out);
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{metric} (mean and 95% CI over seeds)"), ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1.max(x0 + 1.0), (y0 - pad)..(y1 + pad))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("environment steps")
        .y_desc(metric)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    for (i, c) in curves.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let band: Vec<(f64, f64)> = c
            .points
            .iter()
            .map(|(x, m)| (*x, m.mean + if m.ci95.is_nan() { 0.0 } else { m.ci95 }))
            .chain(c.points.iter().rev().map(|(x, m)| (*x, m.mean - if m.ci95.is_nan() { 0.0 } else { m.ci95 })))
            .collect();
        chart.draw_series(std::iter::once(Polygon::new(band, color.mix(0.2).filled()))).map_err(err)?;
        chart
            .draw_series(LineSeries::new(c.points.iter().map(|(x, m)| (*x, m.mean)), color.stroke_width(2)))
            .map_err(err)?
            .label(format!("{} ({} seed{})", c.label, c.seeds, if c.seeds == 1 { "" } else { "s" }))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    series_legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    root.present().map_err(err)?;
    Ok(())
}
