//! Evaluation: deterministic episodes of a policy, each seeded so that every policy evaluated
//! with the same seed meets the same initial states.

use serde::Serialize;

use sacmoe_core::{Env, EnvError, ResetOptions};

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

/// Runs `episodes` episodes; episode `i` starts from `reset(seed_base + i)`. `policy` maps an
/// observation to an action in `[-1, 1]^A`, which is scaled into the env's action space.
pub fn evaluate(
    env: &mut dyn Env,
    policy: &mut dyn FnMut(&[f32]) -> Vec<f32>,
    episodes: usize,
    seed_base: u64,
    options: &ResetOptions,
) -> Result<EvalResult, EnvError> {
    let mut returns = Vec::with_capacity(episodes);
    let mut lengths = Vec::with_capacity(episodes);
    for i in 0..episodes {
        let (mut obs, _) = env.reset(Some(seed_base.wrapping_add(i as u64)), options)?;
        let (mut ret, mut len) = (0.0, 0usize);
        loop {
            let a = env.action_space().unscale(&policy(&obs));
            let step = env.step(&a)?;
            ret += step.reward;
            len += 1;
            if step.done() {
                break;
            }
            obs = step.obs;
        }
        returns.push(ret);
        lengths.push(len);
    }
    Ok(EvalResult::from_episodes(returns, lengths))
}
