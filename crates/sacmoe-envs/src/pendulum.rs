//! Gymnasium's Pendulum-v1, with its dynamics and reward reproduced exactly: the same
//! constants, the same order of operations, and the same float32 arithmetic where Gymnasium's
//! numpy code computes in float32 (terms involving the float32 action, under NumPy 2's scalar
//! promotion). Only the reset generator differs (ChaCha8 instead of numpy's PCG64).

use std::f64::consts::PI;

use rand::Rng as _;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use sacmoe_core::env::{state_from_json, state_to_json};
use sacmoe_core::seed::Rng;
use sacmoe_core::{BoxSpace, Env, EnvError, Info, ResetOptions, Step};

const MAX_SPEED: f64 = 8.0;
const MAX_TORQUE: f32 = 2.0;
const DT: f64 = 0.05;
const G: f64 = 10.0;
const M: f64 = 1.0;
const L: f64 = 1.0;

#[derive(Debug, Clone, Serialize, Deserialize)]
struct State {
    th: f64,
    thdot: f64,
    rng: Rng,
}

pub struct Pendulum {
    obs_space: BoxSpace,
    act_space: BoxSpace,
    state: State,
}

impl Default for Pendulum {
    fn default() -> Self {
        Self::new()
    }
}

/// `((x + pi) % (2 pi)) - pi` with Python's floored modulo.
pub fn angle_normalize(x: f64) -> f64 {
    let m = 2.0 * PI;
    let y = (x + PI) % m;
    (if y < 0.0 { y + m } else { y }) - PI
}

impl Pendulum {
    pub fn new() -> Self {
        Self {
            obs_space: BoxSpace::new(vec![-1.0, -1.0, -MAX_SPEED as f32], vec![1.0, 1.0, MAX_SPEED as f32])
                .expect("static bounds"),
            act_space: BoxSpace::uniform(1, -MAX_TORQUE, MAX_TORQUE).expect("static bounds"),
            state: State { th: 0.0, thdot: 0.0, rng: Rng::seed_from_u64(0) },
        }
    }

    fn obs(&self) -> Vec<f32> {
        vec![self.state.th.cos() as f32, self.state.th.sin() as f32, self.state.thdot as f32]
    }

    /// Sets the state directly (for tests against recorded values).
    pub fn set_state(&mut self, th: f64, thdot: f64) {
        self.state.th = th;
        self.state.thdot = thdot;
    }
}

impl Env for Pendulum {
    fn observation_space(&self) -> &BoxSpace {
        &self.obs_space
    }
    fn action_space(&self) -> &BoxSpace {
        &self.act_space
    }
    fn reward_terms(&self) -> &[&'static str] {
        &["angle", "velocity", "torque"]
    }
    fn max_episode_steps(&self) -> Option<usize> {
        Some(200)
    }

    fn reset(&mut self, seed: Option<u64>, _options: &ResetOptions) -> Result<(Vec<f32>, Info), EnvError> {
        if let Some(seed) = seed {
            self.state.rng = Rng::seed_from_u64(seed);
        }
        // Gymnasium: high = [pi, 1]; state = uniform(-high, high).
        self.state.th = self.state.rng.random_range(-PI..PI);
        self.state.thdot = self.state.rng.random_range(-1.0..1.0);
        Ok((self.obs(), Info::default()))
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let State { th, thdot, .. } = self.state;
        let u: f32 = action[0].clamp(-MAX_TORQUE, MAX_TORQUE);
        // costs = angle_normalize(th)**2 + .1 * thdot**2 + .001 * (u**2); the last in float32.
        let angle = angle_normalize(th).powi(2);
        let velocity = 0.1 * thdot.powi(2);
        let torque = f64::from(0.001f32 * (u * u));
        // newthdot = thdot + (3 g / (2 l) sin(th) + 3 / (m l^2) u) dt; the u term in float32.
        let push = f64::from((3.0 / (M * L.powi(2))) as f32 * u);
        let newthdot = (thdot + (3.0 * G / (2.0 * L) * th.sin() + push) * DT).clamp(-MAX_SPEED, MAX_SPEED);
        self.state.th = th + newthdot * DT;
        self.state.thdot = newthdot;
        let terms = vec![-angle, -velocity, -torque];
        Ok(Step {
            obs: self.obs(),
            reward: terms.iter().sum(),
            terminated: false,
            truncated: false,
            info: Info { terms, mode: None, context_id: None, episode: None },
        })
    }

    fn save_state(&self) -> serde_json::Value {
        state_to_json(&self.state)
    }
    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        self.state = state_from_json(state)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_step_matches_hand_computation() {
        let mut env = Pendulum::new();
        env.reset(Some(0), &ResetOptions::default()).unwrap();
        env.set_state(1.0, 0.5);
        let s = env.step(&[1.5]).unwrap();
        // Gymnasium, by hand: costs = 1 + 0.1*0.25 + 0.001*2.25.
        let expected_cost = 1.0 + 0.025 + f64::from(0.001f32 * 2.25f32);
        assert!((s.reward + expected_cost).abs() < 1e-12, "{}", s.reward);
        let newthdot = 0.5 + (15.0 * 1.0f64.sin() + 4.5) * 0.05;
        let newth = 1.0 + newthdot * 0.05;
        assert_eq!(s.obs, vec![newth.cos() as f32, newth.sin() as f32, newthdot as f32]);
        assert_eq!(s.info.terms.iter().sum::<f64>(), s.reward);
    }

    #[test]
    fn torque_and_speed_are_clipped() {
        let mut env = Pendulum::new();
        env.reset(Some(0), &ResetOptions::default()).unwrap();
        env.set_state(0.0, 7.9);
        let s = env.step(&[100.0]).unwrap();
        assert_eq!(s.obs[2], 8.0, "speed clipped to max_speed");
        assert_eq!(s.info.terms[2], -f64::from(0.001f32 * 4.0), "torque clipped to 2");
    }

    #[test]
    fn angle_normalize_is_pythons() {
        assert!((angle_normalize(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((angle_normalize(-3.0 * PI / 2.0) - PI / 2.0).abs() < 1e-12);
        assert_eq!(angle_normalize(0.0), 0.0);
    }
}
