//! Evaluation: deterministic episodes of a policy, each seeded so that every policy evaluated
//! with the same seed meets the same initial states.

use std::collections::BTreeMap;

use rand::Rng as _;
use serde::Serialize;

use crate::error::{EvalError, EvalInterrupted};
use sacmoe_core::interrupt::requested;
use sacmoe_core::seed::{self, streams};
use sacmoe_core::stats::MeanCi;
use sacmoe_core::{Env, Info, ResetOptions};
use sacmoe_envs::contexts::ContextSet;

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct EvalResult {
    pub mean_return: f64,
    pub std_return: f64,
    pub mean_length: f64,
    pub returns: Vec<f64>,
    pub lengths: Vec<usize>,
}

impl EvalResult {
    pub fn from_episodes(returns: Vec<f64>, lengths: Vec<usize>) -> Self {
        let n = returns.len().max(1) as f64;
        let mean = returns.iter().sum::<f64>() / n;
        // Population std, as numpy's np.std in SB3's evaluate_policy.
        let std = (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
        let mean_length = lengths.iter().sum::<usize>() as f64 / n;
        Self { mean_return: mean, std_return: std, mean_length, returns, lengths }
    }
}

/// Stops an evaluation loop between episodes when a signal asked for a stop: `done` of `total`
/// episodes have run.
pub fn stop_between_episodes(done: usize, total: usize) -> Result<(), EvalInterrupted> {
    match requested() {
        Some(signal) => Err(EvalInterrupted { signal, done, total }),
        None => Ok(()),
    }
}

/// Runs `episodes` episodes; episode `i` starts from `reset(seed_base + i)`. `policy` maps an
/// observation to an action in `[-1, 1]^A`, which is scaled into the env's action space.
pub fn evaluate(
    env: &mut dyn Env,
    policy: &mut dyn FnMut(&[f32]) -> Vec<f32>,
    episodes: usize,
    seed_base: u64,
    options: &ResetOptions,
) -> Result<EvalResult, EvalError> {
    let eps = run_episodes(env, &mut |obs, _| policy(obs), 0..episodes, seed_base, &|_| options.clone())?;
    Ok(EvalResult::from_episodes(eps.iter().map(|e| e.ret).collect(), eps.iter().map(|e| e.len).collect()))
}

/// Seed of the first evaluation episode; evaluation episode `i` uses `base + i`.
pub fn eval_seed_base(seed: u64) -> u64 {
    seed::stream(seed, streams::EVAL).random()
}

/// One evaluation episode: its context, return, length and the environment's metrics.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct EpisodeOutcome {
    pub context_id: Option<usize>,
    pub ret: f64,
    pub len: usize,
    pub metrics: Vec<(String, f64)>,
}

/// The reset of evaluation episode `i`: its seed `seed_base + i` and, with a context set, the
/// context `set.episode_context(seed_base, i)`; what [`evaluate_episodes`] gives every policy.
pub fn episode_reset(contexts: Option<&ContextSet>, seed_base: u64, i: usize) -> (u64, ResetOptions) {
    (seed_base.wrapping_add(i as u64), ResetOptions { context: contexts.map(|set| set.episode_context(seed_base, i)) })
}

/// Runs `episodes` episodes; episode `i` starts from `reset(seed_base + i)` in context
/// `contexts.episode_context(seed_base, i)` (or the environment's own draw without a set),
/// so every policy meets the same starts and contexts. `policy(obs, info)` sees the info of
/// the observation it acts on (the oracle mode, for SAC-Sw).
pub fn evaluate_episodes(
    env: &mut dyn Env,
    policy: &mut dyn FnMut(&[f32], &Info) -> Vec<f32>,
    episodes: usize,
    seed_base: u64,
    contexts: Option<&ContextSet>,
) -> Result<Vec<EpisodeOutcome>, EvalError> {
    let options = |i: usize| episode_reset(contexts, seed_base, i).1;
    run_episodes(env, policy, 0..episodes, seed_base, &options)
}

/// Evaluation episode `i` alone: the context and start it has in [`evaluate_episodes`].
pub fn evaluate_episode(
    env: &mut dyn Env,
    policy: &mut dyn FnMut(&[f32], &Info) -> Vec<f32>,
    i: usize,
    seed_base: u64,
    contexts: Option<&ContextSet>,
) -> Result<EpisodeOutcome, EvalError> {
    let options = |i: usize| episode_reset(contexts, seed_base, i).1;
    let mut one = run_episodes(env, policy, i..i + 1, seed_base, &options)?;
    Ok(one.remove(0))
}

/// The evaluation loop: episode `i` from `reset(seed_base + i, options(i))` to its end, for
/// each `i` of `episodes`; a signal stops it before the next episode ([`EvalInterrupted`]).
fn run_episodes(
    env: &mut dyn Env,
    policy: &mut dyn FnMut(&[f32], &Info) -> Vec<f32>,
    episodes: std::ops::Range<usize>,
    seed_base: u64,
    options: &dyn Fn(usize) -> ResetOptions,
) -> Result<Vec<EpisodeOutcome>, EvalError> {
    let mut out = Vec::new();
    let total = episodes.len();
    for i in episodes {
        stop_between_episodes(out.len(), total)?;
        let (mut obs, mut info) = env.reset(Some(seed_base.wrapping_add(i as u64)), &options(i))?;
        let context_id = info.context_id;
        let (mut ret, mut len) = (0.0, 0usize);
        loop {
            let a = env.action_space().unscale(&policy(&obs, &info));
            let step = env.step(&a)?;
            ret += step.reward;
            len += 1;
            if step.done() {
                let metrics = step.info.episode.map(|e| e.metrics).unwrap_or_default();
                out.push(EpisodeOutcome { context_id, ret, len, metrics });
                break;
            }
            obs = step.obs;
            info = step.info;
        }
    }
    Ok(out)
}

/// The summary of [`evaluate_episodes`]: SB3's mean/std return and mean length, then every
/// quantity's mean with a 95% confidence interval. A metric is averaged over the episodes that
/// report it with a finite value (`lap_time` is NaN for episodes without a completed lap, and its
/// entry has `n = 0` and null mean when no episode completed one; `crashed`'s mean is
/// the crash rate).
#[derive(Debug, Clone, Serialize)]
pub struct EvalSummary {
    pub contexts: Option<String>,
    pub episodes: usize,
    pub mean_return: f64,
    pub std_return: f64,
    pub mean_length: f64,
    /// Every episode's return and length, in episode order (as `evaluate`'s).
    pub returns: Vec<f64>,
    pub lengths: Vec<usize>,
    #[serde(rename = "return")]
    pub ret: MeanCi,
    pub length: MeanCi,
    pub metrics: BTreeMap<String, MeanCi>,
    pub per_episode: Vec<EpisodeOutcome>,
}

impl EvalSummary {
    pub fn new(contexts: Option<String>, eps: Vec<EpisodeOutcome>) -> Self {
        let returns: Vec<f64> = eps.iter().map(|e| e.ret).collect();
        let lengths: Vec<usize> = eps.iter().map(|e| e.len).collect();
        let sb3 = EvalResult::from_episodes(returns.clone(), lengths.clone());
        let mut values: BTreeMap<String, Vec<f64>> = BTreeMap::new();
        for e in &eps {
            for (k, v) in &e.metrics {
                let seen = values.entry(k.clone()).or_default();
                if v.is_finite() {
                    seen.push(*v);
                }
            }
        }
        Self {
            contexts,
            episodes: eps.len(),
            mean_return: sb3.mean_return,
            std_return: sb3.std_return,
            mean_length: sb3.mean_length,
            returns: returns.clone(),
            lengths: lengths.clone(),
            ret: MeanCi::of(&returns),
            length: MeanCi::of(&lengths.iter().map(|&l| l as f64).collect::<Vec<_>>()),
            metrics: values.into_iter().map(|(k, v)| (k, MeanCi::of(&v))).collect(),
            per_episode: eps,
        }
    }

    pub fn metric(&self, name: &str) -> MeanCi {
        self.metrics.get(name).copied().unwrap_or(MeanCi { mean: f64::NAN, ci95: f64::NAN, n: 0 })
    }
}
