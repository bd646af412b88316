//! `check_env`: the environment checker (as SB3's and Gymnasium's), run on a factory so that it
//! can build fresh instances. Each check reports pass, fail with the reason, or skip.

use rand::Rng as _;

use crate::env::{Env, EnvError, ResetOptions, Step};
use crate::seed::stream;
use crate::space::BoxSpace;

#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Pass,
    Fail(String),
    Skip(String),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Check {
    pub name: &'static str,
    pub outcome: Outcome,
}

pub fn all_passed(checks: &[Check]) -> bool {
    checks.iter().all(|c| !matches!(c.outcome, Outcome::Fail(_)))
}

fn random_action(env: &dyn Env, rng: &mut crate::seed::Rng) -> Vec<f32> {
    let s = env.action_space();
    s.low().iter().zip(s.high()).map(|(&lo, &hi)| lo + (hi - lo) * rng.random::<f32>()).collect()
}

/// Runs up to `steps` random steps from `reset(seed)`, returning the trajectory.
fn rollout(env: &mut dyn Env, seed: u64, steps: usize, options: &ResetOptions) -> Result<Vec<Step>, EnvError> {
    let mut rng = stream(seed, "check-actions");
    env.reset(Some(seed), options)?;
    let mut out = Vec::new();
    for _ in 0..steps {
        let a = random_action(env, &mut rng);
        let step = env.step(&a)?;
        let done = step.done();
        out.push(step);
        if done {
            break;
        }
    }
    Ok(out)
}

/// Checks an environment built by `make` (already wrapped, e.g. by [`crate::wrappers::standard`]).
/// `options` is the reset option used throughout (e.g. a context).
pub fn check_env(make: &dyn Fn() -> Box<dyn Env>, options: &ResetOptions) -> Vec<Check> {
    let mut env = make();
    let (obs_space, act_space) = (env.observation_space().clone(), env.action_space().clone());
    let bounded =
        if act_space.is_bounded() { Outcome::Pass } else { Outcome::Fail("an action bound is infinite".into()) };
    let before_reset = match env.step(&vec![0.0; act_space.dim()]) {
        Err(EnvError::StepBeforeReset) => Outcome::Pass,
        Err(e) => Outcome::Fail(format!("wrong error: {e}")),
        Ok(_) => Outcome::Fail("step() before reset() succeeded".into()),
    };
    let reset = reset_observation(&mut *env, &obs_space, options);
    let random = random_steps(&mut *env, &obs_space, options);
    let same_seed = determinism(make, options);
    let mut env = make();
    let truncated = truncation(&mut *env, options);
    let after_end = step_after_end(&mut *env, act_space.dim(), options);
    let restored = save_load(make, options);
    [
        ("action space is bounded", bounded),
        ("step before reset is an error", before_reset),
        ("reset observation has the right shape, is finite and inside the space", reset),
        ("random steps: observations in the space, finite rewards, reward = sum of its terms", random),
        ("same seed gives the same trajectory", same_seed),
        ("truncation happens exactly at the time limit", truncated),
        ("step after the episode ended is an error", after_end),
        ("save_state / load_state restores the exact continuation", restored),
    ]
    .into_iter()
    .map(|(name, outcome)| Check { name, outcome })
    .collect()
}

/// The reset observation: the right size, finite, inside the space.
fn reset_observation(env: &mut dyn Env, obs_space: &BoxSpace, options: &ResetOptions) -> Outcome {
    let reset = env.reset(Some(0), options);
    match &reset {
        Err(e) => Outcome::Fail(format!("reset failed: {e}")),
        Ok((obs, _)) if obs.len() != obs_space.dim() => {
            Outcome::Fail(format!("{} components, space has {}", obs.len(), obs_space.dim()))
        }
        Ok((obs, _)) if !obs.iter().all(|v| v.is_finite()) => Outcome::Fail("non-finite value".into()),
        Ok((obs, _)) if !obs_space.contains(obs) => Outcome::Fail(format!("outside the space: {obs:?}")),
        Ok(_) => Outcome::Pass,
    }
}

/// Random steps over a few episodes: shapes, bounds, finiteness and reward = sum of terms.
fn random_steps(env: &mut dyn Env, obs_space: &BoxSpace, options: &ResetOptions) -> Outcome {
    let mut problems = Vec::new();
    for seed in 0..3u64 {
        match rollout(&mut *env, seed, 2_000, options) {
            Err(e) => problems.push(format!("step failed: {e}")),
            Ok(traj) => {
                for (t, s) in traj.iter().enumerate() {
                    if s.obs.len() != obs_space.dim() || !obs_space.contains(&s.obs) {
                        problems.push(format!("episode {seed} step {t}: observation outside the space"));
                    }
                    if !s.reward.is_finite() {
                        problems.push(format!("episode {seed} step {t}: reward {}", s.reward));
                    }
                    if s.info.terms.len() != env.reward_terms().len() {
                        problems.push(format!(
                            "episode {seed} step {t}: {} reward terms, reward_terms() names {}",
                            s.info.terms.len(),
                            env.reward_terms().len()
                        ));
                    }
                    let sum: f64 = s.info.terms.iter().sum();
                    if sum != s.reward {
                        problems.push(format!("episode {seed} step {t}: terms sum to {sum}, reward is {}", s.reward));
                    }
                }
            }
        }
        if problems.len() > 5 {
            break;
        }
    }
    if problems.is_empty() {
        Outcome::Pass
    } else {
        Outcome::Fail(problems.into_iter().take(5).collect::<Vec<_>>().join("; "))
    }
}

/// Same seed, same actions: the same trajectory, bit for bit; another seed, another one.
fn determinism(make: &dyn Fn() -> Box<dyn Env>, options: &ResetOptions) -> Outcome {
    let a = rollout(&mut *make(), 42, 300, options);
    let b = rollout(&mut *make(), 42, 300, options);
    let c = rollout(&mut *make(), 43, 300, options);
    match (a, b, c) {
        (Ok(a), Ok(b), Ok(c)) => {
            // Compared through their exact printed form, so that a NaN metric (a lap time
            // without a lap) equals itself.
            let (a, b, c) = (format!("{a:?}"), format!("{b:?}"), format!("{c:?}"));
            if a != b {
                Outcome::Fail("two runs with seed 42 differ".into())
            } else if a == c && a != "[]" {
                Outcome::Fail("seeds 42 and 43 give the same trajectory: reset ignores the seed".into())
            } else {
                Outcome::Pass
            }
        }
        _ => Outcome::Fail("a rollout failed".into()),
    }
}

/// Truncation at exactly the time limit.
fn truncation(env: &mut dyn Env, options: &ResetOptions) -> Outcome {
    match env.max_episode_steps() {
        None => Outcome::Skip("no time limit".into()),
        Some(limit) => {
            let mut outcome = Outcome::Skip("every try terminated before the limit".into());
            for seed in 0..20u64 {
                match rollout(&mut *env, seed, limit + 10, options) {
                    Err(e) => {
                        outcome = Outcome::Fail(format!("step failed: {e}"));
                        break;
                    }
                    Ok(traj) => {
                        let last = traj.last();
                        if last.is_some_and(|s| s.terminated) {
                            continue;
                        }
                        let early = traj.iter().position(|s| s.truncated);
                        outcome = match early {
                            Some(t) if t + 1 == limit => Outcome::Pass,
                            Some(t) => Outcome::Fail(format!("truncated after {} steps, limit {limit}", t + 1)),
                            None => Outcome::Fail(format!("not truncated after {} steps", traj.len())),
                        };
                        break;
                    }
                }
            }
            outcome
        }
    }
}

/// A step after the episode ended is refused.
fn step_after_end(env: &mut dyn Env, act_dim: usize, options: &ResetOptions) -> Outcome {
    let ended = rollout(&mut *env, 7, 100_000, options).is_ok_and(|t| t.last().is_some_and(Step::done));
    match env.step(&vec![0.0; act_dim]) {
        _ if !ended => Outcome::Skip("no episode ended within 100000 steps".into()),
        Err(EnvError::StepAfterDone) => Outcome::Pass,
        Err(e) => Outcome::Fail(format!("wrong error: {e}")),
        Ok(_) => Outcome::Fail("step() after the end succeeded".into()),
    }
}

/// A saved state restores the exact continuation.
fn save_load(make: &dyn Fn() -> Box<dyn Env>, options: &ResetOptions) -> Outcome {
    let mut env = make();
    (|| -> Result<Outcome, EnvError> {
        let mut rng = stream(5, "check-actions");
        env.reset(Some(5), options)?;
        for _ in 0..3 {
            let a = random_action(&*env, &mut rng);
            if env.step(&a)?.done() {
                return Ok(Outcome::Skip("episode ended within 3 steps".into()));
            }
        }
        let state = env.save_state();
        let actions: Vec<Vec<f32>> = (0..5).map(|_| random_action(&*env, &mut rng)).collect();
        let run = |env: &mut dyn Env| -> Result<Vec<Step>, EnvError> {
            let mut out = Vec::new();
            for a in &actions {
                let s = env.step(a)?;
                let done = s.done();
                out.push(s);
                if done {
                    break;
                }
            }
            Ok(out)
        };
        let first = run(&mut *env)?;
        let mut fresh = make();
        fresh.load_state(&state)?;
        let second = run(&mut *fresh)?;
        Ok(if format!("{first:?}") == format!("{second:?}") {
            Outcome::Pass
        } else {
            Outcome::Fail("continuations differ".into())
        })
    })()
    .unwrap_or_else(|e| Outcome::Fail(e.to_string()))
}
