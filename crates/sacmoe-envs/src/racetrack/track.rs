//! Road geometry: lanes made of straight and circular pieces, with local coordinates (arc
//! length `s`, lateral offset `l`) and their inverse, after highway-env's `StraightLane` and
//! `CircularLane` conventions (design §6.1). highway-env's tracks have small gaps at some joints;
//! [`Lane::closed`] closes them: straights are re-anchored to the ends of their neighbours and a
//! gap between two arcs gets a short connecting straight, so every lane is continuous.

use std::f64::consts::PI;

pub type Point = [f64; 2];

fn sub(a: Point, b: Point) -> Point {
    [a[0] - b[0], a[1] - b[1]]
}

fn norm(a: Point) -> f64 {
    // Not hypot: it guards against overflow we cannot meet here, at several times the cost.
    (a[0] * a[0] + a[1] * a[1]).sqrt()
}

/// Wraps an angle to `[-pi, pi)`.
pub fn wrap_to_pi(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

/// One piece of a lane.
#[derive(Debug, Clone, PartialEq)]
pub enum Piece {
    Straight {
        start: Point,
        end: Point,
    },
    /// Phases in radians; `clockwise` in highway-env's (y down) convention: the phase grows
    /// along the lane when clockwise, shrinks otherwise.
    Arc {
        center: Point,
        radius: f64,
        start_phase: f64,
        end_phase: f64,
        clockwise: bool,
    },
}

impl Piece {
    pub fn arc(center: Point, radius: f64, start_deg: f64, end_deg: f64, clockwise: bool) -> Self {
        Piece::Arc { center, radius, start_phase: start_deg.to_radians(), end_phase: end_deg.to_radians(), clockwise }
    }

    fn direction(clockwise: bool) -> f64 {
        if clockwise {
            1.0
        } else {
            -1.0
        }
    }

    pub fn length(&self) -> f64 {
        match *self {
            Piece::Straight { start, end } => norm(sub(end, start)),
            Piece::Arc { radius, start_phase, end_phase, clockwise, .. } => {
                radius * (end_phase - start_phase) * Self::direction(clockwise)
            }
        }
    }

    /// The world point at arc length `s` and lateral offset `l` (positive to the left of the
    /// direction of travel in highway-env's frame).
    pub fn position(&self, s: f64, l: f64) -> Point {
        match *self {
            Piece::Straight { start, end } => {
                let len = norm(sub(end, start));
                let d = [(end[0] - start[0]) / len, (end[1] - start[1]) / len];
                [start[0] + s * d[0] - l * d[1], start[1] + s * d[1] + l * d[0]]
            }
            Piece::Arc { center, radius, start_phase, clockwise, .. } => {
                let dir = Self::direction(clockwise);
                let phi = start_phase + dir * s / radius;
                let r = radius - l * dir;
                [center[0] + r * phi.cos(), center[1] + r * phi.sin()]
            }
        }
    }

    /// Heading of the lane at `s` (radians).
    pub fn heading(&self, s: f64) -> f64 {
        match *self {
            Piece::Straight { start, end } => (end[1] - start[1]).atan2(end[0] - start[0]),
            Piece::Arc { radius, start_phase, clockwise, .. } => {
                let dir = Self::direction(clockwise);
                start_phase + dir * s / radius + PI / 2.0 * dir
            }
        }
    }

    /// Signed curvature (1 / radius, positive when the phase grows), 0 on straights.
    pub fn curvature(&self) -> f64 {
        match *self {
            Piece::Straight { .. } => 0.0,
            Piece::Arc { radius, clockwise, .. } => Self::direction(clockwise) / radius,
        }
    }

    /// `(s, l)` of a world point, the inverse of [`Piece::position`].
    pub fn local(&self, p: Point) -> (f64, f64) {
        match *self {
            Piece::Straight { start, end } => {
                let len = norm(sub(end, start));
                let d = [(end[0] - start[0]) / len, (end[1] - start[1]) / len];
                let q = sub(p, start);
                (q[0] * d[0] + q[1] * d[1], -q[0] * d[1] + q[1] * d[0])
            }
            Piece::Arc { center, radius, start_phase, clockwise, .. } => {
                let dir = Self::direction(clockwise);
                let q = sub(p, center);
                let phi = start_phase + wrap_to_pi(q[1].atan2(q[0]) - start_phase);
                (dir * (phi - start_phase) * radius, dir * (radius - norm(q)))
            }
        }
    }
}

/// How far from a piece [`Lane::local_near`] still trusts it (m): more than a road's width.
pub const NEAR_M: f64 = 12.0;

/// A closed lane: pieces end to end, arc length measured from the start of the first.
#[derive(Debug, Clone)]
pub struct Lane {
    pieces: Vec<Piece>,
    starts: Vec<f64>,
    length: f64,
}

impl Lane {
    /// A lane from pieces as given (gaps and all).
    pub fn new(pieces: Vec<Piece>) -> Self {
        let mut starts = Vec::with_capacity(pieces.len());
        let mut total = 0.0;
        for p in &pieces {
            starts.push(total);
            total += p.length();
        }
        Self { pieces, starts, length: total }
    }

    /// The same lane made continuous: an arc ends at the phase where the next piece starts
    /// when the next is an arc, or a straight laid out tangent to it (highway-env overshoots or
    /// stops short there by a degree or a few); then each straight is re-anchored to start where
    /// the previous piece ends and end where the next begins.
    pub fn closed(pieces: Vec<Piece>) -> Self {
        let n = pieces.len();
        let start_of = |p: &Piece| p.position(0.0, 0.0);
        let mut arcs = pieces.clone();
        for i in 0..n {
            let next = &pieces[(i + 1) % n];
            let next_start = start_of(next);
            if let Piece::Arc { center, end_phase, clockwise, .. } = &mut arcs[i] {
                let q = sub(next_start, *center);
                // The phase of the next start, taken nearest to the old end phase.
                let phase = *end_phase + wrap_to_pi(q[1].atan2(q[0]) - *end_phase);
                let tangent = phase + PI / 2.0 * Piece::direction(*clockwise);
                let follows = match next {
                    Piece::Straight { .. } => wrap_to_pi(next.heading(0.0) - tangent).abs() < 1f64.to_radians(),
                    Piece::Arc { .. } => true,
                };
                if follows {
                    *end_phase = phase;
                }
            }
        }
        let end_of = |p: &Piece| p.position(p.length(), 0.0);
        let out = (0..n)
            .map(|i| match &arcs[i] {
                Piece::Straight { .. } => {
                    Piece::Straight { start: end_of(&arcs[(i + n - 1) % n]), end: start_of(&arcs[(i + 1) % n]) }
                }
                arc => arc.clone(),
            })
            .collect();
        Self::new(out)
    }

    pub fn length(&self) -> f64 {
        self.length
    }

    pub fn pieces(&self) -> &[Piece] {
        &self.pieces
    }

    /// Lap arc length where piece `i` starts.
    pub fn piece_start(&self, i: usize) -> f64 {
        self.starts[i]
    }

    /// The piece holding lap arc length `s` (wrapped into `[0, length)`) and the offset in it.
    fn locate(&self, s: f64) -> (usize, f64) {
        let s = s.rem_euclid(self.length);
        let i = self.starts.partition_point(|&start| start <= s).saturating_sub(1);
        (i, s - self.starts[i])
    }

    pub fn position(&self, s: f64, l: f64) -> Point {
        let (i, ds) = self.locate(s);
        self.pieces[i].position(ds, l)
    }

    pub fn heading(&self, s: f64) -> f64 {
        let (i, ds) = self.locate(s);
        self.pieces[i].heading(ds)
    }

    pub fn curvature(&self, s: f64) -> f64 {
        let (i, _) = self.locate(s);
        self.pieces[i].curvature()
    }

    /// `(s, l)` of a world point: the piece whose span contains its projection with the
    /// smallest |l| (s in `[0, length)`).
    pub fn local(&self, p: Point) -> (f64, f64) {
        let mut best = (f64::INFINITY, 0.0, 0.0);
        for (i, piece) in self.pieces.iter().enumerate() {
            let (s, l) = piece.local(p);
            let len = piece.length();
            // Outside the piece's span, distance to its nearest end counts too.
            let over = if s < 0.0 {
                -s
            } else if s > len {
                s - len
            } else {
                0.0
            };
            let score = l.abs() + over;
            if score < best.0 {
                best = (score, (self.starts[i] + s.clamp(0.0, len)).rem_euclid(self.length), l);
            }
        }
        (best.1, best.2)
    }

    /// [`Lane::local`] and the index of the piece it found (to start a [`Lane::local_near`] chain).
    pub fn local_piece(&self, p: Point) -> (f64, f64, usize) {
        let (s, l) = self.local(p);
        (s, l, self.locate(s).0)
    }

    /// [`Lane::local`] for a point near the last one: tries the piece `hint` and its
    /// neighbours first (a car moves continuously), then all pieces; updates `hint`. The hint
    /// must come from a point within a few metres (a previous call, or [`Lane::local_piece`]):
    /// a stale one can match another stretch of the track less than [`NEAR_M`] away.
    pub fn local_near(&self, p: Point, hint: &mut usize) -> (f64, f64) {
        let n = self.pieces.len();
        let h = *hint % n;
        for k in [h, (h + 1) % n, (h + n - 1) % n] {
            let piece = &self.pieces[k];
            let (s, l) = piece.local(p);
            if (0.0..=piece.length()).contains(&s) && l.abs() < NEAR_M {
                *hint = k;
                return ((self.starts[k] + s).rem_euclid(self.length), l);
            }
        }
        let (s, l) = self.local(p);
        *hint = self.locate(s).0;
        (s, l)
    }

    /// The largest distance between the end of a piece and the start of the next (wrapping).
    pub fn max_gap(&self) -> f64 {
        let n = self.pieces.len();
        (0..n)
            .map(|i| {
                let a = &self.pieces[i];
                norm(sub(self.pieces[(i + 1) % n].position(0.0, 0.0), a.position(a.length(), 0.0)))
            })
            .fold(0.0, f64::max)
    }
}

/// A track: its lanes (lane 0 first), each `lane_width` wide.
#[derive(Debug, Clone)]
pub struct Track {
    pub name: &'static str,
    pub lanes: Vec<Lane>,
    pub lane_width: f64,
}

impl Track {
    /// Lateral extent of the road from lane 0's centre line: `[-w/2, (n - 1) w + w/2]`.
    pub fn road_bounds(&self) -> (f64, f64) {
        let w = self.lane_width;
        (-w / 2.0, (self.lanes.len() as f64 - 0.5) * w)
    }
}

/// highway-env's Track 1 pieces (`racetrack-v0`), lane by lane, before closing the gaps.
pub fn track1_pieces() -> [Vec<Piece>; 2] {
    let lane = |k: usize| {
        let (w, r) = (5.0 * k as f64, |a: f64, b: f64| if k == 0 { a } else { b });
        vec![
            Piece::Straight { start: [42.0, w], end: [100.0, w] },
            Piece::arc([100.0, -20.0], r(20.0, 25.0), 90.0, -1.0, false),
            Piece::Straight { start: [120.0 + w, -20.0], end: [120.0 + w, -30.0] },
            Piece::arc([105.0, -30.0], r(15.0, 20.0), 0.0, -181.0, false),
            Piece::arc([70.0, -30.0], r(20.0, 15.0), 0.0, r(136.0, 137.0), true),
            Piece::Straight {
                start: if k == 0 { [55.7, -15.7] } else { [59.3934, -19.2] },
                end: if k == 0 { [35.7, -35.7] } else { [39.3934, -39.2] },
            },
            Piece::arc([18.1, -18.1], r(25.0, 30.0), 315.0, r(170.0, 165.0), false),
            Piece::arc([18.1, -18.1], r(25.0, 30.0), 170.0, r(56.0, 58.0), false),
            Piece::arc([43.2, 23.4], r(23.5, 18.5), r(240.0, 238.0), r(270.0, 268.0), true),
        ]
    };
    [lane(0), lane(1)]
}

/// highway-env's Track 2 pieces (`racetrack-large-v0`, three lanes), before closing the gaps.
pub fn track2_pieces() -> [Vec<Piece>; 3] {
    let lane = |k: usize| {
        let kf = k as f64;
        let w = 5.0 * kf;
        let pick = |a: f64, b: f64, c: f64| [a, b, c][k];
        // The slant f-g: lane 1 offset by (3.6934, -3.5), lane 2 by twice that.
        let (fx, fy) = (155.7 + 3.6934 * kf, -45.7 - 3.5 * kf);
        let gh_center = [88.1, -78.1];
        let gh_radius = 25.0 + w;
        let h_start = [
            gh_center[0] + gh_radius * 205f64.to_radians().cos(),
            gh_center[1] + gh_radius * 205f64.to_radians().sin(),
        ];
        let r9 = 15.0 + w;
        let h_end = [42.0 - r9 * 30f64.to_radians().cos(), -15.0 - r9 * 30f64.to_radians().sin()];
        vec![
            Piece::Straight { start: [42.0, w], end: [200.0, w] },
            Piece::arc([200.0, -20.0], 20.0 + w, 90.0, -1.0, false),
            Piece::Straight { start: [220.0 + w, -20.0], end: [220.0 + w, -61.0] },
            Piece::arc([205.0, -60.0], 15.0 + w, 0.0, -181.0, false),
            Piece::arc([170.0, -60.0], pick(20.0, 15.0, 10.0), 0.0, pick(136.0, 137.0, 137.0), true),
            Piece::Straight { start: [fx, fy], end: [fx - 50.0, fy - 50.0] },
            Piece::arc(gh_center, gh_radius, 317.0, pick(202.0, 205.0, 205.0), false),
            Piece::Straight { start: h_start, end: h_end },
            Piece::arc([42.0, -15.0], r9, pick(210.0, 210.0, 212.0), pick(88.0, 90.0, 88.0), false),
        ]
    };
    [lane(0), lane(1), lane(2)]
}

/// Track 2 with continuous lanes.
pub fn track2() -> Track {
    let [a, b, c] = track2_pieces();
    Track { name: "track2", lanes: vec![Lane::closed(a), Lane::closed(b), Lane::closed(c)], lane_width: 5.0 }
}

/// Track 1 with continuous lanes.
pub fn track1() -> Track {
    let [a, b] = track1_pieces();
    Track { name: "track1", lanes: vec![Lane::closed(a), Lane::closed(b)], lane_width: 5.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn track1_lanes_are_continuous_with_the_specified_lengths() {
        let t = track1();
        for lane in &t.lanes {
            assert!(lane.max_gap() < 0.01, "joint gap {} m", lane.max_gap());
        }
        // The design's 348.2 m / 381.9 m are the sums of highway-env's piece lengths, which
        // overlap at four joints (a-b starts 1.2 m behind where i-a ends, d-e overshoots e-f's
        // start by 1 degree, ...): the continuous lap a car drives is shorter.
        let [raw0, raw1] = track1_pieces();
        let (raw0, raw1) = (Lane::new(raw0), Lane::new(raw1));
        assert!((raw0.length() - 348.2).abs() < 0.5, "lane 0 pieces: {}", raw0.length());
        assert!((raw1.length() - 381.9).abs() < 0.5, "lane 1 pieces: {}", raw1.length());
        assert!(raw0.max_gap() > 0.1, "highway-env's own pieces do have gaps");
        // Lane 1 loses most at g-h / h-i, which overlap by 5 degrees at R 30.
        assert!((t.lanes[0].length() - 345.30).abs() < 0.05, "lane 0: {}", t.lanes[0].length());
        assert!((t.lanes[1].length() - 376.72).abs() < 0.05, "lane 1: {}", t.lanes[1].length());
        // The closed lap equals the length of the finely sampled centre line.
        for lane in &t.lanes {
            let n = 20_000;
            let poly: f64 = (0..n)
                .map(|k| {
                    let (a, b) = (
                        lane.position(lane.length() * k as f64 / n as f64, 0.0),
                        lane.position(lane.length() * (k + 1) as f64 / n as f64, 0.0),
                    );
                    norm(sub(b, a))
                })
                .sum();
            assert!((poly - lane.length()).abs() < 0.01, "polyline {poly} vs {}", lane.length());
        }
    }

    #[test]
    fn track2_lanes_are_continuous() {
        let t = track2();
        let [raw0, _, _] = track2_pieces();
        let raw0 = Lane::new(raw0);
        assert!((raw0.length() - 554.0).abs() < 1.0, "lane 0 pieces: {}", raw0.length());
        let lengths: Vec<f64> = t.lanes.iter().map(Lane::length).collect();
        for lane in &t.lanes {
            assert!(lane.max_gap() < 0.01, "joint gap {} m", lane.max_gap());
        }
        assert!(lengths[0] < lengths[1] && lengths[1] < lengths[2], "outer lanes are longer: {lengths:?}");
        assert!((lengths[0] - 549.33).abs() < 0.05, "lane 0: {}", lengths[0]);
    }

    #[test]
    fn local_and_world_coordinates_round_trip() {
        let (t1, t2) = (track1(), track2());
        for lane in t1.lanes.iter().chain(&t2.lanes) {
            let mut s = 0.3;
            while s < lane.length() {
                for l in [-2.0, 0.0, 1.5] {
                    let p = lane.position(s, l);
                    let (s2, l2) = lane.local(p);
                    // Exact in the world; in (s, l) exact except within centimetres of the
                    // reference's small kinks, where two pieces both contain the point.
                    assert!(norm(sub(lane.position(s2, l2), p)) < 1e-6, "s {s} l {l}: got ({s2}, {l2})");
                    let ds = wrap_to_pi((s2 - s) / lane.length() * 2.0 * PI) * lane.length() / (2.0 * PI);
                    assert!(ds.abs() < 0.1 && (l2 - l).abs() < 0.01, "s {s} l {l}: got ({s2}, {l2})");
                }
                s += 1.7;
            }
        }
    }

    #[test]
    fn local_near_agrees_with_local_along_a_drive() {
        let t = track1();
        let lane = &t.lanes[0];
        let mut hint = 0;
        let mut s = 0.0;
        while s < 2.0 * lane.length() {
            let p = lane.position(s, 3.0);
            let (a, b) = (lane.local_near(p, &mut hint), lane.local(p));
            let ds = (a.0 - b.0).abs();
            // Within centimetres of a kink (up to 2.2 degrees here) both pieces hold the point.
            assert!(ds.min(lane.length() - ds) < 0.2 && (a.1 - b.1).abs() < 0.02, "s {s}: {a:?} vs {b:?}");
            s += 0.7;
        }
        // A stale hint still finds the right place.
        let mut far = 5;
        let p = lane.position(10.0, 0.0);
        assert!((lane.local_near(p, &mut far).0 - 10.0).abs() < 1e-9);
        assert_eq!(far, 0);
    }

    #[test]
    fn headings_are_continuous_and_the_lap_turns_once() {
        let (t1, t2) = (track1(), track2());
        for lane in t1.lanes.iter().chain(&t2.lanes) {
            heading_turns_once(lane);
        }
    }

    fn heading_turns_once(lane: &Lane) {
        let (mut total, mut prev) = (0.0, lane.heading(0.0));
        let n = 5000;
        for k in 1..=n {
            let h = lane.heading(lane.length() * k as f64 / n as f64);
            let d = wrap_to_pi(h - prev);
            // highway-env's joints are not all tangent: up to 2.2 degrees on Track 1 and 7 on
            // Track 2 (g-h into the slant h-i), kept as they are.
            assert!(d.abs() < 0.13, "heading jumps by {d} rad near step {k}");
            total += d;
            prev = h;
        }
        assert!((total.abs() - 2.0 * PI).abs() < 0.05, "the lap turns by {total} rad");
    }

    #[test]
    fn pieces_follow_highway_env_conventions() {
        // a-b starts at (42, 0) heading +x; lateral +l is +y.
        let a = Piece::Straight { start: [42.0, 0.0], end: [100.0, 0.0] };
        assert_eq!(a.position(8.0, 2.0), [50.0, 2.0]);
        // b-c: counter-clockwise from phase 90 deg, R 20 around (100, -20): starts at (100, 0).
        let b = Piece::arc([100.0, -20.0], 20.0, 90.0, -1.0, false);
        let p = b.position(0.0, 0.0);
        assert!((p[0] - 100.0).abs() < 1e-9 && p[1].abs() < 1e-9);
        assert!((b.length() - 20.0 * 91f64.to_radians()).abs() < 1e-9);
        assert!(wrap_to_pi(b.heading(0.0) - a.heading(58.0)).abs() < 1e-9, "tangent at the joint");
    }
}
