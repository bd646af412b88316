//! The racetrack's named context sets (design §6.1), as arc-length regions of lane 0 read off
//! the paper's `train_eval_tracks.png`: Track 1's five corner patches for training (A), its
//! eight evaluation regions (B) and Track 2's ten (C). A car in another lane is projected onto
//! lane 0, so a region spans the whole width of the road.

use crate::contexts::{regions_from_cuts, ContextError, ContextSet, Friction, Region, Surface};
use crate::racetrack::track::Track;

/// Lap arc length `offset` metres into piece `piece` of lane 0.
fn at(track: &Track, piece: usize, offset: f64) -> f64 {
    track.lanes[0].piece_start(piece) + offset
}

/// Arc length of an arc piece `piece` of radius `r` after turning `deg` degrees.
fn turned(track: &Track, piece: usize, r: f64, deg: f64) -> f64 {
    at(track, piece, r * deg.to_radians())
}

/// Track 1's five corner patches as `[start, end)` (figure A, blue).
pub fn track1_corner_patches(t: &Track) -> Vec<Region> {
    [
        (turned(t, 1, 20.0, 0.0), turned(t, 1, 20.0, 60.0)), // b-c: its first two thirds
        (turned(t, 3, 15.0, 15.0), turned(t, 3, 15.0, 75.0)), // d-e: entry of the hairpin
        (turned(t, 4, 20.0, 60.0), turned(t, 4, 20.0, 125.0)), // e-f: the bottom of the S
        (turned(t, 6, 25.0, 15.0), turned(t, 6, 25.0, 90.0)), // g-h: top of the big circle
        (turned(t, 7, 25.0, 35.0), turned(t, 7, 25.0, 110.0)), // h-i: its bottom
    ]
    .into_iter()
    .map(|(start, end)| Region { start, end })
    .collect()
}

/// Start points of Track 1's eight evaluation regions (figure B).
pub fn track1_eval_cuts(t: &Track) -> Vec<f64> {
    vec![
        at(t, 1, 0.0),            // yellow: b-c entry
        turned(t, 1, 20.0, 60.0), // green: b-c exit and c-d
        at(t, 3, 0.0),            // blue: the hairpin d-e
        at(t, 4, 0.0),            // orange: e-f and the start of f-g
        at(t, 5, 12.3),           // purple: f-g and the top of the big circle
        turned(t, 6, 25.0, 90.0), // cyan: its far side
        turned(t, 7, 25.0, 35.0), // magenta: its bottom
        at(t, 8, 0.0),            // red: i-a and the straight a-b (wraps)
    ]
}

/// Start points of Track 2's ten evaluation regions (figure C).
pub fn track2_eval_cuts(t: &Track) -> Vec<f64> {
    vec![
        at(t, 0, 8.0),            // red: the long straight
        at(t, 1, 0.0),            // green: b-c
        at(t, 2, 0.0),            // yellow: c-d
        at(t, 2, 30.0),           // blue: end of c-d, entry of d-e
        turned(t, 3, 15.0, 90.0), // orange: exit of d-e
        at(t, 4, 0.0),            // purple: e-f
        at(t, 5, 0.0),            // cyan: the slant f-g
        at(t, 6, 0.0),            // magenta: g-h
        at(t, 7, 0.0),            // lime: h-i
        at(t, 8, 0.0),            // pink: i-a and the start of a-b (wraps)
    ]
}

/// C_train for Track 1: the corner patches and the rest each get a value from {1.0, 0.5, 0.3}:
/// three single-mode and six two-mode contexts (ids 0-2 single, 3-8 two-mode).
pub fn track1_train(t: &Track) -> ContextSet {
    let patches = track1_corner_patches(t);
    let mut cuts = Vec::new();
    for p in &patches {
        cuts.push(p.start);
        cuts.push(p.end);
    }
    // Regions alternate patch, rest, patch, ...; the last rest wraps across the line.
    let regions = regions_from_cuts(&cuts);
    let values = [1.0, 0.5, 0.3];
    let mut pairs: Vec<(f64, f64)> = values.iter().map(|&v| (v, v)).collect();
    for &a in &values {
        for &b in &values {
            if a != b {
                pairs.push((a, b));
            }
        }
    }
    let templates = pairs
        .into_iter()
        .map(|(corner, rest)| {
            regions
                .iter()
                .enumerate()
                .map(|(i, &r)| (r, Friction::Fixed(if i % 2 == 0 { corner } else { rest })))
                .collect()
        })
        .collect();
    ContextSet::Templates { name: "track1-train".into(), templates }
}

/// The named sets of `track`, for error messages.
pub fn names(track: &Track) -> Vec<String> {
    let mut out = Vec::new();
    if track.name == "track1" {
        out.push("track1-train".to_string());
    }
    for set in ["L", "M", "H", "LM", "LH", "MH", "LMH"] {
        out.push(format!("{}-eval:{set}", track.name));
    }
    out
}

/// Resolves a context-set spec for `track`: a named set, `uniform:MU`, or a layout file.
pub fn resolve(spec: &str, track: &Track) -> Result<ContextSet, ContextError> {
    let lap = track.lanes[0].length();
    let unknown = || ContextError::Unknown { name: spec.to_string(), known: names(track).join(", ") };
    if spec.ends_with(".toml") {
        let text = std::fs::read_to_string(spec).map_err(|e| ContextError::Layout {
            source_name: spec.to_string(),
            message: format!("cannot read it: {e}"),
        })?;
        return ContextSet::from_toml(&text, spec, track.name, lap);
    }
    if let Some(mu) = spec.strip_prefix("uniform:") {
        let mu: f64 = mu.parse().map_err(|_| unknown())?;
        crate::contexts::check_friction(mu)
            .map_err(|message| ContextError::Layout { source_name: spec.to_string(), message })?;
        let region = Region { start: 0.0, end: 0.0 };
        return Ok(ContextSet::Templates {
            name: spec.to_string(),
            templates: vec![vec![(region, Friction::Fixed(mu))]],
        });
    }
    if spec == "track1-train" && track.name == "track1" {
        return Ok(track1_train(track));
    }
    let (track_name, letters) = spec.split_once("-eval:").ok_or_else(unknown)?;
    if track_name != track.name {
        return Err(unknown());
    }
    let surfaces = Surface::parse_set(letters).ok_or_else(unknown)?;
    let cuts = match track.name {
        "track1" => track1_eval_cuts(track),
        _ => track2_eval_cuts(track),
    };
    let canonical: String = surfaces.iter().map(|s| s.letter()).collect();
    Ok(ContextSet::Surfaces {
        name: format!("{}-eval:{canonical}", track.name),
        regions: regions_from_cuts(&cuts),
        surfaces,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::contexts::check_cover;
    use crate::racetrack::track::{track1, track2};

    #[test]
    fn named_sets_cover_their_laps() {
        for t in [track1(), track2()] {
            let lap = t.lanes[0].length();
            for name in names(&t) {
                let set = resolve(&name, &t).unwrap();
                match &set {
                    ContextSet::Templates { templates, .. } => {
                        for tpl in templates {
                            let regions: Vec<Region> = tpl.iter().map(|r| r.0).collect();
                            check_cover(&regions, lap).unwrap();
                        }
                    }
                    ContextSet::Surfaces { regions, .. } => {
                        check_cover(regions, lap).unwrap();
                        assert_eq!(regions.len(), if t.name == "track1" { 8 } else { 10 });
                    }
                    ContextSet::Stretches { .. } => panic!("{name}: a racetrack set is never a floor's"),
                }
            }
        }
    }

    #[test]
    fn track1_train_has_three_single_and_six_two_mode_contexts() {
        let t = track1();
        let ContextSet::Templates { templates, .. } = track1_train(&t) else { panic!("finite") };
        assert_eq!(templates.len(), 9);
        let mut pairs = Vec::new();
        for tpl in &templates {
            assert_eq!(tpl.len(), 10, "5 patches and 5 stretches between them");
            let mut values: Vec<f64> =
                tpl.iter().map(|(_, f)| if let Friction::Fixed(v) = f { *v } else { f64::NAN }).collect();
            pairs.push((values[0], values[1]));
            values.dedup();
            values.sort_by(f64::total_cmp);
            values.dedup();
            assert!(values.len() <= 2);
        }
        assert_eq!(pairs.iter().filter(|p| p.0 == p.1).count(), 3);
        pairs.sort_by(|a, b| a.partial_cmp(b).unwrap());
        pairs.dedup();
        assert_eq!(pairs.len(), 9, "all distinct");
        // The patches lie on corners: the curvature at their middles is nonzero.
        for p in track1_corner_patches(&t) {
            assert!(t.lanes[0].curvature(0.5 * (p.start + p.end)) != 0.0);
        }
    }

    #[test]
    fn specs_resolve_or_say_what_exists() {
        let t = track1();
        assert_eq!(resolve("track1-eval:HL", &t).unwrap().name(), "track1-eval:LH");
        for bad in ["track1-eval:X", "track2-eval:L", "track1-trian", "uniform:abc"] {
            let e = resolve(bad, &t).unwrap_err().to_string();
            assert!(e.contains("track1-eval:LMH") && e.contains("track1-train"), "{bad}: {e}");
        }
        assert!(resolve("uniform:0", &t).unwrap_err().to_string().contains("outside the models' range (0, 2]"));
        let e = resolve("/nonexistent/layout.toml", &t).unwrap_err().to_string();
        assert!(e.contains("cannot read"), "{e}");
    }
}
