//! Our tracks against highway-env's own lanes (tests/fixtures/highway_env_lanes.json, made by
//! record_highway_lanes.py): every lane piece of racetrack-v0 and racetrack-large-v0 sampled
//! every metre, and the distance of each sample to our lane's centre line.
//!
//! highway-env's lanes have gaps at some joints (up to 0.42 m). We close them keeping every
//! joint tangent-continuous: an arc that ends short of the next straight is extended to it, and
//! a straight runs from its predecessor's end to its successor's start. Arcs therefore match
//! highway-env's to a fraction of a millimetre; a re-anchored straight is moved sideways by a
//! few centimetres along its length (documented per piece in the README). This test pins both:
//! a change of geometry shows up here.

#![allow(clippy::unwrap_used)]

use sacmoe_envs::racetrack::track::{track1, track2, Track};

fn fixture() -> serde_json::Value {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/highway_env_lanes.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// Distance from `p` to the polyline through `ours` (consecutive points).
fn distance(p: [f64; 2], ours: &[[f64; 2]]) -> f64 {
    let mut best = f64::INFINITY;
    for w in ours.windows(2) {
        let (a, b) = (w[0], w[1]);
        let ab = [b[0] - a[0], b[1] - a[1]];
        let ap = [p[0] - a[0], p[1] - a[1]];
        let t = ((ap[0] * ab[0] + ap[1] * ab[1]) / (ab[0] * ab[0] + ab[1] * ab[1]).max(1e-18)).clamp(0.0, 1.0);
        let q = [a[0] + t * ab[0] - p[0], a[1] + t * ab[1] - p[1]];
        best = best.min((q[0] * q[0] + q[1] * q[1]).sqrt());
    }
    best
}

/// (piece, lane, kind, largest distance (m) of the samples more than `margin` m from the
/// piece's ends).
fn deviations(track: &Track, name: &str, margin: f64) -> Vec<(String, usize, String, f64)> {
    let fx = fixture();
    let mut out = Vec::new();
    for piece in fx["tracks"][name].as_array().unwrap() {
        let k = piece["lane"].as_u64().unwrap() as usize;
        let lane = &track.lanes[k];
        let n = (lane.length() / 0.02).ceil() as usize;
        let ours: Vec<[f64; 2]> = (0..=n).map(|i| lane.position(i as f64 * lane.length() / n as f64, 0.0)).collect();
        let pts: Vec<[f64; 2]> = piece["points"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
            .collect();
        let last = pts.len() - 1;
        let far = |i: usize| i as f64 >= margin && (last - i) as f64 >= margin;
        let worst =
            pts.iter().enumerate().filter(|(i, _)| far(*i)).map(|(_, &p)| distance(p, &ours)).fold(0.0, f64::max);
        out.push((piece["piece"].as_str().unwrap().to_string(), k, piece["kind"].as_str().unwrap().to_string(), worst));
    }
    out
}

/// The re-anchored straights that move, and by how much at most (m, more than 3 m from a
/// joint): the README's table. Every other piece is within 1 mm of highway-env's.
const SHIFTED: &[(&str, usize, &str, f64)] = &[
    ("track1", 0, "a-b", 0.097),
    ("track1", 1, "a-b", 0.085),
    ("track1", 0, "f-g", 0.211),
    ("track1", 1, "f-g", 0.125),
    ("track2", 0, "f-g", 0.218),
    ("track2", 1, "f-g", 0.132),
    ("track2", 2, "f-g", 0.081),
    ("track2", 0, "h-i", 0.119),
    ("track2", 2, "h-i", 0.032),
];

#[test]
fn arcs_match_highway_env_and_re_anchored_straights_move_by_the_documented_amounts() {
    for (track, name) in [(track1(), "track1"), (track2(), "track2")] {
        let found = deviations(&track, name, 3.0);
        assert_eq!(found.len(), if name == "track1" { 18 } else { 27 }, "every lane piece is in the fixture");
        for (piece, lane, kind, d) in found {
            let documented = SHIFTED.iter().find(|s| s.0 == name && s.1 == lane && s.2 == piece).map(|s| s.3);
            match documented {
                Some(shift) => {
                    assert_eq!(kind, "straight");
                    assert!((d - shift).abs() < 0.001, "{name} lane {lane} {piece}: {d:.4} m, documented {shift} m");
                }
                None => assert!(d < 0.001, "{name} lane {lane} {piece} ({kind}) is {d:.4} m from highway-env's"),
            }
        }
    }
}
