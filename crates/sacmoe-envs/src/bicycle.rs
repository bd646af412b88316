//! The perturbed kinematic bicycle of the paper's Example 2 (design §6.3): goal seeking in a
//! 10 m x 10 m workspace whose areas carry a latent mode mu in {0, 6},
//!
//! ```text
//! x' = v cos(theta), y' = v sin(theta)
//! theta' = (v / L) tan(psi) - (0.05 e^psi + 0.15 a tanh(theta)) mu
//! v'     = a - (0.1 a cos(theta) + 0.3 v sin(psi)) mu
//! ```
//!
//! Details [ours]: wheelbase 1 m, steering in [-0.5, 0.5] rad, acceleration in [-2, 2] m/s^2,
//! speed kept in [0, 3] m/s, 0.1 s steps of 10 Euler sub-steps (the mode is looked up at every
//! sub-step), 120 steps per episode. The car starts at rest at x = 1 m, y in [3, 7] m, heading
//! in [-0.5, 0.5] rad; the goal is the disc of radius 0.5 m around (9, 5). Reward: the metres
//! advanced towards the goal per 0.3 m (1 per step at full speed straight at it), -0.1 per
//! step, +10 on reaching the goal and -10 on leaving the workspace (both end the episode). The policy sees position, heading, speed and the goal
//! offset, never the mode; the info carries mu for the oracle switching policy.

use rand::Rng as _;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use sacmoe_core::env::{state_from_json, state_to_json};
use sacmoe_core::seed::Rng;
use sacmoe_core::{BoxSpace, Env, EnvError, Info, ResetOptions, Step};

pub const SIZE: f64 = 10.0;
pub const GOAL: [f64; 2] = [9.0, 5.0];
pub const GOAL_RADIUS: f64 = 0.5;
/// The two modes of the example.
pub const MODES: [f64; 2] = [0.0, 6.0];
/// The mixed workspace's mode-2 area: the band `MODE2_BAND.0 <= x < MODE2_BAND.1`.
pub const MODE2_BAND: (f64, f64) = (3.5, 6.5);
const WHEELBASE: f64 = 1.0;
const MAX_STEER: f64 = 0.5;
const MAX_ACCEL: f64 = 2.0;
const MAX_SPEED: f64 = 3.0;
const DT: f64 = 0.1;
const SUBSTEPS: usize = 10;
const EPISODE_STEPS: usize = 120;
const TIME_COST: f64 = 0.1;
const GOAL_REWARD: f64 = 10.0;
const OUT_REWARD: f64 = -10.0;
const REWARD_TERMS: &[&str] = &["progress", "time", "goal", "out"];

/// Where each mode is active.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Workspace {
    /// mu = 0 everywhere (pi_1's training workspace).
    Mode1,
    /// mu = 6 everywhere (pi_2's).
    Mode2,
    /// mu = 6 in the band 3.5 <= x < 6.5 between start and goal, 0 elsewhere (the test).
    Mixed,
}

impl Workspace {
    /// The mode at position `x` (the workspace's areas are bands across x).
    pub fn mode_at(self, x: f64) -> f64 {
        match self {
            Workspace::Mode1 => MODES[0],
            Workspace::Mode2 => MODES[1],
            Workspace::Mixed if (MODE2_BAND.0..MODE2_BAND.1).contains(&x) => MODES[1],
            Workspace::Mixed => MODES[0],
        }
    }
}

/// The vehicle's state.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub v: f64,
}

/// The time derivative of `p` under steering `psi`, acceleration `a` and mode `mu`.
pub fn derivative(p: &Pose, psi: f64, a: f64, mu: f64) -> Pose {
    Pose {
        x: p.v * p.theta.cos(),
        y: p.v * p.theta.sin(),
        theta: p.v / WHEELBASE * psi.tan() - (0.05 * psi.exp() + 0.15 * a * p.theta.tanh()) * mu,
        v: a - (0.1 * a * p.theta.cos() + 0.3 * p.v * psi.sin()) * mu,
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct State {
    pose: Pose,
    steps: usize,
    reached: bool,
    rng: Rng,
}

pub struct Bicycle {
    workspace: Workspace,
    obs_space: BoxSpace,
    act_space: BoxSpace,
    state: State,
}

fn distance_to_goal(p: &Pose) -> f64 {
    (p.x - GOAL[0]).hypot(p.y - GOAL[1])
}

impl Bicycle {
    pub fn new(workspace: Workspace) -> Self {
        // Positions in workspace units; a step can end up to 0.3 m outside (the terminal one).
        let lo = vec![-0.1, -0.1, -1.0, -1.0, 0.0, -1.1, -1.1];
        let hi = vec![1.1, 1.1, 1.0, 1.0, 1.0, 1.1, 1.1];
        Self {
            workspace,
            obs_space: BoxSpace::new(lo, hi).expect("static bounds"),
            act_space: BoxSpace::new(
                vec![-MAX_STEER as f32, -MAX_ACCEL as f32],
                vec![MAX_STEER as f32, MAX_ACCEL as f32],
            )
            .expect("static bounds"),
            state: State { pose: Pose::default(), steps: 0, reached: false, rng: Rng::seed_from_u64(0) },
        }
    }

    pub fn workspace(&self) -> Workspace {
        self.workspace
    }

    pub fn pose(&self) -> Pose {
        self.state.pose
    }

    /// Places the vehicle (for scripted tests).
    pub fn set_pose(&mut self, pose: Pose) {
        self.state.pose = pose;
    }

    fn obs(&self) -> Vec<f32> {
        let p = &self.state.pose;
        [
            p.x / SIZE,
            p.y / SIZE,
            p.theta.cos(),
            p.theta.sin(),
            p.v / MAX_SPEED,
            (GOAL[0] - p.x) / SIZE,
            (GOAL[1] - p.y) / SIZE,
        ]
        .map(|v| v as f32)
        .to_vec()
    }

    fn info(&self, terms: Vec<f64>) -> Info {
        Info { terms, mode: Some(self.workspace.mode_at(self.state.pose.x)), context_id: None, episode: None }
    }
}

fn inside(p: &Pose) -> bool {
    (0.0..=SIZE).contains(&p.x) && (0.0..=SIZE).contains(&p.y)
}

impl Env for Bicycle {
    fn observation_space(&self) -> &BoxSpace {
        &self.obs_space
    }
    fn action_space(&self) -> &BoxSpace {
        &self.act_space
    }
    fn reward_terms(&self) -> &[&'static str] {
        REWARD_TERMS
    }
    fn max_episode_steps(&self) -> Option<usize> {
        Some(EPISODE_STEPS)
    }

    fn reset(&mut self, seed: Option<u64>, _options: &ResetOptions) -> Result<(Vec<f32>, Info), EnvError> {
        if let Some(seed) = seed {
            self.state.rng = Rng::seed_from_u64(seed);
        }
        let rng = &mut self.state.rng;
        let y = rng.random_range(3.0..7.0);
        let theta = rng.random_range(-0.5..0.5);
        self.state.pose = Pose { x: 1.0, y, theta, v: 0.0 };
        self.state.steps = 0;
        self.state.reached = false;
        Ok((self.obs(), self.info(vec![0.0; REWARD_TERMS.len()])))
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let psi = f64::from(action[0]).clamp(-MAX_STEER, MAX_STEER);
        let a = f64::from(action[1]).clamp(-MAX_ACCEL, MAX_ACCEL);
        let before = distance_to_goal(&self.state.pose);
        let h = DT / SUBSTEPS as f64;
        let mut p = self.state.pose;
        for _ in 0..SUBSTEPS {
            let d = derivative(&p, psi, a, self.workspace.mode_at(p.x));
            p = Pose {
                x: p.x + h * d.x,
                y: p.y + h * d.y,
                theta: p.theta + h * d.theta,
                v: (p.v + h * d.v).clamp(0.0, MAX_SPEED),
            };
        }
        self.state.pose = p;
        self.state.steps += 1;
        let after = distance_to_goal(&p);
        let reached = after < GOAL_RADIUS;
        let out = !reached && !inside(&p);
        self.state.reached = reached;
        let terms = vec![
            (before - after) / (MAX_SPEED * DT),
            -TIME_COST,
            if reached { GOAL_REWARD } else { 0.0 },
            if out { OUT_REWARD } else { 0.0 },
        ];
        Ok(Step {
            obs: self.obs(),
            reward: terms.iter().sum(),
            terminated: reached || out,
            truncated: false,
            info: self.info(terms),
        })
    }

    fn episode_metrics(&self) -> Vec<(String, f64)> {
        vec![
            ("reached".into(), f64::from(u8::from(self.state.reached))),
            ("final_distance".into(), distance_to_goal(&self.state.pose)),
        ]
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

    fn drive(ws: Workspace, actions: &[[f32; 2]]) -> (Bicycle, Vec<Step>) {
        let mut env = Bicycle::new(ws);
        env.reset(Some(3), &ResetOptions::default()).unwrap();
        env.set_pose(Pose { x: 1.0, y: 5.0, theta: 0.0, v: 0.0 });
        let mut steps = Vec::new();
        for a in actions {
            let s = env.step(a).unwrap();
            let done = s.terminated;
            steps.push(s);
            if done {
                break;
            }
        }
        (env, steps)
    }

    #[test]
    fn the_derivative_is_the_papers_equation_by_hand() {
        let p = Pose { x: 2.0, y: 3.0, theta: 0.4, v: 1.5 };
        let (psi, a) = (0.2f64, 1.0f64);
        let d = derivative(&p, psi, a, 6.0);
        assert_eq!(d.x, 1.5 * 0.4f64.cos());
        assert_eq!(d.y, 1.5 * 0.4f64.sin());
        let theta = 1.5 * 0.2f64.tan() - (0.05 * 0.2f64.exp() + 0.15 * 0.4f64.tanh()) * 6.0;
        let v = 1.0 - (0.1 * 0.4f64.cos() + 0.3 * 1.5 * 0.2f64.sin()) * 6.0;
        assert!((d.theta - theta).abs() < 1e-15 && (d.v - v).abs() < 1e-15, "{d:?}");
        let nominal = derivative(&p, psi, a, 0.0);
        assert_eq!((nominal.theta, nominal.v), (1.5 * 0.2f64.tan(), 1.0), "mu = 0 is the nominal bicycle");
    }

    #[test]
    fn the_mode_perturbs_the_motion() {
        let full = [[0.0f32, 1.0]; 15];
        let (m1, _) = drive(Workspace::Mode1, &full);
        let (m2, _) = drive(Workspace::Mode2, &full);
        let (p1, p2) = (m1.pose(), m2.pose());
        assert!(p1.theta.abs() < 1e-12 && (p1.y - 5.0).abs() < 1e-12, "mode 1 drives straight: {p1:?}");
        assert!(p2.theta < -0.2, "mode 2 pulls to the right: {p2:?}");
        assert!(p2.v < p1.v, "mode 2 saps the acceleration: {} vs {}", p2.v, p1.v);
    }

    #[test]
    fn the_mixed_workspace_has_mode_2_only_in_its_band() {
        let ws = Workspace::Mixed;
        assert_eq!((ws.mode_at(1.0), ws.mode_at(3.5), ws.mode_at(6.49), ws.mode_at(6.5)), (0.0, 6.0, 6.0, 0.0));
        let mut env = Bicycle::new(ws);
        env.reset(Some(0), &ResetOptions::default()).unwrap();
        env.set_pose(Pose { x: 4.0, y: 5.0, theta: 0.0, v: 1.0 });
        assert_eq!(env.step(&[0.0, 0.0]).unwrap().info.mode, Some(6.0));
    }

    #[test]
    fn reward_is_the_sum_of_its_terms_and_the_goal_ends_the_episode() {
        let (env, steps) = drive(Workspace::Mode1, &[[0.0, 2.0]; 60]);
        let last = steps.iter().position(|s| s.terminated).expect("a straight run at full throttle reaches the goal");
        for s in &steps[..=last] {
            assert_eq!(s.info.terms.iter().sum::<f64>(), s.reward);
        }
        assert_eq!(steps[last].info.terms[2], GOAL_REWARD);
        let progress: f64 = steps[..=last].iter().map(|s| s.info.terms[0]).sum();
        let metres = 8.0 - distance_to_goal(&env.pose());
        assert!((progress - metres / 0.3).abs() < 1e-9, "progress telescopes: {progress}");
        assert_eq!(env.episode_metrics()[0], ("reached".into(), 1.0));
    }

    #[test]
    fn leaving_the_workspace_is_a_terminal_penalty() {
        let (_, steps) = drive(Workspace::Mode1, &[[0.5, 2.0]; 80]);
        let last = steps.iter().position(|s| s.terminated).expect("full left lock leaves the workspace");
        assert_eq!(steps[last].info.terms[3], OUT_REWARD);
    }

    #[test]
    fn same_seed_same_start() {
        let mut a = Bicycle::new(Workspace::Mixed);
        let mut b = Bicycle::new(Workspace::Mixed);
        let o = ResetOptions::default();
        assert_eq!(a.reset(Some(9), &o).unwrap().0, b.reset(Some(9), &o).unwrap().0);
        assert_ne!(a.reset(Some(10), &o).unwrap().0, b.reset(Some(9), &o).unwrap().0);
    }
}
