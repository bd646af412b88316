//! A one-step continuous bandit in the spirit of stable-baselines3's `IdentityEnvBox`: the
//! observation is a target drawn uniformly from `[-1, 1]^d`, the action should reproduce it,
//! and the reward is `1 - mean |a - target|` (1 for a perfect match). Each episode is one step
//! and terminates, so the optimal Q-value is the reward itself: a learner that works solves it
//! in a few hundred updates.

use rand::Rng as _;
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use sacmoe_core::env::{state_from_json, state_to_json};
use sacmoe_core::seed::Rng;
use sacmoe_core::{BoxSpace, Env, EnvError, Info, ResetOptions, Step};

#[derive(Debug, Clone, Serialize, Deserialize)]
struct State {
    target: Vec<f32>,
    rng: Rng,
}

pub struct Identity {
    space: BoxSpace,
    state: State,
}

impl Identity {
    pub fn new(dim: usize) -> Self {
        Self {
            space: BoxSpace::uniform(dim, -1.0, 1.0).expect("static bounds"),
            state: State { target: vec![0.0; dim], rng: Rng::seed_from_u64(0) },
        }
    }
}

impl Env for Identity {
    fn observation_space(&self) -> &BoxSpace {
        &self.space
    }
    fn action_space(&self) -> &BoxSpace {
        &self.space
    }
    fn reward_terms(&self) -> &[&'static str] {
        &["match"]
    }
    fn reset(&mut self, seed: Option<u64>, _options: &ResetOptions) -> Result<(Vec<f32>, Info), EnvError> {
        if let Some(seed) = seed {
            self.state.rng = Rng::seed_from_u64(seed);
        }
        let rng = &mut self.state.rng;
        self.state.target.iter_mut().for_each(|t| *t = rng.random_range(-1.0..=1.0));
        Ok((self.state.target.clone(), Info::default()))
    }
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let t = &self.state.target;
        let err: f64 = t.iter().zip(action).map(|(&t, &a)| f64::from((a - t).abs())).sum::<f64>() / t.len() as f64;
        let terms = vec![1.0 - err];
        Ok(Step {
            obs: t.clone(),
            reward: terms[0],
            terminated: true,
            truncated: false,
            info: Info { terms, ..Info::default() },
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
