//! A non-learning reference driver: pure pursuit on the centre line of the lane the car starts
//! in, and a speed profile from the curvature for an *assumed* friction: in a corner of radius
//! R the target is `sqrt(safety mu g R)`, and the car brakes early enough, at a fraction of
//! `mu g`, to be at that speed on entry. It sees the true state of the car (not the policy's
//! observation), so it validates the physics and is a model-based baseline: right about the
//! friction it laps safely, wrong about it (ice taken for asphalt) it slides off.

use sacmoe_core::env::{Context, Env, EnvError, ResetOptions};
use serde::Serialize;

use crate::racetrack::env::{Racetrack, DT};
use crate::racetrack::track::{wrap_to_pi, Lane};
use crate::racetrack::vehicle::G;

/// Share of the assumed friction a corner may use laterally.
pub const LATERAL_SAFETY: f64 = 0.75;
/// Share of the assumed friction used to brake before a corner.
pub const BRAKE_SHARE: f64 = 0.5;
/// Top speed of the profile (m/s).
pub const TOP_SPEED: f64 = 20.0;
const PROFILE_STEP: f64 = 0.5;
/// How many policy steps ahead the oracle and sensing plans read their speed profile.
const ANTICIPATION_STEPS: f64 = 4.0;

/// What the driver knows of the friction it plans its speeds with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Plan {
    /// One assumed friction everywhere (`assumed_mu`).
    Fixed,
    /// The true friction at every point of the lap (it reads the context): a bound that no
    /// policy that cannot see the context reaches.
    Oracle,
    /// Feels the friction under the car, trusts it for `horizon_m` metres ahead and assumes
    /// `worst` beyond: the best a policy could do that senses the grip it is on (through slip)
    /// but cannot see the surface ahead.
    Sensing { worst: f64, horizon_m: f64 },
}

#[derive(Debug, Clone)]
pub struct Driver {
    pub assumed_mu: f64,
    pub plan: Plan,
    /// Hold this speed instead of following the profile (for physics tests).
    pub fixed_speed: Option<f64>,
    lane: Option<usize>,
    hint: usize,
    /// Per lane: target speed every `PROFILE_STEP` m of its arc length.
    profiles: Vec<Vec<f64>>,
    /// Per lane: lane 0's arc length at each profile point (for the oracle and sensing plans).
    lane0_s: Vec<Vec<f64>>,
}

fn profile(lane: &Lane, mu: f64) -> Vec<f64> {
    let n = (lane.length() / PROFILE_STEP).ceil() as usize;
    profile_with(lane, &vec![mu; n], false)
}

/// The speed profile of `lane` for the friction `mu[i]` at each of its profile points. With
/// `circle`, braking in a corner gets only what the lateral demand leaves of the friction
/// circle (needed where the friction drops inside a corner; the fixed plans keep their
/// simpler profile, which the driver table of docs/results was made with).
fn profile_with(lane: &Lane, mu: &[f64], circle: bool) -> Vec<f64> {
    let n = mu.len();
    let ds = lane.length() / n as f64;
    let mut v: Vec<f64> = (0..n)
        .map(|i| {
            let k = lane.curvature(i as f64 * ds).abs();
            if k > 0.0 {
                (LATERAL_SAFETY * mu[i] * G / k).sqrt().min(TOP_SPEED)
            } else {
                TOP_SPEED
            }
        })
        .collect();
    // Backward pass (twice round the closed lap): reachable by braking at BRAKE_SHARE mu g.
    for j in (0..2 * n).rev() {
        let (i, next) = (j % n, (j + 1) % n);
        let mut decel = BRAKE_SHARE * mu[i] * G;
        if circle {
            let lateral = v[next] * v[next] * lane.curvature(i as f64 * ds).abs();
            let left = ((0.85 * mu[i] * G).powi(2) - lateral * lateral).max(0.0).sqrt();
            decel = decel.min(0.8 * left).max(0.05 * mu[i] * G);
        }
        v[i] = v[i].min((v[next] * v[next] + 2.0 * decel * ds).sqrt());
    }
    v
}

/// Lane 0's arc length at each profile point of `lane` (contexts are laid out on lane 0).
fn lane0_positions(lane: &Lane, lane0: &Lane) -> Vec<f64> {
    let n = (lane.length() / PROFILE_STEP).ceil() as usize;
    let ds = lane.length() / n as f64;
    (0..n).map(|i| lane0.local(lane.position(i as f64 * ds, 0.0)).0.rem_euclid(lane0.length())).collect()
}

impl Driver {
    pub fn new(env: &Racetrack, assumed_mu: f64) -> Self {
        let profiles = env.track().lanes.iter().map(|lane| profile(lane, assumed_mu)).collect();
        Self { assumed_mu, plan: Plan::Fixed, fixed_speed: None, lane: None, hint: 0, profiles, lane0_s: Vec::new() }
    }

    /// A driver with another [`Plan`] (its `assumed_mu` is unused).
    pub fn with_plan(env: &Racetrack, plan: Plan) -> Self {
        let mut d = Self::new(env, 1.0);
        d.plan = plan;
        let lanes = &env.track().lanes;
        d.lane0_s = lanes.iter().map(|lane| lane0_positions(lane, &lanes[0])).collect();
        d
    }

    /// Forgets the lane (call at every reset).
    pub fn reset(&mut self) {
        self.lane = None;
    }

    /// The action `[accel, steer]` in `[-1, 1]` for the current state of `env`.
    pub fn act(&mut self, env: &Racetrack) -> [f32; 2] {
        let Some(st) = env.state() else { return [0.0; 2] };
        let car = &st.car;
        let track = env.track();
        let p = [car.x, car.y];
        let new_episode = self.lane.is_none();
        let lane_index = match self.lane {
            Some(k) => k,
            None => {
                // A new episode: the nearest lane, and a fresh hint for it.
                let k = (0..track.lanes.len())
                    .min_by(|&a, &b| track.lanes[a].local(p).1.abs().total_cmp(&track.lanes[b].local(p).1.abs()))
                    .unwrap_or(0);
                self.hint = track.lanes[k].local_piece(p).2;
                self.lane = Some(k);
                k
            }
        };
        let lane = &track.lanes[lane_index];
        let (s, _) = lane.local_near(p, &mut self.hint);
        let v = car.speed();
        let segments = &st.context.segments;
        let mu_here = crate::contexts::mode_at(segments, st.s);
        match self.plan {
            Plan::Fixed => {}
            Plan::Oracle => {
                if new_episode {
                    let mu: Vec<f64> =
                        self.lane0_s[lane_index].iter().map(|&s0| crate::contexts::mode_at(segments, s0)).collect();
                    self.profiles[lane_index] = profile_with(lane, &mu, true);
                }
            }
            Plan::Sensing { worst, horizon_m } => {
                let n = self.lane0_s[lane_index].len();
                let ds = lane.length() / n as f64;
                let mu: Vec<f64> = (0..n)
                    .map(|i| {
                        let ahead = (i as f64 * ds - s).rem_euclid(lane.length());
                        if ahead <= horizon_m {
                            mu_here
                        } else {
                            worst
                        }
                    })
                    .collect();
                self.profiles[lane_index] = profile_with(lane, &mu, true);
            }
        }

        // Pure pursuit: steer onto the arc through a point on the centre line ahead.
        let lookahead = (0.8 * v).max(5.0);
        let target = lane.position(s + lookahead, 0.0);
        let (dx, dy) = (target[0] - p[0], target[1] - p[1]);
        let alpha = wrap_to_pi(dy.atan2(dx) - car.yaw);
        let params = env.params();
        let wheelbase = params.lf_m + params.lr_m;
        let delta = (2.0 * wheelbase * alpha.sin() / lookahead).atan();
        let steer = (delta / params.max_steer).clamp(-1.0, 1.0);

        // Speed: the profile a little ahead (the car reacts within a step).
        let v_target = self.fixed_speed.unwrap_or_else(|| {
            let prof = &self.profiles[lane_index];
            // The plans with varying friction look further ahead: the speed controller lags
            // by a few steps, which a fixed plan's margins absorb but a drop from asphalt to
            // ice at a corner's entry does not.
            let ahead = s + v * DT * if self.plan == Plan::Fixed { 1.0 } else { ANTICIPATION_STEPS };
            let i = ((ahead.rem_euclid(lane.length())) / lane.length() * prof.len() as f64) as usize;
            prof[i.min(prof.len() - 1)]
        });
        // Longitudinal demand capped at the share of the assumed friction the profile plans
        // with: the friction circle gives the tyres' lateral grip only what braking leaves.
        // In a corner, only what the lateral demand leaves of the friction circle.
        let mu_g = if self.plan == Plan::Fixed { self.assumed_mu } else { mu_here } * G;
        let lateral = v * v * lane.curvature(s).abs();
        let left = ((0.85 * mu_g).powi(2) - lateral * lateral).max((0.1 * mu_g).powi(2)).sqrt();
        let cap = (BRAKE_SHARE * mu_g).min(left);
        let accel = (2.0 * (v_target - v)).clamp(-cap, cap);
        let a = if accel >= 0.0 { accel / params.max_accel } else { accel / params.max_brake };
        [a.clamp(-1.0, 1.0) as f32, steer as f32]
    }
}

/// One episode's outcome.
#[derive(Debug, Clone, Serialize)]
pub struct DriveEpisode {
    pub context_id: usize,
    pub ret: f64,
    pub steps: usize,
    pub laps: usize,
    pub progress_laps: f64,
    pub lap_times: Vec<f64>,
    pub crashed: bool,
    /// The car's position after every step (for rendering).
    #[serde(skip)]
    pub path: Vec<[f64; 2]>,
    /// The friction under the car after every step.
    #[serde(skip)]
    pub mu: Vec<f64>,
    /// The car's heading after every step.
    #[serde(skip)]
    pub yaw: Vec<f64>,
    /// Every step's reward.
    #[serde(skip)]
    pub rewards: Vec<f64>,
}

impl DriveEpisode {
    /// The discounted return from the start, `sum_t gamma^t r_t` (what SAC's critic estimates
    /// for the first state, up to the bootstrap at a time limit).
    pub fn discounted_return(&self, gamma: f64) -> f64 {
        self.rewards.iter().rev().fold(0.0, |acc, r| r + gamma * acc)
    }
}

/// Drives one episode from `seed` in `context` (or one the env draws) with the reference
/// driver.
pub fn drive_episode(
    env: &mut Racetrack,
    driver: &mut Driver,
    seed: u64,
    context: Option<Context>,
) -> Result<DriveEpisode, EnvError> {
    driver.reset();
    run_episode(env, seed, context, &mut |env, _| driver.act(env))
}

/// Runs one episode from `seed` in `context` (or one the env draws) to its end, asking
/// `act(env, obs)` for every action (the driver reads `env`, a policy `obs`).
pub fn run_episode(
    env: &mut Racetrack,
    seed: u64,
    context: Option<Context>,
    act: &mut dyn FnMut(&Racetrack, &[f32]) -> [f32; 2],
) -> Result<DriveEpisode, EnvError> {
    let (mut obs, info) = env.reset(Some(seed), &ResetOptions { context })?;
    let limit = env.max_episode_steps().unwrap_or(usize::MAX);
    let car = env.state().map(|s| s.car).unwrap_or_default();
    let (mut path, mut mu, mut yaw) = (vec![[car.x, car.y]], vec![info.mode.unwrap_or(f64::NAN)], vec![car.yaw]);
    let mut ret = 0.0;
    let mut steps = 0;
    let mut rewards = Vec::new();
    loop {
        let a = act(env, &obs);
        let step = env.step(&a)?;
        ret += step.reward;
        rewards.push(step.reward);
        steps += 1;
        if let Some(st) = env.state() {
            path.push([st.car.x, st.car.y]);
            yaw.push(st.car.yaw);
        }
        mu.push(step.info.mode.unwrap_or(f64::NAN));
        obs = step.obs;
        if step.terminated || steps >= limit {
            break;
        }
    }
    let st = env.state().ok_or(EnvError::StepBeforeReset)?;
    Ok(DriveEpisode {
        context_id: st.context.id,
        ret,
        steps,
        laps: st.lap_times.len(),
        progress_laps: st.progress / env.track().lanes[0].length(),
        lap_times: st.lap_times.clone(),
        crashed: st.crashed,
        path,
        mu,
        yaw,
        rewards,
    })
}
