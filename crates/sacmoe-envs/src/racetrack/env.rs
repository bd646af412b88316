//! The racetrack environment (design §6.1): the vehicle on Track 1 or 2, friction from the
//! context's regions under the car at every sub-step, the occupancy-grid / ego-state
//! observation, reward terms in the info, a crash when a body corner leaves the road, laps
//! counted from the start position.
//!
//! Coordinates are highway-env's (x right, y down on screen; renderers flip y). The lap
//! coordinate is lane 0's arc length; a car in another lane is projected onto it.

use std::cell::Cell;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sacmoe_core::config::{RacetrackObservation, RacetrackOptions};
use sacmoe_core::env::{state_from_json, state_to_json, Context, Env, EnvError, Info, ResetOptions, Step};
use sacmoe_core::space::BoxSpace;
use serde::{Deserialize, Serialize};

use crate::contexts::{mode_at, mode_changes, nearest_distance, ContextError, ContextSet};
use crate::racetrack::grid::{RoadSamples, GRID_LEN};
use crate::racetrack::regions;
use crate::racetrack::track::{track1, track2, wrap_to_pi, Track};
use crate::racetrack::vehicle::{VehicleParams, VehicleState};

/// Policy step (s): 5 Hz (design §6.1).
pub const DT: f64 = 0.2;
/// Speed at the start (m/s).
pub const START_SPEED: f64 = 10.0;
/// Body length and width (m).
pub const BODY: [f64; 2] = [5.0, 2.0];
/// Ego state entries: speed / 10, lateral velocity / 5, yaw rate / 2, steering angle / max,
/// previous action (2).
pub const EGO_LEN: usize = 6;
/// Road preview entries of the state-only observation: lateral offset from the road's centre
/// over its half width, sin and cos of the heading error, curvature (x 10) at 0, 5, 10, 20 and
/// 30 m ahead.
pub const PREVIEW_LEN: usize = 8;
const PREVIEW_AHEAD: [f64; 5] = [0.0, 5.0, 10.0, 20.0, 30.0];

pub const REWARD_TERMS: &[&str] = &["progress", "centering", "action_change", "crash"];

/// Which track.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackId {
    Track1,
    Track2,
}

impl TrackId {
    pub fn track(self) -> Track {
        match self {
            TrackId::Track1 => track1(),
            TrackId::Track2 => track2(),
        }
    }

    /// Episode length: 250 steps on Track 1, 400 on Track 2 (design §6.1).
    pub fn episode_steps(self) -> usize {
        match self {
            TrackId::Track1 => 250,
            TrackId::Track2 => 400,
        }
    }

    pub fn default_contexts(self) -> &'static str {
        match self {
            TrackId::Track1 => "track1-train",
            TrackId::Track2 => "track2-eval:LMH",
        }
    }

    /// The context set `opts` names, or the track's default when it names none.
    pub fn context_spec(self, opts: &RacetrackOptions) -> &str {
        if opts.contexts.is_empty() {
            self.default_contexts()
        } else {
            &opts.contexts
        }
    }
}

/// Everything that changes during an episode (saved for exact resume).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RaceState {
    pub car: VehicleState,
    pub context: Context,
    pub prev_action: [f64; 2],
    /// Lane-0 lap coordinate of the car and the piece it is on.
    pub s: f64,
    pub hint: usize,
    /// Metres advanced along the lap since the start (negative when reversing).
    pub progress: f64,
    pub time: f64,
    pub steps: usize,
    /// Durations of the completed laps (s), counted from the start position.
    pub lap_times: Vec<f64>,
    pub last_lap_at: f64,
    pub crashed: bool,
    pub distance: f64,
}

pub struct Racetrack {
    id: TrackId,
    track: Track,
    road: RoadSamples,
    params: VehicleParams,
    opts: RacetrackOptions,
    contexts: ContextSet,
    obs_space: BoxSpace,
    act_space: BoxSpace,
    rng: ChaCha8Rng,
    st: Option<RaceState>,
    /// Where the current context's mode changes (derived from `st.context` at reset and load).
    changes: Vec<f64>,
}

impl Racetrack {
    pub fn new(id: TrackId, opts: &RacetrackOptions) -> Result<Self, ContextError> {
        let track = id.track();
        let contexts = regions::resolve(id.context_spec(opts), &track)?;
        let (mut low, mut high) = (Vec::new(), Vec::new());
        if opts.observation != RacetrackObservation::State {
            low.extend([0.0; GRID_LEN]);
            high.extend([1.0; GRID_LEN]);
        }
        if opts.observation != RacetrackObservation::Grid {
            // speed, lateral velocity, yaw rate: unbounded in principle; steering and actions
            // in [-1, 1].
            low.extend([0.0, f32::NEG_INFINITY, f32::NEG_INFINITY, -1.0, -1.0, -1.0]);
            high.extend([f32::INFINITY, f32::INFINITY, f32::INFINITY, 1.0, 1.0, 1.0]);
        }
        if opts.observation == RacetrackObservation::State {
            low.extend([f32::NEG_INFINITY, -1.0, -1.0, -10.0, -10.0, -10.0, -10.0, -10.0]);
            high.extend([f32::INFINITY, 1.0, 1.0, 10.0, 10.0, 10.0, 10.0, 10.0]);
        }
        let obs_space = BoxSpace::new(low, high).expect("bounds are ordered");
        let act_space = BoxSpace::uniform(2, -1.0, 1.0).expect("bounds are ordered");
        let road = RoadSamples::new(&track);
        Ok(Self {
            id,
            track,
            road,
            params: VehicleParams::default(),
            opts: opts.clone(),
            contexts,
            obs_space,
            act_space,
            rng: ChaCha8Rng::seed_from_u64(0),
            st: None,
            changes: Vec::new(),
        })
    }

    pub fn track(&self) -> &Track {
        &self.track
    }

    pub fn track_id(&self) -> TrackId {
        self.id
    }

    pub fn params(&self) -> &VehicleParams {
        &self.params
    }

    pub fn contexts(&self) -> &ContextSet {
        &self.contexts
    }

    /// The episode's state (after the first reset).
    pub fn state(&self) -> Option<&RaceState> {
        self.st.as_ref()
    }

    /// The episode's state, to script situations in tests and tools (the context stays the
    /// one of the last reset: change it through `reset`).
    pub fn state_mut(&mut self) -> Option<&mut RaceState> {
        self.st.as_mut()
    }

    /// Places the car (for scripted tests and tools): keeps the context, restarts the lap
    /// counters at the new position.
    pub fn place(&mut self, car: VehicleState) {
        let lane0 = &self.track.lanes[0];
        if let Some(st) = self.st.as_mut() {
            let (s, _, hint) = lane0.local_piece([car.x, car.y]);
            st.s = s;
            st.hint = hint;
            st.car = car;
            st.progress = 0.0;
            st.lap_times.clear();
            st.last_lap_at = st.time;
        }
    }

    /// Whether a body corner of `car` is off the road; `hint` as for
    /// [`crate::racetrack::track::Lane::local_near`], `l` the lateral offset of the centre.
    fn off_road(&self, car: &VehicleState, hint: usize, l: f64) -> bool {
        let (lo, hi) = self.track.road_bounds();
        // The lateral offset changes by at most the distance moved: with the centre more than
        // the half diagonal inside, every corner is on the road.
        let reach = (BODY[0] * BODY[0] + BODY[1] * BODY[1]).sqrt() / 2.0;
        if l - reach > lo && l + reach < hi {
            return false;
        }
        let (sy, cy) = car.yaw.sin_cos();
        let (hl, hw) = (BODY[0] / 2.0, BODY[1] / 2.0);
        [(hl, hw), (hl, -hw), (-hl, hw), (-hl, -hw)].iter().any(|&(bx, by)| {
            let p = [car.x + bx * cy - by * sy, car.y + bx * sy + by * cy];
            let mut h = hint;
            let l = self.track.lanes[0].local_near(p, &mut h).1;
            !(lo..=hi).contains(&l)
        })
    }

    fn observe(&self, st: &RaceState) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.obs_space.dim());
        let car = &st.car;
        if self.opts.observation != RacetrackObservation::State {
            out.resize(GRID_LEN, 0.0);
            self.road.fill_grid([car.x, car.y], car.yaw, &mut out[..GRID_LEN]);
        }
        if self.opts.observation != RacetrackObservation::Grid {
            out.extend([
                (car.speed() / 10.0) as f32,
                (car.vy / 5.0) as f32,
                (car.yaw_rate / 2.0) as f32,
                (car.steer / self.params.max_steer) as f32,
                st.prev_action[0] as f32,
                st.prev_action[1] as f32,
            ]);
        }
        if self.opts.observation == RacetrackObservation::State {
            let lane0 = &self.track.lanes[0];
            let mut hint = st.hint;
            let (s, l) = lane0.local_near([car.x, car.y], &mut hint);
            let (lo, hi) = self.track.road_bounds();
            let herr = wrap_to_pi(car.yaw - lane0.heading(s));
            out.push(((l - 0.5 * (lo + hi)) / (0.5 * (hi - lo))) as f32);
            out.push(herr.sin() as f32);
            out.push(herr.cos() as f32);
            for d in PREVIEW_AHEAD {
                out.push((10.0 * lane0.curvature(s + d)).clamp(-10.0, 10.0) as f32);
            }
        }
        out
    }

    fn info(&self, st: &RaceState, terms: Vec<f64>) -> Info {
        Info { terms, mode: Some(mode_at(&st.context.segments, st.s)), context_id: Some(st.context.id), episode: None }
    }
}

impl Env for Racetrack {
    fn observation_space(&self) -> &BoxSpace {
        &self.obs_space
    }

    fn action_space(&self) -> &BoxSpace {
        &self.act_space
    }

    fn reward_terms(&self) -> &[&'static str] {
        REWARD_TERMS
    }

    fn reset(&mut self, seed: Option<u64>, options: &ResetOptions) -> Result<(Vec<f32>, Info), EnvError> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        let context = self.contexts.reset_context(options, &mut self.rng)?;
        let lane_index = self.rng.random_range(0..self.track.lanes.len());
        let offset = self.rng.random_range(20.0..50.0);
        let lane = &self.track.lanes[lane_index];
        let p = lane.position(offset, 0.0);
        let car = VehicleState { x: p[0], y: p[1], yaw: lane.heading(offset), vx: START_SPEED, ..Default::default() };
        let (s, _, hint) = self.track.lanes[0].local_piece(p);
        let st = RaceState {
            car,
            context,
            prev_action: [0.0; 2],
            s,
            hint,
            progress: 0.0,
            time: 0.0,
            steps: 0,
            lap_times: Vec::new(),
            last_lap_at: 0.0,
            crashed: false,
            distance: 0.0,
        };
        let obs = self.observe(&st);
        let info = self.info(&st, vec![0.0; REWARD_TERMS.len()]);
        self.changes = mode_changes(&st.context.segments);
        self.st = Some(st);
        Ok((obs, info))
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        if action.len() != 2 {
            return Err(EnvError::ActionShape { expected: 2, got: action.len() });
        }
        let mut st = self.st.take().ok_or(EnvError::StepBeforeReset)?;
        let a = [f64::from(action[0]).clamp(-1.0, 1.0), f64::from(action[1]).clamp(-1.0, 1.0)];
        let lane0 = &self.track.lanes[0];
        let lap = lane0.length();
        let (x0, y0) = (st.car.x, st.car.y);
        let segments = &st.context.segments;
        // The lap coordinate advances at most 3 (v + 1 m/s per step of throttle) m/s: 3 bounds
        // R / (R - l) inside the tightest arc. Farther than that from a region boundary, the
        // friction is the same for the whole step and need not be looked up per sub-step.
        let reach = 3.0 * (st.car.speed() + self.params.max_accel * DT) * DT + 2.0;
        if nearest_distance(&self.changes, st.s, lap) > reach {
            let m = mode_at(segments, st.s);
            self.params.step(&mut st.car, a, DT, self.opts.substeps, &|_, _| m);
        } else {
            let hint = Cell::new(st.hint);
            let mu = |x: f64, y: f64| {
                let mut h = hint.get();
                let s = lane0.local_near([x, y], &mut h).0;
                hint.set(h);
                mode_at(segments, s)
            };
            self.params.step(&mut st.car, a, DT, self.opts.substeps, &mu);
            st.hint = hint.get();
        }
        let (s_new, l) = lane0.local_near([st.car.x, st.car.y], &mut st.hint);
        let ds = wrap_to_pi((s_new - st.s) / lap * std::f64::consts::TAU) * lap / std::f64::consts::TAU;
        let before = st.progress;
        st.s = s_new;
        st.progress += ds;
        st.distance += ((st.car.x - x0).powi(2) + (st.car.y - y0).powi(2)).sqrt();
        let t0 = st.time;
        st.time += DT;
        st.steps += 1;
        // A lap ends when the progress passes a multiple of the lap length; the crossing time
        // is interpolated within the step.
        while st.progress >= (st.lap_times.len() + 1) as f64 * lap {
            let target = (st.lap_times.len() + 1) as f64 * lap;
            let at = t0 + DT * (target - before) / (st.progress - before);
            st.lap_times.push(at - st.last_lap_at);
            st.last_lap_at = at;
        }

        let o = &self.opts;
        let w = self.track.lane_width;
        let nearest = (l / w).round().clamp(0.0, (self.track.lanes.len() - 1) as f64) * w;
        let d = l - nearest;
        let change = (a[0] - st.prev_action[0]).powi(2) + (a[1] - st.prev_action[1]).powi(2);
        let crashed = self.off_road(&st.car, st.hint, l);
        st.crashed = crashed;
        let terms = vec![
            ds / (o.v_ref * DT),
            o.centering_weight / (1.0 + 4.0 * d * d),
            -o.action_change_weight * change,
            if crashed { o.crash_reward } else { 0.0 },
        ];
        st.prev_action = a;
        let reward = terms.iter().sum();
        let obs = self.observe(&st);
        let info = self.info(&st, terms);
        self.st = Some(st);
        Ok(Step { obs, reward, terminated: crashed, truncated: false, info })
    }

    fn max_episode_steps(&self) -> Option<usize> {
        Some(self.id.episode_steps())
    }

    fn episode_metrics(&self) -> Vec<(String, f64)> {
        let Some(st) = &self.st else { return Vec::new() };
        let lap = self.track.lanes[0].length();
        let mut out = vec![
            ("laps".to_string(), st.lap_times.len() as f64),
            ("progress_laps".to_string(), st.progress / lap),
            ("crashed".to_string(), if st.crashed { 1.0 } else { 0.0 }),
            ("distance_m".to_string(), st.distance),
            ("mean_speed".to_string(), if st.time > 0.0 { st.distance / st.time } else { 0.0 }),
        ];
        // NaN (null in JSON) without a completed lap, so every episode reports the same metrics.
        let lap_time = if st.lap_times.is_empty() {
            f64::NAN
        } else {
            st.lap_times.iter().sum::<f64>() / st.lap_times.len() as f64
        };
        out.push(("lap_time".to_string(), lap_time));
        out
    }

    fn save_state(&self) -> serde_json::Value {
        serde_json::json!({ "rng": state_to_json(&self.rng), "st": state_to_json(&self.st) })
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        self.rng = state_from_json(&state["rng"])?;
        self.st = state_from_json(&state["st"])?;
        self.changes = self.st.as_ref().map(|st| mode_changes(&st.context.segments)).unwrap_or_default();
        Ok(())
    }
}
