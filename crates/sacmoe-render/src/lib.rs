//! Pictures of the racetrack with plotters: the road coloured by the friction of each region,
//! lane lines, region boundaries, and driven trajectories (PNG), or an episode as an animated
//! GIF. y is flipped so the tracks look as in the paper's figures. The font is bundled, so
//! this works on a machine without any fonts installed.

use std::path::Path;
use std::sync::Once;

use anyhow::{anyhow, Context as _, Result};
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};
use sacmoe_core::env::Segment;
use sacmoe_envs::contexts::mode_at;
use sacmoe_envs::racetrack::env::BODY;
use sacmoe_envs::racetrack::track::Track;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the bundled font as "sans-serif" (once per process).
pub fn init_fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType file compiled into the binary.
        let _ = register_font("sans-serif", FontStyle::Normal, FONT);
        let _ = register_font("sans-serif", FontStyle::Bold, FONT);
    });
}

/// Friction to colour, one hue per surface type of design §6.1: low (0.25-0.35) blue, medium
/// (0.45-0.60) orange, high (0.80-1.00) asphalt grey, darker as the friction grows.
pub fn friction_color(mu: f64) -> RGBColor {
    let stops = [
        (0.25, (40.0, 90.0, 200.0)),
        (0.35, (110.0, 160.0, 240.0)),
        (0.45, (250.0, 195.0, 90.0)),
        (0.60, (225.0, 120.0, 30.0)),
        (0.80, (165.0, 165.0, 165.0)),
        (1.00, (95.0, 95.0, 95.0)),
    ];
    let mu = mu.clamp(stops[0].0, stops[stops.len() - 1].0);
    let i = stops.iter().rposition(|s| s.0 <= mu).unwrap_or(0).min(stops.len() - 2);
    let (a, b) = (stops[i], stops[i + 1]);
    let t = (mu - a.0) / (b.0 - a.0);
    let mix = |x: f64, y: f64| (x + t * (y - x)).round() as u8;
    RGBColor(mix(a.1 .0, b.1 .0), mix(a.1 .1, b.1 .1), mix(a.1 .2, b.1 .2))
}

/// A trajectory to draw.
pub struct Trace<'a> {
    pub path: &'a [[f64; 2]],
    pub color: RGBColor,
    pub label: String,
    pub crashed: bool,
    /// Draw the points, not a line through them (for paths split into pieces).
    pub dots: bool,
}

fn flip(p: [f64; 2]) -> (f64, f64) {
    (p[0], -p[1])
}

/// Plot ranges with a margin, in the flipped frame, and a pixel size of the same aspect.
fn frame(track: &Track, width: u32) -> ((f64, f64), (f64, f64), (u32, u32)) {
    let (lo, hi) = track.road_bounds();
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    let lane = &track.lanes[0];
    let n = lane.length().ceil() as usize;
    for k in 0..n {
        for l in [lo, hi] {
            let (x, y) = flip(lane.position(k as f64, l));
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    let m = 6.0;
    let (xr, yr) = ((x0 - m, x1 + m), (y0 - m, y1 + m));
    let height = ((width as f64 - 60.0) * (yr.1 - yr.0) / (xr.1 - xr.0) + 110.0) as u32;
    (xr, yr, (width, height))
}

/// Maps plotters' errors to one that names the file being drawn.
pub fn draw_error<E: std::error::Error + Send + Sync>(
    out: &Path,
) -> impl Fn(DrawingAreaErrorKind<E>) -> anyhow::Error + Copy + '_ {
    move |e| anyhow!("drawing {} failed: {e}", out.display())
}

/// Draws the legend of the series labelled so far, framed on a translucent white box.
pub fn series_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    position: SeriesLabelPosition,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| anyhow!("drawing the legend failed: {e}"))
}

/// The label of category `i` for an axis tick at `x = i` (categories at the integers), empty
/// between them.
pub fn index_label(labels: &[String], x: f64) -> String {
    let i = x.round();
    if (x - i).abs() < 1e-6 && i >= 0.0 {
        labels.get(i as usize).cloned().unwrap_or_default()
    } else {
        String::new()
    }
}

pub type Chart<'a, DB> =
    ChartContext<'a, DB, Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>>;

fn draw_road<DB: DrawingBackend>(chart: &mut Chart<'_, DB>, track: &Track, segments: &[Segment]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let lane = &track.lanes[0];
    let (lo, hi) = track.road_bounds();
    let step = 1.0;
    let n = (lane.length() / step).ceil() as usize;
    let ds = lane.length() / n as f64;
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {e}");
    chart
        .draw_series((0..n).map(|k| {
            let (s0, s1) = (k as f64 * ds, (k + 1) as f64 * ds + 0.05);
            let color = friction_color(mode_at(segments, k as f64 * ds + 0.5 * ds));
            Polygon::new(
                vec![
                    flip(lane.position(s0, lo)),
                    flip(lane.position(s0, hi)),
                    flip(lane.position(s1, hi)),
                    flip(lane.position(s1, lo)),
                ],
                color.filled(),
            )
        }))
        .map_err(err)?;
    let line = |l: f64| (0..=n).map(move |k| flip(lane.position(k as f64 * ds, l))).collect::<Vec<_>>();
    for k in 1..track.lanes.len() {
        chart
            .draw_series(std::iter::once(PathElement::new(
                line((k as f64 - 0.5) * track.lane_width),
                WHITE.stroke_width(1),
            )))
            .map_err(err)?;
    }
    for l in [lo, hi] {
        chart.draw_series(std::iter::once(PathElement::new(line(l), BLACK.stroke_width(2)))).map_err(err)?;
    }
    // Region boundaries across the road.
    if segments.len() > 1 {
        chart
            .draw_series(segments.iter().map(|g| {
                PathElement::new(
                    vec![flip(lane.position(g.start, lo)), flip(lane.position(g.start, hi))],
                    BLACK.stroke_width(1),
                )
            }))
            .map_err(err)?;
    }
    Ok(())
}

fn draw_legend<DB: DrawingBackend>(root: &DrawingArea<DB, plotters::coord::Shift>, width: u32) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("drawing failed: {e}");
    let x0 = width as i32 - 330;
    root.draw(&Text::new("friction:", (x0 - 70, 42), ("sans-serif", 15).into_font())).map_err(err)?;
    for (i, mu) in [0.3, 0.5, 0.8, 1.0].into_iter().enumerate() {
        let x = x0 + i as i32 * 75;
        root.draw(&Rectangle::new([(x, 40), (x + 20, 56)], friction_color(mu).filled())).map_err(err)?;
        root.draw(&Text::new(format!("{mu:.1}"), (x + 25, 42), ("sans-serif", 15).into_font())).map_err(err)?;
    }
    Ok(())
}

/// Draws `track` with the friction of `segments` and `traces` into a PNG at `out`.
pub fn track_png(out: &Path, track: &Track, segments: &[Segment], title: &str, traces: &[Trace<'_>]) -> Result<()> {
    init_fonts();
    let (xr, yr, size) = frame(track, 1100);
    {
        let root = BitMapBackend::new(out, size).into_drawing_area();
        let err = draw_error(out);
        root.fill(&WHITE).map_err(err)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
            .map_err(err)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("x (m)")
            .y_desc("y (m)")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(err)?;
        draw_road(&mut chart, track, segments)?;
        for t in traces {
            let pts: Vec<(f64, f64)> = t.path.iter().map(|&p| flip(p)).collect();
            let color = t.color;
            if t.dots {
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 3, color.filled())))
                    .map_err(err)?
                    .label(t.label.clone())
                    .legend(move |(x, y)| Circle::new((x + 10, y), 4, color.filled()));
                continue;
            }
            chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
                .map_err(err)?
                .label(t.label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2)));
            if let Some(&first) = pts.first() {
                chart.draw_series(std::iter::once(Circle::new(first, 5, color.filled()))).map_err(err)?;
            }
            if let (true, Some(&last)) = (t.crashed, pts.last()) {
                chart.draw_series(std::iter::once(Cross::new(last, 8, RED.stroke_width(3)))).map_err(err)?;
            }
        }
        if !traces.is_empty() {
            series_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        }
        draw_legend(&root, size.0)?;
        root.present().map_err(err)?;
    }
    check_written(out)
}

/// Writes an episode as an animated GIF: the car (its 5 m x 2 m body) and its trail, one
/// frame per step, `frame_ms` per frame.
pub fn episode_gif(
    out: &Path,
    track: &Track,
    segments: &[Segment],
    title: &str,
    path: &[[f64; 2]],
    yaw: &[f64],
    frame_ms: u32,
) -> Result<()> {
    init_fonts();
    let (xr, yr, size) = frame(track, 700);
    {
        let root = BitMapBackend::gif(out, size, frame_ms)
            .with_context(|| format!("cannot create {}", out.display()))?
            .into_drawing_area();
        let err = draw_error(out);
        for k in 0..path.len() {
            root.fill(&WHITE).map_err(err)?;
            let mut chart = ChartBuilder::on(&root)
                .caption(format!("{title}  t = {:.1} s", k as f64 * 0.2), ("sans-serif", 18))
                .margin(10)
                .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
                .map_err(err)?;
            draw_car(&mut chart, track, segments, &path[..=k], yaw.get(k).copied().unwrap_or(0.0), err)?;
            root.present().map_err(err)?;
        }
    }
    check_written(out)
}

/// The road, the car's trail `path` (its last point the car's centre) and its body at heading
/// `yaw`, on `chart`.
fn draw_car<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    track: &Track,
    segments: &[Segment],
    path: &[[f64; 2]],
    yaw: f64,
    err: impl Fn(DrawingAreaErrorKind<DB::ErrorType>) -> anyhow::Error + Copy,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    draw_road(chart, track, segments)?;
    let trail: Vec<(f64, f64)> = path.iter().map(|&p| flip(p)).collect();
    chart.draw_series(LineSeries::new(trail, RED.stroke_width(2))).map_err(err)?;
    let Some(&c) = path.last() else { return Ok(()) };
    let (hl, hw) = (BODY[0] / 2.0, BODY[1] / 2.0);
    let body: Vec<(f64, f64)> = [(hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw)]
        .iter()
        .map(|&(bx, by)| flip([c[0] + bx * yaw.cos() - by * yaw.sin(), c[1] + bx * yaw.sin() + by * yaw.cos()]))
        .collect();
    chart.draw_series(std::iter::once(Polygon::new(body, RED.filled()))).map_err(err)?;
    Ok(())
}

/// One frame of the episode view `episode_gif` draws (the road coloured by friction, the
/// car's trail and body), `width` pixels wide, as RGB bytes: `(pixels, height, width)`, the
/// pixels row-major, three bytes each.
pub fn frame_rgb(
    track: &Track,
    segments: &[Segment],
    path: &[[f64; 2]],
    yaw: f64,
    width: u32,
) -> Result<(Vec<u8>, u32, u32)> {
    init_fonts();
    let (xr, yr, size) = frame(track, width);
    let mut pixels = vec![255u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, size).into_drawing_area();
        let err = |e| anyhow!("cannot draw the frame: {e}");
        root.fill(&WHITE).map_err(err)?;
        let mut chart = ChartBuilder::on(&root).margin(10).build_cartesian_2d(xr.0..xr.1, yr.0..yr.1).map_err(err)?;
        draw_car(&mut chart, track, segments, path, yaw, err)?;
        root.present().map_err(err)?;
    }
    Ok((pixels, size.1, size.0))
}

fn check_written(out: &Path) -> Result<()> {
    let len = std::fs::metadata(out).with_context(|| format!("{} was not written", out.display()))?.len();
    if len == 0 {
        return Err(anyhow!("{} is empty", out.display()));
    }
    Ok(())
}
