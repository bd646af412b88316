//! Friction contexts along a one-dimensional coordinate (arc length along a lap, x along a
//! floor): a lap cut into regions, each with a friction value or a surface type to draw one
//! from (design §6.1). A [`ContextSet`] is what trainers and evaluators name: a finite list of
//! templates (the training sets; a curriculum picks among them) or a surface-set sampler
//! (the evaluation sets: every region draws a surface type from the set, each type at least
//! once, then a value from the type's range). Sets are built in ([`crate::racetrack::regions`])
//! or read from a TOML layout file, validated against the lap length.

use rand::seq::SliceRandom;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use sacmoe_core::env::{Context, Segment};
use serde::Deserialize;
use thiserror::Error;

#[derive(Debug, Error, PartialEq)]
pub enum ContextError {
    #[error("unknown context set {name:?}; known: {known}, uniform:MU, or a layout file path ending in .toml")]
    Unknown { name: String, known: String },
    #[error("context layout {source_name}: {message}")]
    Layout { source_name: String, message: String },
}

/// Surface types of the evaluation sets and their friction ranges (design §6.1).
/// Ordered from low to high friction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Deserialize)]
pub enum Surface {
    #[serde(rename = "L")]
    Low,
    #[serde(rename = "M")]
    Medium,
    #[serde(rename = "H")]
    High,
}

impl Surface {
    pub fn range(self) -> (f64, f64) {
        match self {
            Surface::Low => (0.25, 0.35),
            Surface::Medium => (0.45, 0.60),
            Surface::High => (0.80, 1.00),
        }
    }

    pub fn letter(self) -> char {
        match self {
            Surface::Low => 'L',
            Surface::Medium => 'M',
            Surface::High => 'H',
        }
    }

    pub fn from_letter(c: char) -> Option<Self> {
        match c {
            'L' => Some(Surface::Low),
            'M' => Some(Surface::Medium),
            'H' => Some(Surface::High),
            _ => None,
        }
    }

    /// `"LM"` -> `[Low, Medium]`; each letter once, in the order L, M, H.
    pub fn parse_set(text: &str) -> Option<Vec<Surface>> {
        let mut out: Vec<Surface> = Vec::new();
        for c in text.chars() {
            let s = Surface::from_letter(c)?;
            if out.contains(&s) {
                return None;
            }
            out.push(s);
        }
        out.sort();
        (!out.is_empty()).then_some(out)
    }
}

/// The friction of one region: fixed, or drawn uniformly from a range at every reset.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Friction {
    Fixed(f64),
    Uniform(f64, f64),
}

impl Friction {
    fn draw(self, rng: &mut ChaCha8Rng) -> f64 {
        match self {
            Friction::Fixed(mu) => mu,
            Friction::Uniform(lo, hi) if hi > lo => rng.random_range(lo..hi),
            Friction::Uniform(lo, _) => lo,
        }
    }
}

/// A stretch `[start, end)` of the coordinate; `start > end` wraps across the start line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Region {
    pub start: f64,
    pub end: f64,
}

/// The regions of a lap given by their start points (sorted, the first region starting at
/// `cuts[0]`, the last wrapping to it).
pub fn regions_from_cuts(cuts: &[f64]) -> Vec<Region> {
    let n = cuts.len();
    (0..n).map(|i| Region { start: cuts[i], end: cuts[(i + 1) % n] }).collect()
}

#[derive(Debug, Clone, PartialEq)]
pub enum ContextSet {
    /// A finite set: context `k` is template `k` (ranges are drawn at every reset).
    Templates { name: String, templates: Vec<Vec<(Region, Friction)>> },
    /// Every region draws a surface type from `surfaces` (each at least once), then a value.
    Surfaces { name: String, regions: Vec<Region>, surfaces: Vec<Surface> },
    /// Stretches along a floor (Walker2d, design §6.2): context `k` gives `contexts[k]`'s values in
    /// turn to consecutive stretches of random length in `stretch`, covering `extent`, starting
    /// with a random one of them; a single value covers the whole floor.
    Stretches { name: String, contexts: Vec<Vec<f64>>, extent: (f64, f64), stretch: (f64, f64) },
}

impl ContextSet {
    pub fn name(&self) -> &str {
        match self {
            ContextSet::Templates { name, .. }
            | ContextSet::Surfaces { name, .. }
            | ContextSet::Stretches { name, .. } => name,
        }
    }

    /// The number of contexts of a finite set (what a curriculum chooses among); `None` for
    /// a sampler.
    pub fn len(&self) -> Option<usize> {
        match self {
            ContextSet::Templates { templates, .. } => Some(templates.len()),
            ContextSet::Stretches { contexts, .. } => Some(contexts.len()),
            ContextSet::Surfaces { .. } => None,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == Some(0)
    }

    /// Draws a context: template `k` of a finite set (uniformly chosen when `None`), or a fresh
    /// sample of a surface set (`k` is then only recorded as the id).
    pub fn draw(&self, k: Option<usize>, rng: &mut ChaCha8Rng) -> Context {
        match self {
            ContextSet::Templates { templates, .. } => {
                let k = k.unwrap_or_else(|| rng.random_range(0..templates.len())) % templates.len();
                let segments = templates[k]
                    .iter()
                    .map(|&(r, f)| Segment { start: r.start, end: r.end, mode: f.draw(rng) })
                    .collect();
                Context { id: k, segments }
            }
            ContextSet::Surfaces { regions, surfaces, .. } => {
                let mut types = surfaces.clone();
                while types.len() < regions.len() {
                    types.push(surfaces[rng.random_range(0..surfaces.len())]);
                }
                types.shuffle(rng);
                let segments = regions
                    .iter()
                    .zip(&types)
                    .map(|(r, t)| {
                        let (lo, hi) = t.range();
                        Segment { start: r.start, end: r.end, mode: Friction::Uniform(lo, hi).draw(rng) }
                    })
                    .collect();
                Context { id: k.unwrap_or(0), segments }
            }
            ContextSet::Stretches { contexts, extent, stretch, .. } => {
                let k = k.unwrap_or_else(|| rng.random_range(0..contexts.len())) % contexts.len();
                let values = &contexts[k];
                if values.len() == 1 {
                    return Context {
                        id: k,
                        segments: vec![Segment { start: extent.0, end: extent.1, mode: values[0] }],
                    };
                }
                let mut i = rng.random_range(0..values.len());
                let mut segments = Vec::new();
                let mut at = extent.0;
                while at < extent.1 {
                    let length = Friction::Uniform(stretch.0, stretch.1).draw(rng);
                    let end = (at + length).min(extent.1);
                    segments.push(Segment { start: at, end, mode: values[i % values.len()] });
                    i += 1;
                    at = end;
                }
                Context { id: k, segments }
            }
        }
    }

    /// The context of a reset: the one `options` gives (checked), else a draw from this set.
    pub fn reset_context(
        &self,
        options: &sacmoe_core::ResetOptions,
        rng: &mut ChaCha8Rng,
    ) -> Result<Context, sacmoe_core::EnvError> {
        match &options.context {
            Some(c) => check_context(c).map(|()| c.clone()),
            None => Ok(self.draw(None, rng)),
        }
    }

    /// The friction of template `k` when it has one value everywhere (a single-mode context).
    pub fn single_mode(&self, k: usize) -> Option<f64> {
        if let ContextSet::Stretches { contexts, .. } = self {
            return contexts.get(k).and_then(|v| (v.len() == 1).then_some(v[0]));
        }
        let ContextSet::Templates { templates, .. } = self else { return None };
        let mut values = templates.get(k)?.iter().map(|(_, f)| match f {
            Friction::Fixed(mu) => Some(*mu),
            Friction::Uniform(..) => None,
        });
        let first = values.next()??;
        values.all(|v| v == Some(first)).then_some(first)
    }

    /// The context of evaluation episode `episode` under `seed`: template `episode mod n` of
    /// a finite set (so every context is met equally often), a fresh sample of a surface set;
    /// from its own generator, so every policy evaluated with the same seed meets the same
    /// contexts whatever it does.
    pub fn episode_context(&self, seed: u64, episode: usize) -> Context {
        let mut rng = sacmoe_core::seed::stream(seed.wrapping_add(episode as u64), "eval-contexts");
        let mut c = self.draw(Some(episode), &mut rng);
        if self.len().is_none() {
            c.id = episode;
        }
        c
    }

    /// Reads a layout file (see [`Layout`]) for track `track` with a lap of length `lap`; a
    /// layout written for another track is refused.
    pub fn from_toml(text: &str, source_name: &str, track: &str, lap: f64) -> Result<Self, ContextError> {
        let err = |message: String| ContextError::Layout { source_name: source_name.into(), message };
        let layout: Layout = toml::from_str(text).map_err(|e| err(e.to_string()))?;
        match layout.track.as_deref() {
            None => {
                return Err(err(format!(
                    "say which track the layout is for: add `track = \"{track}\"` at the top (its lap is {lap:.2} m)"
                )))
            }
            Some(t) if t != track => {
                return Err(err(format!(
                    "the layout is for {t}, not {track} (whose lap is {lap:.2} m): write one for {track}"
                )))
            }
            Some(_) => {}
        }
        let name = source_name.to_string();
        match (layout.context.is_empty(), layout.sampler) {
            (false, None) => {
                let mut templates = Vec::new();
                for (k, c) in layout.context.iter().enumerate() {
                    let mut regions = Vec::new();
                    for (i, r) in c.regions.iter().enumerate() {
                        let f = r.friction().map_err(|m| err(format!("context {k}, region {i}: {m}")))?;
                        regions.push((Region { start: r.start, end: r.end }, f));
                    }
                    let only: Vec<Region> = regions.iter().map(|r| r.0).collect();
                    check_cover(&only, lap).map_err(|m| err(format!("context {k}: {m}")))?;
                    templates.push(regions);
                }
                Ok(ContextSet::Templates { name, templates })
            }
            (true, Some(s)) => {
                let surfaces = Surface::parse_set(&s.surfaces).ok_or_else(|| {
                    err(format!("sampler.surfaces = {:?}: use letters L, M, H, each once", s.surfaces))
                })?;
                let mut cuts = s.cuts.clone();
                cuts.sort_by(f64::total_cmp);
                let regions = regions_from_cuts(&cuts);
                if regions.len() < surfaces.len() {
                    return Err(err(format!(
                        "sampler: {} regions cannot hold all {} surface types",
                        regions.len(),
                        surfaces.len()
                    )));
                }
                check_cover(&regions, lap).map_err(|m| err(format!("sampler: {m}")))?;
                Ok(ContextSet::Surfaces { name, regions, surfaces })
            }
            (false, Some(_)) => Err(err("give either [[context]] tables or one [sampler], not both".into())),
            (true, None) => Err(err("no contexts: add [[context]] tables with regions, or a [sampler]".into())),
        }
    }
}

/// The largest friction coefficient the models are valid for. The tyre model's 60 Hz
/// integration stays stable and physical up to here (racing slicks reach about 1.7); above it
/// the car's forces outgrow the step (at mu = 100 it leaves the road every time, at 1e30 the
/// state turns NaN). Walker2d shares the range.
pub const MAX_FRICTION: f64 = 2.0;

/// A friction coefficient in the models' range (0, [`MAX_FRICTION`]], or a message saying so.
pub fn check_friction(mu: f64) -> Result<f64, String> {
    if mu > 0.0 && mu <= MAX_FRICTION {
        Ok(mu)
    } else {
        let shown = if mu.abs() >= 1e6 || (mu != 0.0 && mu.abs() < 1e-4) { format!("{mu:e}") } else { format!("{mu}") };
        Err(format!(
            "friction {shown} is outside the models' range (0, {MAX_FRICTION}] (dry asphalt is about 1.0, ice 0.1)"
        ))
    }
}

/// Checks a context given at reset: at least one segment, every friction in (0, 2].
pub fn check_context(c: &Context) -> Result<(), sacmoe_core::EnvError> {
    if c.segments.is_empty() {
        return Err(sacmoe_core::EnvError::Context("a context needs at least one segment".into()));
    }
    for g in &c.segments {
        check_friction(g.mode).map_err(sacmoe_core::EnvError::Context)?;
    }
    Ok(())
}

/// The Walker2d training set's name: all 1.0, all 0.1, alternating 1.0 / 0.1 (design §6.2).
pub const WALKER_TRAIN: &str = "walker-train";
const WALKER_EVAL: &str = "walker-eval:";

/// The Walker2d context sets: `walker-train`, `walker-eval:MU` (one friction everywhere) and
/// `walker-eval:MU1,MU2,...` (alternating stretches), over `extent` with stretch lengths in
/// `stretch`.
pub fn walker_set(spec: &str, extent: (f64, f64), stretch: (f64, f64)) -> Result<ContextSet, ContextError> {
    let contexts = if spec == WALKER_TRAIN {
        vec![vec![1.0], vec![0.1], vec![1.0, 0.1]]
    } else if let Some(list) = spec.strip_prefix(WALKER_EVAL) {
        let values: Option<Vec<f64>> = list.split(',').map(|v| v.trim().parse::<f64>().ok()).collect();
        match values {
            Some(v) if !v.is_empty() => {
                if let Some(m) = v.iter().find_map(|&mu| check_friction(mu).err()) {
                    return Err(ContextError::Layout { source_name: spec.into(), message: m });
                }
                vec![v]
            }
            _ => {
                return Err(ContextError::Layout {
                    source_name: spec.into(),
                    message: "give frictions after walker-eval:, separated by commas (walker-eval:0.1,1.0)".into(),
                })
            }
        }
    } else {
        return Err(ContextError::Layout {
            source_name: spec.into(),
            message: format!(
                "not a Walker2d context set; known: {WALKER_TRAIN}, {WALKER_EVAL}MU, {WALKER_EVAL}MU1,MU2 (e.g. {WALKER_EVAL}0.1,1.0)"
            ),
        });
    };
    Ok(ContextSet::Stretches { name: spec.into(), contexts, extent, stretch })
}

/// Checks that `regions` cover `[0, lap)` exactly once (wrapping regions allowed).
pub fn check_cover(regions: &[Region], lap: f64) -> Result<(), String> {
    if regions.is_empty() {
        return Err("no regions".into());
    }
    let tol = 1e-6;
    for r in regions {
        for v in [r.start, r.end] {
            if !(v.is_finite() && (-tol..=lap + tol).contains(&v)) {
                return Err(format!("region [{}, {}) is outside the lap [0, {lap:.2})", r.start, r.end));
            }
        }
        if (r.end - r.start).abs() < tol && regions.len() > 1 {
            return Err(format!("region [{}, {}) is empty", r.start, r.end));
        }
    }
    // Unroll into pieces within [0, lap), sort, and walk.
    let mut pieces: Vec<(f64, f64)> = Vec::new();
    for r in regions {
        let end = if r.end <= tol { lap } else { r.end };
        if r.start < end - tol {
            pieces.push((r.start, end));
        } else {
            pieces.push((r.start, lap));
            pieces.push((0.0, r.end));
        }
    }
    pieces.retain(|p| p.1 - p.0 > tol);
    pieces.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut at = 0.0;
    for &(a, b) in &pieces {
        if a > at + tol {
            return Err(format!("[{at:.3}, {a:.3}) is not covered by any region"));
        }
        if a < at - tol {
            return Err(format!("regions overlap on [{a:.3}, {:.3})", at.min(b)));
        }
        at = b;
    }
    if at < lap - tol {
        return Err(format!("[{at:.3}, {lap:.3}) is not covered by any region (the lap is {lap:.3} m)"));
    }
    Ok(())
}

/// Whether `s` lies in the segment (wrapping when `start > end`).
pub fn segment_contains(seg: &Segment, s: f64) -> bool {
    if seg.start <= seg.end {
        s >= seg.start && s < seg.end
    } else {
        s >= seg.start || s < seg.end
    }
}

/// The mode at `s`; the first segment's where none contains it (only at the lap's end point).
pub fn mode_at(segments: &[Segment], s: f64) -> f64 {
    segments.iter().find(|seg| segment_contains(seg, s)).or(segments.first()).map_or(1.0, |seg| seg.mode)
}

/// The points of the lap where the mode changes: segment starts, except where the segment
/// ending there has the same mode.
pub fn mode_changes(segments: &[Segment]) -> Vec<f64> {
    let n = segments.len();
    segments
        .iter()
        .enumerate()
        .filter(|&(i, g)| {
            segments.iter().enumerate().any(|(j, h)| j != i && h.mode != g.mode && (h.end - g.start).abs() < 1e-9)
                || (n > 1 && segments.iter().all(|h| (h.end - g.start).abs() >= 1e-9))
        })
        .map(|(_, g)| g.start)
        .collect()
}

/// Distance along a lap of length `lap` from `s` to the nearest of `points` (infinite for none).
pub fn nearest_distance(points: &[f64], s: f64, lap: f64) -> f64 {
    points.iter().map(|&p| (s - p).rem_euclid(lap)).map(|d| d.min(lap - d)).fold(f64::INFINITY, f64::min)
}

/// Distance along a lap of length `lap` from `s` to the nearest point where the mode changes
/// (infinite when it never does).
pub fn boundary_distance(segments: &[Segment], s: f64, lap: f64) -> f64 {
    nearest_distance(&mode_changes(segments), s, lap)
}

/// A context layout file:
///
/// ```toml
/// track = "track1"   # required: the regions' positions are metres along this track's lap
///
/// # A finite set: one [[context]] per context, each cutting the lap into regions. A region
/// # gives exactly one of: mu (fixed), surface ("L", "M" or "H": drawn from its range at each
/// # reset), or range = [lo, hi].
/// [[context]]
/// regions = [
///   { start = 0.0, end = 56.8, mu = 1.0 },
///   { start = 56.8, end = 0.0, surface = "L" },   # start > end wraps across the line
/// ]
///
/// # Or a sampler, as the evaluation sets: regions start at the cuts; each draws a type.
/// # [sampler]
/// # cuts = [0.0, 56.8, 120.0]
/// # surfaces = "LM"
/// ```
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Layout {
    /// The track the regions are measured on (`track1`, `track2`).
    track: Option<String>,
    #[serde(default)]
    context: Vec<LayoutContext>,
    sampler: Option<LayoutSampler>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LayoutContext {
    regions: Vec<LayoutRegion>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LayoutSampler {
    cuts: Vec<f64>,
    surfaces: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LayoutRegion {
    start: f64,
    end: f64,
    mu: Option<f64>,
    surface: Option<Surface>,
    range: Option<[f64; 2]>,
}

impl LayoutRegion {
    fn friction(&self) -> Result<Friction, String> {
        let positive = check_friction;
        match (self.mu, self.surface, self.range) {
            (Some(mu), None, None) => Ok(Friction::Fixed(positive(mu)?)),
            (None, Some(s), None) => {
                let (lo, hi) = s.range();
                Ok(Friction::Uniform(lo, hi))
            }
            (None, None, Some([lo, hi])) => {
                positive(lo)?;
                positive(hi)?;
                if lo > hi {
                    return Err(format!("range [{lo}, {hi}] is inverted"));
                }
                Ok(Friction::Uniform(lo, hi))
            }
            _ => Err("give exactly one of mu, surface, range".into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn cover_accepts_a_partition_with_a_wrapping_region() {
        let regions = regions_from_cuts(&[10.0, 40.0, 70.0]);
        assert_eq!(check_cover(&regions, 100.0), Ok(()));
        assert_eq!(check_cover(&[Region { start: 0.0, end: 100.0 }], 100.0), Ok(()));
        assert_eq!(check_cover(&[Region { start: 0.0, end: 0.0 }], 100.0), Ok(()));
    }

    #[test]
    fn cover_names_gaps_overlaps_and_strays() {
        let gap = [Region { start: 0.0, end: 40.0 }, Region { start: 50.0, end: 100.0 }];
        assert!(check_cover(&gap, 100.0).unwrap_err().contains("[40.000, 50.000) is not covered"));
        let overlap = [Region { start: 0.0, end: 60.0 }, Region { start: 50.0, end: 0.0 }];
        assert!(check_cover(&overlap, 100.0).unwrap_err().contains("overlap"));
        let short = [Region { start: 0.0, end: 90.0 }];
        assert!(check_cover(&short, 100.0).unwrap_err().contains("not covered"));
        let stray = [Region { start: 0.0, end: 120.0 }];
        assert!(check_cover(&stray, 100.0).unwrap_err().contains("outside the lap"));
    }

    #[test]
    fn surface_sets_contain_every_type_and_values_in_range() {
        let set = ContextSet::Surfaces {
            name: "t".into(),
            regions: regions_from_cuts(&[0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0]),
            surfaces: vec![Surface::Low, Surface::Medium, Surface::High],
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..500 {
            let c = set.draw(None, &mut rng);
            assert_eq!(c.segments.len(), 8);
            for s in [Surface::Low, Surface::Medium, Surface::High] {
                let (lo, hi) = s.range();
                assert!(c.segments.iter().any(|g| (lo..hi).contains(&g.mode)), "{s:?} missing in {c:?}");
            }
            assert!(c.segments.iter().all(|g| (0.25..=1.0).contains(&g.mode)));
        }
        // The same generator state gives the same context.
        let (mut a, mut b) = (ChaCha8Rng::seed_from_u64(9), ChaCha8Rng::seed_from_u64(9));
        assert_eq!(set.draw(None, &mut a), set.draw(None, &mut b));
    }

    #[test]
    fn layout_files_parse_and_bad_ones_name_the_problem() {
        let ok = r#"
            track = "t"
            [[context]]
            regions = [{ start = 0.0, end = 50.0, mu = 1.0 }, { start = 50.0, end = 0.0, surface = "L" }]
            [[context]]
            regions = [{ start = 0.0, end = 100.0, range = [0.2, 0.4] }]
        "#;
        let set = ContextSet::from_toml(ok, "ok.toml", "t", 100.0).unwrap();
        assert_eq!(set.len(), Some(2));
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let c = set.draw(Some(0), &mut rng);
        assert_eq!(c.segments[0].mode, 1.0);
        assert!((0.25..0.35).contains(&c.segments[1].mode));
        assert_eq!(mode_at(&c.segments, 75.0), c.segments[1].mode);
        assert_eq!(mode_at(&c.segments, 10.0), 1.0);

        let cases = [
            ("[[context]]\nregions = [{ start = 0.0, end = 100.0, mu = 0.0 }]", "outside the models' range (0, 2]"),
            ("[[context]]\nregions = [{ start = 0.0, end = 100.0, mu = -1.0 }]", "outside the models' range"),
            ("[[context]]\nregions = [{ start = 0.0, end = 100.0, mu = 1e30 }]", "outside the models' range"),
            ("[[context]]\nregions = [{ start = 0.0, end = 100.0, range = [0.5, 100.0] }]", "friction 100 is outside"),
            ("[[context]]\nregions = [{ start = 0.0, end = 100.0, mu = 1.0, surface = \"L\" }]", "exactly one of"),
            (
                "[[context]]\nregions = [{ start = 0.0, end = 60.0, mu = 1.0 }, { start = 50.0, end = 0.0, mu = 1.0 }]",
                "overlap",
            ),
            (
                "[[context]]\nregions = [{ start = 0.0, end = 40.0, mu = 1.0 }, { start = 50.0, end = 0.0, mu = 1.0 }]",
                "not covered",
            ),
            ("[[context]]\nregions = [{ start = 0.0, end = 100.0, friction = 1.0 }]", "unknown field `friction`"),
            ("[sampler]\ncuts = [0.0, 50.0]\nsurfaces = \"LMH\"", "cannot hold all 3"),
            ("[sampler]\ncuts = [0.0, 50.0]\nsurfaces = \"LX\"", "letters L, M, H"),
            ("", "no contexts"),
        ];
        let wrong = ContextSet::from_toml(
            "track = \"track2\"\n[[context]]\nregions = [{ start = 0.0, end = 0.0, mu = 1.0 }]",
            "w.toml",
            "track1",
            345.3,
        );
        let wrong = wrong.unwrap_err().to_string();
        assert!(wrong.contains("is for track2, not track1") && wrong.contains("345.30 m"), "{wrong}");
        let unsaid = ContextSet::from_toml(
            "[[context]]\nregions = [{ start = 0.0, end = 0.0, mu = 1.0 }]",
            "u.toml",
            "track1",
            345.3,
        );
        assert!(unsaid.unwrap_err().to_string().contains("add `track = \"track1\"`"));
        for (text, want) in cases {
            let e = ContextSet::from_toml(&format!("track = \"t\"\n{text}"), "bad.toml", "t", 100.0)
                .unwrap_err()
                .to_string();
            assert!(e.contains("bad.toml") && e.contains(want), "{text}: {e}");
        }
    }

    #[test]
    fn boundary_distance_counts_only_mode_changes() {
        let seg = |start, end, mode| Segment { start, end, mode };
        let lap = 100.0;
        let two = [seg(10.0, 40.0, 0.3), seg(40.0, 10.0, 1.0)];
        assert_eq!(boundary_distance(&two, 20.0, lap), 10.0);
        assert_eq!(boundary_distance(&two, 38.0, lap), 2.0);
        assert_eq!(boundary_distance(&two, 95.0, lap), 15.0, "across the line");
        // Equal neighbours are no boundary.
        let same = [seg(10.0, 40.0, 1.0), seg(40.0, 10.0, 1.0)];
        assert_eq!(boundary_distance(&same, 20.0, lap), f64::INFINITY);
        assert_eq!(boundary_distance(&[seg(0.0, 0.0, 0.5)], 20.0, lap), f64::INFINITY);
        let three = [seg(0.0, 30.0, 1.0), seg(30.0, 60.0, 1.0), seg(60.0, 0.0, 0.5)];
        assert_eq!(boundary_distance(&three, 31.0, lap), 29.0);
    }

    #[test]
    fn surface_set_letters() {
        assert_eq!(Surface::parse_set("HL"), Some(vec![Surface::Low, Surface::High]));
        assert_eq!(Surface::parse_set("LL"), None);
        assert_eq!(Surface::parse_set(""), None);
    }

    #[test]
    fn walker_training_set_has_two_single_modes_and_an_alternating_context() {
        let set = walker_set(WALKER_TRAIN, (-5.0, 80.0), (2.0, 6.0)).unwrap();
        assert_eq!(set.len(), Some(3));
        assert_eq!((set.single_mode(0), set.single_mode(1), set.single_mode(2)), (Some(1.0), Some(0.1), None));
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let c = set.draw(Some(0), &mut rng);
        assert_eq!(c.segments, vec![Segment { start: -5.0, end: 80.0, mode: 1.0 }]);
        for seed in 0..20 {
            let c = set.draw(Some(2), &mut ChaCha8Rng::seed_from_u64(seed));
            assert_eq!(c.id, 2);
            // Contiguous from -5 to 80, alternating, every stretch but the last 2..6 m long.
            assert_eq!(c.segments.first().unwrap().start, -5.0);
            assert_eq!(c.segments.last().unwrap().end, 80.0);
            for w in c.segments.windows(2) {
                assert_eq!(w[0].end, w[1].start);
                assert_ne!(w[0].mode, w[1].mode);
                assert!((2.0..=6.0).contains(&(w[0].end - w[0].start)), "{:?}", w[0]);
            }
            assert!(c.segments.iter().all(|g| g.mode == 1.0 || g.mode == 0.1));
        }
        // Either value may come first.
        let firsts: Vec<f64> =
            (0..20).map(|s| set.draw(Some(2), &mut ChaCha8Rng::seed_from_u64(s)).segments[0].mode).collect();
        assert!(firsts.contains(&1.0) && firsts.contains(&0.1));
    }

    #[test]
    fn walker_evaluation_sets_parse_and_bad_ones_name_the_syntax() {
        let set = walker_set("walker-eval:0.05,0.5", (-5.0, 80.0), (2.0, 6.0)).unwrap();
        assert_eq!(set.len(), Some(1));
        assert_eq!(set.single_mode(0), None);
        let a = set.episode_context(7, 0);
        let b = set.episode_context(7, 1);
        assert_ne!(a.segments, b.segments, "every episode draws its own stretches");
        assert_eq!(a, set.episode_context(7, 0));
        assert_eq!(walker_set("walker-eval:0.3", (0.0, 1.0), (2.0, 6.0)).unwrap().single_mode(0), Some(0.3));
        for bad in ["walker-eval:", "walker-eval:0,1", "walker-eval:ice", "track1-train"] {
            let err = walker_set(bad, (0.0, 1.0), (2.0, 6.0)).unwrap_err().to_string();
            assert!(err.contains("walker-eval:"), "{bad}: {err}");
        }
    }
}
