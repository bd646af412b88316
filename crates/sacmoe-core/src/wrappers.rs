//! Wrappers, as in Gymnasium: order enforcing (no step before reset or after the end), a
//! finiteness check that says who produced a NaN, the time limit, and episode statistics.
//! [`standard`] stacks them the way every sacmoe environment is used.

use serde::{Deserialize, Serialize};
use serde_json::json;

use crate::env::{state_from_json, state_to_json, Env, EnvError, EpisodeSummary, Info, ResetOptions, Step};
use crate::space::BoxSpace;

/// Wraps an environment with, from the inside out: the finiteness check, the time limit (the
/// env's own unless `max_episode_steps` overrides it), episode statistics and order enforcing
/// (outermost, so that it sees the time limit's truncation).
pub fn standard<E: Env + 'static>(env: E, max_episode_steps: Option<usize>) -> Box<dyn Env> {
    let limit = max_episode_steps.or(env.max_episode_steps());
    let inner: Box<dyn Env> = match limit {
        Some(limit) => Box::new(TimeLimit::new(FiniteCheck::new(env), limit)),
        None => Box::new(FiniteCheck::new(env)),
    };
    Box::new(OrderEnforcing::new(EpisodeStats::new(inner)))
}

macro_rules! delegate_spaces {
    () => {
        fn observation_space(&self) -> &BoxSpace {
            self.env.observation_space()
        }
        delegate_spaces!(except_observation);
    };
    (except_observation) => {
        fn action_space(&self) -> &BoxSpace {
            self.env.action_space()
        }
        fn reward_terms(&self) -> &[&'static str] {
            self.env.reward_terms()
        }
        fn episode_metrics(&self) -> Vec<(String, f64)> {
            self.env.episode_metrics()
        }
    };
}

/// For wrappers without state of their own: the limit and the saved state are the inner env's.
macro_rules! delegate_state {
    () => {
        fn max_episode_steps(&self) -> Option<usize> {
            self.env.max_episode_steps()
        }
        fn save_state(&self) -> serde_json::Value {
            self.env.save_state()
        }
        fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
            self.env.load_state(state)
        }
    };
}

/// Refuses `step` before the first `reset` and after the episode has ended.
pub struct OrderEnforcing<E> {
    env: E,
    state: Phase,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
enum Phase {
    NeedsReset,
    Running,
    Done,
}

impl<E: Env> OrderEnforcing<E> {
    pub fn new(env: E) -> Self {
        Self { env, state: Phase::NeedsReset }
    }
}

impl<E: Env> Env for OrderEnforcing<E> {
    delegate_spaces!();
    fn reset(&mut self, seed: Option<u64>, options: &ResetOptions) -> Result<(Vec<f32>, Info), EnvError> {
        let out = self.env.reset(seed, options)?;
        self.state = Phase::Running;
        Ok(out)
    }
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        match self.state {
            Phase::NeedsReset => return Err(EnvError::StepBeforeReset),
            Phase::Done => return Err(EnvError::StepAfterDone),
            Phase::Running => {}
        }
        let expected = self.env.action_space().dim();
        if action.len() != expected {
            return Err(EnvError::ActionShape { expected, got: action.len() });
        }
        let step = self.env.step(action)?;
        if step.done() {
            self.state = Phase::Done;
        }
        Ok(step)
    }
    fn max_episode_steps(&self) -> Option<usize> {
        self.env.max_episode_steps()
    }
    fn save_state(&self) -> serde_json::Value {
        json!({ "phase": state_to_json(&self.state), "env": self.env.save_state() })
    }
    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        self.state = state_from_json(&state["phase"])?;
        self.env.load_state(&state["env"])
    }
}

/// Appends the active mode's value from the info (the true friction) to every observation:
/// the observation of SAC-UPTrue (design §5). Errors if the environment reports no mode.
pub struct ModeObservation<E> {
    env: E,
    space: BoxSpace,
}

impl<E: Env> ModeObservation<E> {
    pub fn new(env: E) -> Self {
        let inner = env.observation_space();
        let mut low = inner.low().to_vec();
        let mut high = inner.high().to_vec();
        low.push(0.0);
        high.push(f32::INFINITY);
        let space = BoxSpace::new(low, high).expect("the inner space is valid and 0 <= inf");
        Self { env, space }
    }

    fn extend(obs: &mut Vec<f32>, info: &Info) -> Result<(), EnvError> {
        let mode = info.mode.ok_or_else(|| {
            EnvError::Context("sac-uptrue observes the active mode, but this environment reports none".into())
        })?;
        obs.push(mode as f32);
        Ok(())
    }
}

impl<E: Env> Env for ModeObservation<E> {
    fn observation_space(&self) -> &BoxSpace {
        &self.space
    }
    delegate_spaces!(except_observation);
    delegate_state!();
    fn reset(&mut self, seed: Option<u64>, options: &ResetOptions) -> Result<(Vec<f32>, Info), EnvError> {
        let (mut obs, info) = self.env.reset(seed, options)?;
        Self::extend(&mut obs, &info)?;
        Ok((obs, info))
    }
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let mut step = self.env.step(action)?;
        Self::extend(&mut step.obs, &step.info)?;
        Ok(step)
    }
}

/// Checks that actions going in and observations and rewards coming out are finite, and says
/// which side is to blame.
pub struct FiniteCheck<E> {
    env: E,
}

impl<E: Env> FiniteCheck<E> {
    pub fn new(env: E) -> Self {
        Self { env }
    }
}

fn first_non_finite(xs: &[f32]) -> Option<(usize, f64)> {
    xs.iter().position(|v| !v.is_finite()).map(|i| (i, f64::from(xs[i])))
}

fn check_obs(obs: &[f32]) -> Result<(), EnvError> {
    match first_non_finite(obs) {
        Some((index, value)) => {
            Err(EnvError::NonFinite { what: "observation", blame: "the environment", index, value })
        }
        None => Ok(()),
    }
}

impl<E: Env> Env for FiniteCheck<E> {
    delegate_spaces!();
    fn reset(&mut self, seed: Option<u64>, options: &ResetOptions) -> Result<(Vec<f32>, Info), EnvError> {
        let (obs, info) = self.env.reset(seed, options)?;
        check_obs(&obs)?;
        Ok((obs, info))
    }
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        if let Some((index, value)) = first_non_finite(action) {
            return Err(EnvError::NonFinite { what: "action", blame: "the policy", index, value });
        }
        let step = self.env.step(action)?;
        check_obs(&step.obs)?;
        if !step.reward.is_finite() {
            return Err(EnvError::NonFinite { what: "reward", blame: "the environment", index: 0, value: step.reward });
        }
        Ok(step)
    }
    delegate_state!();
}

/// Truncates an episode after exactly `limit` steps (unless it terminated on that step).
pub struct TimeLimit<E> {
    env: E,
    limit: usize,
    elapsed: usize,
}

impl<E: Env> TimeLimit<E> {
    pub fn new(env: E, limit: usize) -> Self {
        Self { env, limit, elapsed: 0 }
    }
}

impl<E: Env> Env for TimeLimit<E> {
    delegate_spaces!();
    fn reset(&mut self, seed: Option<u64>, options: &ResetOptions) -> Result<(Vec<f32>, Info), EnvError> {
        self.elapsed = 0;
        self.env.reset(seed, options)
    }
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let mut step = self.env.step(action)?;
        self.elapsed += 1;
        if self.elapsed >= self.limit {
            step.truncated = true;
        }
        Ok(step)
    }
    fn max_episode_steps(&self) -> Option<usize> {
        Some(self.limit)
    }
    fn save_state(&self) -> serde_json::Value {
        json!({ "elapsed": self.elapsed, "env": self.env.save_state() })
    }
    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        self.elapsed = state_from_json(&state["elapsed"])?;
        self.env.load_state(&state["env"])
    }
}

/// Accumulates the episode's return and length and reports them in the last step's info.
pub struct EpisodeStats<E> {
    env: E,
    ret: f64,
    len: usize,
}

impl<E: Env> EpisodeStats<E> {
    pub fn new(env: E) -> Self {
        Self { env, ret: 0.0, len: 0 }
    }
}

impl<E: Env> Env for EpisodeStats<E> {
    delegate_spaces!();
    fn reset(&mut self, seed: Option<u64>, options: &ResetOptions) -> Result<(Vec<f32>, Info), EnvError> {
        self.ret = 0.0;
        self.len = 0;
        self.env.reset(seed, options)
    }
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let mut step = self.env.step(action)?;
        self.ret += step.reward;
        self.len += 1;
        if step.done() {
            step.info.episode =
                Some(EpisodeSummary { ret: self.ret, len: self.len, metrics: self.env.episode_metrics() });
        }
        Ok(step)
    }
    fn max_episode_steps(&self) -> Option<usize> {
        self.env.max_episode_steps()
    }
    fn save_state(&self) -> serde_json::Value {
        json!({ "ret": self.ret, "len": self.len, "env": self.env.save_state() })
    }
    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        self.ret = state_from_json(&state["ret"])?;
        self.len = state_from_json(&state["len"])?;
        self.env.load_state(&state["env"])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Info;

    /// An env that returns whatever observation and reward it is told to.
    struct Puppet {
        space: BoxSpace,
        obs: f32,
        reward: f64,
    }

    impl Env for Puppet {
        fn observation_space(&self) -> &BoxSpace {
            &self.space
        }
        fn action_space(&self) -> &BoxSpace {
            &self.space
        }
        fn reward_terms(&self) -> &[&'static str] {
            &["r"]
        }
        fn reset(&mut self, _: Option<u64>, _: &ResetOptions) -> Result<(Vec<f32>, Info), EnvError> {
            Ok((vec![0.0], Info::default()))
        }
        fn step(&mut self, _: &[f32]) -> Result<Step, EnvError> {
            Ok(Step {
                obs: vec![self.obs],
                reward: self.reward,
                terminated: false,
                truncated: false,
                info: Info { terms: vec![self.reward], ..Info::default() },
            })
        }
        fn save_state(&self) -> serde_json::Value {
            serde_json::Value::Null
        }
        fn load_state(&mut self, _: &serde_json::Value) -> Result<(), EnvError> {
            Ok(())
        }
    }

    fn puppet(obs: f32, reward: f64) -> Box<dyn Env> {
        let space = BoxSpace::uniform(1, f32::NEG_INFINITY, f32::INFINITY).unwrap();
        standard(Puppet { space, obs, reward }, Some(3))
    }

    #[test]
    fn non_finite_values_are_blamed_on_their_source() {
        let mut env = puppet(0.0, 0.0);
        env.reset(None, &ResetOptions::default()).unwrap();
        let err = env.step(&[f32::NAN]).unwrap_err().to_string();
        assert!(err.contains("NaN or infinity in the action, from the policy"), "{err}");
        let mut env = puppet(f32::NAN, 0.0);
        env.reset(None, &ResetOptions::default()).unwrap();
        let err = env.step(&[0.0]).unwrap_err().to_string();
        assert!(err.contains("in the observation, from the environment"), "{err}");
        let mut env = puppet(0.0, f64::INFINITY);
        env.reset(None, &ResetOptions::default()).unwrap();
        let err = env.step(&[0.0]).unwrap_err().to_string();
        assert!(err.contains("in the reward, from the environment"), "{err}");
    }

    #[test]
    fn time_limit_truncates_exactly_and_stats_report_the_episode() {
        let mut env = puppet(0.0, 1.5);
        assert!(matches!(env.step(&[0.0]), Err(EnvError::StepBeforeReset)));
        env.reset(None, &ResetOptions::default()).unwrap();
        assert!(!env.step(&[0.0]).unwrap().truncated);
        assert!(!env.step(&[0.0]).unwrap().truncated);
        let last = env.step(&[0.0]).unwrap();
        assert!(last.truncated && !last.terminated);
        assert_eq!(last.info.episode, Some(EpisodeSummary { ret: 4.5, len: 3, metrics: vec![] }));
        assert!(matches!(env.step(&[0.0]), Err(EnvError::StepAfterDone)));
        assert!(matches!(env.step(&[0.0, 1.0]), Err(EnvError::StepAfterDone)));
        env.reset(None, &ResetOptions::default()).unwrap();
        assert!(matches!(env.step(&[0.0, 1.0]), Err(EnvError::ActionShape { expected: 1, got: 2 })));
    }
}
