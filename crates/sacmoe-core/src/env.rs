//! The environment API, shaped like Gymnasium's: `reset(seed, options)` with the context in the
//! options, `step(action)` returning `terminated` and `truncated` separately, and an info that
//! carries every reward term (their sum is the reward, exactly), the active mode and the
//! context id.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::space::BoxSpace;

#[derive(Debug, Error)]
pub enum EnvError {
    #[error("step() called before reset(): call reset() first")]
    StepBeforeReset,
    #[error("step() called after the episode ended (terminated or truncated): call reset() first")]
    StepAfterDone,
    #[error("action has {got} components, the action space has {expected}")]
    ActionShape { expected: usize, got: usize },
    #[error("NaN or infinity in the {what}, from {blame} (component {index}: {value})")]
    NonFinite { what: &'static str, blame: &'static str, index: usize, value: f64 },
    #[error("invalid context: {0}")]
    Context(String),
    #[error("cannot restore the environment state: {0}")]
    State(String),
    /// The environment cannot save or restore its state (one from Python without the
    /// `sacmoe_save_state` / `sacmoe_load_state` methods).
    #[error("the environment cannot restore a saved state")]
    NoState,
    /// An error raised by an environment outside sacmoe (a Python exception), as its text.
    #[error("{0}")]
    External(String),
}

/// A stretch `[start, end)` of a one-dimensional coordinate (arc length along a track, x along
/// a floor) and the mode (friction coefficient) that is active there.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Segment {
    pub start: f64,
    pub end: f64,
    pub mode: f64,
}

/// A context of a hybrid contextual MDP: a set of modes and where each is active. The policy
/// never sees it; the environment receives it at reset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Context {
    /// Index into the context set it came from (logged, never observed by the policy).
    pub id: usize,
    pub segments: Vec<Segment>,
}

/// Per-episode options of `reset`, as in Gymnasium's `options` dict.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ResetOptions {
    pub context: Option<Context>,
}

/// A finished episode's statistics, filled in by the episode-statistics wrapper on the last step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    pub ret: f64,
    pub len: usize,
    /// The environment's own per-episode metrics ([`Env::episode_metrics`]), e.g. laps.
    #[serde(default)]
    pub metrics: Vec<(String, f64)>,
}

impl EpisodeSummary {
    pub fn metric(&self, name: &str) -> Option<f64> {
        self.metrics.iter().find(|(n, _)| n == name).map(|&(_, v)| v)
    }
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct Info {
    /// Reward terms in the order of [`Env::reward_terms`]; their sum is the step's reward.
    pub terms: Vec<f64>,
    /// The value of the active mode (friction under the car / walker), for oracle baselines.
    pub mode: Option<f64>,
    pub context_id: Option<usize>,
    /// Set on the last step of an episode by [`crate::wrappers::EpisodeStats`].
    pub episode: Option<EpisodeSummary>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    pub obs: Vec<f32>,
    pub reward: f64,
    /// The episode reached a terminal state (no bootstrapping past it).
    pub terminated: bool,
    /// The episode was cut short (a time limit); the value of `obs` still counts.
    pub truncated: bool,
    pub info: Info,
}

impl Step {
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// A Gymnasium-shaped environment. Actions are in the action space's units (not `[-1, 1]`).
pub trait Env {
    fn observation_space(&self) -> &BoxSpace;
    fn action_space(&self) -> &BoxSpace;
    /// Names of the reward terms reported in [`Info::terms`].
    fn reward_terms(&self) -> &[&'static str];
    /// Starts an episode. `Some(seed)` reseeds the environment's generator; `None` continues it.
    fn reset(&mut self, seed: Option<u64>, options: &ResetOptions) -> Result<(Vec<f32>, Info), EnvError>;
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError>;
    /// The environment's own episode limit, applied by the [`crate::wrappers::TimeLimit`] wrapper.
    fn max_episode_steps(&self) -> Option<usize> {
        None
    }
    /// Metrics of the episode so far (laps, distance, ...), reported on its last step by
    /// [`crate::wrappers::EpisodeStats`].
    fn episode_metrics(&self) -> Vec<(String, f64)> {
        Vec::new()
    }
    /// The complete state (dynamics, generator, step counters) as JSON, for exact resume.
    fn save_state(&self) -> serde_json::Value;
    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError>;
}

/// One sub-environment's part of a vector step.
#[derive(Debug, Clone, PartialEq)]
pub struct VecStep {
    /// The transition to store: its successor observation (an episode's last one at its end),
    /// reward and ends; `None` for a sub-environment whose step only reset it (Gymnasium's
    /// next-step autoreset: the step after an episode's end starts the next one).
    pub transition: Option<Transition>,
    /// What the policy acts on next: the successor, or the new episode's first observation.
    pub next_obs: Vec<f32>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    pub obs: Vec<f32>,
    pub reward: f64,
    pub terminated: bool,
    pub truncated: bool,
}

/// Several environments stepped together, as Gymnasium's vector environments and
/// stable-baselines3's `VecEnv` are: each sub-environment runs its own episodes and starts the
/// next one itself when one ends. Actions are in the action space's units.
pub trait VecEnv {
    fn num_envs(&self) -> usize;
    /// A sub-environment's spaces.
    fn observation_space(&self) -> &BoxSpace;
    fn action_space(&self) -> &BoxSpace;
    /// Starts every sub-environment, sub-environment i from seed `seed + i`; their first
    /// observations.
    fn reset(&mut self, seed: u64) -> Result<Vec<Vec<f32>>, EnvError>;
    /// One action per sub-environment.
    fn step(&mut self, actions: &[Vec<f32>]) -> Result<Vec<VecStep>, EnvError>;
    /// Whether sub-environment `i`'s next step only resets it (next-step autoreset): its
    /// action is ignored, so none is drawn for it.
    fn resets_next(&self, _i: usize) -> bool {
        false
    }
}

impl<E: Env + ?Sized> Env for Box<E> {
    fn observation_space(&self) -> &BoxSpace {
        (**self).observation_space()
    }
    fn action_space(&self) -> &BoxSpace {
        (**self).action_space()
    }
    fn reward_terms(&self) -> &[&'static str] {
        (**self).reward_terms()
    }
    fn reset(&mut self, seed: Option<u64>, options: &ResetOptions) -> Result<(Vec<f32>, Info), EnvError> {
        (**self).reset(seed, options)
    }
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        (**self).step(action)
    }
    fn max_episode_steps(&self) -> Option<usize> {
        (**self).max_episode_steps()
    }
    fn episode_metrics(&self) -> Vec<(String, f64)> {
        (**self).episode_metrics()
    }
    fn save_state(&self) -> serde_json::Value {
        (**self).save_state()
    }
    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        (**self).load_state(state)
    }
}

/// Deserialises an environment's saved state, mapping errors to [`EnvError::State`].
pub fn state_from_json<T: serde::de::DeserializeOwned>(v: &serde_json::Value) -> Result<T, EnvError> {
    T::deserialize(v).map_err(|e| EnvError::State(e.to_string()))
}

/// Serialises an environment's state; the state types are plain data, so this cannot fail.
pub fn state_to_json<T: Serialize>(state: &T) -> serde_json::Value {
    serde_json::to_value(state).unwrap_or(serde_json::Value::Null)
}
