//! The ego-aligned occupancy grid of design §6.1: (2, 12, 12) cells of 3 m over [-18, 18] m
//! around the car, x along its heading, y to its left. Channel 0 holds the vehicles (here only
//! the ego, in the centre cell, as highway-env draws it); channel 1 the drivable road, sampled
//! along every lane's centre line and both its edges every [`SAMPLE_STEP`] metres (highway-env
//! samples centre lines only; the edges make the road's width visible). The samples are
//! computed once per track and bucketed in a coarse world grid, so an observation costs a few
//! hundred multiply-adds and no trigonometry.

use crate::racetrack::track::Track;

pub const CELLS: usize = 12;
pub const CELL_M: f64 = 3.0;
pub const HALF_EXTENT_M: f64 = CELLS as f64 * CELL_M / 2.0;
pub const GRID_LEN: usize = 2 * CELLS * CELLS;
/// Spacing of the road samples along each lane (m).
pub const SAMPLE_STEP: f64 = 1.5;
const BUCKET_M: f64 = 3.0;

/// Lateral offsets sampled on lane `k`: its centre and left edge, and on lane 0 also its right
/// edge (a lane's right edge is the left edge of the lane before it).
fn offsets(k: usize, half: f64) -> &'static [f64] {
    match (k, half) {
        (0, _) => &[-1.0, 0.0, 1.0],
        _ => &[0.0, 1.0],
    }
}

/// Every road sample of `track` in world coordinates.
fn samples(track: &Track) -> Vec<[f64; 2]> {
    let half = track.lane_width / 2.0;
    let mut raw = Vec::new();
    for (k, lane) in track.lanes.iter().enumerate() {
        let n = (lane.length() / SAMPLE_STEP).ceil() as usize;
        for i in 0..n {
            let s = lane.length() * i as f64 / n as f64;
            for &l in offsets(k, half) {
                raw.push(lane.position(s, l * half));
            }
        }
    }
    raw
}

/// Road samples of a track in world coordinates, bucketed for range queries.
#[derive(Debug, Clone)]
pub struct RoadSamples {
    origin: [f64; 2],
    cols: usize,
    rows: usize,
    /// Bucket `b` holds `points[offsets[b]..offsets[b + 1]]`.
    offsets: Vec<usize>,
    points: Vec<[f64; 2]>,
}

impl RoadSamples {
    pub fn new(track: &Track) -> Self {
        let raw = samples(track);
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in &raw {
            for d in 0..2 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        let cols = ((hi[0] - lo[0]) / BUCKET_M).floor() as usize + 1;
        let rows = ((hi[1] - lo[1]) / BUCKET_M).floor() as usize + 1;
        let bucket = |p: &[f64; 2]| {
            let c = ((p[0] - lo[0]) / BUCKET_M) as usize;
            let r = ((p[1] - lo[1]) / BUCKET_M) as usize;
            r * cols + c
        };
        let mut counts = vec![0usize; cols * rows + 1];
        for p in &raw {
            counts[bucket(p) + 1] += 1;
        }
        for b in 1..counts.len() {
            counts[b] += counts[b - 1];
        }
        let offsets = counts.clone();
        let mut fill = counts;
        let mut points = vec![[0.0; 2]; raw.len()];
        for p in &raw {
            let b = bucket(p);
            points[fill[b]] = *p;
            fill[b] += 1;
        }
        Self { origin: lo, cols, rows, offsets, points }
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Writes the (2, 12, 12) grid for a car at `pos` with heading `yaw` into `out`
    /// (`GRID_LEN` values, channel-major, then x cell, then y cell).
    pub fn fill_grid(&self, pos: [f64; 2], yaw: f64, out: &mut [f32]) {
        debug_assert_eq!(out.len(), GRID_LEN);
        out.fill(0.0);
        let c = CELLS / 2;
        out[c * CELLS + c] = 1.0;
        // One spare cell takes the samples outside the grid, so the loop has no branch.
        let mut road = [0.0f32; CELLS * CELLS + 1];
        let (sy, cy) = yaw.sin_cos();
        // Every point of the grid lies within the circumscribed radius.
        let reach = HALF_EXTENT_M * std::f64::consts::SQRT_2;
        let col_range = self.bucket_range(pos[0] - reach, pos[0] + reach, self.origin[0], self.cols);
        let row_range = self.bucket_range(pos[1] - reach, pos[1] + reach, self.origin[1], self.rows);
        let Some(((c0, c1), (r0, r1))) = col_range.zip(row_range) else { return };
        for r in r0..=r1 {
            // Only the buckets of this row that reach into the circle around the car.
            let y_lo = self.origin[1] + r as f64 * BUCKET_M;
            let dy = (pos[1] - (y_lo + BUCKET_M).min(pos[1])).max(y_lo - pos[1]).max(0.0);
            if dy > reach {
                continue;
            }
            let half_chord = (reach * reach - dy * dy).sqrt();
            let Some((a, b)) = self.bucket_range(pos[0] - half_chord, pos[0] + half_chord, self.origin[0], self.cols)
            else {
                continue;
            };
            let (a, b) = (a.max(c0), b.min(c1));
            if a > b {
                continue;
            }
            let (b0, b1) = (r * self.cols + a, r * self.cols + b);
            for p in &self.points[self.offsets[b0]..self.offsets[b1 + 1]] {
                let (dx, dy) = (p[0] - pos[0], p[1] - pos[1]);
                let fx = (dx * cy + dy * sy + HALF_EXTENT_M) * (1.0 / CELL_M);
                let fy = (-dx * sy + dy * cy + HALF_EXTENT_M) * (1.0 / CELL_M);
                // floor() without a libm call: the samples lie within a few cells of the grid
                // (fx, fy > -16), where truncation after a shift by 16 is the floor.
                let (ix, iy) = (((fx + 16.0) as i64 - 16) as u64, ((fy + 16.0) as i64 - 16) as u64);
                let inside = ix < CELLS as u64 && iy < CELLS as u64;
                let cell = if inside { ix as usize * CELLS + iy as usize } else { CELLS * CELLS };
                road[cell] = 1.0;
            }
        }
        out[CELLS * CELLS..].copy_from_slice(&road[..CELLS * CELLS]);
    }

    fn bucket_range(&self, lo: f64, hi: f64, origin: f64, n: usize) -> Option<(usize, usize)> {
        let a = ((lo - origin) / BUCKET_M).floor();
        let b = ((hi - origin) / BUCKET_M).floor();
        if b < 0.0 || a >= n as f64 {
            return None;
        }
        Some((a.max(0.0) as usize, (b as usize).min(n - 1)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::racetrack::track::{track1, track2};

    /// The grid computed from every sample, without buckets.
    fn brute(track: &Track, pos: [f64; 2], yaw: f64) -> Vec<f32> {
        let mut out = vec![0.0; GRID_LEN];
        out[(CELLS / 2) * CELLS + CELLS / 2] = 1.0;
        for p in samples(track) {
            let (dx, dy) = (p[0] - pos[0], p[1] - pos[1]);
            let fx = dx * yaw.cos() + dy * yaw.sin() + HALF_EXTENT_M;
            let fy = -dx * yaw.sin() + dy * yaw.cos() + HALF_EXTENT_M;
            if (0.0..36.0).contains(&fx) && (0.0..36.0).contains(&fy) {
                out[CELLS * CELLS + (fx / 3.0) as usize * CELLS + (fy / 3.0) as usize] = 1.0;
            }
        }
        out
    }

    #[test]
    fn bucketed_grid_equals_the_brute_force_one() {
        let t = track1();
        let road = RoadSamples::new(&t);
        let mut out = vec![0.0; GRID_LEN];
        for (k, s) in (0..60).map(|k| (k, k as f64 * 5.9)) {
            let lane = &t.lanes[k % 2];
            let pos = lane.position(s, 1.0);
            let yaw = lane.heading(s) + 0.1 * k as f64;
            road.fill_grid(pos, yaw, &mut out);
            assert_eq!(out, brute(&t, pos, yaw), "at s {s}");
        }
        // Far off the track only the ego cell is set.
        road.fill_grid([1000.0, 1000.0], 0.0, &mut out);
        assert_eq!(out.iter().sum::<f32>(), 1.0);
    }

    #[test]
    fn on_a_straight_the_road_lies_ahead_and_behind_not_beside() {
        let t = track2();
        let road = RoadSamples::new(&t);
        let mut out = vec![0.0; GRID_LEN];
        // Lane 0 of Track 2's long straight, heading +x; its three lanes lie at y 0, 5, 10, so
        // the road spans y in [-2.5, 12.5]: y cells 5 ([-3, 0)) to 10 ([12, 15)).
        let pos = t.lanes[0].position(80.0, 0.0);
        road.fill_grid(pos, t.lanes[0].heading(80.0), &mut out);
        let cell = |ix: usize, iy: usize| out[CELLS * CELLS + ix * CELLS + iy];
        for ix in 0..CELLS {
            for iy in 0..CELLS {
                let want = if (5..=10).contains(&iy) { 1.0 } else { 0.0 };
                assert_eq!(cell(ix, iy), want, "x cell {ix}, y cell {iy}");
            }
        }
        assert_eq!(out[..CELLS * CELLS].iter().sum::<f32>(), 1.0, "only the ego in channel 0");
    }
}
